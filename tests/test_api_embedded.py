"""End to end over real HTTP against the embedded default (`tcsr serve`: API + one
in-process Celery worker, SQLite, a local artifact folder), with auth on."""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import time
import zipfile
from datetime import datetime
from pathlib import Path

import httpx
import numpy as np
import pytest
from scipy.spatial import cKDTree
from test_service_support import (
    TCSR,
    TINY,
    TOKENS,
    Server,
    base_env,
    npz_bytes,
    sample_upload,
    validate_glbs,
    wait_for,
    wait_iterating,
)

from service.client import ApiError, Client

pytestmark = pytest.mark.server
MAX_UPLOAD = 3 * 1024 * 1024
MAX_ITERATIONS = 200_000


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    root = tmp_path_factory.mktemp("embedded")
    env = base_env(TCSR_AUTH="on", TCSR_TOKENS=",".join(f"{u}:{t}" for u, t in TOKENS.items()),
                   TCSR_MAX_UPLOAD_BYTES=str(MAX_UPLOAD), TCSR_PROGRESS_EVERY_S="0.2",
                   TCSR_EVENTS_POLL_S="0.2", TCSR_MAX_ITERATIONS=str(MAX_ITERATIONS))
    srv = Server(root / "data", env)
    srv.data_dir = root / "data"
    yield srv
    srv.stop()


@pytest.fixture(scope="module")
def alice(server) -> Client:
    with Client(server.url, TOKENS["alice"], retries=2) as c:
        yield c


@pytest.fixture(scope="module")
def finished(server, alice, tmp_path_factory):
    """A sample job run to the end, with the progress seen on the way."""
    tmp = tmp_path_factory.mktemp("upload")
    points, gt, sample = sample_upload(tmp, "sheet", n_frames=4, n_points=400)
    job = alice.submit(points, ground_truth=gt, params={**TINY, "schedule.iterations": 300},
                       name="e2e")
    assert job["status"] == "queued" and job["progress"] == 0
    seen: list[dict] = []
    final = alice.wait(job["id"], progress=seen.append, timeout=240)
    return final, seen, sample


def _auth(user: str = "alice") -> dict[str, str]:
    return {"Authorization": f"Bearer {TOKENS[user]}"}


def test_startup_message_and_info(server) -> None:
    out = server.output()
    assert "auth ON" in out and "one worker in this process" in out
    anonymous = httpx.get(f"{server.url}/api/v1/info").json()  # what anyone may know
    assert anonymous["auth"] is True and anonymous["limits"]["max_upload_bytes"] == MAX_UPLOAD
    assert anonymous["workers"] is anonymous["device"] is anonymous["queue_length"] is None
    info = httpx.get(f"{server.url}/api/v1/info", headers=_auth()).json()
    assert info["auth"] is True and info["embedded_worker"] is True
    assert info["workers"] and info["limits"]["max_upload_bytes"] == MAX_UPLOAD
    assert info["device"] and info["queue_length"] is not None
    assert httpx.get(f"{server.url}/api/v1/health").json()["database"] is True


def test_job_runs_to_the_end_with_rising_progress(finished, alice) -> None:
    job, seen, _ = finished
    assert job["status"] == "succeeded", job["error"]
    progress = [s["progress"] for s in seen]
    assert progress == sorted(progress), f"progress went down: {progress}"
    assert any(0 < p < 100 for p in progress), f"no intermediate progress: {progress}"
    assert {s["status"] for s in seen} >= {"running", "succeeded"}
    assert job["progress"] == 100 and job["iteration"] == 300 + TINY["refine.steps"]
    its = [h["iteration"] for h in job["loss_history"]]
    assert its and its == sorted(set(its))
    assert set(job["metrics"]) >= {"sL2", "rank", "AUC", "CD"}
    assert job["quality"]["verdict"] in ("good", "check", "poor") and job["quality"]["reasons"]
    assert job["quality"]["attempts"] == 1
    assert job["frames"] is None
    frames = alice.job(job["id"], frames=True)["frames"]
    assert len(frames) == 4 and all(f["n_points"] == 400 for f in frames)
    for name in ("animation.glb", "frames/0.glb", "frames/3.glb", "reconstruction.npz",
                 "input.npz"):
        assert name in job["assets"]


