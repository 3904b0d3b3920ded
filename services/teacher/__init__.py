"""The teacher service: Decision Engine, LLM backends, Reflective Evaluator, queue worker."""
