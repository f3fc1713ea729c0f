"""Our method beside the baselines and peer methods, on the real sequences.

For each sequence of ../shared/data and each variant (plain, rotated, noisy:
the point clouds of bench/accuracy.py's `prepare`), one row per method, ours
first: sL2, rank, AUC (docs/evaluation.md), CD where the method has a surface, and
wall time. Every method sees the same 10,000-point clouds (normalised ground
truth) and is scored by solver.evaluation on the same pairs.

Methods (pair-wise ones predict each scored pair (A, B) directly, as in the paper):
- our: run_reconstruction, method our (--preset, default fast), evaluate_atlas;
- atlasnet, dsr: the same with those methods (Chamfer only; Chamfer and DSR's
  distortion terms), same preset;
- nricp: solver.baselines.nricp (--nricp-strategy, default direct);
- cc: solver.baselines.cc, trained on the sequence (--cc-iterations);
- cpd: Coherent Point Drift, deformable (rustcpd, low rank 300, normalised inputs);
- fmaps: functional maps on point clouds (pyfmaps: robust point-cloud Laplacian,
  WKS descriptors, ZoomOut refinement);
- icp: rigid ICP (open3d), the floor;
- identity: every point stays where it is (a reference: on a sequence that
  moves little, it is a hard floor to beat with random pairs).
Peers come from the `bench` extra (pip install -e '.[bench]'); a missing one
is reported as such in its row.

    python bench/compare.py --pairs 50
    python bench/compare.py --sequences walking_cat kangaroo --variants plain rotated
    python bench/compare.py --skip-ours --our-results ours.json   # rows of accuracy.py --json
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.accuracy import prepare
from bench.responsive import machine

METHODS = ("our", "atlasnet", "dsr", "nricp", "cc", "cpd", "fmaps", "icp", "identity")
ATLAS_METHODS = ("our", "atlasnet", "dsr")
PEER_POINTS = 2000  # points per frame given to the peers (subsampled once per frame)

Match = Callable[[int, int, np.ndarray], np.ndarray]


def subsample(clouds: list[np.ndarray], n: int, seed: int) -> list[np.ndarray]:
    """Each cloud (N, 3) reduced to n points (fixed per frame), float64."""
    rng = np.random.default_rng(seed)
    out = []
    for c in clouds:
        c = np.asarray(c, dtype=np.float64)
        out.append(c[np.sort(rng.choice(len(c), n, replace=False))] if len(c) > n else c)
    return out


class CachedPairs:
    """match(a, b, query) from a pair-wise solver: `solve(a, b)` returns the
    positions in frame b of points[a] (N_a, 3); each query point takes the
    result of its nearest point of frame a. Pair results are cached."""

    def __init__(self, points: list[np.ndarray], solve: Callable[[int, int], np.ndarray]):
        self.points, self.solve = points, solve
        self.trees = [cKDTree(p) for p in points]
        self.cache: dict[tuple[int, int], np.ndarray] = {}

    def __call__(self, a: int, b: int, query: np.ndarray) -> np.ndarray:
        if (a, b) not in self.cache:
            self.cache[(a, b)] = self.solve(a, b)
        return self.cache[(a, b)][self.trees[a].query(query)[1]]


def cpd_match(clouds: list[np.ndarray], seed: int) -> Match:
    import rustcpd

    pts = subsample(clouds, PEER_POINTS, seed)

    def solve(a: int, b: int) -> np.ndarray:
        result = rustcpd.register_deformable(pts[b], pts[a], low_rank=300, normalize=True)
        return np.asarray(result.points)

    return CachedPairs(pts, solve)


def fmaps_match(clouds: list[np.ndarray], seed: int) -> Match:
    from pyFM.functional import FunctionalMapping
    from pyFM.mesh import TriMesh

    pts = subsample(clouds, PEER_POINTS, seed)
    meshes: dict[int, TriMesh] = {}

    def mesh(k: int) -> TriMesh:
        if k not in meshes:
            meshes[k] = TriMesh(pts[k]).process(k=120, robust=True)
        return meshes[k]

    def solve(a: int, b: int) -> np.ndarray:
        fm = FunctionalMapping(mesh(b), mesh(a))  # p2p_21: a's points -> b's indices
        fm.preprocess(n_descr=60, descr_type="WKS", k_process=120, subsample_step=5)
        fm.fit(K=(30, 30), w_descr=1e0, w_lap=1e-2, w_dcomm=1e-1, w_orient=0)
        fm.zoomout_refine(nit=10, step=5)
        return pts[b][fm.get_p2p()]

    return CachedPairs(pts, solve)


def icp_match(clouds: list[np.ndarray], seed: int) -> Match:
    import open3d as o3d

    pts = subsample(clouds, PEER_POINTS, seed)
    reg = o3d.pipelines.registration

    def cloud(p: np.ndarray):
        return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))

    transforms: dict[tuple[int, int], np.ndarray] = {}

    def match(a: int, b: int, query: np.ndarray) -> np.ndarray:
        if (a, b) not in transforms:
            init = np.eye(4)
            init[:3, 3] = pts[b].mean(axis=0) - pts[a].mean(axis=0)
            result = reg.registration_icp(
                cloud(pts[a]), cloud(pts[b]), 0.1, init,
                reg.TransformationEstimationPointToPoint(),
                reg.ICPConvergenceCriteria(max_iteration=50))
            transforms[(a, b)] = np.asarray(result.transformation)
        t = transforms[(a, b)]
        return query @ t[:3, :3].T + t[:3, 3]

    return match


def run_atlas(method: str, gt, clouds, args) -> dict:
    from solver.config import make_config
    from solver.evaluation import evaluate_atlas
    from solver.run import run_reconstruction

    config = make_config(method, args.preset, {"seed": args.seed})
    with tempfile.TemporaryDirectory() as tmp:
        run_reconstruction(clouds, config, tmp)
        with np.load(Path(tmp) / "reconstruction.npz") as rec:
            points = rec["points"]
    return evaluate_atlas(points, gt, n_pairs=args.pairs, seed=args.seed).as_dict()


def pairwise_scores(method: str, gt, clouds, args) -> dict:
    """Scores of a pair-wise method; its set-up (CC training) counts in the wall time."""
    from solver.evaluation import evaluate_matches

    if method == "nricp":
        from solver.baselines.nricp import NricpMatcher, NricpParams

        match: Match = NricpMatcher(clouds, NricpParams(strategy=args.nricp_strategy,
                                                        seed=args.seed)).match
    elif method == "cc":
        from solver.baselines.cc import CCTrainer
        from solver.optimize import resolve_device

        trainer = CCTrainer(clouds, cc_config(args, len(clouds)), resolve_device(args.device))
        trainer.run()
        match = trainer.match
    elif method == "identity":
        match = lambda a, b, points: points  # noqa: E731
    else:
        match = {"cpd": cpd_match, "fmaps": fmaps_match, "icp": icp_match}[method](
            clouds, args.seed)
    return evaluate_matches(match, gt, n_pairs=args.pairs, seed=args.seed).as_dict()


def cc_config(args, n_frames: int):
    """CC's configuration for n_frames frames: the method's, its steps resolved
    as the service resolves them (steps per frame on long sequences), with --seed
    and --cc-iterations (exactly that many steps) where given."""
    from solver.config import make_config, with_effective_iterations

    overrides = {"seed": args.seed}
    if args.cc_iterations is not None:
        overrides.update({"schedule.iterations": args.cc_iterations,
                          "schedule.iterations_per_frame": 0})
    return with_effective_iterations(make_config("cc", overrides=overrides), n_frames)[0]


def label(method: str, args, n_frames: int) -> str:
    return {"our": f"our ({args.preset})", "atlasnet": f"AtlasNet ({args.preset})",
            "dsr": f"DSR ({args.preset})", "nricp": f"nrICP {args.nricp_strategy}",
            "cc": f"CC {cc_config(args, n_frames).schedule.iterations} it",
            "cpd": "CPD (rustcpd)", "fmaps": "fmaps (pyfmaps)", "icp": "rigid ICP (open3d)",
            "identity": "identity (no motion)"}[method]


def run_method(method: str, sequence: str, variant: str, gt, clouds, args) -> dict:
    row = {"sequence": sequence, "variant": variant, "method": label(method, args, len(clouds))}
    started = time.monotonic()
    try:
        scores = (run_atlas(method, gt, clouds, args) if method in ATLAS_METHODS
                  else pairwise_scores(method, gt, clouds, args))
    except ImportError as exc:
        return {**row, "error": f"not installed: {exc.name} (pip install -e '.[bench]')"}
    return {**row, **scores, "wall_s": time.monotonic() - started}


def stored_ours(path: str, sequence: str, variant: str) -> dict | None:
    """Our row for (sequence, variant) from a bench/accuracy.py --json file."""
    for r in json.loads(Path(path).read_text()):
        if r["sequence"] == sequence and r["variant"] == variant and r["method"] == "our":
            return {"sequence": sequence, "variant": variant,
                    "method": f"our ({r.get('preset', '?')}, stored)",
                    **{k: r[k] for k in ("sL2", "rank", "AUC", "CD", "pairs", "wall_s")}}
    return None


def format_row(r: dict) -> str:
    head = f"{r['sequence']:<14}{r['variant']:<9}{r['method']:<24}"
    if "error" in r:
        return head + r["error"]
    cd = f"{r['CD']:7.3f}" if r.get("CD") is not None else "      -"
    return (head + f"{r['sL2']:8.2f}{r['rank']:7.2f}{r['AUC']:8.2f}{cd}{r['pairs']:7d}"
            f"{r['wall_s']:9.0f}")


def print_table(rows: list[dict]) -> None:
    head = f"{'sequence':<14}{'variant':<9}{'method':<24}"
    head += f"{'sL2':>8}{'rank':>7}{'AUC':>8}{'CD':>7}{'pairs':>7}{'wall s':>9}"
    print(head)
    print("-" * len(head))
    for r in rows:
        print(format_row(r))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("--sequences", nargs="+", default=["walking_cat"],
                        help="names in ../shared/data")
    parser.add_argument("--variants", nargs="+", default=["plain"],
                        choices=["plain", "rotated", "noisy"])
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    parser.add_argument("--pairs", type=int, default=500, help="scored pairs (protocol: 500)")
    parser.add_argument("--frames", help="slice of frames, e.g. 0:20")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--preset", default="fast", help="preset of our method")
    parser.add_argument("--skip-ours", action="store_true", help="do not run our method")
    parser.add_argument("--our-results", help="JSON rows of bench/accuracy.py --json for ours")
    parser.add_argument("--nricp-strategy", default="direct",
                        choices=["direct", "propagate-nn", "propagate-hungarian",
                                 "propagate-deform"])
    parser.add_argument("--cc-iterations", type=int, help="CC's steps (default: the method's)")
    parser.add_argument("--device", default="auto", help="device of CC (cpu, cuda, auto)")
    parser.add_argument("--json", help="also write the rows to this JSON file")
    args = parser.parse_args(argv)
    if args.pairs < 1:
        parser.error("--pairs must be >= 1")
    methods = [m for m in args.methods if m != "our" or not args.skip_ours]
    print(f"machine: {machine()}; seed {args.seed}, {args.pairs} scored pairs", flush=True)
    rows: list[dict] = []
    for sequence in args.sequences:
        for variant in args.variants:
            gt, clouds = prepare(sequence, variant, args.frames, args.seed)
            if args.our_results:
                stored = stored_ours(args.our_results, sequence, variant)
                if stored is None:
                    print(f"no stored row for our method on {sequence}/{variant} in "
                          f"{args.our_results}", file=sys.stderr)
                else:
                    rows.append(stored)
                    print(format_row(stored), flush=True)
            for method in methods:
                rows.append(run_method(method, sequence, variant, gt, clouds, args))
                print(format_row(rows[-1]), flush=True)
    print()
    print_table(rows)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
