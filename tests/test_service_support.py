"""Helpers of the service tests (no tests here): real server processes, tiny configs.

Servers are real `tcsr serve` / `tcsr worker` processes on free ports; the
PostgreSQL tests use a fresh schema per run and a unique Celery queue in Redis.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import uuid
from pathlib import Path

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
TCSR = str(Path(sys.executable).with_name("tcsr"))
PG_URL = "postgresql+psycopg://postgres@127.0.0.1:5432/test"
REDIS_URL = "redis://127.0.0.1:6379/0"

# A small network that runs ~100 iterations per second on a 2-core machine.
TINY = {"model.n_patches": 2, "model.code_size": 32, "model.encoder_widths": [32, 32],
        "model.decoder_widths": [32, 32],
        "sampling.points_per_frame": 200, "sampling.atlas_points": 200, "losses.rigid_copies": 2,
        "outputs.eval_points": 500,
        "outputs.mesh_resolution": 8, "outputs.log_every": 10, "input.max_points": 500,
        "refine.steps": 20,
        # One training attempt, so the step totals are known in advance (a
        # poor quality report would train again: tests/test_quality.py).
        "quality.recovery_attempts": 0}
TOKENS = {"alice": "alice-token-0123456789", "bob": "bob-token-9876543210"}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def port_open(host: str, port: int) -> bool:
    try:
        with socket.create_connection((host, port), timeout=1):
            return True
    except OSError:
        return False


def base_env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("TCSR_")}
    env.update({"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"})
    env.update(extra)
    return env


class Proc:
    """A child process with its output in a log file; stopped by its own pid."""

    def __init__(self, args: list[str], env: dict[str, str], log: Path) -> None:
        self.log_path = log
        self.log = open(log, "wb")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(args, env=env, stdout=self.log, stderr=subprocess.STDOUT,
                                     cwd=ROOT, start_new_session=True)

    def output(self) -> str:
        self.log.flush()
        return self.log_path.read_text(errors="replace")

    def kill(self) -> None:
        """SIGKILL, as a crash would."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(10)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                self.kill()
        self.log.close()


class Server(Proc):
    """`tcsr serve` on a free port; `url`, `wait_ready()`."""

    def __init__(self, data_dir: Path, env: dict[str, str], *, no_worker: bool = False) -> None:
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        args = [TCSR, "serve", "--host", "127.0.0.1", "--port", str(self.port),
                "--data-dir", str(data_dir)]
        if no_worker:
            args.append("--no-worker")
        super().__init__(args, env, data_dir.parent / f"serve-{self.port}.log")
        self.wait_ready()

    def wait_ready(self, timeout: float = 90) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"tcsr serve exited:\n{self.output()}")
            try:
                if httpx.get(f"{self.url}/api/v1/health", timeout=2).status_code == 200:
                    return
            except httpx.TransportError:
                pass
            time.sleep(0.3)
        raise RuntimeError(f"tcsr serve did not answer in {timeout} s:\n{self.output()}")


def sample_upload(tmp: Path, name: str = "sheet", n_frames: int = 4, n_points: int = 400
                  ) -> tuple[Path, Path, object]:
    """A sample written as points.npz (points (T, N, 3)) + ground_truth.npz; the sample."""
    from solver.samples import make_sample

    s = make_sample(name, n_frames=n_frames, n_points=n_points)
    points = tmp / f"{name}_points.npz"
    np.savez(points, points=np.stack(s.frames))
    gt = tmp / f"{name}_gt.npz"
    np.savez(gt, vertices=s.gt_vertices, faces=s.faces)
    return points, gt, s


def form(params: dict, **fields: str) -> dict[str, str]:
    return {"params": json.dumps(params), **fields}


def npz_bytes(**arrays: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def wait_for(predicate, timeout: float, what: str, poll: float = 0.3):
    """Poll predicate() until it returns something truthy; that value."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(poll)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def validate_glbs(paths: list[Path]) -> list[dict]:
    """Khronos glTF validator reports of the files (skips without node/the validator)."""
    from conftest import require

    node = shutil.which("node")
    vdir = ROOT / "tests" / "gltf_validator"
    require(node is not None, "node is not installed (Khronos glTF validator)")
    require((vdir / "node_modules" / "gltf-validator").is_dir(),
            "npm gltf-validator missing in tests/gltf_validator (run scripts/setup.sh)")
    proc = subprocess.run([node, str(vdir / "validate.mjs"), *map(str, paths)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr + proc.stdout[:2000]
    return json.loads(proc.stdout)


def new_schema() -> str:
    return f"t_{uuid.uuid4().hex[:12]}"


def pg_url(schema: str) -> str:
    return f"{PG_URL}?options=-csearch_path%3D{schema}"


def wait_iterating(client, job_id: str, iterations: int, timeout: float = 180,
                   also=lambda: True) -> dict:
    """Wait until the job has passed `iterations` (and also() holds); fails at once if
    the job ends first (naming its error)."""

    def check():
        job = client.job(job_id)
        if job["status"] in ("succeeded", "failed", "canceled"):
            raise AssertionError(f"job ended as {job['status']} while waited on: "
                                 f"{job['error']}")
        return job if job["iteration"] >= iterations and also() else None

    return wait_for(check, timeout, f"job {job_id} to pass iteration {iterations}")
