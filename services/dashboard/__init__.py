"""The dashboard: one web page over every service's /metrics and the training curves."""
