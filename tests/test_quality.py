"""The quality report (solver.quality) on sequences with known correspondences,
and the recovery it drives in run_reconstruction."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.cluster.vq import kmeans2
from scipy.spatial import cKDTree

from solver.config import make_config
from solver.quality import QualitySettings, assess, frame_ranges, seam_strain, vertex_strain
from solver.run import run_reconstruction
from solver.samples import make_sample


@pytest.fixture(scope="module")
def sheet():
    """The cloth sheet's true vertices (T, V, 3) as a perfect reconstruction, cut
    into 8 patches by k-means on the middle frame, its input clouds and
    another, denser draw of its surface."""
    sample = make_sample("sheet", n_frames=12, n_points=3000, seed=0)
    surface = make_sample("sheet", n_frames=12, n_points=12000, seed=1).frames
    points = sample.gt_vertices.astype(np.float64)
    _, patch = kmeans2(points[len(points) // 2], 8, seed=3, minit="++")
    return points, patch, sample.frames, surface


def _unit(clouds) -> float:
    first = clouds[0]
    return float((first.max(axis=0) - first.min(axis=0)).max())


def test_true_correspondences_are_good(sheet) -> None:
    points, patch, clouds, surface = sheet
    report, strain, measured = assess(points, patch, clouds, surface=surface)
    assert report.verdict == "good", report.reasons
    assert report.weak_frames == [] and report.strain < QualitySettings().frame_check
    assert measured.mean() > 0.2  # the seams are a good part of the sample
    assert strain.shape == points.shape[:2] and np.all(strain[:, ~measured] == 0)
    assert len(report.frames) == len(points)


def test_a_patch_that_slides_in_some_frames_is_flagged_there(sheet) -> None:
    points, patch, clouds, _ = sheet
    slid = points.copy()
    unit = _unit(clouds)
    # Patch 2 slides by 0.2 (protocol units) along the body in frames 3-5 only:
    # every frame still has a surface there, but the material points are wrong.
    frames = [3, 4, 5]
    slid[np.ix_(frames, np.flatnonzero(patch == 2))] += np.array([0.0, 0.2 * unit, 0.0])
    report, strain, measured = assess(slid, patch, clouds)
    assert report.verdict == "poor"
    assert report.weak_frames == frames
    assert all(report.frames[t]["verdict"] == "poor" for t in frames)
    assert "frames 3-5" in report.reasons[0]
    seam = measured & (patch == 2)
    assert strain[np.ix_(frames, np.flatnonzero(seam))].mean() > 5 * strain[:3, seam].mean()


def test_a_refined_result_keeps_the_trained_atlass_broken_frames(sheet) -> None:
    """The refinement pulls slid seams together; the frames that the trained
    atlas broke stay broken in the result's report."""
    points, patch, clouds, _ = sheet
    trained = np.full(len(points), 0.02)
    trained[[6, 7]] = 0.3
    report, _, _ = assess(points, patch, clouds, trained=trained)
    assert report.verdict == "poor" and report.weak_frames == [6, 7]
    assert report.strain == pytest.approx(0.3) and "frames 6-7" in report.reasons[0]
    assert assess(points, patch, clouds)[0].verdict == "good"
    with pytest.raises(ValueError, match="trained must be"):
        assess(points, patch, clouds, trained=trained[:3])


def test_a_hole_in_the_surface_is_reported(sheet) -> None:
    points, patch, clouds, surface = sheet
    # Frame 7's surface lacks the part that patch 5 covers.
    _, nearest = cKDTree(points[7]).query(surface[7])
    hole = patch[nearest] == 5
    holed = [s[~hole] if t == 7 else s for t, s in enumerate(surface)]
    report, _, _ = assess(points, patch, clouds, surface=holed)
    assert report.frames[7]["uncovered"] > 0.02
    assert report.weak_frames == [7] and report.verdict == "check"
    assert any("not covered" in r for r in report.reasons)


def test_inputs_are_checked(sheet) -> None:
    points, patch, clouds, _ = sheet
    with pytest.raises(ValueError, match="points must be"):
        assess(points[:3], patch, clouds)
    with pytest.raises(ValueError, match="patch must be"):
        assess(points, patch[:-1], clouds)


