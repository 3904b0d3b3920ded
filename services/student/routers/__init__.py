"""Routers of the student service: decisions, model management, health and metrics."""
