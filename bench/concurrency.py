"""Step cost of one job alone and of two jobs sharing the machine's cores.

    .venv/bin/python bench/concurrency.py [--frames 35] [--points 8000] [--steps 300]

Runs the `fast` preset for --steps steps (no refinement, no recovery) on a
generated walker sequence, each run a `tcsr reconstruct` process, and one job
through a real `tcsr serve` (the embedded worker):

- cli alone: one run with the default threads (every core);
- service alone: the same run as a job of the embedded worker;
- 2 at once, every core each: two runs started together, each with as many
  threads as cores (what two jobs did before their threads were sized);
- 2 at once, sized: two runs with solver.threads.job_threads(concurrency=2)
  threads each, what `tcsr worker --concurrency 2` gives its jobs.

Prints one table: seconds per optimisation step (report.json's optimisation_s
over its iterations) and its ratio to the cli run alone. Two sized jobs should
each cost at most about 2.2 times one job alone.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.service import start_server
from solver.threads import available_cores, job_threads

TCSR = str(Path(sys.executable).with_name("tcsr"))


def cpu_name() -> str:
    """The CPU's model name and whether it has bfloat16 instructions (Linux)."""
    try:
        info = Path("/proc/cpuinfo").read_text()
    except OSError:
        return platform.machine()
    name = next((line.split(":", 1)[1].strip() for line in info.splitlines()
                 if line.startswith("model name")), platform.machine())
    bf16 = "avx512_bf16" in info or "amx_bf16" in info
    return f"{name} ({'with' if bf16 else 'without'} bfloat16 instructions)"


def params(steps: int) -> dict[str, str]:
    return {"schedule.iterations": str(steps), "schedule.iterations_per_frame": "0",
            "refine.steps": "0",
            "quality.recovery_attempts": "0", "outputs.log_every": "50"}


def step_cost(report: dict) -> float:
    return report["optimisation_s"] / report["iterations"]


def cli_runs(sequence: Path, out: Path, steps: int, threads: list[int]) -> list[dict]:
    """Start one `tcsr reconstruct` per entry of threads at once; their reports."""
    procs = []
    for k, n in enumerate(threads):
        flags = [a for key, value in params(steps).items()
                 for a in ("--" + key.replace("_", "-"), value)]
        procs.append(subprocess.Popen(
            [TCSR, "reconstruct", str(sequence), "-o", str(out / f"run{k}"), "--quiet",
             "--threads", str(n), *flags], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE))
    for proc in procs:
        _, err = proc.communicate()
        if proc.returncode:
            raise RuntimeError(f"tcsr reconstruct failed: {err.decode()[-2000:]}")
    return [json.loads((out / f"run{k}" / "report.json").read_text())
            for k in range(len(threads))]


def service_run(sequence: Path, data_dir: Path, steps: int) -> dict:
    """One job through `tcsr serve` (SQLite, embedded worker); its report."""
    server, url = start_server(data_dir, worker=True)
    env = {k: v for k, v in os.environ.items() if not k.startswith("TCSR_")}
    try:
        flags = [a for key, value in params(steps).items() for a in ("--param", f"{key}={value}")]
        submit = subprocess.run([TCSR, "submit", str(sequence), "--server", url, "--wait",
                                 *flags], capture_output=True, text=True, env=env)
        if submit.returncode:
            raise RuntimeError(f"tcsr submit failed: {submit.stdout} {submit.stderr}")
        job = submit.stdout.split()[0]
        return httpx.get(f"{url}/api/v1/jobs/{job}/assets/report.json", timeout=30).json()
    finally:
        server.terminate()
        server.wait(30)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=35)
    ap.add_argument("--points", type=int, default=8000)
    ap.add_argument("--steps", type=int, default=300)
    args = ap.parse_args()
    cores = available_cores()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        subprocess.run([TCSR, "sample", "walker", "-o", str(tmp / "sample"), "--frames",
                        str(args.frames), "--points", str(args.points)], check=True,
                       stdout=subprocess.DEVNULL)
        sequence = tmp / "sample" / "points.npz"
        rows: list[tuple[str, int, list[dict]]] = []
        rows.append(("cli alone", cores, cli_runs(sequence, tmp / "a", args.steps, [cores])))
        rows.append(("service alone", cores, [service_run(sequence, tmp / "svc", args.steps)]))
        rows.append(("2 at once, every core each", cores,
                     cli_runs(sequence, tmp / "b", args.steps, [cores, cores])))
        sized = job_threads(concurrency=2)
        rows.append(("2 at once, sized", sized,
                     cli_runs(sequence, tmp / "c", args.steps, [sized, sized])))
    alone = step_cost(rows[0][2][0])
    print(f"{cpu_name()}, {cores} cores; {args.frames} frames "
          f"of {args.points} points, {args.steps} steps of the fast preset")
    print(f"{'case':<28} {'threads/job':>11} {'s/step (each job)':>20} {'x alone':>10}")
    for name, threads, reports in rows:
        costs = [step_cost(r) for r in reports]
        print(f"{name:<28} {threads:>11} {' / '.join(f'{c:.3f}' for c in costs):>20} "
              f"{' / '.join(f'{c / alone:.2f}' for c in costs):>10}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
