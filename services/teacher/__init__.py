"""The teacher service: the Decision Engine of ``telldrive.teachers`` over HTTP and a queue."""
