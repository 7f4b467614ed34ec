"""What the full-shape matchers give on SHREC'16 partial pairs: the baselines of the
partial model (docs/RESULTS.md, "Partial shapes").

    python benchmarks/partial_baselines.py [--methods axiomatic auto partial partial-auto]
        [--per-class 2] [--start 0]

Each test partial shape of the seeded split (`datasets.shrec16_names`, as the partial
model's evaluation) is matched into its class's null shape by `fmapjax.match` as
`fmapjax match NULL PARTIAL` runs it: 'axiomatic' (`--method axiomatic`), 'auto' (the
default: the shipped full model with automatic alignment, against the axiomatic map, the
better kept); or by `fmapjax.match_partial` as `fmapjax match NULL PARTIAL --partial` runs
it: 'partial' (the default: the shipped partial models pooled; before 2026-12-21 the
shipped partial model alone), 'partial-auto' (`--method
auto`: also the full-shape matcher where PARTIAL has half of NULL's area, the better
kept). Scored as `fmapjax eval` scores a partial model (`evaluate.partial_errors`:
per partial vertex, the geodesic distance on the null shape to the barycentric ground
truth, / √area × 100); --per-class N takes N test shapes of each class and kind from the
`--start`-th (N = 0: all). Rows are printed as they come.
"""
import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
import common  # noqa: E402

ap = argparse.ArgumentParser()
ap.add_argument("--methods", nargs="+", default=["axiomatic", "auto"])
ap.add_argument("--per-class", type=int, default=2)
ap.add_argument("--start", type=int, default=0)
args = ap.parse_args()
warnings.simplefilter("ignore")

from fmapjax import evaluate, geodesics, matching  # noqa: E402
from fmapjax.data import datasets  # noqa: E402
from fmapjax.mesh import area  # noqa: E402

root, cache = common.data_root(), common.cache_dir()
print(f"benchmarks/partial_baselines.py {' '.join(sys.argv[1:])}; {common.machine()}")
names = []
for kind in ("cuts", "holes"):
    test = datasets.shrec16_names(kind, "test", root=root)
    for cls in datasets.SHREC16_CLASSES:
        members = [n for n in test if datasets.shrec16_class(n) == cls]
        names += members[args.start:(args.start + args.per_class) if args.per_class else None]
nulls = {}
results = {m: {"cuts": [], "holes": []} for m in args.methods}
print("| partial shape | vertices | " + " | ".join(args.methods) + " |")
print("|---|---|" + "---|" * len(args.methods))
for name in names:
    cls = datasets.shrec16_class(name)
    if cls not in nulls:
        null = datasets.load_shrec16(f"null_{cls}", root)
        nulls[cls] = (null, geodesics.distance_matrix(null, cache_dir=cache), np.sqrt(area(null)))
    null, dist, sqrt_area = nulls[cls]
    part = datasets.load_shrec16(name, root)
    gt = datasets.load_baryc(name, part.n_vertices, null, root)
    cells = []
    for method in args.methods:
        t = time.perf_counter()
        if method.startswith("partial"):
            r = matching.match_partial(null, part, cache_dir=cache,
                                       method="auto" if method == "partial-auto" else "partial")
        else:
            r = matching.match(null, part, method, cache_dir=cache)
        e = evaluate.partial_errors(r.p2p_21, *gt, null.faces, dist, sqrt_area)
        results[method][name.split("_")[0]].append(e)
        cells.append(f"{e.mean():.2f} ({r.method}, {time.perf_counter() - t:.0f} s)")
    print(f"| {name} | {part.n_vertices} | " + " | ".join(cells) + " |", flush=True)
for kind in ("cuts", "holes"):
    line = []
    for method in args.methods:
        errs = results[method][kind]
        if errs:
            line.append(f"{method} {np.concatenate(errs).mean():.2f} over vertices, "
                        f"{np.mean([e.mean() for e in errs]):.2f} per-pair ({len(errs)} pairs)")
    print(f"{kind}: " + "; ".join(line))
