"""Subcommands of `tcsr` that start or talk to the HTTP service.

serve: the API (+ one in-process Celery worker unless --no-worker).
submit / status / download: the Python client (service.client) on the command line.
token: create an API token for a user (stored hashed in the database).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

DEFAULT_SERVER = os.environ.get("TCSR_SERVER", "http://127.0.0.1:8000")


def add_commands(subparsers: argparse._SubParsersAction) -> None:
    """Register the service's subcommands (serve, submit, status, download, token)."""
    p = subparsers.add_parser(
        "serve", help="start the HTTP service (API + one in-process worker)",
        description="Start the API. By default it also runs one Celery worker in the same "
                    "process (in-memory broker), with SQLite and an artifact folder under "
                    "--data-dir: nothing else to install. For scale: --no-worker plus "
                    "`tcsr worker` processes, with TCSR_BROKER_URL and TCSR_DATABASE_URL.")
    p.add_argument("--host", default=None, help="listen address (default TCSR_HOST or 127.0.0.1)")
    p.add_argument("--port", type=int, default=None, help="port (default TCSR_PORT or 8000)")
    p.add_argument("--data-dir", default=None, help="artifact store and SQLite folder")
    p.add_argument("--no-worker", action="store_true",
                   help="run no worker in this process (separate `tcsr worker`s do the jobs)")
    p.set_defaults(handler=serve)

    p = subparsers.add_parser("submit", help="upload a sequence to a tcsr server",
                              description="Upload a sequence (a zip, an NPZ, or per-frame "
                                          "files) and queue its reconstruction.")
    p.add_argument("inputs", nargs="+", help="the sequence file(s)")
    _server_args(p)
    p.add_argument("--method", default="our")
    p.add_argument("--preset", default="fast")
    p.add_argument("--name", default="")
    p.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                   help="a solver parameter (repeatable), e.g. --param iterations=500")
    p.add_argument("--ground-truth", default=None, help="NPZ: vertices (T, V, 3), faces")
    p.add_argument("--job-id", default=None, help="choose the job id (safe to retry)")
    p.add_argument("--wait", action="store_true", help="follow progress until it finishes")
    p.set_defaults(handler=submit)

    p = subparsers.add_parser("status", help="show one job or list your jobs")
    p.add_argument("job", nargs="?", help="job id (omit to list)")
    _server_args(p)
    p.add_argument("--json", action="store_true", help="print the raw JSON")
    p.set_defaults(handler=status)

    p = subparsers.add_parser("download", help="download a job's assets")
    p.add_argument("job")
    p.add_argument("assets", nargs="*", help="asset names (default: all)")
    _server_args(p)
    p.add_argument("--out", default=".", help="folder to write into")
    p.set_defaults(handler=download)

    p = subparsers.add_parser("token", help="create an API token for a user")
    p.add_argument("user")
    p.set_defaults(handler=token)


def _server_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--server", default=DEFAULT_SERVER, help=f"server URL ({DEFAULT_SERVER})")
    p.add_argument("--token", default=os.environ.get("TCSR_TOKEN"),
                   help="API token (default TCSR_TOKEN)")


def _prepare_samples(data_dir: Path) -> list[Path]:
    """Write the sample sequences (mesh-sequence NPZ with ground truth) on first start."""
    folder = data_dir / "samples"
    if folder.is_dir():
        return sorted(folder.glob("*.npz"))
    import numpy as np

    from solver.samples import SAMPLES, make_sample

    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for name in SAMPLES:
        s = make_sample(name)
        path = folder / f"{name}.npz"
        tmp = folder / f".{name}.npz.part"
        with open(tmp, "wb") as fh:
            np.savez(fh, vertices=s.gt_vertices, faces=s.faces)
        tmp.replace(path)
        out.append(path)
    return out


