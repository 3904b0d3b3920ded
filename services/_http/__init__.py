"""What every service shares over HTTP (not a service): the error body (errors.py) and the
liveness / readiness probes with their body (health.py)."""
