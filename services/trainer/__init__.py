"""The trainer service: starts training runs as worker processes and reports their progress."""