def serve(args: argparse.Namespace) -> int:
    """`tcsr serve`: migrate, requeue, start the worker (unless --no-worker), serve HTTP."""
    import logging

    import uvicorn

    from service.app import create_app
    from service.settings import Settings, is_loopback, masked

    overrides = {k: v for k, v in {"host": args.host, "port": args.port,
                                   "data_dir": args.data_dir}.items() if v is not None}
    settings = Settings(**overrides)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: "
                                                   "%(message)s")
    logging.getLogger("alembic").setLevel(logging.WARNING)
    auth = settings.auth_enabled()
    if auth and not settings.token_map():
        print("tcsr serve: note: auth is on and TCSR_TOKENS is empty; only tokens made "
              "with `tcsr token USER` will work")
    if not auth and not is_loopback(settings.host):
        print(f"tcsr serve: refusing to listen on {settings.host} without auth "
              "(TCSR_AUTH=off); use a loopback address or set tokens")
        return 2
    embedded = not args.no_worker
    # the in-process worker comes from the composing layer (worker.cli), never imported here
    worker_factory = getattr(args, "embedded_worker_factory", None) if embedded else None
    if embedded and worker_factory is None:
        print("tcsr serve: no in-process worker is available here; use --no-worker")
        return 2
    if not embedded and settings.broker_url.startswith("memory"):
        print("tcsr serve: note: --no-worker with the in-process broker: jobs are accepted "
              "but nothing runs them (set TCSR_BROKER_URL to a Redis URL for `tcsr worker`)")
    if embedded and not settings.broker_url.startswith("memory"):
        print(f"tcsr serve: in-process worker on broker {settings.broker_url}")
    samples = _prepare_samples(settings.data_dir)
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
    app = create_app(settings, embedded_worker_factory=worker_factory)
    uvicorn.run(app, host=settings.host, port=settings.port, log_level="warning")
    return 0


def _params(pairs: list[str]) -> dict:
    out = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise SystemExit(f"--param {pair!r}: expected KEY=VALUE")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def _bar(job: dict) -> None:
    pct = float(job.get("progress", 0))
    filled = int(pct / 100 * 30)
    losses = " ".join(f"{k}={v:.4g}" for k, v in list((job.get("losses") or {}).items())[:3])
    line = (f"\r[{'#' * filled}{'.' * (30 - filled)}] {pct:5.1f}% {job.get('status')} "
            f"{job.get('stage')} it {job.get('iteration')}/{job.get('total_iterations')} "
            f"{losses}")
    sys.stderr.write(line[:160].ljust(100))
    sys.stderr.flush()


def submit(args: argparse.Namespace) -> int:
    """`tcsr submit`: upload, print the job id, optionally follow it to the end."""
    from service.client import ApiError, Client

    with Client(args.server, args.token) as c:
        try:
            job = c.submit(args.inputs, method=args.method, preset=args.preset,
                           params=_params(args.param), name=args.name,
                           ground_truth=args.ground_truth, job_id=args.job_id)
            print(job["id"])
            sys.stdout.flush()
            if not args.wait:
                return 0
            job = c.wait(job["id"], progress=_bar)
            sys.stderr.write("\n")
        except ApiError as exc:
            print(f"tcsr submit: {exc}", file=sys.stderr)
            return 1
        print(f"{job['status']}" + (f": {job['error']}" if job.get("error") else ""))
        for name, value in (job.get("metrics") or {}).items():
            print(f"  {name} = {value:.4g}")
        if job.get("quality"):
            print(f"quality: {job['quality']['verdict']}")
            for reason in job["quality"]["reasons"]:
                print(f"  - {reason}")
        return 0 if job["status"] == "succeeded" else 1


def status(args: argparse.Namespace) -> int:
    """`tcsr status [JOB]`."""
    from service.client import ApiError, Client

    with Client(args.server, args.token) as c:
        try:
            data = c.job(args.job) if args.job else c.jobs()
        except ApiError as exc:
            print(f"tcsr status: {exc}", file=sys.stderr)
            return 1
    if args.json:
        print(json.dumps(data, indent=2))
        return 0
    for job in [data] if args.job else data["items"]:
        quality = f"  quality: {job['quality']['verdict']}" if job.get("quality") else ""
        print(f"{job['id']}  {job['status']:<9} {job['progress']:5.1f}%  {job['stage']:<14} "
              f"{job['name']}" + (f"  error: {job['error']}" if job.get("error") else "")
              + quality)
    return 0


def download(args: argparse.Namespace) -> int:
    """`tcsr download JOB [ASSET ...] --out DIR`."""
    from service.client import ApiError, Client

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with Client(args.server, args.token) as c:
        try:
            names = args.assets or c.assets(args.job)
            for name in names:
                dest = out / name
                dest.parent.mkdir(parents=True, exist_ok=True)
                print(c.download(args.job, name, dest))
        except ApiError as exc:
            print(f"tcsr download: {exc}", file=sys.stderr)
            return 1
    return 0


def token(args: argparse.Namespace) -> int:
    """`tcsr token USER`: print a new API token for USER."""
    from service.auth import create_token
    from service.db import Database
    from service.settings import get_settings

    db = Database(get_settings().resolved_database_url())
    db.migrate()
    print(create_token(db, args.user))
    return 0
