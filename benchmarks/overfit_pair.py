"""Unsupervised training on one generated limb pair, read four ways, from several inits:
the evidence behind the xfail of `tests/test_pointnet2.py::test_overfitting_a_pair_improves_the_map`.

    python benchmarks/overfit_pair.py [--angle 40] [--inits 1 2 3 4 5 6] [--steps 400]
                                      [--lr 1e-3] [--points 512]

The test's SMALL network and pair (limb of 1500 vertices, straight, against one of 1600
vertices bent by --angle degrees), the paper's loss (E3 on evals divided by their max,
weight 1) with lstsq fmaps, fresh --points-point samples every step drawn as training draws
them (`prepare.sample_batch`), Adam at --lr decayed by a cosine over --steps. For each
init (the network's and the samples' seed), the mean geodesic error
×100 (unit: the limb's length ≈ 2) of the map before and after training:
- full: features of the full meshes in the file's vertex order, lstsq fmap (what the test
  reads);
- full, 8 orders: the same, features averaged over 8 random vertex orders
  (`pipeline.learned_features`, as inference computes them);
- sampled: `pipeline.sampled_projection` at the training density (16 samples of
  --points points per shape), lstsq fmap;
- sampled+res: the same projections, resolvent-penalised fmap (alpha 1, the library's
  inference default).
"""
import argparse
import sys
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
import common  # noqa: E402

ap = argparse.ArgumentParser()
ap.add_argument("--angle", type=float, default=40.0)
ap.add_argument("--inits", type=int, nargs="+", default=[1, 2, 3, 4, 5, 6])
ap.add_argument("--steps", type=int, default=400)
ap.add_argument("--lr", type=float, default=1e-3)
ap.add_argument("--points", type=int, default=512)
args = ap.parse_args()
warnings.simplefilter("ignore")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import optax  # noqa: E402

from fmapjax import evaluate, fmap, geodesics, losses, mesh as M, pipeline, train  # noqa: E402
from fmapjax.data import synthetic  # noqa: E402
from fmapjax.align import IDENTITY  # noqa: E402
from fmapjax.config import DataConfig  # noqa: E402
from fmapjax.data.prepare import prepare_shape, sample_batch  # noqa: E402
from fmapjax.nets.pointnet2 import PointNet2Config  # noqa: E402

SMALL = PointNet2Config(npoint=(128, 64, 16, 8), nsample=(16, 16, 16, 8),
                        sa_mlp=((16, 16, 32), (32, 32, 64), (64, 64, 128), (128, 128, 128)),
                        fp_mlp=((128, 128), (128, 128), (128, 64), (64, 64, 64)), out_dim=64)
K, N = 20, args.points

g1, g2 = synthetic.limb(1500, angle=0.0, seed=1), synthetic.limb(1600, angle=args.angle, seed=2)
gt = synthetic.ground_truth_p2p(g1, g2)
shapes = [prepare_shape(name, g.mesh, IDENTITY,  # at the limb's own scale (SMALL's radii)
                        DataConfig(k=K, evals="max", net_area=M.area(g.mesh)))
          for name, g in (("straight", g1), ("bent", g2))]
m1, m2 = shapes[0].mesh, shapes[1].mesh
sources = np.unique(gt)
dist1 = np.zeros((m1.n_vertices,) * 2, np.float32)
dist1[sources] = geodesics.distances(m1, sources)


def error(A, B, mask):
    s1, s2 = shapes
    C12 = fmap.solve_penalised(A, B, jnp.asarray(s1.evals, jnp.float32),
                               jnp.asarray(s2.evals, jnp.float32), mask, 1.0)
    p2p = fmap.to_p2p(C12, jnp.asarray(s1.evecs, jnp.float32),
                      jnp.asarray(s2.evecs, jnp.float32))
    return evaluate.geodesic_errors(p2p, gt, np.arange(m2.n_vertices), dist1, 1.0).mean()


def readings(params):
    full = [fmap.project(jnp.asarray(s.evecs_trans, jnp.float32),
                         train.features(SMALL, params, jnp.asarray(s.xyz))) for s in shapes]
    orders = [fmap.project(jnp.asarray(s.evecs_trans, jnp.float32),
                           pipeline.learned_features(SMALL, params, s.xyz, 8)) for s in shapes]
    sampled = [pipeline.sampled_projection(SMALL, params, s, K, N, 16, seed=7 + i)
               for i, s in enumerate(shapes)]
    return (error(*full, "none"), error(*orders, "none"), error(*sampled, "none"),
            error(*sampled, "resolvent"))


print(f"limb pair bent {args.angle:g} deg, SMALL network, {args.steps} steps, lr {args.lr:g} "
      f"(cosine), fresh {N}-point samples; {common.machine()}")
print("| init | full: untrained → trained | full, 8 orders | sampled | sampled+res | s |\n"
      "|---|---|---|---|---|---|")
rows = []
for init in args.inits:
    t = time.perf_counter()
    tx = optax.adam(optax.cosine_decay_schedule(args.lr, args.steps))
    state = train.init_state(SMALL, tx, jax.random.PRNGKey(init), N)
    before = readings(state.params)
    step = train.make_train_step(SMALL, losses.LossWeights(laplacian=1.0), tx)
    for i in range(args.steps):
        state, _ = step(state, {k: jnp.asarray(v) for k, v in
                                sample_batch(shapes, 1, N, init, i).items()})
    after = readings(state.params)
    rows.append((before, after))
    print(f"| {init} | " + " | ".join(f"{b:.1f} → {a:.1f}" for b, a in zip(before, after))
          + f" | {time.perf_counter() - t:.0f} |", flush=True)
b, a = np.array([r[0] for r in rows]), np.array([r[1] for r in rows])
print("| mean | " + " | ".join(f"{x:.1f} → {y:.1f}" for x, y in zip(b.mean(0), a.mean(0)))
      + " | |")
print("inits where training lowered the error by 40% or more (trained < 0.6 × untrained): "
      + ", ".join(f"{name} {int((a[:, c] < 0.6 * b[:, c]).sum())}/{len(rows)}"
                  for c, name in enumerate(("full", "full 8 orders", "sampled", "sampled+res"))))
