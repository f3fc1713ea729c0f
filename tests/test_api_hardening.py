"""The API against careless and concurrent clients (issue #35), on a real
`tcsr serve --no-worker` (jobs stay queued), with SQLite and with PostgreSQL.

- Several submissions with one client job id at once (the stock client retries
  a timed-out upload with the same id) give one job: every answer is 201 or
  200 with that id, the job is there afterwards with its input, and a loser
  never removes the winner's row or files.
"""

from __future__ import annotations

import io
import uuid
from concurrent.futures import ThreadPoolExecutor

import httpx
import numpy as np
import psycopg
import pytest
from conftest import require
from test_service_support import TOKENS, Server, base_env, new_schema, pg_url, port_open

pytestmark = pytest.mark.server
HEADERS = {"Authorization": f"Bearer {TOKENS['alice']}"}


@pytest.fixture(scope="module", params=["sqlite", "postgresql"])
def server(request, tmp_path_factory):
    root = tmp_path_factory.mktemp(f"hardening-{request.param}")
    extra = {"TCSR_AUTH": "on", "TCSR_TOKENS": f"alice:{TOKENS['alice']}"}
    schema = None
    if request.param == "postgresql":
        require(port_open("127.0.0.1", 5432), "PostgreSQL is not running on 127.0.0.1:5432")
        schema = new_schema()
        with psycopg.connect("postgresql://postgres@127.0.0.1:5432/test", autocommit=True) as c:
            c.execute(f"CREATE SCHEMA {schema}")
        extra["TCSR_DATABASE_URL"] = pg_url(schema)
    srv = Server(root / "data", base_env(**extra), no_worker=True)
    srv.root = root / "data"
    yield srv
    srv.stop()
    if schema is not None:
        with psycopg.connect("postgresql://postgres@127.0.0.1:5432/test", autocommit=True) as c:
            c.execute(f"DROP SCHEMA {schema} CASCADE")


def _upload(frames: int = 6, points: int = 3000) -> bytes:
    buf = io.BytesIO()
    rng = np.random.default_rng(0)
    np.savez(buf, points=rng.normal(size=(frames, points, 3)).astype(np.float32))
    return buf.getvalue()


def test_concurrent_submits_with_one_id_give_one_job(server) -> None:
    data = _upload()
    for _ in range(3):  # a few rounds: the race is not won the same way each time
        job_id = str(uuid.uuid4())

        def submit(_: int, job_id: str = job_id) -> httpx.Response:
            return httpx.post(f"{server.url}/api/v1/jobs", headers=HEADERS, timeout=60,
                              files={"files": ("seq.npz", data)},
                              data={"job_id": job_id, "params": '{"iterations": 10}'})

        with ThreadPoolExecutor(4) as pool:
            answers = list(pool.map(submit, range(4)))
        codes = sorted(r.status_code for r in answers)
        assert all(c in (200, 201) for c in codes), [(r.status_code, r.text) for r in answers]
        assert codes.count(201) >= 1
        assert {r.json()["id"] for r in answers} == {job_id}
        job = httpx.get(f"{server.url}/api/v1/jobs/{job_id}", headers=HEADERS, timeout=30)
        assert job.status_code == 200, job.text
        assert job.json()["status"] == "queued" and job.json()["n_frames"] == 6
        assert (server.root / "jobs" / job_id / "input" / "sequence.npz").is_file()
        listed = httpx.get(f"{server.url}/api/v1/jobs", headers=HEADERS, timeout=30).json()
        rows = listed["items"]
        assert sum(1 for j in rows if j["id"] == job_id) == 1