def test_glbs_download_and_validate(finished, alice, tmp_path) -> None:
    job, _, _ = finished
    paths = [alice.download(job["id"], "animation.glb", tmp_path / "animation.glb")]
    paths += [alice.download(job["id"], f"frames/{k}.glb", tmp_path / f"{k}.glb")
              for k in range(4)]
    for p in paths:
        assert p.read_bytes()[:4] == b"glTF"
    for report in validate_glbs(paths):
        assert report["numErrors"] == 0, report["messages"][:5]
    rec = alice.download(job["id"], "reconstruction.npz", tmp_path)
    with np.load(rec) as z:
        assert z["points"].shape[0] == 4 and z["points"].shape[2] == 3


def test_correspondences_follow_the_ground_truth(finished, alice, tmp_path) -> None:
    """Each input point of frame 0, mapped to frame 3, lands nearer to where the ground
    truth puts it than a random point of frame 3 would (far nearer, in fact)."""
    job, _, sample = finished
    points, nearest = alice.correspondences(job["id"], source=0, target=3)
    frames, gt = sample.frames, sample.gt_vertices
    assert points.shape == (400, 3) and nearest.shape == (400,)
    # nearest really is the nearest input point of frame 3
    _, want = cKDTree(frames[3]).query(points)
    assert np.array_equal(nearest, want)
    # ground truth: the vertex nearest to each input point of frame 0, in frame 3
    _, v = cKDTree(gt[0]).query(frames[0])
    truth = gt[3][v]
    err = np.linalg.norm(points - truth, axis=1).mean()
    rng = np.random.default_rng(0)
    chance = np.linalg.norm(frames[3][rng.integers(0, 400, 400)] - truth, axis=1).mean()
    size = float(np.ptp(gt[0], axis=0).max())
    # a 300-iteration tiny network is no accuracy test: better than chance is the bar
    assert err < 0.8 * chance, (err, chance)
    assert err < 0.5 * size, (err, size)
    # and exactly what the solver's own files say: maps (stored compactly in the
    # database) applied to surface 3 of surface.npz
    from solver.correspondence import CorrespondenceMaps, surface_points

    with np.load(alice.download(job["id"], "surface.npz", tmp_path / "s.npz")) as z:
        grid = z["grid"]
    maps = CorrespondenceMaps.load(alice.download(job["id"], "correspondences.npz",
                                                  tmp_path / "c.npz"))
    patch, uv = maps.frame(0)
    want = surface_points(grid[3], patch, uv)
    assert np.abs(points - want).max() < 1e-3 * size
    # JSON form answers the same
    r = httpx.get(f"{alice.api}/jobs/{job['id']}/correspondences",
                  params={"source": 0, "target": 3}, headers=alice.http.headers)
    assert r.status_code == 200
    assert np.allclose(np.array(r.json()["points"]), points, atol=1e-5)
    r = httpx.get(f"{alice.api}/jobs/{job['id']}/correspondences",
                  params={"source": 0, "target": 9}, headers=alice.http.headers)
    assert r.status_code == 422 and "0..3" in r.json()["detail"]


def test_assets_not_ready_answer_404_with_reason(server, alice) -> None:
    job = alice.submit_sample("sheet", params={**TINY, "schedule.iterations": 100000},
                              sample_options={"n_frames": 3, "n_points": 300})
    try:
        with pytest.raises(ApiError) as err:
            alice.download(job["id"], "animation.glb", "/tmp/never")
        assert err.value.status == 404 and "assets are written when it succeeds" in \
            err.value.detail
    finally:
        alice.cancel(job["id"])


