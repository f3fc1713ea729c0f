"""A baseline without a surface (nricp) through the embedded service end to end:
it succeeds, its GLBs answer 404 with a reason, its correspondences come from the
tracked points, its metrics leave CD out; `tcsr evaluate` prints "CD -" for it."""

from __future__ import annotations

import subprocess

import httpx
import numpy as np
import pytest
from scipy.spatial import cKDTree
from test_service_support import TCSR, TOKENS, Server, base_env, sample_upload

from service.client import ApiError, Client

pytestmark = pytest.mark.server
NRICP = {"nricp.source_points": 150, "nricp.neighbours": 6, "outputs.eval_points": 300,
         "input.max_points": 300}


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    root = tmp_path_factory.mktemp("baselines")
    env = base_env(TCSR_AUTH="on", TCSR_TOKENS=",".join(f"{u}:{t}" for u, t in TOKENS.items()),
                   TCSR_PROGRESS_EVERY_S="0.2", TCSR_EVENTS_POLL_S="0.2")
    srv = Server(root / "data", env)
    yield srv
    srv.stop()


def test_nricp_job_end_to_end(server, tmp_path) -> None:
    points, gt_path, sample = sample_upload(tmp_path, "sheet", n_frames=3, n_points=250)
    with Client(server.url, TOKENS["alice"], retries=2) as alice:
        job = alice.submit(points, method="nricp", ground_truth=gt_path, params=NRICP,
                           name="nricp e2e")
        job = alice.wait(job["id"], timeout=120)
        assert job["status"] == "succeeded", job["error"]
        assert job["method"] == "nricp" and job["progress"] == 100

        # metrics of the tracked points; CD is not defined without a surface
        assert set(job["metrics"]) >= {"sL2", "rank", "AUC"}
        assert "CD" not in job["metrics"]
        assert all(np.isfinite(v) for v in job["metrics"].values())

        # no surface: no GLBs, no surface.npz, and a 404 saying why
        assert {"reconstruction.npz", "correspondences.npz", "input.npz",
                "report.json"} <= set(job["assets"])
        assert not any(a.endswith(".glb") or a == "surface.npz" for a in job["assets"])
        for name in ("animation.glb", "frames/0.glb", "surface.npz"):
            with pytest.raises(ApiError) as err:
                alice.download(job["id"], name, tmp_path / "x")
            assert err.value.status == 404
            assert "method nricp produces no surface" in err.value.detail

        # correspondences: input point -> its tracked point -> that point in frame 2
        got, nearest = alice.correspondences(job["id"], source=0, target=2)
        frames = sample.frames
        assert got.shape == (250, 3) and nearest.shape == (250,)
        _, want_nearest = cKDTree(frames[2]).query(got)
        assert np.array_equal(nearest, want_nearest)
        with np.load(alice.download(job["id"], "reconstruction.npz", tmp_path / "r.npz")) as z:
            tracked = z["points"]
        with np.load(alice.download(job["id"], "correspondences.npz",
                                    tmp_path / "c.npz")) as z:
            offsets, track = z["offsets"], z["track"]
        np.testing.assert_allclose(got, tracked[2][track[offsets[0]:offsets[1]]], atol=1e-5)
        # and they follow the ground truth better than chance (tiny nricp: no accuracy test)
        gt = sample.gt_vertices
        _, v = cKDTree(gt[0]).query(frames[0])
        truth = gt[2][v]
        err_mean = np.linalg.norm(got - truth, axis=1).mean()
        rng = np.random.default_rng(0)
        chance = np.linalg.norm(frames[2][rng.integers(0, 250, 250)] - truth, axis=1).mean()
        assert err_mean < 0.8 * chance, (err_mean, chance)
        # JSON form answers the same
        r = httpx.get(f"{alice.api}/jobs/{job['id']}/correspondences",
                      params={"source": 0, "target": 2}, headers=alice.http.headers)
        assert r.status_code == 200, r.text
        assert r.json()["nearest"] == nearest.tolist()

        # `tcsr evaluate` on the downloaded folder: scores, but "CD -"
        outdir = tmp_path / "run"
        outdir.mkdir()
        for name in ("reconstruction.npz", "report.json"):
            alice.download(job["id"], name, outdir / name)
    out = subprocess.run([TCSR, "evaluate", str(outdir), str(gt_path), "--pairs", "50"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "CD -" in out.stdout and "sL2" in out.stdout, out.stdout


def test_a_baseline_that_learns_nothing_says_so(server, tmp_path) -> None:
    """One CC step without the pre-alignment leaves every point where it was:
    the job succeeds, but its quality verdict is poor and its first reason says
    that no motion was learned (solver.quality.motion_fit); the nricp job of the
    same sequence learns it."""
    points, _, _ = sample_upload(tmp_path, "walker", n_frames=3, n_points=250)
    with Client(server.url, TOKENS["alice"], retries=2) as alice:
        still = alice.submit(points, method="cc", name="cc, one step",
                             params={"schedule.iterations": 1, "schedule.iterations_per_frame": 0,
                                     "cc.prealign": "none", "sampling.points_per_frame": 50,
                                     "model.code_size": 8,
                                     "model.encoder_widths": [8, 16], "model.decoder_widths": [16],
                                     "outputs.eval_points": 200})
        moving = alice.submit(points, method="nricp", params=NRICP)
        still = alice.wait(still["id"], timeout=120)
        moving = alice.wait(moving["id"], timeout=120)
    assert still["status"] == "succeeded", still["error"]
    assert still["quality"]["verdict"] == "poor", still["quality"]
    assert "learned no motion" in still["quality"]["reasons"][0]
    assert moving["status"] == "succeeded", moving["error"]
    assert not any("learned no motion" in r for r in moving["quality"]["reasons"])
