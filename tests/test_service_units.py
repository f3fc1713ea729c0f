"""Unit tests of the service's pieces: artifact store, settings, auth, job ids, queue."""

from __future__ import annotations

import subprocess
import uuid

import numpy as np
import pytest
from test_service_support import TCSR, Server, base_env

from service.settings import Settings, is_loopback
from service.store import ArtifactStore
from service.submission import new_job_id

JID = str(uuid.uuid4())


def test_store_writes_atomically(tmp_path) -> None:
    store = ArtifactStore(tmp_path)
    store.write_bytes(JID, "assets/a.bin", b"first")
    with pytest.raises(RuntimeError), store.open_atomic(JID, "assets/a.bin") as fh:
        fh.write(b"half of the second vers")
        raise RuntimeError("crash mid-write")
    assert store.path(JID, "assets/a.bin").read_bytes() == b"first"
    assert [p.name for p in store.path(JID, "assets").iterdir()] == ["a.bin"]


def test_store_frames_round_trip(tmp_path) -> None:
    store = ArtifactStore(tmp_path)
    frames = [np.random.default_rng(k).normal(size=(100 + k, 3)).astype(np.float32)
              for k in range(12)]
    store.save_frames(JID, frames)
    back = store.load_frames(JID)
    assert len(back) == 12 and all(np.array_equal(a, b) for a, b in zip(frames, back,
                                                                        strict=True))
    store.delete_job(JID)
    assert not store.job_dir(JID).exists()


@pytest.mark.parametrize("bad", ["../x", "abc", "", JID + "/.."])
def test_store_refuses_non_ids(tmp_path, bad: str) -> None:
    with pytest.raises(ValueError):
        ArtifactStore(tmp_path).job_dir(bad)


@pytest.mark.parametrize("bad", ["../etc/passwd", "/abs", "assets/../../x", "a//b", ""])
def test_store_refuses_bad_names(tmp_path, bad: str) -> None:
    with pytest.raises(ValueError):
        ArtifactStore(tmp_path).path(JID, bad)


def test_settings_from_environment(monkeypatch) -> None:
    monkeypatch.setenv("TCSR_TOKENS", "alice:abc, bob:def")
    monkeypatch.setenv("TCSR_MAX_FRAMES", "7")
    s = Settings()
    assert s.token_map() == {"abc": "alice", "def": "bob"} and s.max_frames == 7
    assert s.resolved_database_url().startswith("sqlite:///")
    with pytest.raises(ValueError, match="user:token"):
        Settings(tokens="nocolon").token_map()


def test_auth_modes() -> None:
    assert not Settings(auth="auto").auth_enabled("127.0.0.1")
    assert Settings(auth="auto").auth_enabled("0.0.0.0")
    assert Settings(auth="on").auth_enabled("127.0.0.1")
    assert is_loopback("::1") and is_loopback("localhost") and not is_loopback("10.0.0.1")


def test_job_ids() -> None:
    assert uuid.UUID(new_job_id(None))
    assert new_job_id(JID.upper()) == JID
    with pytest.raises(ValueError, match="UUID"):
        new_job_id("../../x")


def test_worker_refuses_the_in_process_broker() -> None:
    r = subprocess.run([TCSR, "worker"], capture_output=True, text=True, env=base_env(),
                       timeout=60)
    assert r.returncode == 2 and "redis://" in r.stdout


def test_serve_refuses_public_address_without_auth(tmp_path) -> None:
    r = subprocess.run([TCSR, "serve", "--host", "0.0.0.0", "--data-dir", str(tmp_path)],
                       capture_output=True, text=True, env=base_env(TCSR_AUTH="off"),
                       timeout=60)
    assert r.returncode == 2 and "without auth" in r.stdout


@pytest.mark.server
def test_loopback_default_needs_no_token_and_says_so(tmp_path) -> None:
    import httpx

    srv = Server(tmp_path / "data", base_env(), no_worker=True)
    try:
        out = srv.output()
        assert "auth OFF" in out and "loopback" in out
        assert "try a sample" in out and (tmp_path / "data" / "samples").is_dir()
        r = httpx.get(f"{srv.url}/api/v1/jobs")
        assert r.status_code == 200 and r.json()["total"] == 0
    finally:
        srv.stop()


@pytest.mark.server
def test_concurrent_migrations_on_postgresql() -> None:
    """The API and every worker migrate at start; on PostgreSQL they take turns."""
    import threading

    import psycopg
    from conftest import require
    from test_service_support import new_schema, pg_url, port_open

    from service.db import Database

    require(port_open("127.0.0.1", 5432), "PostgreSQL is not running on 127.0.0.1:5432")
    schema = new_schema()
    admin = "postgresql://postgres@127.0.0.1:5432/test"
    with psycopg.connect(admin, autocommit=True) as c:
        c.execute(f"CREATE SCHEMA {schema}")
    errors: list[Exception] = []

    def migrate() -> None:
        try:
            db = Database(pg_url(schema))
            db.migrate()
            db.dispose()
        except Exception as exc:
            errors.append(exc)

    try:
        threads = [threading.Thread(target=migrate) for _ in range(3)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(60)
        assert not errors, errors
        with psycopg.connect(admin) as c:
            tables = {r[0] for r in c.execute(
                "SELECT table_name FROM information_schema.tables WHERE table_schema = %s",
                (schema,))}
            version = c.execute(f"SELECT version_num FROM {schema}.alembic_version").fetchall()
        assert {"jobs", "frames", "correspondence_maps", "metrics", "loss_records"} <= tables
        from alembic.script import ScriptDirectory

        from service.db.session import MIGRATIONS

        assert version == [(ScriptDirectory(str(MIGRATIONS)).get_current_head(),)]
        assert version == [("0004",)]  # jobs.lease
    finally:
        with psycopg.connect(admin, autocommit=True) as c:
            c.execute(f"DROP SCHEMA {schema} CASCADE")


def test_api_process_stays_torch_free(tmp_path) -> None:
    """The API (without its embedded worker) answers its routes without loading torch."""
    import sys

    code = f"""
import sys
from fastapi.testclient import TestClient
from service.app import create_app
from service.settings import Settings
with TestClient(create_app(Settings(data_dir={str(tmp_path)!r})),
                base_url="http://127.0.0.1") as c:  # a loopback Host (service.origin)
    for path in ("info", "samples", "parameters", "jobs", "health"):
        assert c.get("/api/v1/" + path).status_code == 200, path
    r = c.post("/api/v1/jobs/from-sample", json={{"sample": "sheet", "params": {{}}}})
    assert r.status_code == 201, r.text
print("torch" in sys.modules)
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       env=base_env(), timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip().splitlines()[-1] == "False"


def test_urls_are_printed_without_their_passwords() -> None:
    from service.settings import masked

    assert masked("postgresql+psycopg://tcsr:secret@db:5432/tcsr") == \
        "postgresql+psycopg://tcsr:***@db:5432/tcsr"
    assert masked("redis://:pw@redis:6379/0") == "redis://:***@redis:6379/0"
    assert masked("amqp://guest:guest@[::1]:5672//") == "amqp://guest:***@[::1]:5672//"
    assert masked("memory://") == "memory://"
    assert masked("sqlite:////data/tcsr.db") == "sqlite:////data/tcsr.db"
