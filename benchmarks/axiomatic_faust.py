"""Axiomatic matching on FAUST_r test pairs: fmapjax vs pyFM, same settings, same pairs.

    python benchmarks/axiomatic_faust.py --pairs 40 [--threads 1] [--pyfm-python PATH]

Prints mean geodesic error (x100, /sqrt(area)) before/after ZoomOut for both, the GT k=30
floor, and median per-pair times of the fit, p2p conversion and ZoomOut, each side's with
the same thread count (pyFM runs in its own venv: `python -m venv venv-pyfm &&
venv-pyfm/bin/pip install pyfmaps==1.3.1`).
"""
import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
import common  # noqa: E402

ap = argparse.ArgumentParser()
ap.add_argument("--pairs", type=int, default=40)
ap.add_argument("--seed", type=int, default=0)
ap.add_argument("--threads", type=int, default=1)
ap.add_argument("--pyfm-python", default=str(Path(__file__).resolve().parents[2] / "venv-pyfm" / "bin" / "python"))
args = ap.parse_args()
env = common.pin_threads(args.threads)

import numpy as np  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from scipy.spatial import cKDTree  # noqa: E402

from fmapjax import evaluate, fmap, geodesics, mesh as M  # noqa: E402
from fmapjax.config import AxiomaticConfig  # noqa: E402
from fmapjax.pipeline import match_axiomatic  # noqa: E402
from fmapjax.spectral import cached_eigenpairs  # noqa: E402

root = common.data_root()
rng = np.random.default_rng(args.seed)
all_pairs = [(i, j) for i in range(80, 100) for j in range(i + 1, 100)]
pairs = [all_pairs[t] for t in sorted(rng.choice(len(all_pairs), args.pairs, replace=False))]
cfg = AxiomaticConfig()


def load(i):
    m = M.read_mesh(root / "FAUST_r" / "off" / f"tr_reg_{i:03d}.off")
    return m, np.loadtxt(root / "FAUST_r" / "corres" / f"tr_reg_{i:03d}.vts", dtype=np.int64) - 1


meshes = {i: load(i) for i in sorted({i for p in pairs for i in p})}
dist = {i: geodesics.source_rows(M.normalise(m), vts) for i, (m, vts) in meshes.items()}


def err(i, j, p2p):
    return evaluate.geodesic_errors(p2p, meshes[i][1], meshes[j][1], dist[i], 1.0).mean()


# fmapjax
ours = {"before": [], "after": [], "floor": [], "fit": [], "p2p": [], "p2p_kdtree": [],
        "zoomout": []}
cache = tempfile.mkdtemp()
warm = match_axiomatic(meshes[pairs[0][0]][0], meshes[pairs[0][1]][0], cfg, cache_dir=cache)  # compile
for i, j in pairs:
    r = match_axiomatic(meshes[i][0], meshes[j][0], cfg, cache_dir=cache)
    ours["before"].append(err(i, j, r.p2p_21))
    ours["after"].append(err(i, j, r.p2p_21_zo))
    ours["zoomout"].append(r.seconds["zoomout"])
    ours["fit"].append(r.seconds["fit"])
    s1 = cached_eigenpairs(M.normalise(meshes[i][0]), 30, cache)
    s2 = cached_eigenpairs(M.normalise(meshes[j][0]), 30, cache)
    e1, e2 = jnp.asarray(s1.evecs), jnp.asarray(s2.evecs)
    C = jnp.asarray(r.C12)
    fmap.to_p2p(C, e1, e2).block_until_ready()
    ours["p2p"].append(common.median_time(lambda: fmap.to_p2p(C, e1, e2).block_until_ready()))
    emb = np.asarray(e1 @ C.T)
    ours["p2p_kdtree"].append(common.median_time(lambda: cKDTree(emb).query(np.asarray(e2))))
    gt = cKDTree(meshes[i][0].vertices[meshes[i][1]]).query(meshes[j][0].vertices[meshes[j][1]])
    # GT map on the reference points, extended to all of shape 2 by its nearest reference point.
    ref2 = cKDTree(meshes[j][0].vertices[meshes[j][1]]).query(meshes[j][0].vertices)[1]
    gt_21 = meshes[i][1][ref2]
    Cgt = fmap.from_p2p(jnp.asarray(gt_21), e1[:, :30], jnp.asarray(s2.evecs_trans))
    ours["floor"].append(err(i, j, fmap.to_p2p(Cgt, e1, e2)))
    print(f"fmapjax {i}-{j}: {ours['before'][-1]:.2f} -> {ours['after'][-1]:.2f}", flush=True)

# pyFM, in its own interpreter
out = Path(tempfile.mkdtemp())
subprocess.run([args.pyfm_python, str(Path(__file__).parent / "pyfm_runner.py"), str(root),
                str(out)] + [f"{i}:{j}" for i, j in pairs], check=True,
               env={**__import__("os").environ, **env})
theirs = {"before": [err(i, j, np.load(out / f"pyfm_{i}_{j}.npy")) for i, j in pairs],
          "after": [err(i, j, np.load(out / f"pyfm_zo_{i}_{j}.npy")) for i, j in pairs]}
theirs.update(json.loads((out / "timings.json").read_text()))

med = lambda x: float(np.median(x))  # noqa: E731
print(f"\n{len(pairs)} FAUST_r test pairs (seed {args.seed}), {args.threads} thread(s), "
      f"{common.machine()}")
print("| | fmapjax | pyFM 1.3.1 | ratio (ours/pyFM) |\n|---|---|---|---|")
print(f"| mean error before ZoomOut | {np.mean(ours['before']):.2f} | {np.mean(theirs['before']):.2f} | |")
print(f"| mean error after ZoomOut | {np.mean(ours['after']):.2f} | {np.mean(theirs['after']):.2f} | |")
print(f"| median error after ZoomOut | {med(ours['after']):.2f} | {med(theirs['after']):.2f} | |")
print(f"| GT k=30 map floor | {np.mean(ours['floor']):.2f} | | |")
print(f"| fit, median s/pair | {med(ours['fit']):.3f} | {med(theirs['fit']):.3f} | {med(ours['fit'])/med(theirs['fit']):.2f} |")
print(f"| ZoomOut 30→110 step 5, median s/pair | {med(ours['zoomout']):.3f} | {med(theirs['zoomout']):.3f} | {med(ours['zoomout'])/med(theirs['zoomout']):.2f} |")
print(f"| fmap→p2p (k=30), median s | {med(ours['p2p']):.4f} | {med(theirs['p2p']):.4f} | {med(ours['p2p'])/med(theirs['p2p']):.2f} |")
print(f"| fmap→p2p, cKDTree on the same input | {med(ours['p2p_kdtree']):.4f} | | {med(ours['p2p'])/med(ours['p2p_kdtree']):.2f} |")
