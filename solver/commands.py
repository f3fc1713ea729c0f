"""`tcsr reconstruct` and `tcsr evaluate`: the solver from the command line."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from solver.config import METHODS, PRESETS, parameter_schema


def add_reconstruct_command(subparsers: argparse._SubParsersAction) -> None:
    """Register `tcsr reconstruct INPUT -o OUTDIR` with every solver parameter."""
    p = subparsers.add_parser(
        "reconstruct",
        help="reconstruct a point-cloud sequence locally",
        description="Optimise temporally consistent atlases for a sequence and write "
        "reconstruction.npz, surface.npz, correspondences.npz, input.npz, report.json "
        "and checkpoint.pt into OUTDIR.",
    )
    p.add_argument("input", help="a sequence: .npz with `points`, a folder or zip of frames, ...")
    p.add_argument("-o", "--output", required=True, help="output folder (created)")
    p.add_argument("--method", choices=METHODS, default="our")
    p.add_argument("--preset", choices=PRESETS, default="fast")
    p.add_argument("--resume", action="store_true", help="continue from OUTDIR/checkpoint.pt")
    p.add_argument("--glb", action="store_true", help="also write animation.glb and frames/*.glb")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--threads", type=int, default=0,
                   help="CPU threads (default 0: every core this process may run on)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    tun = p.add_argument_group("solver parameters (defaults from the preset)")
    for name, spec in parameter_schema().items():
        if not spec["public"]:
            continue
        flag = "--" + name.split(".")[-1].replace("_", "-")
        if spec["type"] == "bool":
            tun.add_argument(flag, dest=name, default=None,
                             type=lambda s: s.lower() in ("1", "true", "yes", "on"),
                             metavar="BOOL", help=f"{spec['description']}")
        elif spec["type"].startswith("list"):
            tun.add_argument(flag, dest=name, default=None, nargs="+",
                             help=f"{spec['description']} (default {spec['default']})")
        else:
            tun.add_argument(flag, dest=name, default=None,
                             help=f"{spec['description']} (default {spec['default']})")
    p.set_defaults(handler=_run_reconstruct)


def _run_reconstruct(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from solver.config import make_config
    from solver.run import Cancelled, Progress, run_reconstruction
    from solver.sequence import SequenceError, load_sequence
    from solver.threads import job_threads, use_threads

    overrides = {name: getattr(args, name) for name, spec in parameter_schema().items()
                 if spec["public"] and getattr(args, name) is not None}
    for pair in args.set:
        key, _, value = pair.partition("=")
        overrides[key] = value
    try:
        config = make_config(args.method, args.preset, overrides)
        sequence = load_sequence(Path(args.input))
    except (ValueError, SequenceError) as exc:
        print(f"tcsr reconstruct: error: {exc}", file=sys.stderr)
        return 2
    try:
        use_threads(job_threads(threads=args.threads))
    except ValueError as exc:
        print(f"tcsr reconstruct: error: {exc}", file=sys.stderr)
        return 2
    # The bar shows the solver's own estimate of the time left (solver.eta),
    # which knows that late steps cost more, rather than tqdm's average rate.
    bar = None if args.quiet else tqdm(
        total=config.schedule.iterations, unit="it", dynamic_ncols=True,
        bar_format="{desc}: {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} [{elapsed}{postfix}]")

    def progress(p: Progress) -> None:
        if bar is None:
            return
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

    try:
        report = run_reconstruction(sequence.frames, config, args.output, progress=progress,
                                    resume=args.resume)
    except SequenceError as exc:
        print(f"tcsr reconstruct: error: {exc}", file=sys.stderr)
        return 2
    except Cancelled as exc:
        print(f"tcsr reconstruct: {exc}", file=sys.stderr)
        return 130
    finally:
        if bar is not None:
            bar.close()
    if args.glb:
        write_glbs(Path(args.output))
    print(f"{report['frames']} frames, {report['iterations']} iterations in "
          f"{report['wall_s']:.0f} s on {report['device']}: {args.output}")
    quality = report.get("quality")
    if quality:
        print(f"quality: {quality['verdict']}")
        for reason in quality["reasons"]:
            print(f"  - {reason}")
    return 0


def write_glbs(outdir: Path) -> None:
    """animation.glb and frames/{k}.glb from outdir/surface.npz."""
    import numpy as np

    from solver.gltf import animation_glb, frame_glb

    with np.load(outdir / "surface.npz") as s:
        grid, axis, ok = s["grid"], s["uv_axis"], s["patch_ok"]
    (outdir / "animation.glb").write_bytes(animation_glb(grid, axis, ok))
    (outdir / "frames").mkdir(exist_ok=True)
    for k in range(len(grid)):
        (outdir / "frames" / f"{k}.glb").write_bytes(frame_glb(grid[k], axis, ok))


def add_evaluate_command(subparsers: argparse._SubParsersAction) -> None:
    """Register `tcsr evaluate OUTDIR GT.npz`."""
    p = subparsers.add_parser(
        "evaluate",
        help="score a reconstruction against a ground-truth mesh sequence",
        description="Print sL2, rank, AUC and CD (docs/evaluation.md, the units of the paper's "
        "tables). GT.npz holds `vertices` (T, V, 3) and `faces`; both are normalised by the "
        "ground truth's first frame.",
    )
    p.add_argument("outdir", help="a folder written by tcsr reconstruct")
    p.add_argument("ground_truth", help="GT.npz as in ../shared/data")
    p.add_argument("--pairs", type=int, default=500)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(handler=_run_evaluate)


def _run_evaluate(args: argparse.Namespace) -> int:
    import numpy as np

    from solver.evaluation import evaluate_atlas, normalisation

    try:
        with np.load(Path(args.outdir) / "reconstruction.npz") as rec:
            points = rec["points"]
            # the baselines (nricp, cc) track points but have no surface: no CD there
            surface = "uv" in rec.files and "patch" in rec.files
        with np.load(args.ground_truth) as gt:
            vertices = gt["vertices"]
    except (OSError, KeyError, ValueError) as exc:
        print(f"tcsr evaluate: error: {exc}", file=sys.stderr)
        return 2
    if len(vertices) != len(points):
        print(f"tcsr evaluate: error: {len(points)} reconstructed frames but "
              f"{len(vertices)} ground-truth frames", file=sys.stderr)
        return 2
    centre, scale = normalisation(vertices[0])
    scores = evaluate_atlas((points - centre) / scale, (vertices - centre) / scale,
                            n_pairs=args.pairs, seed=args.seed, surface=surface)
    if args.json:
        print(json.dumps(scores.as_dict()))
    else:
        cd = "-" if scores.CD is None else f"{scores.CD:.3f}"
        print(f"sL2 {scores.sL2:.2f}  rank {scores.rank:.2f}  AUC {scores.AUC:.2f}  "
              f"CD {cd}  ({scores.pairs} pairs)")
    return 0
