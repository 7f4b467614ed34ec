"""Run pyFM (pyfmaps 1.3.1) on FAUST_r pairs; called by axiomatic_faust.py in its own venv.

Usage: python pyfm_runner.py DATA_ROOT OUT_DIR I:J [I:J ...]
Writes OUT_DIR/pyfm_I_J.npy (p2p_21 before ZoomOut), pyfm_zo_I_J.npy, and timings.json.
Settings: pyFM's README Quickstart (see shared FACTS.md).
"""
import json
import sys
import time
from pathlib import Path

import numpy as np
from pyFM.functional import FunctionalMapping
from pyFM.mesh import TriMesh

root, out = Path(sys.argv[1]), Path(sys.argv[2])
out.mkdir(parents=True, exist_ok=True)
times = {"process": [], "fit": [], "p2p": [], "zoomout": []}
meshes = {}


def load(i):
    if i not in meshes:
        t = time.perf_counter()
        m = TriMesh.load(str(root / "FAUST_r" / "off" / f"tr_reg_{i:03d}.off"),
                         area_normalize=True, center=True)
        m.process(k=150, intrinsic=True, verbose=False)
        times["process"].append(time.perf_counter() - t)
        meshes[i] = m
    return meshes[i]


for pair in sys.argv[3:]:
    i, j = map(int, pair.split(":"))
    fm = FunctionalMapping(load(i), load(j))
    fm.preprocess(n_descr=100, descr_type="WKS", subsample_step=2, k_process=150,
                  k_descr=128, verbose=False)
    t = time.perf_counter()
    fm.fit(K=(30, 30), w_descr=1, w_lap=0.1, w_dcomm=1, w_orient=1, verbose=False)
    times["fit"].append(time.perf_counter() - t)
    t = time.perf_counter()
    p2p = fm.get_p2p()
    times["p2p"].append(time.perf_counter() - t)
    np.save(out / f"pyfm_{i}_{j}.npy", p2p)
    t = time.perf_counter()
    FM_zo = fm.zoomout_refine(nit=16, step=5, verbose=False)
    times["zoomout"].append(time.perf_counter() - t)
    np.save(out / f"pyfm_zo_{i}_{j}.npy", fm.get_p2p(FM=FM_zo))
    print(pair, {k: round(v[-1], 3) for k, v in times.items() if v}, flush=True)
(out / "timings.json").write_text(json.dumps(times))
