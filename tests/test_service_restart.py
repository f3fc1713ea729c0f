"""The embedded default survives restarts: unfinished jobs are requeued at start and
resume from their checkpoints (the in-memory broker forgets its messages)."""

from __future__ import annotations

import signal
from pathlib import Path

import pytest
from test_service_support import TINY, Server, base_env, wait_iterating

from service.client import Client

pytestmark = pytest.mark.server
TOTAL = 700


def _stop(srv: Server, how: str, jid: str) -> None:
    if how == "SIGTERM":
        srv.proc.send_signal(signal.SIGTERM)
        srv.proc.wait(30)  # uvicorn re-raises the signal after a graceful shutdown
        assert srv.proc.returncode in (0, -signal.SIGTERM), srv.output()[-2000:]
        assert f"job {jid}: shutdown" in srv.output()  # checkpointed and handed back
    else:
        srv.kill()
    srv.stop()


def test_unfinished_job_resumes_after_graceful_stop_and_after_kill(tmp_path: Path) -> None:
    """SIGTERM the server mid-job, start it again; SIGKILL it mid-job, start it again:
    the job finishes, with one attempt per start and no duplicated history."""
    data = tmp_path / "data"
    env = base_env(TCSR_PROGRESS_EVERY_S="0.3")
    srv = Server(data, env)
    with Client(srv.url) as c:
        job = c.submit_sample("sheet", params={**TINY, "schedule.iterations": TOTAL,
                                               "outputs.checkpoint_every_s": 0.5},
                              sample_options={"n_frames": 3, "n_points": 300})
        jid = job["id"]
        ckpt = data / "jobs" / jid / "run" / "checkpoint.pt"
        wait_iterating(c, jid, 100, also=ckpt.exists)
    _stop(srv, "SIGTERM", jid)
    srv = Server(data, env)
    try:
        assert "requeued 1 unfinished job" in srv.output()
        with Client(srv.url) as c:
            first = c.job(jid)["iteration"]
            wait_iterating(c, jid, first + 100)
            assert c.job(jid)["attempts"] == 2
    finally:
        _stop(srv, "SIGKILL", jid)
    srv = Server(data, env)
    try:
        assert "requeued 1 unfinished job" in srv.output()
        with Client(srv.url) as c:
            done = c.wait(jid, timeout=240)
            assert done["status"] == "succeeded", done["error"]
            assert done["attempts"] == 3 and done["iteration"] == TOTAL + TINY["refine.steps"]
            its = [h["iteration"] for h in done["loss_history"]]
            assert its == sorted(set(its)) and its[-1] == TOTAL + TINY["refine.steps"]
    finally:
        srv.stop()
