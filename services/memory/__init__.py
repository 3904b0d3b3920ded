"""The Memory Repository service: the store of ``telldrive.memory`` over HTTP."""
