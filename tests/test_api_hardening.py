"""The API against careless and concurrent clients (issue #35), on a real
`tcsr serve --no-worker` (jobs stay queued), with SQLite and with PostgreSQL.

- Several submissions with one client job id at once (the stock client retries
  a timed-out upload with the same id) give one job: every answer is 201 or
  200 with that id, the job is there afterwards with its input, and a loser
  never removes the winner's row or files.
"""

from __future__ import annotations

import io
import json
import uuid
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager

import httpx
import numpy as np
import psycopg
import pytest
from conftest import require
from test_service_support import TOKENS, Server, base_env, new_schema, pg_url, port_open

pytestmark = pytest.mark.server
HEADERS = {"Authorization": f"Bearer {TOKENS['alice']}"}
ADMIN_URL = "postgresql://postgres@127.0.0.1:5432/test"


@pytest.fixture(scope="module", params=["sqlite", "postgresql"])
def server(request, tmp_path_factory):
    root = tmp_path_factory.mktemp(f"hardening-{request.param}")
    with database_env(request.param) as extra:
        srv = Server(root / "data", base_env(**extra, TCSR_AUTH="on",
                                             TCSR_TOKENS=f"alice:{TOKENS['alice']}"),
                     no_worker=True)
        srv.root = root / "data"
        yield srv
        srv.stop()


@contextmanager
def database_env(database: str):
    """{} for SQLite (the data folder's file); for PostgreSQL, TCSR_DATABASE_URL of
    a fresh schema of database `test`, dropped afterwards."""
    if database == "sqlite":
        yield {}
        return
    require(port_open("127.0.0.1", 5432), "PostgreSQL is not running on 127.0.0.1:5432")
    schema = new_schema()
    with psycopg.connect(ADMIN_URL, autocommit=True) as c:
        c.execute(f"CREATE SCHEMA {schema}")
    try:
        yield {"TCSR_DATABASE_URL": pg_url(schema)}
    finally:
        with psycopg.connect(ADMIN_URL, autocommit=True) as c:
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
                              data={"job_id": job_id, "params": '{"schedule.iterations": 10}'})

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


def test_every_answer_has_a_request_id_and_nested_params_get_a_422(server) -> None:
    health = httpx.get(f"{server.url}/api/v1/health", timeout=30)
    assert len(health.headers["x-request-id"]) == 16
    nested = "[" * 100_000 + "]" * 100_000  # json.loads: RecursionError, not a decode error
    r = httpx.post(f"{server.url}/api/v1/jobs", headers=HEADERS, timeout=60,
                   files={"files": ("seq.npz", _upload(3, 100))}, data={"params": nested})
    assert r.status_code == 422 and "nested too deeply" in r.json()["detail"], r.text
    assert r.headers["x-request-id"] != health.headers["x-request-id"]
    r = httpx.post(f"{server.url}/api/v1/jobs/from-sample", headers={
        **HEADERS, "content-type": "application/json"}, content=nested, timeout=60)
    assert 400 <= r.status_code < 500 and isinstance(r.json()["detail"], str), r.text


@pytest.fixture
def small_disk(tmp_path):
    """A 3 MiB tmpfs for a server's data folder (needs mount rights: root)."""
    import subprocess

    mount = tmp_path / "disk"
    mount.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=3m", "tmpfs", str(mount)],
                          capture_output=True, text=True)
    require(done.returncode == 0, f"cannot mount a small tmpfs here: {done.stderr.strip()}")
    yield mount
    subprocess.run(["umount", "-l", str(mount)], check=False)


