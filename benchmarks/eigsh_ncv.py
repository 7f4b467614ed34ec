"""ARPACK basis size for the eigensolve: scipy's default ncv (2k+1) against the one
`spectral.eigenpairs` uses, min(2k+1, k+64), interleaved, FAUST_r tr_reg_000, 1 thread, median of 5.

    python benchmarks/eigsh_ncv.py
"""
import os

os.environ["OMP_NUM_THREADS"] = "1"
os.environ["OPENBLAS_NUM_THREADS"] = "1"
import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

sys.path.insert(0, str(Path(__file__).parent))
import common  # noqa: E402
from fmapjax import mesh as M, spectral  # noqa: E402
from fmapjax.data import datasets as D  # noqa: E402
m = M.normalise(D.load_shape("FAUST_r", "tr_reg_000", common.data_root()))
S, mass = spectral.laplacian(m)
Mm = sp.diags(mass).tocsc()
v0 = np.random.default_rng(0).uniform(0.5, 1.5, m.n_vertices)
for k in (30, 60, 200):
    t = {"default": [], "ours": []}
    for rep in range(5):
        for label, ncv in (("default", None), ("ours", spectral.arpack_ncv(m.n_vertices, k))):
            t0 = time.perf_counter()
            spla.eigsh(S, k=k, M=Mm, sigma=-1e-5, which="LM", tol=1e-10, v0=v0, ncv=ncv)
            t[label].append(time.perf_counter() - t0)
    d, o = np.median(t["default"]), np.median(t["ours"])
    print(f"k={k}: default ncv {d:.3f} s, ncv=min(2k+1,k+64) {o:.3f} s, ratio {o/d:.2f}")
print(common.machine())