def test_cancel_stops_a_running_job_and_restart_resumes_it(alice, tmp_path) -> None:
    total = 700
    job = alice.submit_sample("cylinder", params={**TINY, "schedule.iterations": total},
                              sample_options={"n_frames": 3, "n_points": 300})
    wait_iterating(alice, job["id"], 20)
    alice.cancel(job["id"])
    done = wait_for(lambda: (j := alice.job(job["id"]))["status"] == "canceled" and j,
                    10, "the job to stop")
    assert done["stage"] == "canceled" and done["iteration"] < total
    with pytest.raises(ApiError) as err:
        alice.cancel(job["id"])
    assert err.value.status == 409
    # restart: it goes on from the checkpoint written at the cancel
    again = alice.restart(job["id"])
    assert again["status"] == "queued" and again["progress"] == done["progress"]
    final = alice.wait(job["id"], timeout=180)
    assert final["status"] == "succeeded" and final["attempts"] == 2
    report = json.loads(alice.download(job["id"], "report.json", tmp_path / "r.json")
                        .read_text())
    assert any(n.startswith("resumed from iteration") for n in report["notes"])
    with pytest.raises(ApiError) as err:
        alice.cancel(job["id"])
    assert err.value.status == 409


def test_info_counts_the_queued_jobs(server, alice) -> None:
    """/info's queue_length is the number of jobs in status queued (the database), also
    while the single worker is busy and has already taken the next message."""
    busy = alice.submit_sample("sheet", params={**TINY, "schedule.iterations": 100000},
                               sample_options={"n_frames": 3, "n_points": 300})
    waiting: list[str] = []
    try:
        wait_for(lambda: alice.job(busy["id"])["status"] == "running", 60, "a running job")
        waiting = [alice.submit_sample("sheet", params=TINY,
                                       sample_options={"n_frames": 3, "n_points": 300})["id"]
                   for _ in range(2)]
        queued = alice.jobs(status="queued", limit=200)["total"]
        assert queued >= 2
        info = httpx.get(f"{server.url}/api/v1/info", headers=_auth()).json()
        assert info["queue_length"] == queued, info
        # a canceled queued job leaves its message in the broker: no longer counted
        alice.cancel(waiting.pop())
        info = httpx.get(f"{server.url}/api/v1/info", headers=_auth()).json()
        assert info["queue_length"] == queued - 1, info
    finally:
        for job_id in waiting:
            alice.cancel(job_id)
        alice.cancel(busy["id"])
        wait_for(lambda: alice.job(busy["id"])["status"] == "canceled", 20, "the cancel")
    assert httpx.get(f"{server.url}/api/v1/info",
                     headers=_auth()).json()["queue_length"] == 0


def test_canceled_job_reports_how_long_it_ran(alice) -> None:
    """Canceled before its first progress report (log_every > iterations done), the job
    still says how long it ran: elapsed_s about finished_at - started_at, well above 0."""
    job = alice.submit_sample("sheet", params={**TINY, "schedule.iterations": 100000,
                                               "outputs.log_every": 100000},
                              sample_options={"n_frames": 3, "n_points": 300})
    wait_for(lambda: alice.job(job["id"])["status"] == "running", 60, "a running job")
    time.sleep(2.0)
    alice.cancel(job["id"])
    done = wait_for(lambda: (j := alice.job(job["id"]))["status"] == "canceled" and j,
                    20, "the job to stop")
    t = done["timings"]
    wall = (datetime.fromisoformat(t["finished_at"])
            - datetime.fromisoformat(t["started_at"])).total_seconds()
    assert wall >= 2.0, t
    assert 0.5 * wall <= t["elapsed_s"] <= wall + 1.0, t


def _counts(server, alice) -> tuple[int, list[str], list[str]]:
    jobs = alice.jobs(limit=200)["total"]
    files = sorted(p.name for p in (server.data_dir / "jobs").iterdir())
    tmp = sorted(p.name for p in (server.data_dir / "tmp").iterdir())
    return jobs, files, tmp


