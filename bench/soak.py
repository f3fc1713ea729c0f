"""Soak: the scale topology under load while its parts fail, on loopback.

    .venv/bin/python bench/soak.py [--minutes 5] [--clients 8] [--workers 2]
                                   [--database postgresql|sqlite]

`tcsr serve --no-worker` (auth on, two users), `--workers` `tcsr worker`
processes, a private Redis (started here on a free port) as the broker, and
PostgreSQL (a fresh schema of database `test` on 127.0.0.1:5432) or SQLite as the
database. `--clients` threads each submit small sample jobs, poll them, open
their event streams, download their results and delete most of them, for
--minutes. Meanwhile a worker is SIGKILLed every 10-25 s (and started again
1-3 s later), and Redis is restarted once, halfway (its queue is lost: the API's
reconciler must send those jobs again). Then the clients stop and the jobs left
get --grace seconds to end.

Prints one table: requests, jobs submitted / completed / failed, lost (jobs that
never ended, must be 0), run twice (jobs that two runs completed, from the
workers' logs, must be 0), HTTP 5xx (must be 0), the p50 / p99 latency of
`GET /jobs/{id}` and the API's peak RSS.
"""

from __future__ import annotations

import argparse
import collections
import os
import random
import re
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
TCSR = str(Path(sys.executable).with_name("tcsr"))
TOKENS = {"ann": "ann-soak-token-0123456789", "bob": "bob-soak-token-9876543210"}
PARAMS = {"model.n_patches": 2, "model.code_size": 32, "model.encoder_widths": [32, 32],
          "model.decoder_widths": [32, 32], "sampling.points_per_frame": 200,
          "sampling.atlas_points": 200,
          "losses.rigid_copies": 2, "outputs.eval_points": 500, "outputs.mesh_resolution": 8,
          "outputs.log_every": 10,
          "input.max_points": 500, "refine.steps": 20, "quality.recovery_attempts": 0,
          "outputs.checkpoint_every_s": 1.0}
TERMINAL = {"succeeded", "failed", "canceled"}
PG_ADMIN = "postgresql://postgres@127.0.0.1:5432/test"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Redis:
    """A private redis-server (no persistence) on one port; restart() loses its data."""

    def __init__(self, folder: Path) -> None:
        self.port = free_port()
        self.folder = folder
        self.proc: subprocess.Popen | None = None
        self.start()

    def start(self) -> None:
        self.proc = subprocess.Popen(
            ["redis-server", "--port", str(self.port), "--bind", "127.0.0.1", "--save", "",
             "--appendonly", "no", "--dir", str(self.folder)],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        for _ in range(100):
            try:
                socket.create_connection(("127.0.0.1", self.port), 0.2).close()
                return
            except OSError:
                time.sleep(0.1)
        raise RuntimeError("redis-server did not start")

    def restart(self) -> None:
        self.stop()
        self.start()

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)


class Proc:
    """A child process with its output in a log file."""

    def __init__(self, args: list[str], env: dict[str, str], log: Path) -> None:
        self.args, self.env, self.log_path = args, env, log
        self.proc: subprocess.Popen | None = None
        self.start()

    def start(self) -> None:
        with open(self.log_path, "ab") as log:
            self.proc = subprocess.Popen(self.args, env=self.env, stdout=log,
                                         stderr=subprocess.STDOUT, cwd=ROOT,
                                         start_new_session=True)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                self.kill()


