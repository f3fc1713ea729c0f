"""Responsiveness: `GET /jobs/{id}` latency while the embedded default runs a job.

    .venv/bin/python bench/responsive.py [--clients 50] [--poll 1.0] [--iterations 300]

One sample sequence (cylinder, --frames x --points), the fast preset cut to
--iterations, one training attempt. It is reconstructed four ways on this
machine, one after the other:

1. `tcsr reconstruct` alone: the step cost without a service;
2. `tcsr serve` (embedded default: the job in a niced child process), no clients;
3. the same with --clients clients polling `GET /jobs/{id}` every --poll seconds
   (open loop: each request is sent on its schedule, and its latency counts from
   that scheduled moment, so a server that falls behind is not hidden);
4. the same with TCSR_EMBEDDED_JOB_PROCESS=false (the job in a thread of the API
   process, as before worker.child).

The clients are raw HTTP/1.1 keep-alive sockets (asyncio), so the load
generator costs little of the two cores it shares with the server. The job's
step cost is its report's optimisation_s / iterations. Prints one table.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np

TCSR = str(Path(sys.executable).with_name("tcsr"))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def machine() -> str:
    """The CPU model (lscpu) and whether it has bfloat16 instructions."""
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
    except OSError:
        return platform.processor() or "unknown CPU"
    model = next((ln.split(":", 1)[1].strip() for ln in out.splitlines()
                  if ln.startswith("Model name")), "unknown CPU")
    bf16 = "bf16" in out
    return f"{model}, {os.cpu_count()} cores, bfloat16 {'yes' if bf16 else 'no'}"


def write_sequence(path: Path, frames: int, points: int) -> None:
    from solver.samples import make_sample

    sample = make_sample("cylinder", n_frames=frames, n_points=points)
    np.savez(path, points=np.stack(sample.frames).astype(np.float32))


def step_ms(report: dict) -> float:
    return 1000.0 * float(report["optimisation_s"]) / max(int(report["iterations"]), 1)


def reconstruct_alone(seq: Path, out: Path, params: dict) -> dict:
    """`tcsr reconstruct` of `seq` with `params`; its report."""
    flags = []
    for key, value in params.items():
        flags += [f"--{key.replace('_', '-')}", str(value)]
    subprocess.run([TCSR, "reconstruct", str(seq), "-o", str(out), "--quiet", *flags],
                   check=True, stdout=subprocess.DEVNULL)
    return json.loads((out / "report.json").read_text())


async def get(reader: asyncio.StreamReader, writer: asyncio.StreamWriter,
              path: str) -> int:
    """One GET on a keep-alive connection; the status code."""
    writer.write(f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n".encode())
    await writer.drain()
    head = await reader.readuntil(b"\r\n\r\n")
    status = int(head.split(b" ", 2)[1])
    length = next(int(line.split(b":", 1)[1]) for line in head.split(b"\r\n")
                  if line.lower().startswith(b"content-length:"))
    await reader.readexactly(length)
    return status


async def poll_while_running(port: int, job_id: str, clients: int, poll_s: float,
                             done: asyncio.Event) -> list[float]:
    """Latencies (s) of `clients` clients polling the job every poll_s until `done`."""
    latencies: list[float] = []

    async def one_client(k: int) -> None:
        reader, writer = await asyncio.open_connection("127.0.0.1", port)
        due = time.perf_counter() + poll_s * k / clients  # spread over one period
        try:
            while not done.is_set():
                await asyncio.sleep(max(0.0, due - time.perf_counter()))
                status = await get(reader, writer, f"/api/v1/jobs/{job_id}")
                latencies.append(time.perf_counter() - due)
                assert status == 200, status
                due += poll_s
        finally:
            writer.close()

    await asyncio.gather(*(one_client(k) for k in range(clients)))
    return latencies


def through_the_service(seq: Path, data_dir: Path, params: dict, clients: int, poll_s: float,
                        job_in_child: bool) -> tuple[dict, list[float]]:
    """Submit `seq` to a fresh embedded `tcsr serve`, poll it with `clients` clients
    (none: 0) while it runs; (its report, the latencies)."""
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("TCSR_")}
    env["TCSR_EMBEDDED_JOB_PROCESS"] = "true" if job_in_child else "false"
    proc = subprocess.Popen([TCSR, "serve", "--port", str(port), "--data-dir", str(data_dir)],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    url = f"http://127.0.0.1:{port}/api/v1"
    try:
        for _ in range(300):
            try:
                if httpx.get(f"{url}/health", timeout=2).status_code == 200:
                    break
            except httpx.TransportError:
                time.sleep(0.2)
        r = httpx.post(f"{url}/jobs", files={"files": ("seq.npz", seq.read_bytes())},
                       data={"params": json.dumps(params)}, timeout=300)
        assert r.status_code == 201, r.text
        job_id = r.json()["id"]
        while httpx.get(f"{url}/jobs/{job_id}", timeout=30).json()["status"] == "queued":
            time.sleep(0.2)

        async def measure() -> list[float]:
            done = asyncio.Event()

            async def watch() -> None:
                async with httpx.AsyncClient(timeout=60) as http:
                    while (await http.get(f"{url}/jobs/{job_id}")).json()["status"] not in (
                            "succeeded", "failed", "canceled"):
                        await asyncio.sleep(1.0)
                done.set()

            polls = (poll_while_running(port, job_id, clients, poll_s, done) if clients
                     else asyncio.sleep(0, result=[]))
            latencies, _ = await asyncio.gather(polls, watch())
            return latencies

        latencies = asyncio.run(measure())
        job = httpx.get(f"{url}/jobs/{job_id}", timeout=30).json()
        assert job["status"] == "succeeded", job["error"]
        report = httpx.get(f"{url}/jobs/{job_id}/assets/report.json", timeout=30).json()
        return report, latencies
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(60)


def ms(values: list[float], q: float) -> str:
    return f"{1000 * float(np.percentile(values, q)):.0f}" if values else "-"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clients", type=int, default=50)
    ap.add_argument("--poll", type=float, default=1.0,
                    help="seconds between one client's polls (service.client waits 1 s)")
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--points", type=int, default=3000)
    ap.add_argument("--iterations", type=int, default=300)
    args = ap.parse_args()
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(1))  # run the clean-ups below
    params = {"schedule.iterations": args.iterations, "schedule.iterations_per_frame": 1,
              "quality.recovery_attempts": 0}
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        seq = Path(tmp) / "cylinder.npz"
        write_sequence(seq, args.frames, args.points)
        alone = reconstruct_alone(seq, Path(tmp) / "alone", params)
        rows.append(("`tcsr reconstruct` alone", alone, []))
        for name, clients, child in [
                ("embedded, job in a child process, no clients", 0, True),
                (f"embedded, job in a child process, {args.clients} clients", args.clients,
                 True),
                (f"embedded, job in a thread of the API, {args.clients} clients",
                 args.clients, False)]:
            report, lat = through_the_service(seq, Path(tmp) / f"data{len(rows)}", params,
                                              clients, args.poll, child)
            rows.append((name, report, lat))
    base = step_ms(alone)
    print(f"machine: {machine()}; {args.frames} frames x {args.points} points, fast preset, "
          f"{args.iterations} iterations; clients poll every {args.poll:g} s")
    print("| run | step (ms) | vs alone | GET /jobs/{id} p50 / p99 / max (ms) | requests |")
    print("|---|---|---|---|---|")
    for name, report, lat in rows:
        step = step_ms(report)
        print(f"| {name} | {step:.1f} | {step / base:.2f} | {ms(lat, 50)} / {ms(lat, 99)} / "
              f"{ms(lat, 100)} | {len(lat)} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