def test_a_full_disk_answers_507_and_keeps_nothing(small_disk) -> None:
    srv = Server(small_disk / "data", base_env(TCSR_AUTH="on",
                                                TCSR_TOKENS=f"alice:{TOKENS['alice']}"),
                 no_worker=True)
    try:
        data = _upload(frames=8, points=40_000)  # 3.8 MB: more than the disk holds
        r = httpx.post(f"{srv.url}/api/v1/jobs", headers=HEADERS, timeout=60,
                       files={"files": ("seq.npz", data)})
        assert r.status_code == 507, (r.status_code, r.text)
        body = r.json()
        assert "disk is full" in body["detail"] and body["request_id"] in body["detail"]
        assert r.headers["x-request-id"] == body["request_id"]
        assert list((small_disk / "data" / "tmp").iterdir()) == []
        assert not any((small_disk / "data" / "jobs").iterdir())
        listed = httpx.get(f"{srv.url}/api/v1/jobs", headers=HEADERS, timeout=30).json()
        assert listed["total"] == 0
        # the service keeps serving once there is room: a small upload is taken
        r = httpx.post(f"{srv.url}/api/v1/jobs", headers=HEADERS, timeout=60,
                       files={"files": ("seq.npz", _upload(3, 500))})
        assert r.status_code == 201, r.text
    finally:
        srv.stop()


def test_a_body_without_a_token_is_refused_before_it_is_read(server) -> None:
    """The headers of a 100 MB upload without a token (or with a wrong one) get
    their 401 at once: the server does not wait for, spool or parse the body."""
    import socket
    from urllib.parse import urlparse

    url = urlparse(server.url)
    for auth in ("", "Authorization: Bearer not-a-token\r\n"):
        with socket.create_connection((url.hostname, url.port), timeout=10) as sock:
            sock.sendall((f"POST /api/v1/jobs HTTP/1.1\r\nHost: {url.netloc}\r\n{auth}"
                          "Content-Type: multipart/form-data; boundary=x\r\n"
                          "Content-Length: 104857600\r\n\r\n").encode())
            answer = b""
            while b"\r\n\r\n" not in answer or not answer.rstrip().endswith(b"}"):
                chunk = sock.recv(4096)  # socket.timeout here: the server waited for the body
                if not chunk:
                    break
                answer += chunk
        head, _, body = answer.partition(b"\r\n\r\n")
        assert head.startswith(b"HTTP/1.1 401"), answer[:300]
        assert b"API token" in body and b"x-request-id" in head.lower()


def test_without_auth_only_this_machines_pages_are_served(tmp_path) -> None:
    """Loopback without tokens: a rebound DNS name in Host gets a 400, a cross-site
    post (another Origin) a 403, both JSON; the machine's own pages go through."""
    srv = Server(tmp_path / "data", base_env(), no_worker=True)  # auth auto: off here
    try:
        rebound = httpx.get(f"{srv.url}/api/v1/jobs", headers={"Host": "evil.example"},
                            timeout=30)
        assert rebound.status_code == 400 and "evil.example" in rebound.json()["detail"]
        body = {"sample": "walker", "params": {"schedule.iterations": 10}}
        cross = httpx.post(f"{srv.url}/api/v1/jobs/from-sample", json=body, timeout=30,
                           headers={"Origin": "http://evil.example"})
        assert cross.status_code == 403 and "cross-site" in cross.json()["detail"], cross.text
        assert httpx.get(f"{srv.url}/api/v1/jobs", timeout=30).json()["total"] == 0
        own = httpx.post(f"{srv.url}/api/v1/jobs/from-sample", json=body, timeout=60,
                         headers={"Origin": srv.url})
        assert own.status_code == 201, own.text
        local = httpx.get(f"http://localhost:{srv.port}/api/v1/health", timeout=30)
        assert local.status_code == 200
    finally:
        srv.stop()


@pytest.mark.parametrize(("options", "named"), [
    ({"n_points": 3_000_000, "n_frames": 40}, "n_points"),
    ({"n_frames": 100_000}, "n_frames"),
    ({"n_points": 1.5}, "n_points"),
    ({"noise": 1e308}, "noise"),
    ({"rotate": "yes"}, "rotate"),
])
def test_sample_options_are_checked_before_anything_is_generated(server, options,
                                                                  named) -> None:
    import time

    started = time.monotonic()
    r = httpx.post(f"{server.url}/api/v1/jobs/from-sample", headers=HEADERS, timeout=60,
                   json={"sample": "walker", "sample_options": options})
    assert r.status_code == 422 and f"'{named}'" in r.json()["detail"], r.text
    assert time.monotonic() - started < 5  # the 3-million-point sample took 99 s to refuse


