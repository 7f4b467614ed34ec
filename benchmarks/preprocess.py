"""Preprocessing of one FAUST_r shape: fmapjax vs pyFM (TriMesh.process), side by side.

    python benchmarks/preprocess.py [--shape 0] [--repeats 3] [--threads 1]

Times (median of --repeats): load, Laplacian + mass, eigenpairs for k = 30, 60, 200, the
all-pairs geodesic matrix by Dijkstra, exact geodesics on 20 sources (extrapolated to all n,
which would take hours), and pyFM 1.3.1's `TriMesh.load` and `process(k, intrinsic=False)`
(cotangent Laplacian, as ours) run in its own venv in the same script.
"""
import argparse
import json
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
import common  # noqa: E402

ap = argparse.ArgumentParser()
ap.add_argument("--shape", type=int, default=0)
ap.add_argument("--repeats", type=int, default=3)
ap.add_argument("--threads", type=int, default=1)
ap.add_argument("--pyfm-python", default=str(Path(__file__).resolve().parents[2] / "venv-pyfm" / "bin" / "python"))
args = ap.parse_args()
env = common.pin_threads(args.threads)

import numpy as np  # noqa: E402

from fmapjax import geodesics, mesh as M, spectral  # noqa: E402

path = common.data_root() / "FAUST_r" / "off" / f"tr_reg_{args.shape:03d}.off"
r = args.repeats
ours = {"load": common.median_time(lambda: M.read_mesh(path), r)}
mesh = M.read_mesh(path)
ours["laplacian+mass"] = common.median_time(lambda: spectral.laplacian(mesh), r)
for k in (30, 60, 200):
    ours[f"eigenpairs k={k}"] = common.median_time(lambda: spectral.eigenpairs(mesh, k), r)
ours["geodesic matrix, dijkstra"] = common.median_time(
    lambda: geodesics.distances(mesh, np.arange(mesh.n_vertices)), 1)
src = np.arange(20)
exact20 = common.median_time(lambda: geodesics.distances(mesh, src, "exact"), 1)
ours["geodesic matrix, exact (extrapolated)"] = exact20 / 20 * mesh.n_vertices
d_ex = geodesics.distances(mesh, src, "exact")
d_dj = geodesics.distances(mesh, src)
far = d_ex > 1e-6
over = float(np.median((d_dj[far] - d_ex[far]) / d_ex[far]))

pyfm_code = f"""
import json, time, statistics
from pyFM.mesh import TriMesh
def med(f, r={r}):
    ts = []
    for _ in range(r):
        t = time.perf_counter(); f(); ts.append(time.perf_counter() - t)
    return statistics.median(ts)
out = {{"load": med(lambda: TriMesh.load({str(path)!r}))}}
m = TriMesh.load({str(path)!r})
for k in (30, 60, 200):
    out[f"eigenpairs k={{k}}"] = med(lambda: TriMesh.load({str(path)!r}).process(k=k, intrinsic=False, verbose=False))
print(json.dumps(out))
"""
res = subprocess.run([args.pyfm_python, "-c", pyfm_code], capture_output=True, text=True,
                     env={**__import__("os").environ, **env}, check=True)
theirs = json.loads(res.stdout.strip().splitlines()[-1])
# pyFM's process() includes its Laplacian; compare it with ours Laplacian + eigenpairs.
print(f"FAUST_r tr_reg_{args.shape:03d} ({mesh.n_vertices} vertices), {args.threads} thread(s), "
      f"median of {r}, {common.machine()}")
print("| step | fmapjax s | pyFM s | ratio (ours/pyFM) |\n|---|---|---|---|")
for name, t in ours.items():
    if name.startswith("eigenpairs"):
        total = t + ours["laplacian+mass"]
        print(f"| Laplacian + {name} | {total:.3f} | {theirs[name]:.3f} | {total / theirs[name]:.2f} |")
    elif name == "load":
        print(f"| load | {t:.3f} | {theirs['load']:.3f} | {t / theirs['load']:.2f} |")
    else:
        print(f"| {name} | {t:.3f} | | |")
print(f"Dijkstra over exact on 20 sources: median +{100 * over:.1f}%")
