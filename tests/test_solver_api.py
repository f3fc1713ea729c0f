"""run_reconstruction end to end on tiny configurations of the project's own
sample sequences: outputs, scoring, reproducibility, resume, cancel, bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

from solver.config import make_config
from solver.correspondence import CorrespondenceMaps, map_frame
from solver.evaluation import evaluate_atlas, normalisation
from solver.run import Cancelled, run_reconstruction
from solver.samples import make_sample
from solver.sequence import SequenceError

TINY = {"model.n_patches": 4, "model.code_size": 32, "model.encoder_widths": (16, 32),
        "model.decoder_widths": (32, 32), "sampling.points_per_frame": 300,
        "sampling.atlas_points": 200, "outputs.eval_points": 400, "losses.rigid_copies": 2,
        "outputs.mesh_resolution": 6, "outputs.log_every": 5, "input.max_points": 600,
        "refine.steps": 20,
        "quality.recovery_attempts": 0}  # one attempt: totals known (recovery: test_quality.py)


@pytest.fixture(scope="module")
def sample():
    return make_sample("walker", n_frames=6, n_points=600, seed=0)


@pytest.fixture(scope="module")
def finished(sample, tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    seen = []
    config = make_config("our", "fast", {"schedule.iterations": 40, "losses.alpha_rigid": 0.1,
                                         **TINY})
    report = run_reconstruction(sample.frames, config, out, progress=seen.append)
    return out, report, seen


def test_outputs_follow_the_contract(finished, sample) -> None:
    out, report, _ = finished
    t = len(sample.frames)
    with np.load(out / "reconstruction.npz") as rec:
        assert rec["points"].shape == (t, 400, 3) and rec["points"].dtype == np.float32
        assert rec["uv"].shape == (400, 2) and rec["patch"].shape == (400,)
        assert np.isfinite(rec["points"]).all()
    with np.load(out / "surface.npz") as s:
        assert s["grid"].shape == (t, 4, 6, 6, 3)
        assert s["patch_ok"].shape == (4,)
        grid = s["grid"]
    maps = CorrespondenceMaps.load(out / "correspondences.npz")
    assert maps.n_frames == t
    assert maps.offsets[-1] == sum(len(f) for f in sample.frames)
    assert maps.uv.min() >= 0 and maps.uv.max() <= 1
    with np.load(out / "input.npz") as inp:
        inputs = [inp[f"points_{k}"] for k in range(t)]
    points, nearest = map_frame(maps, grid, inputs, 0, 3)
    assert points.shape == (len(inputs[0]), 3) and nearest.max() < len(inputs[3])
    saved = json.loads((out / "report.json").read_text())
    assert saved["config"]["schedule"]["iterations"] == 40 and saved["seed"] == 0
    assert saved["iterations"] == report["iterations"] == 40
    assert len(saved["history"]) == 8
    assert {"chamfer", "metric", "rigid", "total"} <= set(saved["history"][-1])
    assert (out / "checkpoint.pt").exists()


def test_results_are_in_user_coordinates(sample, tmp_path) -> None:
    """Normalisation and pre-alignment are undone: a sequence far from the origin
    and at another scale comes back where it was."""
    moved = [f * 40.0 + np.array([300.0, -120.0, 55.0], dtype=np.float32) for f in sample.frames]
    run_reconstruction(moved, make_config("our", overrides={"schedule.iterations": 30, **TINY}),
                       tmp_path)
    with np.load(tmp_path / "reconstruction.npz") as rec:
        points = rec["points"]
    _, scale = normalisation(moved[0])
    for k in (0, len(moved) - 1):
        assert np.linalg.norm(points[k].mean(0) - moved[k].mean(0)) < 0.3 * scale
        extent = (points[k].max(0) - points[k].min(0)).max()
        assert 0.3 * scale < extent < 3 * scale


def test_progress_rises_to_one(finished) -> None:
    _, _, seen = finished
    fractions = [p.fraction for p in seen]
    assert fractions == sorted(fractions)
    assert fractions[0] == 0.0 and fractions[-1] == 1.0
    stages = [p.stage for p in seen]
    assert stages[0] == "preparing" and stages[-1] == "done" and "optimising" in stages
    assert any(p.eta_s is not None for p in seen if p.stage == "optimising")


def test_training_reduces_chamfer(finished) -> None:
    _, report, _ = finished
    history = report["history"]
    assert history[-1]["chamfer"] < 0.5 * history[0]["chamfer"]


def test_runs_are_reproducible_for_a_seed(sample, tmp_path) -> None:
    config = make_config("atlasnet", overrides={"schedule.iterations": 8, **TINY})
    run_reconstruction(sample.frames, config, tmp_path / "a")
    run_reconstruction(sample.frames, config, tmp_path / "b")
    with np.load(tmp_path / "a/reconstruction.npz") as a, np.load(
        tmp_path / "b/reconstruction.npz"
    ) as b:
        np.testing.assert_array_equal(a["points"], b["points"])


def test_cancel_then_resume_matches_an_uninterrupted_run(sample, tmp_path) -> None:
    config = make_config("our", overrides={"schedule.iterations": 12, **TINY})
    calls = {"n": 0}

    def stop_after_six() -> bool:
        calls["n"] += 1
        return calls["n"] > 6

    with pytest.raises(Cancelled):
        run_reconstruction(sample.frames, config, tmp_path / "cut", should_stop=stop_after_six)
    assert (tmp_path / "cut/checkpoint.pt").exists()
    assert not (tmp_path / "cut/reconstruction.npz").exists()
    resumed = run_reconstruction(sample.frames, config, tmp_path / "cut", resume=True)
    assert "resumed from iteration 6" in resumed["notes"]
    run_reconstruction(sample.frames, config, tmp_path / "whole")
    with np.load(tmp_path / "cut/reconstruction.npz") as a, np.load(
        tmp_path / "whole/reconstruction.npz"
    ) as b:
        np.testing.assert_allclose(a["points"], b["points"], atol=1e-5)


def test_every_method_runs(sample, tmp_path) -> None:
    for method in ("atlasnet", "dsr"):
        report = run_reconstruction(sample.frames, make_config(method,
                                                               overrides={"schedule.iterations": 5,
                                                                          **TINY}),
                                    tmp_path / method)
        assert report["method"] == method
        assert "metric" not in report["history"][-1]
    assert "dsr" in json.loads((tmp_path / "dsr/report.json").read_text())["history"][-1]


def test_paper_preset_runs_a_few_steps(sample, tmp_path) -> None:
    # The published architecture and losses; fewer points so it stays a smoke test.
    config = make_config("our", "paper", {"schedule.iterations": 2, "outputs.log_every": 1,
                                          "outputs.eval_points": 200, "outputs.mesh_resolution": 4,
                                          "losses.rigid_copies": 3,
                                          "sampling.points_per_frame": 200,
                                          "sampling.atlas_points": 200, "input.max_points": 300})
    assert config.model.code_size == 1024 and config.model.decoder_widths == (1026, 513, 256)
    report = run_reconstruction(sample.frames[:3], config, tmp_path)
    assert report["iterations"] == 2


@pytest.mark.parametrize(
    ("frames", "message"),
    [
        ([np.zeros((200, 3))], "frame"),
        ([np.random.rand(200, 3), np.random.rand(50, 3)], "frame 1"),
        ([np.random.rand(200, 3), np.full((200, 3), np.nan)], "frame 1"),
        ([np.random.rand(200, 3), np.ones((200, 3))], "frame 1"),
        ([np.random.rand(200, 2), np.random.rand(200, 2)], "frame 0"),
    ],
)
def test_bad_input_is_rejected_before_optimising(frames, message, tmp_path) -> None:
    with pytest.raises(SequenceError, match=message):
        config = make_config(overrides={"schedule.iterations": 1, **TINY})
        run_reconstruction(frames, config, tmp_path)
    assert not (tmp_path / "checkpoint.pt").exists()


def test_scores_of_a_short_run_beat_no_correspondence(sample, finished) -> None:
    out, _, _ = finished
    with np.load(out / "reconstruction.npz") as rec:
        points = rec["points"]
    centre, scale = normalisation(sample.gt_vertices[0])
    gt = (sample.gt_vertices - centre) / scale
    trained = evaluate_atlas((points - centre) / scale, gt, n_pairs=40)
    rng = np.random.default_rng(0)
    shuffled = np.stack([p[rng.permutation(len(p))] for p in points])
    random = evaluate_atlas((shuffled - centre) / scale, gt, n_pairs=40)
    assert trained.AUC > random.AUC + 10


def test_metric_points_carry_the_jacobian_on_a_subset(sample) -> None:
    """metric_points: the metric terms use the first UV points of each patch only,
    with the same Jacobians as a full pass and the same values for every point."""
    import torch

    from solver.optimize import Trainer, normalise_frames

    frames, _, _ = normalise_frames(sample.frames)
    config = make_config("our", overrides={"schedule.iterations": 3, "sampling.metric_points": 8,
                                           **TINY})
    trainer = Trainer(frames, config, torch.device("cpu"))
    losses = trainer.step()
    assert losses["metric"] >= 0 and np.isfinite(losses["chamfer"])
    uv = torch.rand(config.model.n_patches, 50, 2)
    codes = torch.randn(2, config.model.code_size)
    points, full = trainer.model.decoder(uv, codes, jacobian=True)
    same_points, part = trainer.model.decoder(uv, codes, jacobian=True, jacobian_points=2)
    assert part.shape == (2, config.model.n_patches, 2, 3, 2)
    torch.testing.assert_close(part, full[:, :, :2])
    torch.testing.assert_close(same_points, points)
    with pytest.raises(ValueError, match=r"sampling\.metric_points"):
        make_config("our", overrides={"sampling.metric_points": 3, **TINY})


def test_late_atlas_points_take_over_at_late_from(sample) -> None:
    import torch

    from solver.optimize import Trainer, normalise_frames

    frames, _, _ = normalise_frames(sample.frames)
    config = make_config("our", overrides={"schedule.iterations": 10, "sampling.pairs_per_step": 2,
                                           "sampling.late_atlas_points": 400,
                                           "sampling.late_from": 0.5, **TINY})
    trainer = Trainer(frames, config, torch.device("cpu"))
    per_patch: list[int] = []
    trainer.model.decoder.register_forward_pre_hook(
        lambda module, args: per_patch.append(args[0].shape[-2]))
    for _ in range(config.schedule.iterations):
        trainer.step()
    n_p = config.model.n_patches
    assert per_patch == [200 // n_p] * 5 + [400 // n_p] * 5
    with pytest.raises(ValueError, match=r"sampling\.late_atlas_points"):
        make_config("our", overrides={"sampling.late_atlas_points": 2, **TINY})
    with pytest.raises(ValueError, match=r"sampling\.late_from"):
        make_config("our", overrides={"sampling.late_from": 1.5, **TINY})


def test_a_dead_encoder_is_skipped_with_the_same_result(sample, tmp_path, monkeypatch) -> None:
    """skip_dead_encoder: after DEAD_CHECKS checks in a row that find the head dead
    the encoder is skipped, every parameter ends bit for bit as in a run that
    computes it, a checkpoint keeps the skip, and a live encoder is never skipped."""
    import torch

    from solver import optimize
    from solver.optimize import Trainer, normalise_frames

    monkeypatch.setattr(optimize, "DEAD_CHECK_EVERY", 10)  # checks every 10 steps, not 100
    frames, _, _ = normalise_frames(sample.frames)
    frozen_at = optimize.DEAD_CHECK_EVERY * optimize.DEAD_CHECKS
    runs = {}
    for skip in (True, False):
        config = make_config("our", overrides={"schedule.iterations": frozen_at + 20,
                                               "sampling.pairs_per_step": 2,
                                               "schedule.skip_dead_encoder": skip, **TINY})
        trainer = Trainer(frames, config, torch.device("cpu"))
        with torch.no_grad():
            trainer.model.encoder.head[1].bias.fill_(-100.0)  # dead from the start
        for _ in range(config.schedule.iterations):
            trainer.step()
        runs[skip] = trainer
    on, off = runs[True], runs[False]
    assert on.state.encoder_constant_from == frozen_at and on.model.encoder.constant
    assert off.state.encoder_constant_from is None and not off.model.encoder.constant
    for (name, a), b in zip(on.model.state_dict().items(), off.model.state_dict().values(),
                            strict=True):
        assert torch.equal(a, b), name
    on.save(tmp_path / "checkpoint.pt")
    resumed = Trainer(frames, on.config, torch.device("cpu"))
    resumed.load(tmp_path / "checkpoint.pt")
    assert resumed.model.encoder.constant
    live = Trainer(frames, on.config, torch.device("cpu"))
    for _ in range(optimize.DEAD_CHECKS):
        live._check_encoder()
    assert live.state.encoder_constant_from is None and not live.model.encoder.constant


def test_bfloat16_precision_trains_and_is_checked(sample, tmp_path) -> None:
    """precision=bfloat16 (the networks' products in bfloat16) still fits:
    the Chamfer loss falls, the outputs are finite float32."""
    config = make_config("our", overrides={"schedule.iterations": 40,
                                           "schedule.precision": "bfloat16", **TINY})
    report = run_reconstruction(sample.frames, config, tmp_path)
    history = report["history"]
    assert report["config"]["schedule"]["precision"] == "bfloat16"
    assert history[-1]["chamfer"] < 0.5 * history[0]["chamfer"]
    with np.load(tmp_path / "reconstruction.npz") as rec:
        assert rec["points"].dtype == np.float32 and np.isfinite(rec["points"]).all()
    with pytest.raises(ValueError, match=r"schedule\.precision"):
        make_config("our", overrides={"schedule.precision": "float16"})


def test_auto_precision_follows_the_hardware() -> None:
    import torch

    from solver.optimize import resolve_precision

    cpu = torch.device("cpu")
    assert resolve_precision("float32", cpu) == "float32"
    assert resolve_precision("bfloat16", cpu) == "bfloat16"
    assert resolve_precision("auto", torch.device("cuda")) == "float32"
    fast = torch.cpu._is_amx_tile_supported() or torch.cpu._is_avx512_bf16_supported()
    assert resolve_precision("auto", cpu) == ("bfloat16" if fast else "float32")


def test_long_sequences_get_at_least_iterations_per_frame(sample, tmp_path) -> None:
    from solver.config import effective_iterations

    # The fast preset's floor applies unless a step count is given explicitly.
    assert make_config("our").schedule.iterations_per_frame > 0
    explicit = make_config("our", overrides={"schedule.iterations": 50})
    assert explicit.schedule.iterations_per_frame == 0
    config = make_config("our", overrides={"schedule.iterations": 4,
                                           "schedule.iterations_per_frame": 3, **TINY})
    assert effective_iterations(config, 6) == 18 and effective_iterations(config, 1) == 4
    seen = []
    report = run_reconstruction(sample.frames, config, tmp_path, progress=seen.append)
    assert report["iterations"] == 18 == report["config"]["schedule"]["iterations"]
    assert any("18 iterations instead of 4" in n for n in report["notes"])
    assert {p.total for p in seen} == {18 + TINY["refine.steps"]}


def test_prepare_training_is_the_path_run_reconstruction_takes(sample, tmp_path) -> None:
    """A Trainer on prepare_training's output follows run_reconstruction's
    trajectory exactly (bench/window_probe.py relies on it)."""
    from solver.optimize import Trainer
    from solver.pipelines.prepare import prepare_training
    from solver.reconstruction import Reconstruction

    # The atlas's own sample: without the refinement that follows training.
    config = make_config("our", overrides={"schedule.iterations": 10, **{**TINY,
                                                                         "refine.steps": 0}})
    run_reconstruction(sample.frames, config, tmp_path / "run")
    run = prepare_training(sample.frames, config)
    assert run.rotations is not None and len(run.normalised) == len(sample.frames)
    trainer = Trainer(run.normalised, run.config, run.device)
    trainer.run()
    recon = Reconstruction(trainer.model, run.normalised, run.centre, run.scale, run.config,
                           run.device, run.rotations, run.translations)
    points, _, _ = recon.scoring_sample(recon.patch_ok())
    with np.load(tmp_path / "run/reconstruction.npz") as rec:
        np.testing.assert_array_equal(points, rec["points"])


def test_window_end_is_resolved_and_recorded(sample, tmp_path) -> None:
    """With progressive_frame_steps the run records the window end it used."""
    config = make_config("our", overrides={"schedule.iterations": 40, "progressive.start": 0.05,
                                           "progressive.initial_frames": 2,
                                           "progressive.frame_steps": 5, **TINY})
    report = run_reconstruction(sample.frames, config, tmp_path)
    assert report["config"]["progressive"]["end"] == 0.55  # 0.05 + 4 frames x 5 / 40
    assert any("one more frame every 5 steps" in note for note in report["notes"])


@pytest.mark.parametrize(("overrides", "named"), [
    ({"losses.alpha_mc": float("inf")}, "losses.alpha_mc"),
    ({"cc.alpha_cycle": float("nan")}, "cc.alpha_cycle"),
    ({"schedule.lr_drops": (0.5, float("nan"))}, "schedule.lr_drops"),
    ({"target_area": float("inf")}, "target_area"),
    ({"schedule.iterations": float("inf")}, "schedule.iterations"),
    ({"losses.alpha_rigid": 1e7}, "losses.alpha_rigid"),
    ({"outputs.eval_points": 10**9}, "outputs.eval_points"),
    ({"input.max_points": 10**8}, "input.max_points"),
    ({"model.decoder_widths": (4096,) * 8}, "model.decoder_widths"),
    ({"model.encoder_widths": (8,) * 9}, "model.encoder_widths"),
    ({"outputs.mesh_resolution": 256}, "outputs.mesh_resolution"),  # 10 patches: 655,360 vertices
    ({"schedule.iterations": 1_000_000, "outputs.log_every": 25}, "outputs.log_every"),
    ({"outputs.checkpoint_every_s": 1e9}, "outputs.checkpoint_every_s"),
])
def test_every_parameter_is_finite_and_bounded(overrides, named) -> None:
    with pytest.raises(ValueError, match=f"'{named}'"):
        make_config("our", overrides={**overrides})


def test_the_presets_sit_inside_the_bounds() -> None:
    from solver.config import METHODS, PRESETS

    for method in METHODS:
        for preset in PRESETS:
            make_config(method, preset)
    make_config("our", overrides={"schedule.iterations": 1_000_000,
                                  "outputs.log_every": 50})  # 20,000 rows: the limit
