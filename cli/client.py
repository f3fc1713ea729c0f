"""`tcsr submit`, `tcsr status` and `tcsr download` (service.client on the command
line) and `tcsr token` (an API token for a user, stored hashed in the database)."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Any

import click

from cli.base import Argument, Command, Option

DEFAULT_SERVER = os.environ.get("TCSR_SERVER", "http://127.0.0.1:8000")


def server_options(f: Any) -> Any:
    """--server and --token, the options of every command that talks to a server."""
    f = click.option("--token", cls=Option, default=os.environ.get("TCSR_TOKEN"),
                     help="API token (default TCSR_TOKEN)")(f)
    return click.option("--server", cls=Option, default=DEFAULT_SERVER,
                        help=f"server URL ({DEFAULT_SERVER})")(f)


def parse_params(pairs: tuple[str, ...]) -> dict[str, Any]:
    """KEY=VALUE pairs as a dict, each value JSON where it parses, text otherwise;
    ValueError for a pair without "="."""
    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise ValueError(f"--param {pair!r}: expected KEY=VALUE")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def _bar(job: dict) -> None:
    """One line of a job's progress on stderr, redrawn in place."""
    pct = float(job.get("progress", 0))
    filled = int(pct / 100 * 30)
    losses = " ".join(f"{k}={v:.4g}" for k, v in list((job.get("losses") or {}).items())[:3])
    line = (f"\r[{'#' * filled}{'.' * (30 - filled)}] {pct:5.1f}% {job.get('status')} "
            f"{job.get('stage')} it {job.get('iteration')}/{job.get('total_iterations')} "
            f"{losses}")
    sys.stderr.write(line[:160].ljust(100))
    sys.stderr.flush()


@click.command(cls=Command, short_help="upload a sequence to a tcsr server",
               help="Upload a sequence (a zip, an NPZ, or per-frame files) and queue its "
                    "reconstruction.")
@click.argument("inputs", cls=Argument, nargs=-1, required=True, help="the sequence file(s)")
@server_options
@click.option("--method", cls=Option, default="our")
@click.option("--preset", cls=Option, default="fast")
@click.option("--name", cls=Option, default="")
@click.option("--param", cls=Option, multiple=True, metavar="KEY=VALUE",
              help="a solver parameter (repeatable), e.g. --param iterations=500")
@click.option("--ground-truth", cls=Option, default=None,
              help="NPZ: vertices (T, V, 3), faces")
@click.option("--job-id", cls=Option, default=None, help="choose the job id (safe to retry)")
@click.option("--wait", cls=Option, is_flag=True, help="follow progress until it finishes")
def submit(inputs: tuple[str, ...], server: str, token: str | None, method: str, preset: str,
           name: str, param: tuple[str, ...], ground_truth: str | None, job_id: str | None,
           wait: bool) -> int:
    """Upload, print the job id, optionally follow it to the end."""
    from service.client import ApiError, Client

    try:
        params = parse_params(param)
    except ValueError as exc:
        print(exc, file=sys.stderr)
        return 1
    with Client(server, token) as c:
        try:
            job = c.submit(list(inputs), method=method, preset=preset, params=params,
                           name=name, ground_truth=ground_truth, job_id=job_id)
            print(job["id"])
            sys.stdout.flush()
            if not wait:
                return 0
            job = c.wait(job["id"], progress=_bar)
            sys.stderr.write("\n")
        except ApiError as exc:
            print(f"tcsr submit: {exc}", file=sys.stderr)
            return 1
        print(f"{job['status']}" + (f": {job['error']}" if job.get("error") else ""))
        for metric, value in (job.get("metrics") or {}).items():
            print(f"  {metric} = {value:.4g}")
        if job.get("quality"):
            print(f"quality: {job['quality']['verdict']}")
            for reason in job["quality"]["reasons"]:
                print(f"  - {reason}")
        return 0 if job["status"] == "succeeded" else 1


@click.command(cls=Command, short_help="show one job or list your jobs")
@click.argument("job", cls=Argument, required=False, default=None,
                help="job id (omit to list)")
@server_options
@click.option("--json", "as_json", cls=Option, is_flag=True, help="print the raw JSON")
def status(job: str | None, server: str, token: str | None, as_json: bool) -> int:
    from service.client import ApiError, Client

    with Client(server, token) as c:
        try:
            data = c.job(job) if job else c.jobs()
        except ApiError as exc:
            print(f"tcsr status: {exc}", file=sys.stderr)
            return 1
    if as_json:
        print(json.dumps(data, indent=2))
        return 0
    for row in [data] if job else data["items"]:
        quality = f"  quality: {row['quality']['verdict']}" if row.get("quality") else ""
        print(f"{row['id']}  {row['status']:<9} {row['progress']:5.1f}%  {row['stage']:<14} "
              f"{row['name']}" + (f"  error: {row['error']}" if row.get("error") else "")
              + quality)
    return 0


@click.command(cls=Command, short_help="download a job's assets")
@click.argument("job", cls=Argument)
@click.argument("assets", cls=Argument, nargs=-1, help="asset names (default: all)")
@server_options
@click.option("--out", cls=Option, default=".", help="folder to write into")
def download(job: str, assets: tuple[str, ...], server: str, token: str | None,
             out: str) -> int:
    from service.client import ApiError, Client

    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    with Client(server, token) as c:
        try:
            for name in assets or c.assets(job):
                dest = folder / name
                dest.parent.mkdir(parents=True, exist_ok=True)
                print(c.download(job, name, dest))
        except ApiError as exc:
            print(f"tcsr download: {exc}", file=sys.stderr)
            return 1
    return 0


@click.command(cls=Command, short_help="create an API token for a user")
@click.argument("user", cls=Argument)
def token(user: str) -> int:
    """Print a new API token for USER."""
    from service.auth import create_token
    from service.db import Database
    from service.settings import get_settings

    db = Database(get_settings().resolved_database_url())
    db.migrate()
    print(create_token(db, user))
    return 0