def _peak_rss_mb(pid: int) -> float:
    """The process's peak resident set (VmHWM, Linux) in MB."""
    from pathlib import Path

    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    raise AssertionError("no VmHWM")


def test_a_ground_truth_bomb_is_refused_before_it_is_read(server, tmp_path) -> None:
    """A 0.6 MB ground-truth NPZ that expands to 576 MB: refused from its zip
    directory, the API's peak memory unmoved (it grew 219 MB for 192 MB before)."""
    bomb = io.BytesIO()
    np.savez_compressed(bomb, vertices=np.zeros((6, 4_000_000, 3)))
    assert len(bomb.getvalue()) < 2 * 1024**2
    before = _peak_rss_mb(server.proc.pid)
    r = httpx.post(f"{server.url}/api/v1/jobs", headers=HEADERS, timeout=60,
                   files={"files": ("seq.npz", _upload(6, 500)),
                          "ground_truth": ("gt.npz", bomb.getvalue())})
    assert r.status_code == 400 and "ground truth" in r.json()["detail"], r.text
    assert _peak_rss_mb(server.proc.pid) - before < 50


def test_a_job_past_the_time_limit_fails_with_the_reason(tmp_path) -> None:
    """TCSR_MAX_JOB_S bounds a job's wall time over its attempts (embedded worker),
    also where the submit-time estimate let it in (here: workers declared 10,000
    times faster than they are, TCSR_WORKER_SPEED)."""
    from test_service_support import TINY

    from service.client import Client

    srv = Server(tmp_path / "data", base_env(TCSR_MAX_JOB_S="3", TCSR_PROGRESS_EVERY_S="0.2",
                                             TCSR_WORKER_SPEED="10000"))
    try:
        with Client(srv.url) as c:
            job = c.submit_sample("sheet", params={**TINY, "schedule.iterations": 200_000},
                                  sample_options={"n_frames": 3, "n_points": 200})
            done = c.wait(job["id"], timeout=120)
        assert done["status"] == "failed", done
        assert "time limit of 3 s" in done["error"], done["error"]
        assert done["iteration"] < 200_000
    finally:
        srv.stop()


@pytest.mark.parametrize("database", ["sqlite", "postgresql"])
def test_the_active_job_quota_holds_against_concurrent_submits(tmp_path, database) -> None:
    """Eight submissions at once against a limit of three unfinished jobs: three
    are created, five get a 409, whichever database (the count and the insert
    are one atomic step)."""
    with database_env(database) as extra:
        srv = Server(tmp_path / "data", base_env(
            **extra, TCSR_AUTH="on", TCSR_TOKENS=f"alice:{TOKENS['alice']}",
            TCSR_MAX_ACTIVE_JOBS_PER_USER="3"), no_worker=True)
        _eight_submits_three_created(srv)


def _eight_submits_three_created(srv: Server) -> None:
    try:
        data = _upload(3, 300)

        def submit(_: int) -> httpx.Response:
            return httpx.post(f"{srv.url}/api/v1/jobs", headers=HEADERS, timeout=60,
                              files={"files": ("seq.npz", data)})

        with ThreadPoolExecutor(8) as pool:
            codes = sorted(r.status_code for r in pool.map(submit, range(8)))
        assert codes == [201] * 3 + [409] * 5, codes
        listed = httpx.get(f"{srv.url}/api/v1/jobs", headers=HEADERS, timeout=30).json()
        assert listed["total"] == 3
    finally:
        srv.stop()


