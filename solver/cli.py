"""Subcommands of `tcsr` that run the solver locally (no server needed).

Each subcommand imports its heavy modules (torch) only when it runs, so that
`tcsr --help` stays fast.
"""

from __future__ import annotations

import argparse


def add_sample_command(subparsers: argparse._SubParsersAction) -> None:
    """`tcsr sample NAME -o DIR`: write a synthetic sequence with ground truth in every format."""
    from solver.samples import DESCRIPTIONS, SAMPLES

    p = subparsers.add_parser(
        "sample",
        help="write a synthetic sample sequence (with ground truth) in every supported format",
        description="Write a sample sequence: a folder per point-cloud format, folders of "
        "ground-truth meshes, a zip, points.npz / points.npy and NAME.npz with the ground truth.",
    )
    p.add_argument("name", choices=SAMPLES, help="which sample: " + "; ".join(
        f"{n}: {d}" for n, d in DESCRIPTIONS.items()))
    p.add_argument("-o", "--output", required=True, help="output folder (created)")
    p.add_argument("--frames", type=int, default=12, help="number of frames (default 12)")
    p.add_argument("--points", type=int, default=2000, help="points per frame (default 2000)")
    p.add_argument("--rotate", action="store_true",
                   help="turn gradually about the vertical axis, up to 180 degrees")
    p.add_argument("--noise", type=float, default=0.0,
                   help="Gaussian noise sigma as a fraction of the shape's size (default 0)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.set_defaults(handler=_run_sample)


def _run_sample(args: argparse.Namespace) -> int:
    from solver.samples import make_sample, write_sample

    try:
        sample = make_sample(args.name, n_frames=args.frames, n_points=args.points,
                             rotate=args.rotate, noise=args.noise, seed=args.seed)
    except ValueError as exc:
        print(f"tcsr sample: error: {exc}")
        return 2
    written = write_sample(sample, args.output)
    print(f"{sample.name}: {len(sample.frames)} frames of {args.points} points, "
          f"{sample.gt_vertices.shape[1]} ground-truth vertices, {len(sample.faces)} faces")
    for label, path in written.items():
        print(f"  {label:13s} {path}")
    return 0


def add_commands(subparsers: argparse._SubParsersAction) -> None:
    """Register the solver's subcommands on the `tcsr` parser."""
    from solver.commands import add_evaluate_command, add_reconstruct_command

    add_reconstruct_command(subparsers)
    add_evaluate_command(subparsers)
    add_sample_command(subparsers)
