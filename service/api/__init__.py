"""The REST API (FastAPI): `create_app(settings)` in `service.api.main`."""
