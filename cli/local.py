"""`tcsr reconstruct`, `tcsr evaluate` and `tcsr sample`: the solver on this machine,
no server needed."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import click

from cli.base import Argument, Command, Option
from cli.parameters import parameter_options
from solver.config import METHODS, PRESETS, has_surface, parameter_schema
from solver.samples import DESCRIPTIONS, SAMPLES

SOLVER_OPTIONS = parameter_options(
    parameter_schema(), section="solver parameters (defaults from the preset)",
    taken=("--output", "--method", "--preset", "--resume", "--glb", "--quiet", "--threads",
           "--help"))


@click.command(
    cls=Command, short_help="reconstruct a point-cloud sequence locally",
    help="Optimise temporally consistent atlases for a sequence and write "
         "reconstruction.npz, surface.npz, correspondences.npz, input.npz, report.json "
         "and checkpoint.pt into OUTDIR.")
@click.argument("input", cls=Argument,
                help="a sequence: .npz with `points`, a folder or zip of frames, ...")
@click.option("-o", "--output", cls=Option, required=True, help="output folder (created)")
@click.option("--method", cls=Option, type=click.Choice(METHODS), default="our")
@click.option("--preset", cls=Option, type=click.Choice(PRESETS), default="fast")
@click.option("--resume", cls=Option, is_flag=True, help="continue from OUTDIR/checkpoint.pt")
@click.option("--glb", cls=Option, is_flag=True,
              help="also write animation.glb and frames/*.glb (atlas methods only)")
@click.option("--quiet", cls=Option, is_flag=True, help="no progress bar")
@click.option("--threads", cls=Option, type=int, default=0,
              help="CPU threads (default 0: every core this process may run on)")
def reconstruct(input: str, output: str, method: str, preset: str, resume: bool, glb: bool,
                quiet: bool, threads: int, **solver_values: Any) -> int:
    from solver.config import make_config
    from solver.run import Cancelled, run_reconstruction
    from solver.sequence import SequenceError, load_sequence
    from solver.threads import job_threads, use_threads

    def error(message: object, code: int = 2) -> int:
        print(f"tcsr reconstruct: error: {message}", file=sys.stderr)
        return code

    if glb and not has_surface(method):
        return error(f"--glb needs a surface, and method {method} has none "
                     "(it tracks the input points); leave --glb out")
    overrides = SOLVER_OPTIONS.overrides(solver_values)
    try:
        config = make_config(method, preset, overrides)
        sequence = load_sequence(Path(input))
    except (ValueError, SequenceError) as exc:
        return error(exc)
    try:
        use_threads(job_threads(threads=threads))
    except ValueError as exc:
        return error(exc)
    # Quiet runs get a callback too, so that the solver runs the same way with and without.
    progress, close = (_ignore, None) if quiet else progress_bar(config.schedule.iterations)
    try:
        report = run_reconstruction(sequence.frames, config, output, progress=progress,
                                    resume=resume)
    except SequenceError as exc:
        return error(exc)
    except Cancelled as exc:
        print(f"tcsr reconstruct: {exc}", file=sys.stderr)
        return 130
    finally:
        if close is not None:
            close()
    if glb:
        from solver.outputs import write_glbs

        write_glbs(Path(output))
    print(f"{report['frames']} frames, {report['iterations']} iterations in "
          f"{report['wall_s']:.0f} s on {report['device']}: {output}")
    quality = report.get("quality")
    if quality:
        print(f"quality: {quality['verdict']}")
        for reason in quality["reasons"]:
            print(f"  - {reason}")
    return 0


reconstruct.params.extend(SOLVER_OPTIONS.params)


def _ignore(_progress: Any) -> None:
    return None


def progress_bar(total: int) -> tuple[Any, Any]:
    """A tqdm bar on stderr: (the solver's progress callback, close).

    It shows the solver's own estimate of the time left (solver.eta), which knows
    that late steps cost more, rather than tqdm's average rate.
    """
    from tqdm import tqdm

    bar = tqdm(total=total, unit="it", dynamic_ncols=True,
               bar_format="{desc}: {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} "
                          "[{elapsed}{postfix}]")

    def progress(p: Any) -> None:  # solver.run.Progress
        bar.set_description(p.stage, refresh=False)
        if bar.total != p.total:  # long sequences get more steps (iterations_per_frame)
            bar.total = p.total
        if p.stage in ("optimising", "refining"):
            bar.update(p.iteration - bar.n)
            shown = {k: f"{v:.2e}" for k, v in p.losses.items() if k != "total"}
            left = "?" if p.eta_s is None else tqdm.format_interval(p.eta_s)
            bar.set_postfix_str(f"left {left}, " + ", ".join(f"{k}={v}" for k, v in shown.items()),
                                refresh=False)
        bar.refresh()

    return progress, bar.close


@click.command(
    cls=Command, short_help="score a reconstruction against a ground-truth mesh sequence",
    help="Print sL2, rank, AUC and CD (EVALUATION.md, the units of the paper's tables). "
         "GT.npz holds `vertices` (T, V, 3) and `faces`; both are normalised by the ground "
         "truth's first frame.")
@click.argument("outdir", cls=Argument, help="a folder written by tcsr reconstruct")
@click.argument("ground_truth", cls=Argument, help="GT.npz as in ../shared/data")
@click.option("--pairs", cls=Option, type=int, default=500)
@click.option("--seed", cls=Option, type=int, default=0)
@click.option("--json", "as_json", cls=Option, is_flag=True, help="print JSON")
def evaluate(outdir: str, ground_truth: str, pairs: int, seed: int, as_json: bool) -> int:
    import numpy as np

    from solver.outputs import score

    try:
        with np.load(ground_truth) as gt:
            vertices = gt["vertices"]
        scores = score(Path(outdir), vertices, n_pairs=pairs, seed=seed)
    except (OSError, KeyError, ValueError) as exc:
        print(f"tcsr evaluate: error: {exc}", file=sys.stderr)
        return 2
    if as_json:
        print(json.dumps(scores.as_dict()))
    else:
        cd = "-" if scores.CD is None else f"{scores.CD:.3f}"
        print(f"sL2 {scores.sL2:.2f}  rank {scores.rank:.2f}  AUC {scores.AUC:.2f}  "
              f"CD {cd}  ({scores.pairs} pairs)")
    return 0


@click.command(
    cls=Command,
    short_help="write a synthetic sample sequence (with ground truth) in every supported format",
    help="Write a sample sequence: a folder per point-cloud format, folders of ground-truth "
         "meshes, a zip, points.npz / points.npy and NAME.npz with the ground truth.")
@click.argument("name", cls=Argument, type=click.Choice(SAMPLES),
                help="which sample: " + "; ".join(f"{n}: {d}" for n, d in DESCRIPTIONS.items()))
@click.option("-o", "--output", cls=Option, required=True, help="output folder (created)")
@click.option("--frames", cls=Option, type=int, default=12,
              help="number of frames (default 12)")
@click.option("--points", cls=Option, type=int, default=2000,
              help="points per frame (default 2000)")
@click.option("--rotate", cls=Option, is_flag=True,
              help="turn gradually about the vertical axis, up to 180 degrees")
@click.option("--noise", cls=Option, type=float, default=0.0,
              help="Gaussian noise sigma as a fraction of the shape's size (default 0)")
@click.option("--seed", cls=Option, type=int, default=0, help="random seed (default 0)")
def sample(name: str, output: str, frames: int, points: int, rotate: bool, noise: float,
           seed: int) -> int:
    from solver.samples import make_sample, write_sample

    try:
        s = make_sample(name, n_frames=frames, n_points=points, rotate=rotate, noise=noise,
                        seed=seed)
    except ValueError as exc:
        print(f"tcsr sample: error: {exc}")
        return 2
    written = write_sample(s, output)
    print(f"{s.name}: {len(s.frames)} frames of {points} points, "
          f"{s.gt_vertices.shape[1]} ground-truth vertices, {len(s.faces)} faces")
    for label, path in written.items():
        print(f"  {label:13s} {path}")
    return 0

