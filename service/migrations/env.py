"""Alembic environment: migrates the engine handed over by service.db.Database.migrate."""

from __future__ import annotations

from alembic import context

from service.db.models import Base

config = context.config
target_metadata = Base.metadata


def run_migrations_online() -> None:
    """Run the migrations on the engine passed in config.attributes["connection_engine"]."""
    engine = config.attributes.get("connection_engine")
    if engine is None:
        from sqlalchemy import create_engine

        from service.settings import get_settings

        engine = create_engine(get_settings().resolved_database_url())
    with engine.begin() as connection:
        context.configure(
            connection=connection,
            target_metadata=target_metadata,
            render_as_batch=connection.dialect.name == "sqlite",
        )
        context.run_migrations()


run_migrations_online()