def test_strain_is_a_length_in_protocol_units() -> None:
    # Two patches side by side on a plane; in frame 1 patch 1 moves 0.1 away.
    xy = np.stack(np.meshgrid(np.linspace(0, 1, 30), np.linspace(0, 0.5, 15)), -1).reshape(-1, 2)
    flat = np.concatenate([xy, np.zeros((len(xy), 1))], axis=1) * 4.0  # unit 4
    patch = (xy[:, 0] > 0.5).astype(int)
    frames = np.stack([flat, flat, flat])
    frames[1, patch == 1, 0] += 0.4
    strain, measured = seam_strain(frames, patch, 4.0, QualitySettings(seam_radius=0.06))
    moved = strain[1, measured]
    # Across the seam the gap grows by 0.1 (x-distance); the median frame is a rest one.
    assert np.all(moved > 0.05) and np.all(moved < 0.101)
    assert np.allclose(strain[[0, 2]], 0)


def test_a_contact_of_the_middle_frame_only_is_not_a_seam() -> None:
    """Two patches that touch only in the middle frame (a hand passing the
    hip) are not seam neighbours: no strain, where the middle frame's
    neighbours alone would call the run broken."""
    xy = np.stack(np.meshgrid(np.linspace(0, 1, 30), np.linspace(0, 0.5, 15)), -1).reshape(-1, 2)
    flat = np.concatenate([xy, np.zeros((len(xy), 1))], axis=1) * 4.0  # unit 4
    patch = (xy[:, 0] > 0.5).astype(int)
    frames = np.stack([flat] * 5)
    frames[np.ix_([0, 1, 3, 4], np.flatnonzero(patch == 1), [0])] += 1.2  # 0.3 apart but in 2
    strain, measured = seam_strain(frames, patch, 4.0, QualitySettings(seam_radius=0.06))
    assert not measured.any() and np.all(strain == 0)
    strain, measured = seam_strain(frames, patch, 4.0,
                                   QualitySettings(seam_radius=0.06, seam_persistence=0.0))
    assert measured.any() and np.all(strain[2, measured] > 0.25)


def test_vertex_strain_follows_the_nearest_measured_sample_of_its_patch() -> None:
    strain = np.array([[0.0, 1.0, 2.0]], dtype=np.float32)
    measured = np.array([True, True, False])
    patch = np.array([0, 0, 1])
    uv = np.array([[0.0, 0.0], [1.0, 1.0], [0.5, 0.5]])
    out = vertex_strain(strain, measured, patch, uv, np.array([True, True]), 3)
    assert out.shape == (1, 2, 3, 3)
    assert out[0, 0, 0, 0] == 0.0 and out[0, 0, 2, 2] == 1.0
    assert np.all(out[0, 1] == 0)  # never measured


def test_frame_ranges() -> None:
    assert frame_ranges([0, 1, 2, 5, 7, 8]) == "0-2, 5, 7-8"
    assert frame_ranges([]) == ""


TINY = {"model.n_patches": 4, "model.code_size": 32, "model.encoder_widths": (16, 32),
        "model.decoder_widths": (32, 32), "sampling.points_per_frame": 300,
        "sampling.atlas_points": 200, "outputs.eval_points": 400, "losses.rigid_copies": 2,
        "outputs.mesh_resolution": 6, "outputs.log_every": 5, "input.max_points": 600,
        "refine.steps": 10}


