"""solver.cleaning: each step removes what it should and keeps the rest; reported in notes."""

from __future__ import annotations

import io

import numpy as np
import pytest

from solver.cleaning import (
    CleaningOptions,
    clean_frames,
    crop_mask,
    ground_plane_mask,
    largest_cluster_mask,
    statistical_outlier_mask,
)
from solver.samples import make_sample
from solver.sequence import LoadOptions, SequenceLimits, load_sequence_from_files


@pytest.fixture(scope="module")
def walker():
    return make_sample("walker", n_frames=3, n_points=3000, seed=2)


def test_statistical_outliers_removed(walker):
    rng = np.random.default_rng(0)
    pts = walker.frames[0]
    junk = rng.uniform(-2, 2, size=(60, 3)).astype(np.float32)
    keep = statistical_outlier_mask(np.concatenate([pts, junk]))
    assert keep[len(pts):].mean() < 0.1  # nearly all junk goes
    assert keep[: len(pts)].mean() > 0.97  # nearly all of the animal stays


def test_largest_cluster_kept(walker):
    pts = walker.frames[0]
    blob = (np.random.default_rng(1).normal(size=(300, 3)) * 0.05 + [3.0, 0.5, 0]).astype(
        np.float32)
    keep = largest_cluster_mask(np.concatenate([pts, blob]))
    assert not keep[len(pts):].any()
    assert keep[: len(pts)].mean() > 0.99


def test_ground_plane_removed_only_when_there_is_one(walker):
    rng = np.random.default_rng(2)
    pts = walker.frames[0]  # feet reach y = 0.05 - radius, i.e. about 0
    floor = np.stack(
        [rng.uniform(-1, 1.2, 4000), np.full(4000, -0.01), rng.uniform(-0.6, 0.6, 4000)], axis=1
    ).astype(np.float32)
    cloud = np.concatenate([pts, floor])
    keep, found = ground_plane_mask(cloud, threshold=0.01, up_axis="y", rng=rng)
    assert found
    assert not keep[len(pts):].any()
    assert keep[: len(pts)].mean() > 0.97  # only the soles of the feet may go
    # a sphere has no ground: nothing is removed
    sphere = rng.normal(size=(3000, 3))
    sphere /= np.linalg.norm(sphere, axis=1, keepdims=True)
    keep, found = ground_plane_mask(sphere, rng=rng)
    assert not found and keep.all()


def test_crop_box():
    pts = np.array([[0, 0, 0], [2, 0, 0], [0.5, 0.5, 0.5], [-0.1, 0, 0]])
    assert crop_mask(pts, (0, 0, 0), (1, 1, 1)).tolist() == [True, False, True, False]


def test_clean_frames_reports_each_step(walker):
    frames = [np.concatenate([f, [[5, 5, 5]] * 3]).astype(np.float32) for f in walker.frames]
    opts = CleaningOptions(outliers=True, largest_cluster=True,
                           crop_box=((-2, -1, -1), (2, 2, 1)))
    out, notes = clean_frames(frames, opts, names=["a", "b", "c"])
    assert all(len(o) <= len(f) - 3 for o, f in zip(out, frames, strict=True))
    assert all((o < 4).all() for o in out)
    assert len(notes) == 3
    assert notes[0].startswith("crop box") and "removed 9 points in total" in notes[0]
    assert notes[1].startswith("statistical outlier removal")
    assert notes[2].startswith("largest cluster")
    assert clean_frames(frames, CleaningOptions()) == (frames, [])


def test_cleaning_through_the_loader(walker):
    rng = np.random.default_rng(3)
    files = []
    for k, f in enumerate(walker.frames):
        floor = np.stack([rng.uniform(-1, 1.2, 2000), np.zeros(2000) - 0.01,
                          rng.uniform(-0.6, 0.6, 2000)], axis=1)
        files.append((f"scan{k}.xyz", "\n".join(" ".join(f"{c:.6f}" for c in p)
                                                for p in np.concatenate([f, floor])).encode()))
    opts = LoadOptions(cleaning=CleaningOptions(ground_plane=True, up_axis="y"))
    seq = load_sequence_from_files(files, options=opts)
    assert all(2900 < len(f) <= 3000 for f in seq.frames)
    assert any("a ground plane was found in 3 of 3 frames" in n for n in seq.notes)


def test_bad_options():
    with pytest.raises(ValueError, match="crop_box"):
        CleaningOptions(crop_box=((0, 0, 0), (1, -1, 1)))
    with pytest.raises(ValueError, match="up_axis"):
        CleaningOptions(up_axis="w")
    with pytest.raises(ValueError, match="plane_threshold"):
        CleaningOptions(plane_threshold=2.0)


def test_crop_runs_before_subsampling_and_the_rest_after():
    rng = np.random.default_rng(4)
    frames = [np.concatenate([rng.uniform(0, 1, (3000, 3)), rng.uniform(5, 9, (30_000, 3))])
              for _ in range(2)]
    files = [(f"f{k}.npy", f) for k, f in enumerate(frames)]

    def npy(a):
        buf = io.BytesIO()
        np.save(buf, a)
        return buf.getvalue()

    opts = LoadOptions(cleaning=CleaningOptions(crop_box=((-0.1,) * 3, (1.1,) * 3),
                                                outliers=True))
    seq = load_sequence_from_files([(n, npy(a)) for n, a in files], options=opts,
                                   limits=SequenceLimits(working_points=2000))
    # the crop leaves 3000 of 33000 points; subsampling to 2000 comes after it
    assert all(1800 < len(f) <= 2000 for f in seq.frames)
    assert [n.split(":")[0] for n in seq.notes] == [
        "crop box (-0.1, -0.1, -0.1)..(1.1, 1.1, 1.1)",
        "subsampled 2 of 2 frames with more than 2000 points to 2000 (random, seed 0)",
        "statistical outlier removal (k=16, std ratio 2.0)"]