def _zip(members: dict[str, bytes], compression: int = zipfile.ZIP_DEFLATED) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression) as z:
        for name, data in members.items():
            z.writestr(name, data)
    return buf.getvalue()


GOOD = npz_bytes(points=np.random.default_rng(0).normal(size=(3, 300, 3)).astype(np.float32))
BAD_UPLOADS = {
    "not a sequence": ({"files": ("notes.txt", b"hello, world\n" * 10)}, {}, 400),
    "unknown extension": ({"files": ("frames.rar", b"Rar!\x1a\x07\x00" + b"x" * 100)}, {}, 400),
    "corrupt npz": ({"files": ("seq.npz", b"PK\x03\x04garbage" * 20)}, {}, 400),
    "one frame only": ({"files": ("seq.npz", npz_bytes(points=np.random.default_rng(1)
                                                      .normal(size=(1, 300, 3))))}, {}, 400),
    "nan points": ({"files": ("seq.npz", npz_bytes(points=np.full((3, 300, 3), np.nan)))},
                   {}, 400),
    "zip bomb": ({"files": ("bomb.zip", _zip({f"f{k}.xyz": b"0 0 0\n" * 400_000
                                              for k in range(3)}))}, {}, 400),
    "too large": ({"files": ("big.npz", b"\0" * (MAX_UPLOAD + 10))}, {}, 413),
    "far too large (refused by Content-Length)": (
        {"files": ("big.npz", b"\0" * (MAX_UPLOAD + 3 * 1024 * 1024))}, {}, 413),
    "bad iterations": ({"files": ("seq.npz", GOOD)},
                       {"params": json.dumps({"schedule.iterations": -5})}, 422),
    # 3 frames x 100,000 steps a frame is above the server's limit (the default
    # 12,000 iterations are not).
    "too many steps for its frames": (
        {"files": ("seq.npz", GOOD)},
        {"params": json.dumps({"schedule.iterations_per_frame": 100_000})},
        422),
    "unknown parameter": ({"files": ("seq.npz", GOOD)},
                          {"params": json.dumps({"no_such_knob": 1})}, 422),
    "params not json": ({"files": ("seq.npz", GOOD)}, {"params": "{iterations:"}, 422),
    "unknown method": ({"files": ("seq.npz", GOOD)}, {"method": "magic"}, 422),
    "bad job id": ({"files": ("seq.npz", GOOD)}, {"job_id": "../../etc"}, 422),
    "ground truth of another length": (
        {"files": ("seq.npz", GOOD),
         "ground_truth": ("gt.npz", npz_bytes(vertices=np.zeros((5, 10, 3))))}, {}, 400),
}


@pytest.mark.parametrize("case", list(BAD_UPLOADS))
def test_bad_upload_is_refused_and_leaves_nothing(server, alice, case: str) -> None:
    files, data, status = BAD_UPLOADS[case]
    before = _counts(server, alice)
    r = httpx.post(f"{alice.api}/jobs", files=files, data=data, headers=alice.http.headers,
                   timeout=60)
    assert r.status_code == status, r.text
    detail = r.json()["detail"]
    assert isinstance(detail, str) and len(detail) > 5
    assert _counts(server, alice) == before


def test_missing_files_field_is_422(alice) -> None:
    r = httpx.post(f"{alice.api}/jobs", data={"name": "x"}, headers=alice.http.headers)
    assert r.status_code == 422 and "files" in r.json()["detail"]