def test_a_poor_run_is_trained_again_and_the_best_attempt_kept(tmp_path) -> None:
    """With a threshold every attempt fails, the run trains recovery_attempts
    more times from other seeds, keeps the one with the least strain, and says
    so in the report; progress never goes back and counts every step."""
    sample = make_sample("walker", n_frames=6, n_points=600, seed=0)
    config = make_config("our", overrides={"schedule.iterations": 20,
                                           "quality.recovery_attempts": 2,
                                           "quality.strain_check": 0.0, "quality.strain_poor": 0.0,
                                           **TINY})
    seen = []
    report = run_reconstruction(sample.frames, config, tmp_path, progress=seen.append)
    attempts = report["quality"]["attempts"]
    assert [a["attempt"] for a in attempts] == [1, 2, 3]
    assert len({a["seed"] for a in attempts}) == 3 and attempts[0]["seed"] == 0
    assert all(a["verdict"] == "poor" for a in attempts)
    best = min(attempts, key=lambda a: a["strain"])
    assert any(f"kept attempt {best['attempt']} of 3" in n for n in report["notes"])
    fractions = [p.fraction for p in seen]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0
    assert seen[-1].total == 3 * 20 + 10 and seen[-1].iteration == seen[-1].total
    assert max(p.iteration for p in seen if p.stage == "optimising") == 60
    written = json.loads((tmp_path / "report.json").read_text())
    assert written["quality"]["verdict"] == "poor"
    # the refined result scores no better than the trained atlas it kept
    assert written["quality"]["strain"] >= best["strain"]
    assert not (tmp_path / "attempts.json").exists() and not (tmp_path / "best_attempt.pt").exists()
    with np.load(tmp_path / "quality.npz") as q:
        assert q["strain"].shape == (6, 4, 6, 6) and q["strain"].dtype == np.float32
        assert q["frame_strain"].shape == (6,)


def test_a_good_run_trains_once(tmp_path) -> None:
    sample = make_sample("walker", n_frames=6, n_points=600, seed=0)
    config = make_config("our", overrides={"schedule.iterations": 20,
                                           "quality.recovery_attempts": 2, **TINY})
    report = run_reconstruction(sample.frames, config, tmp_path)
    assert len(report["quality"]["attempts"]) == 1
    assert report["quality"]["attempts"][0]["verdict"] != "poor"
    assert not any("attempt" in n for n in report["notes"])


def test_the_cli_prints_the_verdict(tmp_path) -> None:
    import subprocess
    import sys
    from pathlib import Path

    from solver.samples import write_sample

    sample = make_sample("walker", n_frames=5, n_points=500, seed=1)
    source = write_sample(sample, tmp_path / "in")["npz"]
    tiny = {**TINY, "model.encoder_widths": "16,32", "model.decoder_widths": "32,32",
            "outputs.log_every": 5}
    flags = [arg for name, value in tiny.items() for arg in ("--set", f"{name}={value}")]
    tcsr = str(Path(sys.executable).with_name("tcsr"))
    result = subprocess.run([tcsr, "reconstruct", str(source), "-o", str(tmp_path / "out"),
                             "--threads", "1", "--iterations", "15", *flags],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    report = json.loads((tmp_path / "out/report.json").read_text())
    assert report["threads"] == 1
    assert "left " in result.stderr  # the bar's time left is the solver's estimate
    lines = result.stdout.splitlines()
    assert f"quality: {report['quality']['verdict']}" in lines
    assert all(f"  - {r}" in lines for r in report["quality"]["reasons"])


def test_a_run_stopped_in_its_second_attempt_resumes_there(tmp_path) -> None:
    from solver.run import Cancelled

    sample = make_sample("walker", n_frames=6, n_points=600, seed=0)
    config = make_config("our", overrides={"schedule.iterations": 20,
                                           "quality.recovery_attempts": 1,
                                           "quality.strain_check": 0.0, "quality.strain_poor": 0.0,
                                           **TINY})
    whole = run_reconstruction(sample.frames, config, tmp_path / "whole")
    calls = {"n": 0}

    def stop_in_the_second_attempt() -> bool:
        calls["n"] += 1
        return calls["n"] > 30  # attempt 1 takes 20 checks

    with pytest.raises(Cancelled):
        run_reconstruction(sample.frames, config, tmp_path / "cut",
                           should_stop=stop_in_the_second_attempt)
    ledger = json.loads((tmp_path / "cut/attempts.json").read_text())
    assert [a["attempt"] for a in ledger] == [1]
    assert (tmp_path / "cut/best_attempt.pt").exists()
    resumed = run_reconstruction(sample.frames, config, tmp_path / "cut", resume=True)
    assert any(n.startswith("resumed from iteration 10") for n in resumed["notes"])
    got, want = resumed["quality"]["attempts"], whole["quality"]["attempts"]
    assert [a["seed"] for a in got] == [a["seed"] for a in want]
    assert got[0]["strain"] == want[0]["strain"]
    assert got[1]["strain"] == pytest.approx(want[1]["strain"], rel=1e-3, abs=1e-4)
    assert not (tmp_path / "cut/attempts.json").exists()
