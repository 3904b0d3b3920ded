"""The student service: POST /decide on the trained policy, versioned models, hot reload."""
