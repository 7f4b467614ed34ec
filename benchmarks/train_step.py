"""Median wall time of one full fmapjax training step, and the PyTorch peer side by side.

    python benchmarks/train_step.py --points 1024 --pairs 4 [--steps 5] [--threads 2]
        [--torch-python venv-torch/bin/python] [--no-peer]

One step = siamese PointNet++ forward of 2B shapes, projection, both-direction lstsq fmaps,
E1 + E2 + 0.001 E3, backward, Adam, on the peer's synthetic inputs (noisy ellipsoids of
height 1.7, a random orthonormal basis scaled by sqrt(N), eigenvalues in [0, 0.5]).
Reports compile time, peak RSS, and last the line `median_step_s=X.XXX` (ours). The peer
(`../shared/peers/torch_pointnet2_fmap_step.py`, torch==2.13.0 CPU in its own venv) runs
first, in a separate process, never at the same time as ours.
"""
import argparse
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
import common  # noqa: E402

ap = argparse.ArgumentParser()
ap.add_argument("--points", type=int, default=3000)
ap.add_argument("--pairs", type=int, default=8)
ap.add_argument("--k", type=int, default=30)
ap.add_argument("--steps", type=int, default=5)
ap.add_argument("--threads", type=int, default=2)
ap.add_argument("--torch-python",
                default=str(Path(__file__).resolve().parents[2] / "venv-torch" / "bin" / "python"))
ap.add_argument("--no-peer", action="store_true")
args = ap.parse_args()
common.pin_threads(args.threads)

# The peer runs first, before this process imports JAX or allocates: Linux carries a
# parent's resident size into a child's ru_maxrss at fork + exec, which would inflate it.
theirs = None
peer = Path(__file__).resolve().parents[2] / "shared" / "peers" / "torch_pointnet2_fmap_step.py"
if not args.no_peer and not Path(args.torch_python).is_file():
    print(f"torch peer: not run, no interpreter at {args.torch_python} (make one with "
          "`python -m venv venv-torch && venv-torch/bin/pip install torch==2.13.0`, or pass "
          "--torch-python PATH); timing fmapjax's step alone")
elif not args.no_peer and not peer.is_file():
    print(f"torch peer: not run, {peer} is missing; timing fmapjax's step alone")
elif not args.no_peer:
    cmd = [args.torch_python, str(peer), "--points", str(args.points), "--pairs",
           str(args.pairs), "--k", str(args.k), "--steps", str(args.steps), "--threads",
           str(args.threads)]
    out = subprocess.run(cmd, capture_output=True, text=True, env=os.environ.copy())
    print("torch peer:", out.stdout.strip().splitlines()[-4:] if out.returncode == 0
          else out.stderr[-2000:])
    if out.returncode == 0:
        theirs = float(out.stdout.strip().splitlines()[-1].split("=")[1])

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import optax  # noqa: E402

from fmapjax import train  # noqa: E402

N, B, k = args.points, args.pairs, args.k
rng = np.random.default_rng(0)


def ellipsoid():
    d = rng.normal(size=(N, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return d * [0.3, 0.85, 0.3] + rng.normal(scale=0.01, size=(N, 3))


def basis():
    q, _ = np.linalg.qr(rng.normal(size=(N, k)))
    return q.T * np.sqrt(N)


evals = np.sort(rng.uniform(0, 0.5, k))
evals[0] = 0
batch = {
    "xyz1": np.stack([ellipsoid() for _ in range(B)]),
    "xyz2": np.stack([ellipsoid() for _ in range(B)]),
    "evecs_trans1": np.stack([basis() for _ in range(B)]),
    "evecs_trans2": np.stack([basis() for _ in range(B)]),
    "evals1": np.tile(evals, (B, 1)), "evals2": np.tile(evals, (B, 1)),
}
batch = {name: jnp.asarray(v, jnp.float32) for name, v in batch.items()}

from fmapjax.losses import LossWeights  # noqa: E402
from fmapjax.nets.pointnet2 import PointNet2Config  # noqa: E402

tx = optax.adam(1e-4)
state = train.init_state(PointNet2Config(), tx, jax.random.PRNGKey(0), N)
step = train.make_train_step(PointNet2Config(), LossWeights(), tx)
t = time.perf_counter()
compiled = step.lower(state, batch).compile()
compile_s = time.perf_counter() - t
state, m = compiled(state, batch)
jax.block_until_ready(m)
times = []
for i in range(args.steps):
    t = time.perf_counter()
    state, m = compiled(state, batch)
    jax.block_until_ready(m)
    times.append(time.perf_counter() - t)
    print(f"step {i + 1}/{args.steps}: {times[-1]:.3f} s  loss={float(m['loss']):.3f}", flush=True)
ours = float(np.median(times))
rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(f"fmapjax: jax {jax.__version__}, compile_s={compile_s:.1f}, peak_rss_mb={rss:.0f}, "
      f"threads={args.threads}, {common.machine()}")

if theirs is not None:
    print(f"torch_median_step_s={theirs:.3f} ratio_ours_over_torch={ours / theirs:.2f}")
print(f"median_step_s={ours:.3f}")