class Tally:
    """What the clients saw, shared by their threads."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.requests = 0
        self.server_errors: list[str] = []
        self.poll_latency: list[float] = []
        self.submitted: dict[str, str] = {}  # job id -> user
        self.deleted: set[str] = set()
        self.ended: dict[str, str] = {}  # job id -> the terminal status a client saw
        self.refused: collections.Counter[int] = collections.Counter()

    def saw(self, r: httpx.Response, what: str) -> httpx.Response:
        with self.lock:
            self.requests += 1
            if r.status_code >= 500:
                self.server_errors.append(f"{what}: {r.status_code} {r.text[:200]}")
        return r


def client_loop(url: str, user: str, tally: Tally, stop: threading.Event,
                rng: random.Random) -> None:
    """Submit a job, follow it to its end, fetch its results, delete it (mostly)."""
    headers = {"Authorization": f"Bearer {TOKENS[user]}"}
    with httpx.Client(base_url=f"{url}/api/v1", headers=headers, timeout=60) as http:
        while not stop.is_set():
            body = {"sample": rng.choice(["sheet", "cylinder"]), "job_id": str(uuid.uuid4()),
                    "sample_options": {"n_frames": 3, "n_points": 200},
                    "params": {**PARAMS, "schedule.iterations": rng.randint(60, 200)}}
            try:
                r = tally.saw(http.post("/jobs/from-sample", json=body), "submit")
                if r.status_code in (409, 429):
                    tally.refused[r.status_code] += 1
                    time.sleep(1.0)
                    continue
                if r.status_code != 201:
                    continue
                job_id = r.json()["id"]
                with tally.lock:
                    tally.submitted[job_id] = user
                if rng.random() < 0.3:  # some clients follow the event stream a while
                    t0 = time.monotonic()
                    with http.stream("GET", f"/jobs/{job_id}/events") as events:
                        tally.saw(events, "events")
                        for _ in events.iter_lines():
                            if time.monotonic() - t0 > 3:
                                break
                status = "queued"
                while status not in TERMINAL and not stop.is_set():
                    t0 = time.perf_counter()
                    r = tally.saw(http.get(f"/jobs/{job_id}"), "poll")
                    with tally.lock:
                        tally.poll_latency.append(time.perf_counter() - t0)
                    status = r.json()["status"] if r.status_code == 200 else "gone"
                    time.sleep(0.5)
                if status in TERMINAL:
                    with tally.lock:
                        tally.ended[job_id] = status
                if status == "succeeded":
                    tally.saw(http.get(f"/jobs/{job_id}/assets/animation.glb"), "download")
                    tally.saw(http.get(f"/jobs/{job_id}/assets/report.json"), "download")
                if (status in TERMINAL and rng.random() < 0.8 and tally.saw(
                        http.delete(f"/jobs/{job_id}"), "delete").status_code == 204):
                    with tally.lock:
                        tally.deleted.add(job_id)
            except httpx.TransportError as exc:  # counted: the API must not drop us
                with tally.lock:
                    tally.server_errors.append(f"transport: {exc!r}")
                time.sleep(0.5)


def chaos_loop(workers: list[Proc], redis: Redis, stop: threading.Event, halfway: float,
               rng: random.Random, events: list[str]) -> None:
    """SIGKILL a worker every 10-25 s and start it again; restart Redis once."""
    restarted = False
    while not stop.wait(rng.uniform(10, 25)):
        if not restarted and time.monotonic() >= halfway:
            redis.restart()
            events.append("redis restarted")
            restarted = True
        w = rng.choice(workers)
        w.kill()
        events.append(f"killed {w.args[w.args.index('--hostname') + 1]}")
        time.sleep(rng.uniform(1, 3))
        w.start()


def peak_rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def database_url(kind: str, folder: Path) -> tuple[str, str | None]:
    """(URL, PostgreSQL schema to drop afterwards or None)."""
    if kind == "sqlite":
        return f"sqlite:///{folder / 'soak.db'}", None
    import psycopg

    schema = f"soak_{uuid.uuid4().hex[:10]}"
    with psycopg.connect(PG_ADMIN, autocommit=True) as c:
        c.execute(f"CREATE SCHEMA {schema}")
    return f"postgresql+psycopg://postgres@127.0.0.1:5432/test?options=-csearch_path%3D{schema}", \
        schema


def wait_ready(url: str, api: Proc) -> None:
    for _ in range(300):
        if api.proc.poll() is not None:
            raise RuntimeError("tcsr serve exited")
        try:
            if httpx.get(f"{url}/api/v1/health", timeout=2).status_code == 200:
                return
        except httpx.TransportError:
            pass
        time.sleep(0.2)
    raise RuntimeError("tcsr serve did not start")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=5.0)
    ap.add_argument("--clients", type=int, default=8)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--grace", type=float, default=240.0, help="seconds for the last jobs")
    ap.add_argument("--database", choices=["postgresql", "sqlite"], default="postgresql")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = random.Random(args.seed)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        redis = Redis(root)
        db_url, schema = database_url(args.database, root)
        port = free_port()
        env = {k: v for k, v in os.environ.items() if not k.startswith("TCSR_")}
        env.update(TCSR_DATABASE_URL=db_url, TCSR_BROKER_URL=f"redis://127.0.0.1:{redis.port}/0",
                   TCSR_QUEUE="tcsr-soak", TCSR_DATA_DIR=str(root / "data"), TCSR_AUTH="on",
                   TCSR_TOKENS=",".join(f"{u}:{t}" for u, t in TOKENS.items()),
                   TCSR_STALE_AFTER_S="6", TCSR_HEARTBEAT_EVERY_S="1",
                   TCSR_REAPER_EVERY_S="1", TCSR_REQUEUE_LOST_AFTER_S="8",
                   TCSR_PROGRESS_EVERY_S="0.5", TCSR_MAX_SUBMITS_PER_MINUTE="1000")
        api = Proc([TCSR, "serve", "--no-worker", "--port", str(port)], env, root / "api.log")
        url = f"http://127.0.0.1:{port}"
        workers = [Proc([TCSR, "worker", "--threads", "1", "--hostname", f"soak{k}@soak",
                         "--loglevel", "INFO"], env, root / f"worker{k}.log")
                   for k in range(args.workers)]
        tally, chaos_events = Tally(), []
        stop_clients, stop_chaos = threading.Event(), threading.Event()
        started = time.monotonic()
        try:
            wait_ready(url, api)
            clients = [threading.Thread(target=client_loop,
                                        args=(url, list(TOKENS)[k % len(TOKENS)], tally,
                                              stop_clients, random.Random(args.seed + k)))
                       for k in range(args.clients)]
            chaos = threading.Thread(target=chaos_loop, args=(
                workers, redis, stop_chaos, started + args.minutes * 30, rng, chaos_events))
            for t in [*clients, chaos]:
                t.start()
            time.sleep(args.minutes * 60)
            stop_clients.set()
            stop_chaos.set()
            for t in [*clients, chaos]:
                t.join(120)
            for w in workers:  # every worker up for the last jobs
                if w.proc.poll() is not None:
                    w.start()
            final = settle(url, tally, args.grace)
            rss = peak_rss_mb(api.proc.pid)
        finally:
            for w in workers:
                w.stop()
            api.stop()
            redis.stop()
            if schema is not None:
                import psycopg

                with psycopg.connect(PG_ADMIN, autocommit=True) as c:
                    c.execute(f"DROP SCHEMA {schema} CASCADE")
        ends = {**tally.ended, **final}
        completed = sum(1 for s in ends.values() if s == "succeeded")
        failed = sum(1 for s in ends.values() if s == "failed")
        lost = sorted(j for j, s in final.items() if s not in TERMINAL)
        twice = run_twice([w.log_path for w in workers])
        lat = np.array(tally.poll_latency) * 1000
        print(f"| soak: {args.minutes:g} min, {args.clients} clients, {args.workers} workers, "
              f"{args.database}, seed {args.seed} ({os.cpu_count()} cores) | value |")
        print("|---|---|")
        print(f"| requests | {tally.requests} |")
        print(f"| jobs submitted / completed / failed | {len(tally.submitted)} / {completed} "
              f"/ {failed} |")
        print(f"| submissions refused (409 quota / 429 rate) | {tally.refused[409]} / "
              f"{tally.refused[429]} |")
        print(f"| lost (never ended) | {len(lost)} |")
        print(f"| run twice (two runs completed one job) | {len(twice)} |")
        print(f"| HTTP 5xx and dropped connections | {len(tally.server_errors)} |")
        print(f"| GET /jobs/{{id}} p50 / p99 | {np.percentile(lat, 50):.0f} / "
              f"{np.percentile(lat, 99):.0f} ms |")
        print(f"| API peak RSS | {rss:.0f} MB |")
        kills = len([e for e in chaos_events if e.startswith("killed")])
        redis_note = "Redis restarted once" if "redis restarted" in chaos_events else "no restart"
        print(f"| chaos | {kills} worker kills, {redis_note} |")
        for line in tally.server_errors[:10]:
            print("  5xx:", line)
        for job_id in lost[:10]:
            print("  lost:", job_id, final[job_id])
        for job_id in twice[:10]:
            print("  run twice:", job_id)
        return 0 if not lost and not twice and not tally.server_errors else 1


def settle(url: str, tally: Tally, grace: float) -> dict[str, str]:
    """The final status of every job submitted and not deleted, after waiting up to
    `grace` seconds for all of them to end."""
    pending = {j: u for j, u in tally.submitted.items() if j not in tally.deleted}
    final: dict[str, str] = {}
    deadline = time.monotonic() + grace
    with httpx.Client(base_url=f"{url}/api/v1", timeout=60) as http:
        while True:
            for job_id, user in pending.items():
                r = tally.saw(http.get(f"/jobs/{job_id}", headers={
                    "Authorization": f"Bearer {TOKENS[user]}"}), "settle")
                final[job_id] = (r.json()["status"] if r.status_code == 200
                                 else f"http {r.status_code}")
            if all(s in TERMINAL for s in final.values()) or time.monotonic() > deadline:
                return final
            time.sleep(2)


def run_twice(logs: list[Path]) -> list[str]:
    """Jobs that more than one run completed ("job ID: succeeded" in the logs)."""
    done = collections.Counter()
    pattern = re.compile(r"job ([0-9a-f-]{36}): succeeded")
    for log in logs:
        done.update(pattern.findall(log.read_text(errors="replace")))
    return sorted(j for j, n in done.items() if n > 1)


if __name__ == "__main__":
    sys.exit(main())
