"""What every service shares over HTTP (not a service): building the app, its background tasks
and its ``app.state`` dependencies (app.py), the bearer-token check (auth.py), the error body
(errors.py), the liveness / readiness probes with their body (health.py) and the Prometheus
series of a service (metrics.py)."""
