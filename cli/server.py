"""`tcsr serve` (the API, with one in-process worker unless --no-worker) and
`tcsr worker` (a Celery worker for a service at scale)."""

from __future__ import annotations

import logging
import sys

import click

from cli.base import Command, Option

LOG_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


@click.command(
    cls=Command, short_help="start the HTTP service (API + one in-process worker)",
    help="Start the API. By default it also runs one Celery worker in the same process "
         "(in-memory broker), with SQLite and an artifact folder under --data-dir: nothing "
         "else to install. For scale: --no-worker plus `tcsr worker` processes, with "
         "TCSR_BROKER_URL and TCSR_DATABASE_URL.")
@click.option("--host", cls=Option, default=None,
              help="listen address (default TCSR_HOST or 127.0.0.1)")
@click.option("--port", cls=Option, type=int, default=None,
              help="port (default TCSR_PORT or 8000)")
@click.option("--data-dir", cls=Option, default=None, help="artifact store and SQLite folder")
@click.option("--no-worker", cls=Option, is_flag=True,
              help="run no worker in this process (separate `tcsr worker`s do the jobs)")
def serve(host: str | None, port: int | None, data_dir: str | None, no_worker: bool) -> int:
    """Check the settings, write the sample files, say where everything is, serve HTTP."""
    import uvicorn

    from service.app import create_app
    from service.settings import Settings, is_loopback, masked
    from solver.samples import write_sample_library

    overrides = {k: v for k, v in {"host": host, "port": port, "data_dir": data_dir}.items()
                 if v is not None}
    settings = Settings(**overrides)
    logging.basicConfig(level=logging.INFO, format=LOG_FORMAT)
    logging.getLogger("alembic").setLevel(logging.WARNING)
    auth = settings.auth_enabled()
    if auth and not settings.token_map():
        print("tcsr serve: note: auth is on and TCSR_TOKENS is empty; only tokens made "
              "with `tcsr token USER` will work")
    if not auth and not is_loopback(settings.host):
        print(f"tcsr serve: refusing to listen on {settings.host} without auth "
              "(TCSR_AUTH=off); use a loopback address or set tokens")
        return 2
    embedded = not no_worker
    if not embedded and settings.broker_url.startswith("memory"):
        print("tcsr serve: note: --no-worker with the in-process broker: jobs are accepted "
              "but nothing runs them (set TCSR_BROKER_URL to a Redis URL for `tcsr worker`)")
    if embedded and not settings.broker_url.startswith("memory"):
        print(f"tcsr serve: in-process worker on broker {settings.broker_url}")
    samples = write_sample_library(settings.data_dir / "samples")
    base = f"http://{settings.host}:{settings.port}"
    print(f"tcsr serve: {base}/  (API {base}/api/v1, docs {base}/api/v1/docs)")
    print(f"tcsr serve: database {masked(settings.resolved_database_url())}, "
          f"artifacts {settings.data_dir.resolve()}, broker {masked(settings.broker_url)}")
    print("tcsr serve: " + ("one worker in this process" if embedded else
                            "no worker in this process (run `tcsr worker`)"))
    if auth:
        print("tcsr serve: auth ON: requests need 'Authorization: Bearer TOKEN'")
    else:
        print("tcsr serve: auth OFF: no API token needed because the server listens on "
              "loopback only; every request acts as the user 'local'")
    if samples:
        print(f"tcsr serve: try a sample: tcsr submit {samples[0]} --server {base} --wait")
    sys.stdout.flush()
    # the composing layer gives the API its in-process worker (service never imports worker)
    from worker.embedded import EmbeddedWorker

    app = create_app(settings, embedded_worker_factory=EmbeddedWorker if embedded else None)
    uvicorn.run(app, host=settings.host, port=settings.port, log_level="warning")
    return 0


@click.command(
    cls=Command, short_help="run a Celery worker that executes reconstruction jobs",
    help="A Celery worker for the jobs of a tcsr service. Set TCSR_BROKER_URL (Redis), "
         "TCSR_DATABASE_URL (PostgreSQL) and TCSR_DATA_DIR (the shared artifact store) to "
         "the same values as the API's.")
@click.option("--concurrency", cls=Option, type=int, default=None,
              help="jobs run at once (solo pool for 1, prefork otherwise; default "
                   "TCSR_WORKER_CONCURRENCY or 1)")
@click.option("--threads", cls=Option, type=int, default=None,
              help="CPU threads per job (default TCSR_SOLVER_THREADS, or 0: the worker's "
                   "cores divided by --concurrency)")
@click.option("--device", cls=Option, default=None, help="solver device: auto, cpu, cuda")
@click.option("--hostname", cls=Option, default=None,
              help="Celery node name (default tcsr@HOST)")
@click.option("--loglevel", cls=Option, default="INFO")
def worker(concurrency: int | None, threads: int | None, device: str | None,
           hostname: str | None, loglevel: str) -> int:
    """Start a worker node (blocks until it is stopped)."""
    from worker.node import node_settings, run_node

    settings = node_settings(device=device, concurrency=concurrency, threads=threads)
    if settings.broker_url.startswith("memory"):
        print("tcsr worker: TCSR_BROKER_URL is memory:// (in-process); a separate worker "
              "needs a shared broker such as redis://HOST:6379/0")
        return 2
    logging.basicConfig(level=loglevel.upper(), format=LOG_FORMAT)
    logging.getLogger("alembic").setLevel(logging.WARNING)
    run_node(settings, loglevel=loglevel, hostname=hostname)
    return 0

