"""TeLL-Drive: teacher LLM-guided deep reinforcement learning for autonomous driving."""

__version__ = "0.1.0"