def test_another_users_token_sees_nothing(server, finished, alice) -> None:
    job, _, _ = finished
    jid = job["id"]
    with Client(server.url, TOKENS["bob"], retries=0) as bob:
        assert all(j["id"] != jid for j in bob.jobs()["items"])
        for call in (lambda: bob.job(jid), lambda: bob.cancel(jid), lambda: bob.restart(jid),
                     lambda: bob.delete(jid), lambda: bob.assets(jid),
                     lambda: bob.download(jid, "animation.glb", "/tmp/x"),
                     lambda: bob.correspondences(jid, 0, 1)):
            with pytest.raises(ApiError) as err:
                call()
            assert err.value.status == 404
        r = httpx.get(f"{server.url}/api/v1/jobs/{jid}/events",
                      headers={"Authorization": f"Bearer {TOKENS['bob']}"})
        assert r.status_code == 404
    for headers in ({}, {"Authorization": "Bearer wrong"}):
        r = httpx.get(f"{server.url}/api/v1/jobs/{jid}", headers=headers)
        assert r.status_code == 401
    assert alice.job(jid)["status"] == "succeeded"  # untouched


def test_idempotent_submit_with_client_chosen_id(server, alice, tmp_path) -> None:
    points, _, _ = sample_upload(tmp_path, "sheet", n_frames=3, n_points=300)
    jid = "0b0c6d2e-8f64-4c4f-9f0e-6a1d2c3b4a59"
    first = alice.submit(points, params={**TINY, "schedule.iterations": 100000}, job_id=jid)
    again = alice.submit(points, params={**TINY, "schedule.iterations": 100000}, job_id=jid)
    assert first["id"] == again["id"] == jid
    assert sum(j["id"] == jid for j in alice.jobs(limit=200)["items"]) == 1
    with Client(server.url, TOKENS["bob"], retries=0) as bob, pytest.raises(ApiError) as err:
        bob.submit(points, job_id=jid)
    assert err.value.status == 409
    alice.cancel(jid)
    alice.delete(jid)
    with pytest.raises(ApiError) as err:
        alice.job(jid)
    assert err.value.status == 404
    assert not (server.data_dir / "jobs" / jid).exists()


def test_cli_submit_wait_status_download(server, tmp_path) -> None:
    points, _, _ = sample_upload(tmp_path, "sheet", n_frames=3, n_points=300)
    common = ["--server", server.url, "--token", TOKENS["alice"]]
    params = [a for k, v in {**TINY, "schedule.iterations": 60}.items()
              for a in ("--param", f"{k}={json.dumps(v)}")]
    r = subprocess.run([TCSR, "submit", str(points), *common, *params, "--wait"],
                       capture_output=True, text=True, timeout=240, env=base_env())
    assert r.returncode == 0, r.stdout + r.stderr
    jid, status = r.stdout.split()[:2]
    assert status == "succeeded" and "%" in r.stderr
    verdict = httpx.get(f"{server.url}/api/v1/jobs/{jid}",
                        headers={"Authorization": f"Bearer {TOKENS['alice']}"}).json()["quality"]
    assert f"quality: {verdict['verdict']}" in r.stdout.splitlines()
    r = subprocess.run([TCSR, "status", jid, *common], capture_output=True, text=True,
                       env=base_env())
    assert r.returncode == 0 and "succeeded" in r.stdout
    assert f"quality: {verdict['verdict']}" in r.stdout
    out = tmp_path / "out"
    r = subprocess.run([TCSR, "download", jid, "animation.glb", "frames/1.glb", *common,
                        "--out", str(out)], capture_output=True, text=True, env=base_env())
    assert r.returncode == 0, r.stderr
    assert (out / "animation.glb").read_bytes()[:4] == b"glTF"
    assert (out / "frames" / "1.glb").is_file()
    r = subprocess.run([TCSR, "status", "not-a-job", *common], capture_output=True, text=True,
                       env=base_env())
    assert r.returncode == 1 and "404" in r.stderr


def test_web_front_end_served_at_root(server) -> None:
    r = httpx.get(f"{server.url}/")
    assert r.status_code == 200 and "<html" in r.text.lower()


