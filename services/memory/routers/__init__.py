"""Thin routers: validate, call the store, map its errors to status codes."""
