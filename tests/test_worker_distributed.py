"""The scale topology on real servers: `tcsr serve --no-worker` + separate `tcsr worker`
processes, Redis as the broker, PostgreSQL (database `test`, a fresh schema) as the
database, a shared artifact folder. The same topology as docker-compose.yml."""

from __future__ import annotations

import json
import uuid

import numpy as np
import psycopg
import pytest
from conftest import require
from test_service_support import (
    TCSR,
    TINY,
    Proc,
    Server,
    base_env,
    new_schema,
    pg_url,
    port_open,
    wait_for,
    wait_iterating,
)

from service.client import Client
from solver.threads import available_cores

pytestmark = pytest.mark.server


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    require(port_open("127.0.0.1", 5432), "PostgreSQL is not running on 127.0.0.1:5432")
    require(port_open("127.0.0.1", 6379), "Redis is not running on 127.0.0.1:6379")
    root = tmp_path_factory.mktemp("cluster")
    schema = new_schema()
    with psycopg.connect("postgresql://postgres@127.0.0.1:5432/test", autocommit=True) as c:
        c.execute(f"CREATE SCHEMA {schema}")
    queue = f"tcsr-test-{uuid.uuid4().hex[:8]}"
    env = base_env(TCSR_DATABASE_URL=pg_url(schema), TCSR_BROKER_URL="redis://127.0.0.1:6379/0",
                   TCSR_QUEUE=queue, TCSR_DATA_DIR=str(root / "shared"),
                   TCSR_STALE_AFTER_S="4", TCSR_HEARTBEAT_EVERY_S="1",
                   TCSR_REAPER_EVERY_S="1", TCSR_PROGRESS_EVERY_S="0.3",
                   TCSR_REQUEUE_LOST_AFTER_S="3")
    api = Server(root / "shared", env, no_worker=True)
    workers: list[Proc] = []

    def start_worker(name: str, *extra: str) -> Proc:
        w = Proc([TCSR, "worker", "--hostname", f"{name}@test", "--loglevel", "INFO", *extra],
                 env, root / f"{name}.log")
        workers.append(w)
        return w

    def stop_workers() -> None:
        for w in workers:
            w.stop()

    cluster = {"api": api, "start_worker": start_worker, "stop_workers": stop_workers,
               "root": root, "schema": schema, "queue": queue}

    def restart_api() -> None:
        cluster["api"].stop()
        cluster["api"] = Server(root / "shared", env, no_worker=True)

    cluster["restart_api"] = restart_api
    yield cluster
    for w in workers:
        w.stop()
    cluster["api"].stop()
    with psycopg.connect("postgresql://postgres@127.0.0.1:5432/test", autocommit=True) as c:
        c.execute(f"DROP SCHEMA {schema} CASCADE")
    import redis

    redis.Redis.from_url("redis://127.0.0.1:6379/0").delete(queue)


def test_killed_worker_job_completes_from_checkpoint(cluster, tmp_path) -> None:
    """SIGKILL the worker mid-job: the stale heartbeat requeues the job, a new worker
    resumes it from its checkpoint, and nothing is lost or duplicated."""
    total = 700
    w = cluster["start_worker"]("w2")
    with Client(cluster["api"].url) as c:
        wait_for(lambda: "w2@test" in c.info()["workers"], 60, "worker w2")
        job = c.submit_sample("cylinder", params={**TINY, "schedule.iterations": total,
                                                  "outputs.checkpoint_every_s": 0.5},
                              sample_options={"n_frames": 3, "n_points": 300})
        jid = job["id"]
        ckpt = cluster["root"] / "shared" / "jobs" / jid / "run" / "checkpoint.pt"
        wait_iterating(c, jid, 150, also=ckpt.exists)
        assert c.job(jid)["worker"].startswith("w2@test")
        w.kill()
        at_kill = c.job(jid)
        assert at_kill["status"] == "running" and at_kill["iteration"] < total
        w3 = cluster["start_worker"]("w3", "--threads", "1")
        done = c.wait(jid, timeout=240)
        assert done["status"] == "succeeded", (done["error"], w3.output()[-3000:])
        assert done["attempts"] == 2 and done["worker"].startswith("w3@test")
        assert done["iteration"] == total + TINY["refine.steps"] and done["progress"] == 100
        its = [h["iteration"] for h in done["loss_history"]]
        assert its == sorted(set(its)), "loss history has duplicates or disorder"
        assert its[-1] == total + TINY["refine.steps"] and its[0] <= 20
        report = json.loads(c.download(jid, "report.json", tmp_path / "r.json").read_text())
        assert report["threads"] == 1  # the worker's --threads
        # The quality report reaches the job's answer (PostgreSQL's JSON column).
        assert done["quality"]["verdict"] == report["quality"]["verdict"]
        assert done["quality"]["weak_frames"] == report["quality"]["weak_frames"]
        resumed = [n for n in report["notes"] if n.startswith("resumed from iteration")]
        assert resumed, report["notes"]
        # It resumed from a recent checkpoint: the checkpoint (every 0.5 s) and the
        # reported iteration (every 0.3 s, TCSR_PROGRESS_EVERY_S) lie at most the
        # steps of those intervals apart, at the first worker's pace (twice, as slack).
        resumed_at = int(resumed[0].split()[-1])
        before = [h for h in done["loss_history"] if 0 < h["iteration"] <= resumed_at]
        assert before, done["loss_history"][:3]
        pace = before[-1]["iteration"] / max(before[-1]["elapsed_s"], 1e-3)  # steps a second
        assert 0 < resumed_at < total
        assert abs(resumed_at - at_kill["iteration"]) <= 2 * pace * (0.5 + 0.3) + 10, (
            resumed_at, at_kill["iteration"], pace)
        assert len(c.assets(jid)) >= 3 + 5
        job_dir = cluster["root"] / "shared" / "jobs" / jid
        assert not list(job_dir.rglob(".part-*")), "half-written files left behind"
        with np.load(job_dir / "assets" / "reconstruction.npz") as z:
            assert z["points"].shape[0] == 3
    with psycopg.connect("postgresql://postgres@127.0.0.1:5432/test") as conn:
        n = conn.execute(f"SELECT count(*) FROM {cluster['schema']}.correspondence_maps "
                         "WHERE job_id = %s", (jid,)).fetchone()[0]
    assert n == 3