def test_samples_listed(alice) -> None:
    names = [s["name"] for s in alice.request("GET", "/samples").json()]
    assert "sheet" in names
    with pytest.raises(ApiError) as err:
        alice.submit_sample("no-such-sample")
    assert err.value.status == 404 and "sheet" in err.value.detail


def test_openapi_documents_the_routes(server) -> None:
    spec = httpx.get(f"{server.url}/api/v1/openapi.json").json()
    paths = set(spec["paths"])
    for p in ("/api/v1/jobs", "/api/v1/jobs/{job_id}", "/api/v1/jobs/{job_id}/events",
              "/api/v1/jobs/{job_id}/cancel", "/api/v1/jobs/{job_id}/restart",
              "/api/v1/jobs/{job_id}/assets/{name}", "/api/v1/jobs/{job_id}/correspondences",
              "/api/v1/info", "/api/v1/health", "/api/v1/samples", "/api/v1/jobs/from-sample"):
        assert p in paths, p




def test_users_take_turns_in_the_queue(server, alice, tmp_path) -> None:
    """Alice queues three jobs, then Bob one, on the one embedded worker: Bob's job
    runs first or second (first when the worker was still busy with an earlier
    job when all four were queued, as Bob was never served), not fourth; Alice's
    run in the order she queued them (service.lifecycle.fair_order)."""
    points, _, _ = sample_upload(tmp_path, "sheet", n_frames=3, n_points=300)
    params = {**TINY, "schedule.iterations": 40, "refine.steps": 0}
    with Client(server.url, TOKENS["bob"], retries=2) as bob:
        mine = [alice.submit(points, params=params, name=f"a{k}")["id"] for k in range(3)]
        theirs = bob.submit(points, params=params, name="b0")["id"]
        done = {jid: alice.wait(jid, timeout=240) for jid in mine}
        done[theirs] = bob.wait(theirs, timeout=240)
    assert all(j["status"] == "succeeded" for j in done.values()), done
    started = sorted(done, key=lambda jid: done[jid]["timings"]["started_at"])
    assert started.index(theirs) <= 1, started
    assert [jid for jid in started if jid != theirs] == mine


def _job_process(job: dict) -> int:
    """The pid of the process running `job` (jobs.worker is NAME:PID:THREAD)."""
    return int(job["worker"].split(":")[-2])


def test_jobs_run_in_a_child_process_whose_death_the_service_survives(server, alice) -> None:
    """The embedded worker runs its jobs in a niced child of `tcsr serve` (worker.child),
    never in the API's own process. Killing that child, as the kernel's OOM killer
    would, counts a crash of its job, which a fresh child runs again from its
    checkpoint; at TCSR_MAX_CRASHES (3) the job fails with the reason. The API
    answers all along, and the next job runs."""
    job = alice.submit_sample("cylinder", params={**TINY, "schedule.iterations": 100_000},
                              sample_options={"n_frames": 3, "n_points": 300})
    pids = []
    for _ in range(3):
        running = wait_iterating(
            alice, job["id"], 5,
            also=lambda: (j := alice.job(job["id"]))["worker"] is not None
            and _job_process(j) not in pids)
        pid = _job_process(running)
        assert pid != server.proc.pid
        stat = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        assert int(stat[1]) == server.proc.pid, "the job process is a child of tcsr serve"
        assert os.getpriority(os.PRIO_PROCESS, pid) == 10
        pids.append(pid)
        os.kill(pid, signal.SIGKILL)
        assert httpx.get(f"{server.url}/api/v1/health", timeout=5).status_code == 200
    final = wait_for(lambda: (j := alice.job(job["id"]))["status"] == "failed" and j, 60,
                     "the job to fail after three crashes")
    assert "3 times" in final["error"], final["error"]
    after = alice.submit_sample("sheet", params={**TINY, "schedule.iterations": 30},
                                sample_options={"n_frames": 3, "n_points": 200})
    assert alice.wait(after["id"], timeout=180)["status"] == "succeeded"
