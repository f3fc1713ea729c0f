"""Claiming jobs (service.lifecycle.claim_next): one lease per job however many workers
race for it, on SQLite (where SELECT ... FOR UPDATE does nothing) and on
PostgreSQL; fencing tokens that a takeover moves on; owners taking turns."""

from __future__ import annotations

import threading
import uuid
from datetime import UTC, datetime, timedelta

import pytest
from test_api_hardening import database_env

from service.db import Database, Job, JobStatus
from service.lifecycle import claim_next, fair_order, hold_lease, requeue_stale
from service.queue import JobQueue
from service.settings import Settings


@pytest.fixture(params=["sqlite", "postgresql"])
def database_url(request, tmp_path):
    with database_env(request.param) as env:
        yield env.get("TCSR_DATABASE_URL", f"sqlite:///{tmp_path / 'jobs.db'}")


def _add_job(db: Database, owner: str, queued_s_ago: float, **fields) -> str:
    job_id = str(uuid.uuid4())
    with db.session() as s:
        s.add(Job(id=job_id, owner=owner, name="", status=fields.pop("status", JobStatus.queued),
                  method="our", preset="fast", config={}, source="test", n_frames=3,
                  n_points=30, queued_at=datetime.now(UTC) - timedelta(seconds=queued_s_ago),
                  **fields))
    return job_id


def test_one_of_many_racing_workers_claims_a_job(database_url) -> None:
    """Six workers (each with its own connections, as processes have) claim one job
    at the same instant, three rounds: exactly one wins each time, and the job's
    lease and attempts count that one claim."""
    db = Database(database_url)
    db.migrate()
    workers = [Database(database_url) for _ in range(6)]
    for _ in range(3):
        job_id = _add_job(db, "alice", 1.0)
        barrier = threading.Barrier(len(workers))
        won: list[str] = []

        def race(k: int, job_id: str = job_id, barrier=barrier, won=won) -> None:
            barrier.wait()
            job = claim_next(workers[k], job_id, f"w{k}", stale_after_s=60)
            if job is not None:
                won.append(job.worker)

        threads = [threading.Thread(target=race, args=(k,)) for k in range(len(workers))]
        for t in threads:
            t.start()
        for t in threads:
            t.join(60)
        assert len(won) == 1, won
        with db.session() as s:
            row = s.get(Job, job_id)
            assert (row.status, row.lease, row.attempts, row.worker) == (
                JobStatus.running, 1, 1, won[0])
            row.status = JobStatus.succeeded  # out of the next round's way
    for w in workers:
        w.dispose()
    db.dispose()


def test_a_takeover_moves_the_fencing_token_on(database_url) -> None:
    """The reaper's requeue of a stale run (and the next claim) move the lease on:
    the old run's token no longer holds anything, the new one does."""
    db = Database(database_url)
    db.migrate()
    job_id = _add_job(db, "alice", 1.0)
    first = claim_next(db, job_id, "w1", stale_after_s=60)
    with db.session() as s:
        assert hold_lease(s, job_id, first.lease) is not None
    with db.session() as s:
        s.get(Job, job_id).heartbeat_at = datetime.now(UTC) - timedelta(seconds=120)
    queue = JobQueue(Settings(broker_url="memory://", database_url=database_url))
    assert requeue_stale(db, queue, 60, max_crashes=3) == [job_id]
    with db.session() as s:
        assert hold_lease(s, job_id, first.lease) is None
    second = claim_next(db, job_id, "w2", stale_after_s=60)
    assert second is not None and second.lease > first.lease
    with db.session() as s:
        assert hold_lease(s, job_id, first.lease) is None
        assert hold_lease(s, job_id, second.lease).worker == "w2"
    db.dispose()


def test_owners_take_turns(tmp_path) -> None:
    """Alice queued three jobs before Bob queued one. One worker: Alice's oldest runs
    first (nobody was served yet), then Bob's (Alice has one running), and only
    then Alice's other two, oldest first. A running job is never a candidate unless
    its heartbeat is stale and it is the message's own."""
    db = Database(f"sqlite:///{tmp_path / 'jobs.db'}")
    db.migrate()
    alice = [_add_job(db, "alice", 30.0 - k) for k in range(3)]
    bob = _add_job(db, "bob", 10.0)
    first = claim_next(db, alice[0], "w", stale_after_s=60)
    assert first.id == alice[0]
    assert fair_order(db, alice[0], 60)[0] == bob  # while Alice's first one runs
    order = [first.id]
    with db.session() as s:
        s.get(Job, first.id).status = JobStatus.succeeded
    for _ in range(3):
        job = claim_next(db, alice[0], "w", stale_after_s=60)
        order.append(job.id)
        with db.session() as s:  # it ends before the next claim
            s.get(Job, job.id).status = JobStatus.succeeded
    assert order == [alice[0], bob, alice[1], alice[2]]
    assert claim_next(db, alice[0], "w", stale_after_s=60) is None
    fresh = _add_job(db, "carol", 1.0, status=JobStatus.running, heartbeat_at=datetime.now(UTC))
    assert fair_order(db, fresh, 60) == []
    with db.session() as s:
        s.get(Job, fresh).heartbeat_at = datetime.now(UTC) - timedelta(seconds=120)
    assert fair_order(db, fresh, 60) == [fresh]
    assert fair_order(db, alice[0], 60) == []  # stale, but not the message's own
    db.dispose()


def test_racing_reconcilers_count_a_dead_workers_job_once(database_url) -> None:
    """Four reconcilers (the API's and three workers', each with its own connections)
    find one stale running job at the same instant: it is queued again once, with
    one crash counted and one message sent, however they interleave."""
    db = Database(database_url)
    db.migrate()
    queue = JobQueue(Settings(broker_url="memory://", queue=f"reconcile-{uuid.uuid4().hex}"))
    reconcilers = [Database(database_url) for _ in range(4)]
    job_id = _add_job(db, "alice", 60.0, status=JobStatus.running, worker="dead:1:1",
                      heartbeat_at=datetime.now(UTC) - timedelta(seconds=600), lease=3)
    barrier = threading.Barrier(len(reconcilers))

    def reconcile(k: int) -> None:
        barrier.wait()
        requeue_stale(reconcilers[k], queue, stale_after_s=60, max_crashes=3)

    threads = [threading.Thread(target=reconcile, args=(k,)) for k in range(len(reconcilers))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    with db.session() as s:
        row = s.get(Job, job_id)
        assert (row.status, row.crashes, row.worker) == (JobStatus.queued, 1, None)
        assert row.lease > 3
    assert queue.length() == 1  # one message in the (in-process) broker's queue
    for r in reconcilers:
        r.dispose()
    db.dispose()
