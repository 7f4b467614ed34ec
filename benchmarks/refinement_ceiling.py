"""What ZoomOut can give on FAUST_r pairs: refined from the ground truth, and from the
learned map, under several settings (issue 26).

    python benchmarks/refinement_ceiling.py [--model PATH] [--pairs 20] [--seed 0]
                                            [--settings 110:5 110:1 150:5 200:5]
                                            [--starts truth learned] [--split test]

Seeded pairs of --split (test, or train to choose a setting away from the test pairs) in
the frames of the model's alignment file, as `fmapjax eval` reads them. For each pair,
the starting maps at the model's k named by --starts: the learned C12 (the model's
features and solve, before ZoomOut) and the ground truth's (C12 = evecs_trans2[:k]
evecs1[p2p_21], each vertex of TGT taking the SRC match of its nearest ground-truth
point), each refined by ZoomOut under every --settings entry: K_FINAL:STEP, or a
schedule K1:STEP1/K2:STEP2/... (steps of STEP1 up to K1, then of STEP2 up to K2). The
start `truth-final` is no refinement: the ground truth's functional map at each
distinct K_FINAL of the settings read by nearest neighbours once, what that basis can carry.
Mean geodesic error ×100 on unit-area SRC (Dijkstra), as Table 1 reads it. The ground
truth's row is the ceiling of the refinement: no network can start it better. Last row:
the median wall time of one ZoomOut (the first pair, which compiles, left out).
"""
import argparse
import dataclasses
import sys
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
import common  # noqa: E402

ap = argparse.ArgumentParser()
ap.add_argument("--model", default=None, help="a saved model or run folder (default: shipped)")
ap.add_argument("--pairs", type=int, default=20)
ap.add_argument("--seed", type=int, default=0)
ap.add_argument("--settings", nargs="+", default=["110:5", "110:1", "150:5", "200:5"])
ap.add_argument("--split", choices=["train", "test"], default="test")
ap.add_argument("--starts", nargs="+", choices=["truth", "learned", "truth-final"],
                default=["truth", "learned"])
args = ap.parse_args()
warnings.simplefilter("ignore")

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from fmapjax import evaluate, fmap, geodesics, model as MD, zoomout  # noqa: E402
from fmapjax.data import datasets as D  # noqa: E402
from fmapjax.data.prepare import alignments_for, prepare_shape  # noqa: E402

settings = [tuple(tuple(int(x) for x in leg.split(":")) for leg in s.split("/"))
            for s in args.settings]  # each a schedule: ((k, step), ...)
root, cache = common.data_root(), common.cache_dir()
model = MD.load(args.model)
data = model.config.inference_data()
data = dataclasses.replace(data, k=max([data.k] + [k for s in settings for k, _ in s]))
k0, dataset = model.config.data.k, model.config.data.dataset
names = D.shape_names(dataset, args.split, root)
pairs = [(a, b) for i, a in enumerate(names) for b in names[i + 1:]]
pick = np.random.default_rng(args.seed).choice(len(pairs), min(args.pairs, len(pairs)),
                                               replace=False)
pairs = [pairs[i] for i in sorted(pick)]
frames = alignments_for(data, names)
shapes, vts, feats, dists = {}, {}, {}, {}


def shape(name: str):
    if name not in shapes:
        mesh = D.load_shape(dataset, name, root)
        shapes[name] = prepare_shape(name, mesh, frames[name], data, cache)
        vts[name] = D.load_vts(dataset, name, mesh.n_vertices, root, mesh.kept)
        feats[name] = model.features(shapes[name])
    return shapes[name]


print(f"benchmarks/refinement_ceiling.py {' '.join(sys.argv[1:])}; model {model.label}; "
      f"{common.machine()}")


def schedules(start: str):
    """--settings for a refinement; for `truth-final`, one column per distinct K_FINAL
    (nothing else of a setting changes what it reads)."""
    if start != "truth-final":
        return settings
    return [((k, 0),) for k in dict.fromkeys(s[-1][0] for s in settings)]


columns = [(start, s) for start in args.starts for s in schedules(start)]


def heading(start: str, schedule) -> str:
    if start == "truth-final":
        return f"the truth's C at {schedule[-1][0]}, nearest neighbours once"
    return f"{start} → " + ", ".join(f"{k} in steps of {st}" for k, st in schedule)


print("| pair | " + " | ".join(heading(start, s) for start, s in columns) + " |")
print("|---|" + "---|" * len(columns))
errors = {c: [] for c in columns}
seconds = {c: [] for c in columns}
for a, b in pairs:
    s1, s2 = shape(a), shape(b)
    if a not in dists:
        dists[a] = geodesics.source_rows(s1.mesh, vts[a])
    e1, e2, et2 = (jnp.asarray(x, jnp.float32) for x in (s1.evecs, s2.evecs, s2.evecs_trans))
    starts = {"truth": lambda: common.truth_fmap(s1, s2, vts[a], vts[b], k0),
              "learned": lambda: jnp.asarray(model.match(s1, s2, refine=False,
                                                         feats=(feats[a], feats[b]))[0])}
    starts = {s: starts[s]() for s in args.starts if s != "truth-final"}
    for start, schedule in columns:
        t = time.perf_counter()
        if start == "truth-final":
            k = schedule[-1][0]
            p2p = fmap.to_p2p(common.truth_fmap(s1, s2, vts[a], vts[b], k), e1, e2)
        else:
            C12 = starts[start]
            for k, step in schedule:
                C12, p2p = zoomout.zoomout(C12, e1, e2, et2, k, step)
        p2p = np.asarray(p2p)
        seconds[(start, schedule)].append(time.perf_counter() - t)
        errors[(start, schedule)].append(
            float(evaluate.geodesic_errors(p2p, vts[a], vts[b], dists[a], 1.0).mean()))
    print(f"| {a} → {b} | " + " | ".join(f"{errors[c][-1]:.2f}" for c in columns) + " |",
          flush=True)
print(f"| **mean of {len(pairs)}** | " + " | ".join(f"**{np.mean(errors[c]):.2f}**"
                                                   for c in columns) + " |")
print("| ZoomOut's median seconds | " + " | ".join(f"{np.median(seconds[c][1:]):.2f}"
                                              for c in columns) + " |")