def test_a_user_keeps_at_most_the_stored_job_quota(tmp_path) -> None:
    """Finished jobs count too (TCSR_MAX_STORED_JOBS_PER_USER): past it, a 409 that
    says to delete some; after a delete there is room again."""
    srv = Server(tmp_path / "data", base_env(
        TCSR_AUTH="on", TCSR_TOKENS=f"alice:{TOKENS['alice']}",
        TCSR_MAX_STORED_JOBS_PER_USER="2"), no_worker=True)
    try:
        data = _upload(3, 300)

        def submit() -> httpx.Response:
            return httpx.post(f"{srv.url}/api/v1/jobs", headers=HEADERS, timeout=60,
                              files={"files": ("seq.npz", data)})

        first, second = submit(), submit()
        assert first.status_code == second.status_code == 201
        for job in (first, second):  # finished (canceled) jobs still count
            httpx.post(f"{srv.url}/api/v1/jobs/{job.json()['id']}/cancel", headers=HEADERS,
                       timeout=30).raise_for_status()
        third = submit()
        assert third.status_code == 409 and "delete some" in third.json()["detail"]
        httpx.delete(f"{srv.url}/api/v1/jobs/{first.json()['id']}", headers=HEADERS,
                     timeout=30).raise_for_status()
        assert submit().status_code == 201
    finally:
        srv.stop()


def test_submissions_are_rate_limited_per_user(tmp_path) -> None:
    """TCSR_MAX_SUBMITS_PER_MINUTE=3: six submissions of Alice's at once give three
    jobs and three 429s that say when to retry; Bob, another user, is not held back."""
    srv = Server(tmp_path / "data", base_env(
        TCSR_AUTH="on", TCSR_TOKENS=",".join(f"{u}:{t}" for u, t in TOKENS.items()),
        TCSR_MAX_SUBMITS_PER_MINUTE="3"), no_worker=True)
    try:
        data = _upload(3, 300)

        def submit(user: str) -> httpx.Response:
            return httpx.post(f"{srv.url}/api/v1/jobs", timeout=60,
                              headers={"Authorization": f"Bearer {TOKENS[user]}"},
                              files={"files": ("seq.npz", data)})

        with ThreadPoolExecutor(6) as pool:
            answers = list(pool.map(submit, ["alice"] * 6))
        assert sorted(r.status_code for r in answers) == [201] * 3 + [429] * 3
        for refused in (r for r in answers if r.status_code == 429):
            assert "in the last minute" in refused.json()["detail"]
            assert 1 <= int(refused.headers["retry-after"]) <= 60
        assert submit("bob").status_code == 201
        assert submit("alice").status_code == 429
    finally:
        srv.stop()


def test_an_upload_that_outgrows_the_parse_memory_gets_a_413(tmp_path) -> None:
    """Uploads are read in a memory-limited child (TCSR_PARSE_MEMORY_BYTES, here
    400 MiB): a sequence of 24 frames of a million points (288 MB of arrays in a
    small upload) is refused with a 413 that names the limit; the API's own
    peak memory does not move, and the next upload is read by a fresh child."""
    srv = Server(tmp_path / "data", base_env(
        TCSR_AUTH="on", TCSR_TOKENS=f"alice:{TOKENS['alice']}",
        TCSR_PARSE_MEMORY_BYTES=str(400 * 1024**2)), no_worker=True)
    try:
        rng = np.random.default_rng(0)
        big = io.BytesIO()
        np.savez_compressed(big, points=rng.integers(0, 2, (24, 1_000_000, 3)).astype(np.float32))
        assert len(big.getvalue()) < 40 * 1024**2
        before = _peak_rss_mb(srv.proc.pid)
        r = httpx.post(f"{srv.url}/api/v1/jobs", headers=HEADERS, timeout=120,
                       files={"files": ("big.npz", big.getvalue())})
        assert r.status_code == 413 and "TCSR_PARSE_MEMORY_BYTES" in r.json()["detail"], r.text
        assert _peak_rss_mb(srv.proc.pid) - before < 60
        small = httpx.post(f"{srv.url}/api/v1/jobs", headers=HEADERS, timeout=60,
                           files={"files": ("seq.npz", _upload(3, 300))})
        assert small.status_code == 201, small.text
    finally:
        srv.stop()


