"""`fmapjax match --partial` when PARTIAL is not in the model's frame: each test partial shape
of the seeded split matched into its null shape as stored, then turned about a seeded
random axis through its centroid by each angle (FULL left as stored).

    python benchmarks/partial_rotated.py [--checkpoint MODEL] [--angles 0 30 90 180] [--per-class 1]
        [--frame-angles 30 60 90] [--any-frame] [--kinds cuts holes]

Scored as `fmapjax eval` scores a partial model (`evaluate.partial_errors`); the map is the
one `matching.match_partial` returns (rank-aware ZoomOut on).
"""
import argparse
import sys
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
import common  # noqa: E402

ap = argparse.ArgumentParser()
ap.add_argument("--checkpoint", nargs="+", default=None,
                help="partial models, pooled as `fmapjax match --partial` pools them "
                     "(default: the shipped ones)")
ap.add_argument("--angles", type=float, nargs="+", default=[0.0, 30.0, 90.0, 180.0])
ap.add_argument("--per-class", type=int, default=1)
ap.add_argument("--frame-angles", type=float, nargs="+", default=None,
                help="the frame search's turns in degrees (as `fmapjax match --frame-angles`; "
                     "0: none); default: the model's own")
ap.add_argument("--any-frame", action="store_true",
                help="as `fmapjax match --any-frame`: the 24 axis turns first (eval.frame_any)")
ap.add_argument("--kinds", nargs="+", default=["cuts", "holes"], choices=("cuts", "holes"))
args = ap.parse_args()
warnings.simplefilter("ignore")

from fmapjax import evaluate, geodesics, matching  # noqa: E402
from fmapjax.data import datasets  # noqa: E402
from fmapjax.mesh import area, centroid, rotate, rotation_matrix  # noqa: E402

root, cache = common.data_root(), common.cache_dir()
model = matching.with_frame_search(matching.resolve_partial_models(args.checkpoint),
                                   args.frame_angles, args.any_frame, "--frame-angles")
print(f"benchmarks/partial_rotated.py {' '.join(sys.argv[1:])}; {common.machine()}")
rng = np.random.default_rng(0)
rows = {a: [] for a in args.angles}
print("| partial shape | " + " | ".join(f"{a:g}°" for a in args.angles) + " |")
print("|---|" + "---|" * len(args.angles))
for kind in ("cuts", "holes"):
    test = datasets.shrec16_names(kind, "test", root=root)
    for cls in datasets.SHREC16_CLASSES:
        for name in [n for n in test if datasets.shrec16_class(n) == cls][: args.per_class]:
            axis = rng.normal(size=3)  # drawn for every pair: --kinds keeps each pair's axis
            if kind not in args.kinds:
                continue
            null = datasets.load_shrec16(f"null_{cls}", root)
            dist = geodesics.distance_matrix(null, cache_dir=cache)
            part = datasets.load_shrec16(name, root)
            gt = datasets.load_baryc(name, part.n_vertices, null, root)
            cells = []
            for angle in args.angles:
                turned = rotate(part, rotation_matrix(axis / np.linalg.norm(axis), angle),
                                about=centroid(part))
                r = matching.match_partial(null, turned, model, cache_dir=cache)
                e = evaluate.partial_errors(r.p2p_21, *gt, null.faces, dist, np.sqrt(area(null)))
                rows[angle].append(e.mean())
                cells.append(f"{e.mean():.2f}")
            print(f"| {name} | " + " | ".join(cells) + " |", flush=True)
print("mean of per-pair means: " + ", ".join(f"{a:g}° {np.mean(v):.2f}" for a, v in rows.items()))
