"""A trained model on FAUST_r test pairs: error versus training steps, and the effect of
per-shape alignment (issue 11).

    python benchmarks/learned_faust.py RUN_DIR [--pairs 40] [--curve]

--curve: mean error (before ZoomOut) of every checkpoint in RUN_DIR on the pairs.
Always, at the latest checkpoint: (a) shapes as stored, (b) automatically aligned (the
alignment file), (c) each shape turned by a seeded random rotation in SO(3), then aligned
automatically (axiomatic map to tr_reg_000 + robust Kabsch + toe vote). Ground truth is read
only to score the maps. Pairs: the same seeded subset as axiomatic_faust.py.
"""
import argparse
import dataclasses
import sys
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
import common  # noqa: E402

ap = argparse.ArgumentParser()
ap.add_argument("run_dir")
ap.add_argument("--pairs", type=int, default=40)
ap.add_argument("--seed", type=int, default=0)
ap.add_argument("--curve", action="store_true")
args = ap.parse_args()
warnings.simplefilter("ignore")

import numpy as np  # noqa: E402
import orbax.checkpoint as ocp  # noqa: E402

from fmapjax import align, evaluate, geodesics, mesh as M, pipeline, train  # noqa: E402
from fmapjax.data import datasets as D, prepare  # noqa: E402

root = common.data_root()
rng = np.random.default_rng(args.seed)
all_pairs = [(i, j) for i in range(80, 100) for j in range(i + 1, 100)]
pairs = [all_pairs[t] for t in sorted(rng.choice(len(all_pairs), args.pairs, replace=False))]
names = sorted({f"tr_reg_{i:03d}" for p in pairs for i in p})
params, cfg = train.load_params(args.run_dir)
data = dataclasses.replace(cfg.data, k=cfg.data.k)
raw = {n: D.load_shape("FAUST_r", n, root) for n in names}
vts = {n: D.load_vts("FAUST_r", n, raw[n].n_vertices, root) for n in names}
stored_al = align.load_alignments(Path(args.run_dir) / "alignments.json")


def prepared(alignments):
    return {n: prepare.prepare_shape(n, raw[n], alignments[n], data) for n in names}


def score(shapes, p):
    errs = []
    feats = {n: pipeline.learned_features(cfg.net, p, s.xyz, cfg.eval.orders) for n, s in shapes.items()}
    for i, j in pairs:
        a, b = shapes[f"tr_reg_{i:03d}"], shapes[f"tr_reg_{j:03d}"]
        _, p2p, _ = pipeline.match_features(feats[a.name], a, feats[b.name], b, cfg.data.k,
                                            cfg.eval.mask, cfg.eval.alpha)
        d = geodesics.distance_matrix(a.mesh)
        errs.append(evaluate.geodesic_errors(p2p, vts[a.name], vts[b.name], d, 1.0).mean())
    return np.array(errs)


aligned = prepared(stored_al)
if args.curve:
    manager = ocp.CheckpointManager(Path(args.run_dir).resolve() / "checkpoints")
    steps = sorted(manager.all_steps())
    manager.close()
    print("| step | mean error (no ZoomOut) | median |\n|---|---|---|")
    init = train.init_state(cfg.net, __import__("optax").adam(1e-4),
                            __import__("jax").random.PRNGKey(cfg.train.seed), cfg.data.n_points)
    e = score(aligned, init.params)
    print(f"| 0 | {e.mean():.2f} | {np.median(e):.2f} |", flush=True)
    for s in steps:
        e = score(aligned, train.load_params(args.run_dir, s)[0])
        print(f"| {s} | {e.mean():.2f} | {np.median(e):.2f} |", flush=True)

ea = score(prepared({n: align.IDENTITY for n in names}), params)
eb = score(aligned, params)
ref = D.load_shape("FAUST_r", "tr_reg_000", root)
rot_rng = np.random.default_rng(1)
turned = {}
for n in names:
    Q = M.random_rotation(rot_rng)
    m = M.rotate(raw[n], Q)
    a = align.reference_rotation(m, ref, align.IDENTITY, "FAUST_r/tr_reg_000")
    turned[n] = prepare.prepare_shape(n, m, a, data)
ec = score(turned, params)
print(f"\n{len(pairs)} FAUST_r test pairs (seed {args.seed}), {args.run_dir} step "
      f"{cfg.train.steps}, {common.machine()}")
print("| shapes | mean error | median |\n|---|---|---|")
for label, e in (("(a) as stored", ea), ("(b) automatically aligned", eb),
                 ("(c) randomly rotated, then aligned", ec)):
    print(f"| {label} | {e.mean():.2f} | {np.median(e):.2f} |")