def test_a_job_that_cannot_fit_a_worker_is_refused_at_submit(tmp_path) -> None:
    """solver.budget at submit: with workers of 2 GiB (TCSR_WORKER_MEMORY_BYTES), 300
    frames at a 128 x 128 surface grid each (about 11 GiB of grids) get a 422 that
    names the memory and its largest part, and leave no job; with the default grid
    (1.4 GiB) the same upload is accepted. A 2 h limit (TCSR_MAX_JOB_S) refuses
    200,000 steps of the fast preset (about 4 h at 75 ms a step), by its estimate."""
    srv = Server(tmp_path / "data", base_env(TCSR_WORKER_MEMORY_BYTES=str(2 * 1024**3),
                                             TCSR_MAX_JOB_S="7200"), no_worker=True)
    try:
        data = _upload(300, 200)

        def submit(params: dict) -> httpx.Response:
            return httpx.post(f"{srv.url}/api/v1/jobs", files={"files": ("seq.npz", data)},
                              data={"params": json.dumps(params)}, timeout=60)

        r = submit({"outputs.mesh_resolution": 128, "model.n_patches": 10})
        assert r.status_code == 422, r.text
        assert "GiB of memory" in r.json()["detail"] and "surface grids" in r.json()["detail"]
        assert httpx.get(f"{srv.url}/api/v1/jobs", timeout=30).json()["total"] == 0
        r = submit({"schedule.iterations": 200_000, "outputs.log_every": 100})
        assert r.status_code == 422 and "time limit of 2.0 h" in r.json()["detail"], r.text
        assert submit({}).status_code == 201
        info = httpx.get(f"{srv.url}/api/v1/info", timeout=30).json()
        assert info["limits"]["worker_memory_bytes"] == 2 * 1024**3
    finally:
        srv.stop()


def _zip_bomb() -> bytes:
    """A zip of three frames whose first member expands from about 0.4 MB to 420 MB
    (under the 512 MiB a member may have, far over the compression ratio allowed)."""
    import zipfile

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        with z.open("frame_000.xyz", "w", force_zip64=True) as f:
            line = b"0 0 0\n" * 100_000
            for _ in range(700):
                f.write(line)
        for k in (1, 2):
            z.writestr(f"frame_{k:03d}.xyz", b"0 0 0\n1 0 0\n0 1 0\n" * 100)
    return buf.getvalue()


def _large_xyz() -> bytes:
    """One 1.3 M-point .xyz frame (about 50 MB of text), above TCSR_MAX_POINTS (1 M)."""
    rng = np.random.default_rng(0)
    out = io.BytesIO()
    np.savetxt(out, rng.normal(size=(1_300_000, 3)), fmt="%.6f")
    return out.getvalue()


@pytest.mark.parametrize("hostile", ["zip bomb", "large xyz", "huge sample"])
def test_hostile_uploads_leave_the_api_s_memory_where_it_was(tmp_path, hostile) -> None:
    """The issue's probes against a fresh `tcsr serve`, each refused with a 4xx naming
    the problem, while the API process's peak RSS (VmHWM, from its idle peak)
    grows by less than 100 MB: uploads are read in a memory-limited child process
    (service.parsing), samples checked before they are generated."""
    srv = Server(tmp_path / "data", base_env(TCSR_AUTH="on",
                                             TCSR_TOKENS=f"alice:{TOKENS['alice']}"),
                 no_worker=True)
    try:
        idle = _peak_rss_mb(srv.proc.pid)
        if hostile == "huge sample":
            r = httpx.post(f"{srv.url}/api/v1/jobs/from-sample", headers=HEADERS,
                           timeout=120, json={"sample": "walker", "sample_options": {
                               "n_frames": 40, "n_points": 3_000_000}})
            expected, named = 422, "n_points"
        else:
            files = ([("files", ("seq.zip", _zip_bomb()))] if hostile == "zip bomb" else
                     [("files", ("f0.xyz", _large_xyz())),
                      ("files", ("f1.xyz", b"0 0 0\n1 0 0\n0 1 0\n" * 100))])
            r = httpx.post(f"{srv.url}/api/v1/jobs", headers=HEADERS, timeout=120,
                           files=files)
            expected, named = 400, ("compression ratio" if hostile == "zip bomb" else "points")
        assert r.status_code == expected and named in r.json()["detail"], r.text
        assert _peak_rss_mb(srv.proc.pid) - idle < 100
    finally:
        srv.stop()
