"""The facing decision of `align.reference_rotation` against the ground-truth frame.

    python benchmarks/facing_check.py [--dataset SCAPE_a] [--pairs 25] [--seed 1]

For seeded test pairs (SRC, TGT): SRC put in the common frame by `geometric_rotation`, the
axiomatic map TGT → SRC, its area-weighted robust fit (what `reference_rotation` fits), the
feet's vote (`toe_offset` in the fitted frame; < 0: "facing backwards") and the map's
`quality.orientation_share` (< 0.5: the map reverses orientation, a left–right flip). The
ground truth (the `.vts` correspondences) is read here only, for the frame each fit should
have reached: whether the fit or its half turn about up lies nearer to it.
"""
import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
import common  # noqa: E402

from fmapjax import align, quality  # noqa: E402
from fmapjax.data import datasets  # noqa: E402
from fmapjax.mesh import vertex_weights  # noqa: E402
from fmapjax.frames import HALF_TURN, apply, kabsch, rotation_angle  # noqa: E402
from fmapjax.pipeline import match_axiomatic  # noqa: E402

ap = argparse.ArgumentParser()
ap.add_argument("--dataset", default="SCAPE_a")
ap.add_argument("--pairs", type=int, default=25)
ap.add_argument("--seed", type=int, default=1)
args = ap.parse_args()
root, cache = common.data_root(), common.cache_dir()
names = datasets.shape_names(args.dataset, "test", root)
pairs = [(a, b) for i, a in enumerate(names) for b in names[i + 1:]]
pick = np.random.default_rng(args.seed).choice(len(pairs), min(args.pairs, len(pairs)),
                                               replace=False)
print(f"benchmarks/facing_check.py {' '.join(sys.argv[1:])}; {common.machine()}")
print("| SRC | TGT | feet vote | orientation kept | fit off truth | half turn off truth |")
print("|---|---|---|---|---|---|")
count = {"feet": 0, "feet_wrong": 0, "both": 0, "both_wrong": 0, "half_nearer": 0}
for i in sorted(pick):
    a, b = pairs[i]
    src, tgt = datasets.load_shape(args.dataset, a, root), datasets.load_shape(args.dataset, b, root)
    ref = apply(src, align.geometric_rotation(src))
    intrinsic = match_axiomatic(ref, tgt, cache_dir=cache).best
    w = vertex_weights(tgt)
    R, _ = align.robust_kabsch(tgt.vertices, ref.vertices[intrinsic], weights=w)
    x = (tgt.vertices - (w[:, None] * tgt.vertices).sum(0)) @ R.T
    toe = align.toe_offset(x, w, np.array([0.0, 1, 0]), np.array([0.0, 0, 1]))
    kept = quality.orientation_share(intrinsic, ref, tgt)
    v1 = datasets.load_vts(args.dataset, a, src.n_vertices, root)
    v2 = datasets.load_vts(args.dataset, b, tgt.n_vertices, root)
    R_gt = kabsch(tgt.vertices[v2], ref.vertices[v1])
    off, off_half = rotation_angle(R @ R_gt.T), rotation_angle(HALF_TURN @ R @ R_gt.T)
    half_nearer = off_half < off
    count["half_nearer"] += half_nearer
    if toe < 0:
        count["feet"] += 1
        count["feet_wrong"] += not half_nearer
        if kept < 0.5:
            count["both"] += 1
            count["both_wrong"] += not half_nearer
    print(f"| {a} | {b} | {toe:+.4f} | {kept:.2f} | {off:.0f}° | {off_half:.0f}° |", flush=True)
n = len(pick)
print(f"{n} pairs: the half turn lies nearer the truth on {count['half_nearer']}; the feet "
      f"alone turn {count['feet']} ({count['feet_wrong']} wrongly); feet and a map that "
      f"reverses orientation turn {count['both']} ({count['both_wrong']} wrongly)")
