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

--dataset SCAPE_a: the model on all 45 pairs of SCAPE_a's test split (F on S), and (c)
aligns each randomly rotated shape by `align.learned_consensus_rotation` then
`align.agreement_rotation` against the 5 shapes the shipped SCAPE_a file is most confident
of (the rule the file was made with, applied to the file itself).
"""
import argparse
import sys
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
import common  # noqa: E402

ap = argparse.ArgumentParser()
ap.add_argument("run_dir")
ap.add_argument("--dataset", choices=["FAUST_r", "SCAPE_a"], default="FAUST_r")
ap.add_argument("--pairs", type=int, default=40)
ap.add_argument("--seed", type=int, default=0)
ap.add_argument("--split", choices=["test", "train"], default="test")
ap.add_argument("--curve", action="store_true")
ap.add_argument("--curve-every", type=int, default=100, metavar="STEPS",
                help="checkpoints on the curve: every STEPS steps")
ap.add_argument("--inference", action="store_true")
ap.add_argument("--alignments", default=None, metavar="FILE",
                help="(b)'s alignment file (default: the one the run trained with, RUN_DIR/"
                     "alignments.json, or for a saved model folder fmapjax/data/alignments/"
                     "FAUST_r.json)")
ap.add_argument("--learned-align", action="store_true",
                help="(c): refine each alignment with align.learned_rotation (this model, "
                     "half-turn check), as fmapjax/data/alignments/FAUST_r.json now is")
args = ap.parse_args()
warnings.simplefilter("ignore")

import jax  # noqa: E402
import numpy as np  # noqa: E402
import orbax.checkpoint as ocp  # noqa: E402

import dataclasses  # noqa: E402

from fmapjax import align, evaluate, frames, geodesics, mesh as M, model as Mdl, pipeline, train  # noqa: E402
from fmapjax.data import datasets as D, prepare  # noqa: E402
from fmapjax.nets.pointnet2 import features, learned_features  # noqa: E402

root = common.data_root()
CACHE = common.cache_dir()
rng = np.random.default_rng(args.seed)
if args.dataset == "FAUST_r":
    ids = [f"tr_reg_{i:03d}" for i in (range(80, 100) if args.split == "test" else range(80))]
    all_pairs = [(a, b) for a in ids for b in ids if a < b]
    pairs = [all_pairs[t] for t in sorted(rng.choice(len(all_pairs), args.pairs, replace=False))]
else:
    ids = D.shape_names(args.dataset, args.split, root)
    pairs = [(a, b) for a in ids for b in ids if a < b]
names = sorted({n for p in pairs for n in p})
model = Mdl.load(args.run_dir)
params, cfg = model.params, model.config
data = cfg.data
raw = {n: D.load_shape(args.dataset, n, root) for n in names}
vts = {n: D.load_vts(args.dataset, n, raw[n].n_vertices, root) for n in names}
# Geodesics do not change under the rotations compared below: one matrix per shape, read once
# (a rotated copy would otherwise hash to a new cache entry and be recomputed).
dists = {n: geodesics.distance_matrix(M.normalise(raw[n]), cache_dir=CACHE) for n in names}
run_al = Path(args.run_dir) / "alignments.json"
if args.dataset != "FAUST_r" or not run_al.is_file():
    run_al = prepare.alignment_file(args.dataset)
stored_al = frames.load_alignments(args.alignments or run_al)


def prepared(alignments):
    return {n: prepare.prepare_shape(n, raw[n], alignments[n], data, CACHE) for n in names}


def score(shapes, p, orders=None, mask=None, alphas=None):
    """Per-pair mean errors (pairs,) or, for several `alphas`, (len(alphas), pairs).
    orders=0: the network on the stored vertex order."""
    orders = cfg.eval.orders if orders is None else orders
    if orders == 0:
        feats = {n: features(cfg.net, p, s.xyz) for n, s in shapes.items()}
    else:
        feats = {n: learned_features(cfg.net, p, s.xyz, orders) for n, s in shapes.items()}
    alphas = alphas or [cfg.eval.alpha]
    errs = []
    for i, j in pairs:
        a, b = shapes[i], shapes[j]
        d = dists[a.name]
        row = []
        for alpha in alphas:
            options = dataclasses.replace(cfg.eval, mask=mask or cfg.eval.mask, alpha=alpha)
            _, p2p, _ = pipeline.match_features(feats[a.name], a, feats[b.name], b, cfg.data.k,
                                                options, refine=False)
            row.append(evaluate.geodesic_errors(p2p, vts[a.name], vts[b.name], d, 1.0).mean())
        errs.append(row)
    errs = np.array(errs).T
    return errs[0] if len(alphas) == 1 else errs


aligned = prepared(stored_al)
init = train.init_state(cfg.net, train.optimizer(cfg.train),
                        jax.random.PRNGKey(cfg.train.seed), cfg.data.n_points)
if args.inference:
    alphas = [0.3, 1.0, 3.0, 10.0]
    print(f"{len(pairs)} {args.dataset} {args.split} pairs (seed {args.seed}), {args.run_dir}, "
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

ea = score(prepared({n: frames.IDENTITY for n in names}), params)
eb = score(aligned, params)
ref = D.load_shape("FAUST_r", "tr_reg_000", root)
rot_rng = np.random.default_rng(1)
turned = {}
for n in names:
    Q = M.random_rotation(rot_rng)
    m = M.rotate(raw[n], Q)
    if args.dataset == "SCAPE_a":
        refs = [(p, D.load_shape(args.dataset, p, root), stored_al[p])
                for p in align.confident_partners(stored_al, n, 5)]
        a = align.learned_consensus_rotation(m, refs, model, CACHE)
        a = align.agreement_rotation(m, a, refs, model, cache_dir=CACHE)[0]
        jax.clear_caches()  # each new pair of mesh sizes compiles anew
    else:
        a = align.reference_rotation(m, ref, frames.IDENTITY, "FAUST_r/tr_reg_000", CACHE)
        if args.learned_align:
            a = align.learned_rotation(m, a, ref, frames.IDENTITY, model, "FAUST_r/tr_reg_000",
                                       flip_check=True, cache_dir=CACHE)
    turned[n] = prepare.prepare_shape(n, m, a, data, CACHE)
ec = score(turned, params)
print(f"\n{len(pairs)} {args.dataset} {args.split} pairs (seed {args.seed}), {args.run_dir} step "
      f"{cfg.train.steps}, {common.machine()}")
print("| shapes | mean error | median |\n|---|---|---|")
for label, e in (("(a) as stored", ea), ("(b) automatically aligned", eb),
                 ("(c) randomly rotated, then aligned", ec)):
    print(f"| {label} | {e.mean():.2f} | {np.median(e):.2f} |")
