"""Thin HTTP routers of the teacher service."""