def test_stopped_worker_hands_its_job_back(cluster, tmp_path) -> None:
    """SIGTERM (warm shutdown) mid-job: the job checkpoints, goes back to the queue at
    once (no heartbeat timeout) and the next worker finishes it: results, metrics,
    correspondences and GLBs served by the API, rows in PostgreSQL."""
    cluster["stop_workers"]()
    w = cluster["start_worker"]("w4")
    with Client(cluster["api"].url) as c:
        wait_for(lambda: "w4@test" in c.info()["workers"], 60, "worker w4")
        job = c.submit_sample("sheet", params={**TINY, "schedule.iterations": 600},
                              sample_options={"n_frames": 3, "n_points": 300})
        jid = job["id"]
        wait_iterating(c, jid, 100)
        w.stop()
        assert w.proc.returncode is not None
        back = c.job(jid)
        assert back["status"] == "queued" and back["stage"] == "interrupted", back
        cluster["start_worker"]("w5", "--concurrency", "2")
        info = wait_for(lambda: (i := c.info())["workers"] and i, 60, "worker w5")
        assert info["workers"] == ["w5@test"] and info["embedded_worker"] is False
        done = c.wait(jid, timeout=240)
        assert done["status"] == "succeeded" and done["attempts"] == 2
        assert done["worker"].startswith("w5@test")
        assert set(done["metrics"]) >= {"sL2", "AUC"}
        points, nearest = c.correspondences(jid, 0, 2)
        assert points.shape == (300, 3) and nearest.max() < 300
        glb = c.download(jid, "animation.glb", tmp_path / "a.glb")
        assert glb.read_bytes()[:4] == b"glTF"
        # Two jobs at once share the cores: each gets its half (solver.threads).
        report = json.loads(c.download(jid, "report.json", tmp_path / "r.json").read_text())
        assert report["threads"] == max(1, available_cores() // 2)
    # the rows are in PostgreSQL, in the test's own schema
    with psycopg.connect("postgresql://postgres@127.0.0.1:5432/test") as conn:
        n = conn.execute(f"SELECT count(*) FROM {cluster['schema']}.correspondence_maps "
                         "WHERE job_id = %s", (jid,)).fetchone()[0]
    assert n == 3


def test_a_job_that_keeps_killing_its_worker_fails_and_others_run(cluster) -> None:
    """A poison job: every worker that runs it dies (SIGKILL here, as the kernel's
    OOM killer does). After max_crashes (3) such runs the reaper fails it with the
    reason instead of queueing it for ever; a job submitted beside it completes,
    and a fresh worker ignores the failed job's leftover message."""
    cluster["stop_workers"]()
    with Client(cluster["api"].url) as c:
        poison = c.submit_sample("cylinder", params={**TINY, "schedule.iterations": 100_000},
                                 sample_options={"n_frames": 3, "n_points": 300})["id"]
        for k in range(3):
            w = cluster["start_worker"](f"p{k}")
            name = f"p{k}@test"
            wait_for(lambda name=name: (j := c.job(poison))["status"] == "running"
                     and (j["worker"] or "").startswith(name), 90,
                     f"worker {name} running the poison job")
            w.kill()
        failed = wait_for(lambda: (j := c.job(poison))["status"] == "failed" and j, 60,
                          "the poison job failed")
        assert "stopped while running it 3 times" in failed["error"], failed["error"]
        assert failed["attempts"] == 3
        other = c.submit_sample("sheet", params={**TINY, "schedule.iterations": 60},
                                sample_options={"n_frames": 3, "n_points": 200})["id"]
        cluster["start_worker"]("p3")
        assert c.wait(other, timeout=180)["status"] == "succeeded"
        assert c.job(poison)["status"] == "failed"  # not run a fourth time


def test_a_lost_message_is_sent_again(cluster) -> None:
    """The broker loses a queued job's message (here: its Redis list is deleted, as
    a Redis restart without persistence does): the API's reconciler finds the job
    queued in the database but not in the broker and sends it again; a worker
    started afterwards runs it."""
    import redis

    cluster["stop_workers"]()
    broker = redis.Redis.from_url("redis://127.0.0.1:6379/0")
    with Client(cluster["api"].url) as c:
        jid = c.submit_sample("sheet", params={**TINY, "schedule.iterations": 60},
                              sample_options={"n_frames": 3, "n_points": 200})["id"]
        assert broker.llen(cluster["queue"]) >= 1
        broker.delete(cluster["queue"])
        wait_for(lambda: broker.llen(cluster["queue"]) >= 1, 30, "the message sent again")
        assert c.job(jid)["status"] == "queued"
        cluster["start_worker"]("w7")
        assert c.wait(jid, timeout=180)["status"] == "succeeded"


def test_a_worker_mends_a_lost_message_while_the_api_is_down(cluster) -> None:
    """The API is stopped and the queued job's message is lost: the reconciler of a
    `tcsr worker` (service.reconcile) sends it again, and that worker runs it."""
    import redis

    cluster["stop_workers"]()
    broker = redis.Redis.from_url("redis://127.0.0.1:6379/0")
    with Client(cluster["api"].url) as c:
        jid = c.submit_sample("sheet", params={**TINY, "schedule.iterations": 40},
                              sample_options={"n_frames": 3, "n_points": 200})["id"]
    cluster["api"].stop()
    try:
        broker.delete(cluster["queue"])
        w = cluster["start_worker"]("w8")
        wait_for(lambda: f"job {jid}: succeeded" in w.output(), 180, "the worker running it")
        assert f"job {jid}: queued but not in the broker, sent again" in w.output()
    finally:
        cluster["restart_api"]()
    with Client(cluster["api"].url) as c:
        assert c.job(jid)["status"] == "succeeded"


def _snapshot(folder) -> dict[str, tuple[int, int, int]]:
    """Every file under folder: (inode, size, mtime in ns); a rename or a write shows."""
    return {str(p.relative_to(folder)): (p.stat().st_ino, p.stat().st_size, p.stat().st_mtime_ns)
            for p in folder.rglob("*") if p.is_file()}


def test_a_run_whose_lease_was_taken_over_never_writes_again(cluster) -> None:
    """A worker freezes (SIGSTOP: a long GC pause, a swapped-out process) until its
    heartbeat goes stale; the reaper sends the job again and another claim takes the
    lease (here the test, claiming and beating as a worker does, so that nothing
    else writes). Thawed, the first run finds its fencing token gone: it stops with
    'lost', and neither the row, nor the loss history, nor any file of the job's
    folder changes."""
    import os
    import signal
    import threading
    import time

    from service.db import Database
    from service.lifecycle import claim_next, hold_lease

    cluster["stop_workers"]()
    w = cluster["start_worker"]("f1")
    db = Database(pg_url(cluster["schema"]))
    stop_beating = threading.Event()
    with Client(cluster["api"].url) as c:
        wait_for(lambda: "f1@test" in c.info()["workers"], 60, "worker f1")
        jid = c.submit_sample("cylinder", params={**TINY, "schedule.iterations": 100_000,
                                                  "outputs.checkpoint_every_s": 0.3},
                              sample_options={"n_frames": 3, "n_points": 300})["id"]
        folder = cluster["root"] / "shared" / "jobs" / jid
        wait_iterating(c, jid, 60, also=(folder / "run" / "checkpoint.pt").exists)
        first_lease = c.job(jid)
        os.kill(w.proc.pid, signal.SIGSTOP)
        try:
            wait_for(lambda: c.job(jid)["status"] == "queued", 30, "the frozen run requeued")
            taken = claim_next(db, jid, "holder@test", stale_after_s=4)
            assert taken is not None and taken.id == jid and taken.worker == "holder@test"

            def beat() -> None:  # the new holder's heartbeat, as a worker beats
                while not stop_beating.wait(1.0):
                    with db.session() as s:
                        assert hold_lease(s, jid, taken.lease) is not None

            threading.Thread(target=beat, daemon=True).start()
            before_files = _snapshot(folder)
            before = c.job(jid)
            assert before["worker"] == "holder@test" and before["attempts"] == 2
        finally:
            os.kill(w.proc.pid, signal.SIGCONT)
        wait_for(lambda: f"job {jid}: lost" in w.output(), 30, "the thawed run stopping")
        time.sleep(1.5)
        after = c.job(jid)
        for key in ("worker", "iteration", "progress", "stage", "attempts", "losses"):
            assert after[key] == before[key], (key, before[key], after[key])
        assert len(after["loss_history"]) == len(before["loss_history"])
        assert after["iteration"] >= first_lease["iteration"]
        assert _snapshot(folder) == before_files, "the fenced-out run changed the job's files"
        stop_beating.set()
        c.delete(jid)
    db.dispose()
