"""A worker node: a Celery worker consuming the tcsr queue, with a reconciler
(service.reconcile) of its own that mends jobs while the API is down."""

from __future__ import annotations

import os

from service.settings import Settings, get_settings


def node_settings(*, device: str | None = None, concurrency: int | None = None,
                  threads: int | None = None) -> Settings:
    """The settings with these overrides, set in the environment because the pool's
    processes read their settings from the environment they inherit."""
    if device:
        os.environ["TCSR_DEVICE"] = device
    if concurrency is not None:
        os.environ["TCSR_WORKER_CONCURRENCY"] = str(concurrency)
    if threads is not None:
        os.environ["TCSR_SOLVER_THREADS"] = str(threads)
    get_settings.cache_clear()
    return get_settings()


def run_node(settings: Settings, *, loglevel: str = "INFO", hostname: str | None = None
             ) -> None:
    """Migrate the database, start the reconciler and run the Celery worker (blocks
    until it is stopped). One job at a time runs in the solo pool, more in prefork."""
    from service.db import Database
    from service.reconcile import Reconciler
    from worker.app import create_worker_app

    worker = create_worker_app(settings)
    app = worker.app

    concurrency = settings.worker_concurrency
    db = Database(settings.resolved_database_url())
    db.migrate()
    reconciler = Reconciler(db, worker.queue, settings)  # mends while the API is down
    reconciler.start()
    argv = ["worker", "--loglevel", loglevel, "-Q", app.conf.task_default_queue,
            "--without-gossip", "--without-mingle",
            "--pool", "solo" if concurrency == 1 else "prefork",
            "--concurrency", str(concurrency)]
    if hostname:
        argv += ["--hostname", hostname]
    try:
        app.worker_main(argv)
    finally:
        reconciler.stop.set()
