"""A tried-and-not-adopted alignment idea (issue 11): a self-supervised yaw classifier.

    python benchmarks/yaw_classifier.py [--steps 1500]

A PointNet on xyz (shared MLP 3-64-128-256, max and mean pool, MLP 512-256-36) learns, from
the 80 FAUST_r train shapes as aligned by `experiments/alignments/FAUST_r.json`, which of 36
yaw bins (about the up axis) was applied to a random sample of 1024 area-weighted points
(random yaw, tilt up to 12°, anisotropic scale ±10%; free labels, no correspondences).
Reports, for the FAUST_r test shapes and every SCAPE_a shape as aligned by their files, the
yaw the classifier reads off the aligned shape and its error on a randomly yawed copy.
Result and verdict in docs/RESULTS.md (issue 11).
"""
import argparse
import sys
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
import common  # noqa: E402

ap = argparse.ArgumentParser()
ap.add_argument("--steps", type=int, default=1500)
args = ap.parse_args()
common.pin_threads(2)
warnings.simplefilter("ignore")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import optax  # noqa: E402

from fmapjax import align  # noqa: E402
from fmapjax.mesh import rotation_matrix  # noqa: E402
from fmapjax.data import datasets as D  # noqa: E402

root = common.data_root()
FILES = Path(__file__).resolve().parents[1] / "experiments" / "alignments"
BINS = 36


def load(ds, split="all"):
    names = D.shape_names(ds, split, root)
    al = align.load_alignments(FILES / f"{ds}.json")
    out = {}
    for s in names:
        m = D.load_shape(ds, s, root)
        a = align.apply(m, al[s])
        w = align.vertex_weights(a)
        x = a.vertices - (w[:, None] * a.vertices).sum(0)
        x = x / np.sqrt((w * (x ** 2).sum(1)).sum())
        out[s] = (x.astype(np.float32), w)
    return out
faust_tr = load("FAUST_r", "train")
print("loaded", len(faust_tr), flush=True)
def tilt(rng, deg):
    """A rotation by up to `deg` about a random horizontal axis (Rodrigues)."""
    ax = rng.normal(size=3)
    ax[1] = 0
    ax /= np.linalg.norm(ax)
    t = np.deg2rad(rng.uniform(0, deg))
    K = np.array([[0, -ax[2], ax[1]], [ax[2], 0, -ax[0]], [-ax[1], ax[0], 0]])
    return np.eye(3) + np.sin(t) * K + (1 - np.cos(t)) * K @ K
def init(key, widths=(3, 64, 128, 256), head=(512, 256, BINS)):
    ps = []
    dims = list(zip(widths[:-1], widths[1:])) + list(zip((2 * widths[-1],) + head[:-1], head))
    for a, b in dims:
        key, k = jax.random.split(key)
        ps.append((jax.random.normal(k, (a, b)) * np.sqrt(2 / a), jnp.zeros(b)))
    return ps
def forward(ps, x):  # x (B, n, 3)
    h = x
    for W, b in ps[:3]:
        h = jax.nn.relu(h @ W + b)
    g = jnp.concatenate([h.max(1), h.mean(1)], -1)
    for W, b in ps[3:-1]:
        g = jax.nn.relu(g @ W + b)
    W, b = ps[-1]
    return g @ W + b
def loss_fn(ps, x, y):
    logits = forward(ps, x)
    # soft labels: neighbouring bins share a little mass (circular)
    oh = jax.nn.one_hot(y, BINS)
    soft = 0.8 * oh + 0.1 * jnp.roll(oh, 1, -1) + 0.1 * jnp.roll(oh, -1, -1)
    return -(soft * jax.nn.log_softmax(logits)).sum(-1).mean()
tx = optax.adam(1e-3)
ps = init(jax.random.PRNGKey(0))
opt = tx.init(ps)
@jax.jit
def step(ps, opt, x, y):
    l, g = jax.value_and_grad(loss_fn)(ps, x, y)
    u, opt = tx.update(g, opt, ps)
    return optax.apply_updates(ps, u), opt, l
rng = np.random.default_rng(0)
names = list(faust_tr)
def sample(shape_xyz, w, n, rng):
    idx = rng.choice(len(shape_xyz), n, p=w / w.sum())
    return shape_xyz[idx]
def batch(rng, B=32, n=1024):
    xs, ys = [], []
    for _ in range(B):
        x, w = faust_tr[names[rng.integers(len(names))]]
        lab = rng.integers(BINS)
        turn = rotation_matrix("y", 360 * (lab + rng.uniform(-0.5, 0.5)) / BINS)
        R = tilt(rng, 12) @ turn
        xs.append(sample(x, w, n, rng) @ R.T * rng.uniform(0.9, 1.1, 3))
        ys.append(lab)
    return jnp.asarray(np.array(xs), jnp.float32), jnp.asarray(ys)
t0 = time.time()
for i in range(args.steps):
    x, y = batch(rng)
    ps, opt, l = step(ps, opt, x, y)
    if (i + 1) % 250 == 0:
        print(i + 1, round(float(l), 3), f"{time.time() - t0:.0f}s", flush=True)
def predict(x, w, rng, reps=8):
    """(yaw in degrees the classifier reads off x, |circular mean| of its bin probabilities
    averaged over `reps` point samples, the top bin's probability)."""
    pts = jnp.asarray(np.array([sample(x, w, 1024, rng) for _ in range(reps)]), jnp.float32)
    p = jax.nn.softmax(forward(ps, pts)).mean(0)
    ang = 2 * np.pi * np.arange(BINS) / BINS
    z = (np.asarray(p) * np.exp(1j * ang)).sum()
    return float(np.degrees(np.angle(z))), float(abs(z)), float(np.asarray(p).max())
for ds, split in (("FAUST_r", "test"), ("SCAPE_a", "all")):
    data = load(ds, split)
    print(ds, flush=True)
    errs = []
    for s, (x, w) in data.items():
        yhat, conf, pmax = predict(x, w, rng)
        t = rng.uniform(0, 360)
        yr, _, _ = predict(x @ rotation_matrix("y", t).T, w, rng)
        errs.append(abs((yr - t + 180) % 360 - 180))
        print(f"  {s}: predicted yaw as aligned {yhat:7.1f}  |z| {conf:.2f} pmax {pmax:.2f}; "
              f"rotated by {t:.0f}: error {errs[-1]:.1f}", flush=True)
    errs = np.array(errs)
    print(f"{ds}: random-yaw recovery error median {np.median(errs):.1f} deg, max {errs.max():.1f}, "
          f">30 deg: {(errs > 30).sum()} of {len(errs)}")
print(common.machine())
