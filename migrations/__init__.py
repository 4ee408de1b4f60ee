"""Alembic migrations: the only way tables are created or changed (`service.db.upgrade(url)`)."""
