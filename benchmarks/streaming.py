"""Resident memory of training with the shapes held in memory against streamed from the
cache (`data.stream`), on training sets of growing size, each run in a process of its own.

    python benchmarks/streaming.py [--dataset FAUST_r] [--sizes 10 40 80] [--steps 20] [--k 30]

Per run: the training split's first SIZE shapes (a temporary dataset of links to their
meshes, in the dataset's alignment file's frames), prepared (spectra from $FMAPJAX_CACHE), then
STEPS training steps of `experiments/faust_cpu.toml`'s recipe; the process's peak RSS and
its RSS after preparing, and the median step time. Streaming holds at most 64 shapes plus
the spectrum memo (`spectral.RECENT_BYTES`), so its memory should not grow with SIZE.
"""
import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
import common  # noqa: E402

ap = argparse.ArgumentParser()
ap.add_argument("--dataset", default="FAUST_r")
ap.add_argument("--sizes", type=int, nargs="+", default=[10, 40, 80])
ap.add_argument("--steps", type=int, default=20)
ap.add_argument("--k", type=int, default=30)
ap.add_argument("--one", nargs=3, help=argparse.SUPPRESS)  # ROOT SIZE STREAM
args = ap.parse_args()


def rss_mb() -> float:
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmRSS")) / 1024


if args.one is None:
    from fmapjax.data import datasets

    names = datasets.shape_names(args.dataset, "train", common.data_root())
    print(f"benchmarks/streaming.py {' '.join(sys.argv[1:])}; {common.machine()}")
    print("| training shapes | held in memory: RSS after preparing / peak (MB), step (s) "
          "| streamed: RSS after preparing / peak (MB), step (s) |\n|---|---|---|")
    for size in args.sizes:
        with tempfile.TemporaryDirectory() as tmp:
            # a dataset of links to the first SIZE training meshes, all in its train split
            off = Path(tmp) / "SUB" / "off"
            off.mkdir(parents=True)
            for n in names[:size]:
                os.symlink(datasets.mesh_path(args.dataset, n, common.data_root()),
                           off / f"{n}.off")
            (off.parent / "train.txt").write_text("\n".join(names[:size]) + "\n")
            cells = []
            for stream in ("false", "true"):
                out = subprocess.run([sys.executable, __file__, "--dataset", args.dataset,
                                      "--steps", str(args.steps), "--k", str(args.k),
                                      "--one", tmp, str(size), stream],
                                     capture_output=True, text=True, check=True)
                r = json.loads(out.stdout.strip().splitlines()[-1])
                cells.append(f"{r['prepared_mb']:.0f} / {r['peak_mb']:.0f}, {r['step_s']:.3f}")
        print(f"| {size} | " + " | ".join(cells) + " |", flush=True)
    sys.exit(0)

import warnings  # noqa: E402

warnings.simplefilter("ignore")
import jax  # noqa: E402
import numpy as np  # noqa: E402

from fmapjax import config as C, train  # noqa: E402
from fmapjax.data import prepare  # noqa: E402

root, size, stream = args.one[0], int(args.one[1]), args.one[2]
alignments = Path(prepare.alignment_file(args.dataset))
cfg = C.load(str(Path(__file__).parents[1] / "experiments" / "faust_cpu.toml"),
             ['data.dataset="SUB"', f"data.k={args.k}", f"data.stream={stream}",
              f'data.alignment="{alignments}"'])
shapes = prepare.training_shapes(cfg.data, (), root, common.cache_dir())
prepared = rss_mb()
tx = train.optimizer(cfg.train)
state = train.init_state(cfg.net, tx, jax.random.PRNGKey(0), cfg.data.n_points)
step = train.make_train_step(cfg.net, cfg.loss, tx, cfg.train.solver, cfg.train.alpha)
times = []
for t in range(args.steps):
    t0 = time.perf_counter()
    batch = prepare.sample_batch(shapes, cfg.train.batch, cfg.data.n_points, 0, t)
    state, m = step(state, batch)
    jax.block_until_ready(m["loss"])
    times.append(time.perf_counter() - t0)
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(json.dumps({"prepared_mb": prepared, "peak_mb": peak, "step_s": float(np.median(times[2:]))}))
