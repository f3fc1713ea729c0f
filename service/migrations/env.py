"""Alembic environment: migrates the engine handed over by service.db.Database.migrate."""

from __future__ import annotations

from alembic import context

from service.db.models import Base

config = context.config
target_metadata = Base.metadata


def run_migrations_online() -> None:
    """Run the migrations on the connection or engine handed over in config.attributes."""
    connection = config.attributes.get("connection")
    if connection is not None:  # handed over by Database.migrate (PostgreSQL, locked)
        context.configure(connection=connection, target_metadata=target_metadata)
        with context.begin_transaction():
            context.run_migrations()
        return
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
