"""Engine, sessions and migrations (Alembic) for one database URL."""

from __future__ import annotations

import os
import weakref
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from sqlalchemy import create_engine, event, text
from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session, sessionmaker

MIGRATIONS = Path(__file__).resolve().parents[1] / "migrations"


class Database:
    """A database: engine + session factory; `migrate()` brings the schema to head."""

    def __init__(self, url: str) -> None:
        self.url = url
        kwargs: dict = {"future": True, "pool_pre_ping": True}
        if url.startswith("sqlite"):
            kwargs["connect_args"] = {"check_same_thread": False, "timeout": 30}
            path = url.split(":///", 1)[-1].split("?", 1)[0]
            if path and path != ":memory:":
                Path(path).parent.mkdir(parents=True, exist_ok=True)
        self.engine: Engine = create_engine(url, **kwargs)
        if url.startswith("sqlite"):
            event.listen(self.engine, "connect", _sqlite_pragmas)
        self.sessions = sessionmaker(self.engine, expire_on_commit=False)
        os.register_at_fork(after_in_child=_forget_pool_in_child(weakref.ref(self)))

    def migrate(self) -> None:
        """Run the Alembic migrations up to head (idempotent)."""
        from alembic import command
        from alembic.config import Config

        cfg = Config()
        cfg.set_main_option("script_location", str(MIGRATIONS))
        if self.engine.dialect.name != "postgresql":
            cfg.attributes["connection_engine"] = self.engine
            command.upgrade(cfg, "head")
            return
        # the API and every worker migrate at start: one at a time (advisory lock)
        with self.engine.connect() as conn:
            conn.execute(text("SELECT pg_advisory_lock(74637372)"))
            conn.commit()
            try:
                cfg.attributes["connection"] = conn
                command.upgrade(cfg, "head")
                conn.commit()
            finally:
                conn.execute(text("SELECT pg_advisory_unlock(74637372)"))
                conn.commit()

    @contextmanager
    def session(self) -> Iterator[Session]:
        """A session that commits on success and rolls back on error."""
        with self.sessions() as s:
            try:
                yield s
                s.commit()
            except BaseException:
                s.rollback()
                raise

    def dispose(self) -> None:
        """Close every pooled connection."""
        self.engine.dispose()


def _forget_pool_in_child(ref: weakref.ref) -> Callable[[], None]:
    """After a fork (Celery's prefork pool): the child drops the parent's pooled
    connections without closing them, so it neither uses nor ends the parent's
    sockets (SQLAlchemy's advice for forked processes)."""

    def forget() -> None:
        db = ref()
        if db is not None:
            db.engine.dispose(close=False)

    return forget


def _sqlite_pragmas(dbapi_conn, _record) -> None:
    """WAL (readers do not block the worker's writes) and enforced foreign keys."""
    cur = dbapi_conn.cursor()
    cur.execute("PRAGMA journal_mode=WAL")
    cur.execute("PRAGMA foreign_keys=ON")
    cur.execute("PRAGMA busy_timeout=30000")
    cur.close()
