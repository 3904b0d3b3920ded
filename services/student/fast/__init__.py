"""The student's speed layer: the same answers as the reference path, in less time.

Each piece has a readable reference that the service can run instead and that tests hold it
equal to (tests/services/student/test_reference.py):

- ``engine.NumpyEngine``: the policy compiled to a few preallocated numpy calls; reference
  ``services.student.engine.TorchEngine``;
- ``asgi``: POST /decide[/batch] answered in front of FastAPI; reference the routes
  (``services.student.routers.decide``);
- ``replies.ReplyTemplate``: the /decide reply from a per-model %-format; reference
  ``services.student.replies.ModelReplies`` (pydantic);
- ``collector.DecisionStats``: the decision counter and histogram; reference
  ``services.student.metrics.DecisionSeries`` (prometheus_client).

Settings: ``engine`` picks the engine (``numpy``, ``torch``); ``fast_path`` the other three.
Measured in bench/decide_latency.py.
"""
