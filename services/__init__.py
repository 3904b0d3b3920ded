"""TeLL-Drive services: each is ``services.<name>.app:create_app(settings)``."""
