"""Service benchmark: upload acceptance, GET /jobs/{id} latency under load, animated GLB.

    .venv/bin/python bench/service.py [--frames 100] [--points 10000] [--clients 50]

1. Time for `POST /jobs` to accept (validate, store, answer 201) a sequence of
   --frames frames of --points points (an NPZ `points` (T, N, 3) float32), against a
   real `tcsr serve --no-worker` on this machine (SQLite, local artifact folder).
2. Latency of `GET /jobs/{id}` with --clients concurrent clients (asyncio + httpx),
   each sending its next request as soon as the last is answered (saturation;
   bench/responsive.py measures pollers while a job runs).
3. Size and write time of the animated GLB (solver.gltf.animation_glb) for --frames
   frames, 10 patches, a 24 x 24 grid per patch (the fast preset's mesh_resolution).
Prints one table.
"""

from __future__ import annotations

import argparse
import asyncio
import io
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(data_dir: Path) -> tuple[subprocess.Popen, str]:
    """A `tcsr serve --no-worker` on a free loopback port (SQLite), once it answers
    /health: (process, base URL)."""
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("TCSR_")}
    proc = subprocess.Popen(
        [str(Path(sys.executable).with_name("tcsr")), "serve", "--port", str(port),
         "--data-dir", str(data_dir), "--no-worker"],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    url = f"http://127.0.0.1:{port}"
    for _ in range(300):
        try:
            if httpx.get(f"{url}/api/v1/health", timeout=2).status_code == 200:
                return proc, url
        except httpx.TransportError:
            time.sleep(0.2)
    proc.kill()
    raise RuntimeError("tcsr serve did not start")


def bench_upload(url: str, frames: int, points: int, repeats: int) -> tuple[list[float], int, str]:
    rng = np.random.default_rng(0)
    buf = io.BytesIO()
    np.savez(buf, points=rng.normal(size=(frames, points, 3)).astype(np.float32))
    data = buf.getvalue()
    times, job_id = [], ""
    for _ in range(repeats):
        t0 = time.perf_counter()
        r = httpx.post(f"{url}/api/v1/jobs", files={"files": ("seq.npz", data)},
                       data={"params": "{}"}, timeout=300)
        times.append(time.perf_counter() - t0)
        assert r.status_code == 201, r.text
        job_id = r.json()["id"]
    return times, len(data), job_id


async def bench_latency(url: str, job_id: str, clients: int, per_client: int
                        ) -> tuple[list[float], float]:
    latencies: list[float] = []
    limits = httpx.Limits(max_connections=clients, max_keepalive_connections=clients)
    async with httpx.AsyncClient(limits=limits, timeout=60) as http:
        async def one_client() -> None:
            for _ in range(per_client):
                t0 = time.perf_counter()
                r = await http.get(f"{url}/api/v1/jobs/{job_id}")
                latencies.append(time.perf_counter() - t0)
                assert r.status_code == 200

        t0 = time.perf_counter()
        await asyncio.gather(*(one_client() for _ in range(clients)))
        wall = time.perf_counter() - t0
    return latencies, wall


def bench_glb(frames: int) -> tuple[float, int]:
    from solver.gltf import animation_glb

    rng = np.random.default_rng(0)
    r = 24
    u = np.linspace(0, 1, r, dtype=np.float32)
    uu, vv = np.meshgrid(u, u, indexing="ij")
    base = np.stack([uu, vv, np.zeros((r, r), np.float32)], -1)  # (R, R, 3)
    offsets = np.array([[0.0, 0.0, p] for p in range(10)], np.float32)[:, None, None, :]
    grid = np.broadcast_to(base + offsets, (frames, 10, r, r, 3))
    grid = (grid + rng.normal(0, 0.01, grid.shape)).astype(np.float32)
    t0 = time.perf_counter()
    data = animation_glb(grid, u, np.ones(10, bool))
    return time.perf_counter() - t0, len(data)


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) * 1000


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--points", type=int, default=10_000)
    ap.add_argument("--clients", type=int, default=50)
    ap.add_argument("--requests", type=int, default=20, help="per client")
    ap.add_argument("--repeats", type=int, default=3, help="uploads timed")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        proc, url = start_server(Path(tmp) / "data")
        try:
            up, size, job_id = bench_upload(url, args.frames, args.points, args.repeats)
            lat, wall = asyncio.run(bench_latency(url, job_id, args.clients, args.requests))
        finally:
            proc.send_signal(signal.SIGTERM)
            proc.wait(30)
    glb_s, glb_bytes = bench_glb(args.frames)
    n = len(lat)
    print(f"| measure ({os.cpu_count()} CPU cores) | value |")
    print("|---|---|")
    print(f"| accept upload: {args.frames} frames x {args.points} points "
          f"({size / 2**20:.1f} MiB NPZ), median of {args.repeats} | "
          f"{statistics.median(up):.2f} s (min {min(up):.2f}, max {max(up):.2f}) |")
    print(f"| GET /jobs/{{id}}, {args.clients} concurrent clients, {n} requests: p50 / p95 / "
          f"p99 | {pct(lat, 50):.0f} / {pct(lat, 95):.0f} / {pct(lat, 99):.0f} ms |")
    print(f"| GET /jobs/{{id}} throughput | {n / wall:.0f} requests/s |")
    print(f"| animated GLB, {args.frames} frames x 10 patches x 24 x 24: size | "
          f"{glb_bytes / 2**20:.1f} MiB |")
    print(f"| animated GLB write time | {glb_s:.2f} s |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
