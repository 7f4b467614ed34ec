"""ZoomOut's steps between spread samples (`eval.zoomout_samples`) against every vertex.

    python benchmarks/zoomout_samples.py [--model faust_cpu] [--dataset FAUST_r]
                                         [--split test] [--pairs 40] [--seed 1]
                                         [--samples 0 1500 2000 3000]
                                         [--step '[[40, 1], [60, 2], [110, 10]]']

Seeded pairs of a split (test, or train to choose a setting away from the test pairs) in
the alignment files' frames (Table 1's path), one learned C12 per pair
(the model's fmap solve), then ZoomOut to the model's `zoomout_k` in its `zoomout_step`
(or --step, JSON: an int or legs) with its steps between N farthest-point samples of each
shape and only the final map over every vertex (`zoomout.zoomout`; N = 0: every step over
every vertex, ZoomOut as published). Prints each pair's error and, per N, the mean error
and the median seconds of the ZoomOut, sampling included (the first pair, which
compiles, left out).
"""
import argparse
import dataclasses
import json
import statistics
import sys
import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
import common  # noqa: E402

from fmapjax import evaluate, fmap, model as M, zoomout  # noqa: E402
from fmapjax.pipeline import zoomout_samples  # noqa: E402

ap = argparse.ArgumentParser()
ap.add_argument("--model", default=None, help="a saved model or run (default: the shipped one)")
ap.add_argument("--dataset", default=None, help="default: the model's")
ap.add_argument("--split", default="test")
ap.add_argument("--pairs", type=int, default=40)
ap.add_argument("--seed", type=int, default=1)
ap.add_argument("--samples", type=int, nargs="+", default=[0, 1500, 2000, 3000])
ap.add_argument("--step", type=json.loads, default=None, help="default: the model's zoomout_step")
args = ap.parse_args()
print(f"benchmarks/zoomout_samples.py {' '.join(sys.argv[1:])}; {common.machine()}")

model = M.load(args.model)
cfg, ev = model.config, model.config.eval
data = dataclasses.replace(cfg.inference_data(), dataset=args.dataset or cfg.data.dataset)
test = evaluate.test_pairs(data, args.split, args.pairs, args.seed, common.data_root(),
                           common.cache_dir())
feats = {s.name: model.features(s) for s in test.shapes}
errors = {n: [] for n in args.samples}
seconds = {n: [] for n in args.samples}
k = cfg.data.k
step = ev.zoomout_step if args.step is None else (
    args.step if isinstance(args.step, int) else tuple(map(tuple, args.step)))
for s1, s2 in test.pairs:
    A = fmap.project(jnp.asarray(s1.evecs_trans), feats[s1.name], k)
    B = fmap.project(jnp.asarray(s2.evecs_trans), feats[s2.name], k)
    C12 = fmap.solve_penalised(A, B, jnp.asarray(s1.evals[:k]), jnp.asarray(s2.evals[:k]),
                               ev.mask, ev.alpha)
    e1, e2, et2 = jnp.asarray(s1.evecs), jnp.asarray(s2.evecs), jnp.asarray(s2.evecs_trans)
    for n in args.samples:
        t = time.perf_counter()
        samples = zoomout_samples(s1.mesh, s2.mesh, n) if n else None
        p2p = np.asarray(zoomout.zoomout(C12, e1, e2, et2, ev.zoomout_k, step,
                                         samples)[1])
        seconds[n].append(time.perf_counter() - t)
        errors[n].append(float(evaluate.geodesic_errors(
            p2p, test.vts[s1.name], test.vts[s2.name], test.dists[s1.name], 1.0).mean()))
    print(f"{s1.name} -> {s2.name}: " + ", ".join(f"{n or 'all'} {errors[n][-1]:.2f}"
                                                  for n in args.samples), flush=True)
for n in args.samples:
    print(f"samples {n or 'all vertices'}: mean {np.mean(errors[n]):.3f} over "
          f"{len(errors[n])} pairs, ZoomOut median {statistics.median(seconds[n][1:]):.2f} s")
