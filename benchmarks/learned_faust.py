"""A trained model on FAUST_r pairs: error versus training steps, the inference settings,
and the effect of per-shape alignment (issue 11).

    python benchmarks/learned_faust.py RUN_DIR [--pairs 40] [--split test|train] [--curve]
                                       [--inference]

--curve: mean error (before ZoomOut, the run's inference settings) of the checkpoints in
RUN_DIR (every --curve-every steps) on the pairs.
--inference: at the latest checkpoint and untrained, the error with features of the stored
vertex order or of random orders, and the fmap by lstsq or with the resolvent penalty at
several alphas (--split train sweeps on training pairs, to check the default alpha away
from the test pairs).
Otherwise, at the latest checkpoint with the run's inference settings: (a) shapes as stored,
(b) automatically aligned (the alignment file), (c) each shape turned by a seeded random
rotation in SO(3), then aligned automatically (axiomatic map to tr_reg_000 + robust Kabsch +
toe vote; with --learned-align, then `align.learned_rotation` with this model). Ground truth is read only to score the maps. Test pairs: the same seeded subset
as axiomatic_faust.py.
"""
import argparse
import sys
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
import common  # noqa: E402

ap = argparse.ArgumentParser()
ap.add_argument("run_dir")
ap.add_argument("--pairs", type=int, default=40)
ap.add_argument("--seed", type=int, default=0)
ap.add_argument("--split", choices=["test", "train"], default="test")
ap.add_argument("--curve", action="store_true")
ap.add_argument("--curve-every", type=int, default=100, metavar="STEPS",
                help="checkpoints on the curve: every STEPS steps")
ap.add_argument("--inference", action="store_true")
ap.add_argument("--alignments", default=None, metavar="FILE",
                help="(b)'s alignment file (default: the one the run trained with, RUN_DIR/"
                     "alignments.json, or for a saved model folder experiments/alignments/"
                     "FAUST_r.json)")
ap.add_argument("--learned-align", action="store_true",
                help="(c): refine each alignment with align.learned_rotation (this model, "
                     "half-turn check), as experiments/alignments/FAUST_r.json now is")
args = ap.parse_args()
warnings.simplefilter("ignore")

import numpy as np  # noqa: E402
import orbax.checkpoint as ocp  # noqa: E402

from fmapjax import align, evaluate, geodesics, mesh as M, pipeline, train  # noqa: E402
from fmapjax.data import datasets as D, prepare  # noqa: E402

root = common.data_root()
rng = np.random.default_rng(args.seed)
ids = range(80, 100) if args.split == "test" else range(80)
all_pairs = [(i, j) for i in ids for j in ids if i < j]
pairs = [all_pairs[t] for t in sorted(rng.choice(len(all_pairs), args.pairs, replace=False))]
names = sorted({f"tr_reg_{i:03d}" for p in pairs for i in p})
params, cfg = train.load_params(args.run_dir)
data = cfg.data
raw = {n: D.load_shape("FAUST_r", n, root) for n in names}
vts = {n: D.load_vts("FAUST_r", n, raw[n].n_vertices, root) for n in names}
# Geodesics do not change under the rotations compared below: one matrix per shape, read once
# (a rotated copy would otherwise hash to a new cache entry and be recomputed).
dists = {n: geodesics.distance_matrix(M.normalise(raw[n])) for n in names}
run_al = Path(args.run_dir) / "alignments.json"
stored_al = align.load_alignments(args.alignments or
                                  (run_al if run_al.is_file() else prepare.alignment_file("FAUST_r")))


def prepared(alignments):
    return {n: prepare.prepare_shape(n, raw[n], alignments[n], data) for n in names}


def score(shapes, p, orders=None, mask=None, alphas=None):
    """Per-pair mean errors (pairs,) or, for several `alphas`, (len(alphas), pairs).
    orders=0: the network on the stored vertex order."""
    orders = cfg.eval.orders if orders is None else orders
    if orders == 0:
        feats = {n: train.features(cfg.net, p, s.xyz) for n, s in shapes.items()}
    else:
        feats = {n: pipeline.learned_features(cfg.net, p, s.xyz, orders) for n, s in shapes.items()}
    alphas = alphas or [cfg.eval.alpha]
    errs = []
    for i, j in pairs:
        a, b = shapes[f"tr_reg_{i:03d}"], shapes[f"tr_reg_{j:03d}"]
        d = dists[a.name]
        row = []
        for alpha in alphas:
            _, p2p, _ = pipeline.match_features(feats[a.name], a, feats[b.name], b, cfg.data.k,
                                                mask or cfg.eval.mask, alpha)
            row.append(evaluate.geodesic_errors(p2p, vts[a.name], vts[b.name], d, 1.0).mean())
        errs.append(row)
    errs = np.array(errs).T
    return errs[0] if len(alphas) == 1 else errs


aligned = prepared(stored_al)
init = train.init_state(cfg.net, __import__("optax").adam(1e-4),
                        __import__("jax").random.PRNGKey(cfg.train.seed), cfg.data.n_points)
if args.inference:
    alphas = [0.3, 1.0, 3.0, 10.0]
    print(f"{len(pairs)} FAUST_r {args.split} pairs (seed {args.seed}), {args.run_dir}, "
          f"{common.machine()}; mean / median error before ZoomOut")
    print("| network | vertex order | fmap solve | mean | median |\n|---|---|---|---|---|")
    for label, p in (("trained", params), ("untrained", init.params)):
        for orders, text in ((0, "stored"), (1, "1 random"), (4, "mean of 4 random")):
            e = score(aligned, p, orders, "none")
            print(f"| {label} | {text} | lstsq | {e.mean():.2f} | {np.median(e):.2f} |", flush=True)
        for alpha, e in zip(alphas, score(aligned, p, 4, "resolvent", alphas)):
            print(f"| {label} | mean of 4 random | resolvent, alpha {alpha} | {e.mean():.2f} | "
                  f"{np.median(e):.2f} |", flush=True)
    sys.exit(0)
if args.curve:
    manager = ocp.CheckpointManager(Path(args.run_dir).resolve() / "checkpoints")
    steps = [s for s in sorted(manager.all_steps()) if s % args.curve_every == 0]
    manager.close()
    print("| step | mean error (no ZoomOut) | median |\n|---|---|---|")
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
    if args.learned_align:
        a = align.learned_rotation(m, a, ref, align.IDENTITY, (params, cfg),
                                   "FAUST_r/tr_reg_000", flip_check=True)
    turned[n] = prepare.prepare_shape(n, m, a, data)
ec = score(turned, params)
print(f"\n{len(pairs)} FAUST_r test pairs (seed {args.seed}), {args.run_dir} step "
      f"{cfg.train.steps}, {common.machine()}")
print("| shapes | mean error | median |\n|---|---|---|")
for label, e in (("(a) as stored", ea), ("(b) automatically aligned", eb),
                 ("(c) randomly rotated, then aligned", ec)):
    print(f"| {label} | {e.mean():.2f} | {np.median(e):.2f} |")
