"""The embedded default survives restarts: unfinished jobs are requeued at start and
resume from their checkpoints (the in-memory broker forgets its messages)."""

from __future__ import annotations

import signal

import pytest
from test_service_support import TINY, Server, base_env, wait_iterating

from service.client import Client

pytestmark = pytest.mark.server


@pytest.mark.parametrize("how", ["SIGTERM", "SIGKILL"])
def test_unfinished_job_resumes_after_restart(tmp_path, how: str) -> None:
    data = tmp_path / "data"
    env = base_env(TCSR_PROGRESS_EVERY_S="0.3")
    srv = Server(data, env)
    try:
        with Client(srv.url) as c:
            job = c.submit_sample("sheet", params={**TINY, "iterations": 900,
                                                   "checkpoint_every_s": 0.5},
                                  sample_options={"n_frames": 3, "n_points": 300})
            jid = job["id"]
            ckpt = data / "jobs" / jid / "run" / "checkpoint.pt"
            wait_iterating(c, jid, 100, also=ckpt.exists)
        if how == "SIGTERM":
            srv.proc.send_signal(signal.SIGTERM)
            srv.proc.wait(30)  # uvicorn re-raises the signal after a graceful shutdown
            assert srv.proc.returncode in (0, -signal.SIGTERM), srv.output()[-2000:]
            assert f"job {jid}: shutdown" in srv.output()  # checkpointed and handed back
        else:
            srv.kill()
    finally:
        srv.stop()
    srv = Server(data, env)
    try:
        assert "requeued 1 unfinished job" in srv.output()
        with Client(srv.url) as c:
            done = c.wait(jid, timeout=240)
            assert done["status"] == "succeeded", done["error"]
            assert done["attempts"] == 2 and done["iteration"] == 900
            its = [h["iteration"] for h in done["loss_history"]]
            assert its == sorted(set(its))
    finally:
        srv.stop()
