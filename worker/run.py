"""`tcsr worker`: a Celery worker consuming the tcsr queue, with a reconciler
(service.reconcile) of its own."""

from __future__ import annotations

import argparse
import logging
import os


def add_worker_command(subparsers: argparse._SubParsersAction) -> None:
    """Register `tcsr worker` on the tcsr parser."""
    p = subparsers.add_parser(
        "worker", help="run a Celery worker that executes reconstruction jobs",
        description="A Celery worker for the jobs of a tcsr service. Set TCSR_BROKER_URL "
                    "(Redis), TCSR_DATABASE_URL (PostgreSQL) and TCSR_DATA_DIR (the shared "
                    "artifact store) to the same values as the API's.")
    p.add_argument("--concurrency", type=int, default=None,
                   help="jobs run at once (solo pool for 1, prefork otherwise; default "
                        "TCSR_WORKER_CONCURRENCY or 1)")
    p.add_argument("--threads", type=int, default=None,
                   help="CPU threads per job (default TCSR_SOLVER_THREADS, or 0: the "
                        "worker's cores divided by --concurrency)")
    p.add_argument("--device", default=None, help="solver device: auto, cpu, cuda")
    p.add_argument("--hostname", default=None, help="Celery node name (default tcsr@HOST)")
    p.add_argument("--loglevel", default="INFO")
    p.set_defaults(handler=run_worker)


def run_worker(args: argparse.Namespace) -> int:
    """Start the worker (blocks until it is stopped)."""
    if args.device:
        os.environ["TCSR_DEVICE"] = args.device
    # The pool's processes read these from their settings (inherited environment).
    if args.concurrency is not None:
        os.environ["TCSR_WORKER_CONCURRENCY"] = str(args.concurrency)
    if args.threads is not None:
        os.environ["TCSR_SOLVER_THREADS"] = str(args.threads)
    from service.settings import get_settings

    get_settings.cache_clear()
    settings = get_settings()
    concurrency = settings.worker_concurrency
    if settings.broker_url.startswith("memory"):
        print("tcsr worker: TCSR_BROKER_URL is memory:// (in-process); a separate worker "
              "needs a shared broker such as redis://HOST:6379/0")
        return 2
    logging.basicConfig(level=args.loglevel.upper(),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    logging.getLogger("alembic").setLevel(logging.WARNING)
    from service.db import Database
    from service.reconcile import Reconciler
    from worker.app import create_worker_app

    worker = create_worker_app(settings)
    app = worker.app
    db = Database(settings.resolved_database_url())
    db.migrate()
    reconciler = Reconciler(db, worker.queue, settings)  # mends while the API is down
    reconciler.start()
    argv = ["worker", "--loglevel", args.loglevel, "-Q", app.conf.task_default_queue,
            "--without-gossip", "--without-mingle",
            "--pool", "solo" if concurrency == 1 else "prefork",
            "--concurrency", str(concurrency)]
    if args.hostname:
        argv += ["--hostname", args.hostname]
    try:
        app.worker_main(argv)
    finally:
        reconciler.stop.set()
    return 0
