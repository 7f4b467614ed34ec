"""Look at a shape in its aligned frame, and set its alignment by hand where it is wrong.

    python benchmarks/hand_align.py DATASET SHAPE [SHAPE ...] --out views.png [--yaw DEG ...]
    python benchmarks/hand_align.py DATASET SHAPE --set-yaw DEG --why "what the views showed"

Renders each shape (flat-shaded) in the frame of experiments/alignments/DATASET.json from
the front (+z), the side (+x), the back (-z) and above, plus one row per --yaw (degrees
about up, +y, applied after the stored rotation; for the last shape named). --set-yaw
stores yaw(DEG) · R as a hand-set entry (method "manual: ..."), which
`benchmarks/alignment.py --write` keeps. Reads meshes and the alignment file only, never
ground truth. Which shapes to look at: the lowest `confidence` entries of the file.
"""
import argparse
import sys
from pathlib import Path

import numpy as np

from fmapjax import align
from fmapjax.data import datasets as D
from fmapjax.errors import DataError
from fmapjax.mesh import rotation_matrix

ap = argparse.ArgumentParser()
ap.add_argument("dataset")
ap.add_argument("shapes", nargs="+")
ap.add_argument("--out", help="PNG of the views")
ap.add_argument("--yaw", type=float, nargs="*", default=[])
ap.add_argument("--set-yaw", type=float)
ap.add_argument("--why", default="")
ap.add_argument("--data-root")
args = ap.parse_args()

path = Path(__file__).resolve().parents[1] / "experiments" / "alignments" / f"{args.dataset}.json"
try:
    stored = align.load_alignments(path)
except DataError as exc:
    sys.exit(str(exc))
missing = [s for s in args.shapes if s not in stored]
if missing:
    sys.exit(f"{path}: no entry for {', '.join(missing)}")
up = "y"

if args.set_yaw is not None:
    import json

    (shape,) = args.shapes
    if not args.why:
        sys.exit("--set-yaw needs --why: say what the views showed")
    old = stored[shape]
    stored[shape] = align.Alignment(
        rotation_matrix(up, args.set_yaw) @ old.rotation, 1.0,
        f"manual: yaw {args.set_yaw:+.0f} deg about up on top of [{old.method}, confidence "
        f"{old.confidence:.4f}]; {args.why}")
    align.save_alignments(path, stored, meta=json.loads(path.read_text()).get("meta"))
    print(f"{path}: {shape} set by hand ({stored[shape].method})")
    sys.exit(0)

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.collections import PolyCollection  # noqa: E402

views = [("front, from +z", np.eye(3)), ("side, from +x", rotation_matrix(up, -90)),
         ("back, from -z", rotation_matrix(up, 180)), ("from above", rotation_matrix("x", 90))]
rows = [(s, 0.0) for s in args.shapes] + [(args.shapes[-1], y) for y in args.yaw]
fig, axes = plt.subplots(len(rows), len(views), figsize=(3 * len(views), 3.2 * len(rows)),
                         squeeze=False)
for r, (shape, yaw) in enumerate(rows):
    mesh = align.apply(D.load_shape(args.dataset, shape, args.data_root), stored[shape])
    v = (mesh.vertices - mesh.vertices.mean(0)) @ rotation_matrix(up, yaw).T
    for c, (title, view) in enumerate(views):
        tri = (v @ view.T)[mesh.faces]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
        order = np.argsort(tri[:, :, 2].mean(1))  # painter's algorithm: far faces first
        shade = plt.cm.gray(0.2 + 0.8 * np.clip(n[order, 2], 0, 1))
        ax = axes[r, c]
        ax.add_collection(PolyCollection(tri[order][:, :, :2], facecolors=shade, edgecolors="none"))
        ax.autoscale()
        ax.set_aspect("equal")
        ax.axis("off")
        ax.set_title(f"{shape} yaw {yaw:+.0f}: {title}", fontsize=8)
plt.tight_layout()
plt.savefig(args.out or "views.png", dpi=80)
print(f"wrote {args.out or 'views.png'}")
