"""`fmapjax match` on a FAUST_r target as users' files arrive: other units, floating debris,
a triangle soup (as STL converters write), coarser and finer remeshings.

    python benchmarks/user_meshes.py [--src tr_reg_080] [--tgt tr_reg_081] [--method learned]
                                     [--model PATH]

Each variant of TGT is written to a temporary folder and matched to SRC through the CLI
(the shipped model, or --model's through `--checkpoint`; automatic alignment, ZoomOut).
Scoring (ground truth used only here), as FAUST_r's own .vts were made: each .vts point
of TGT is read at the variant's vertex nearest to it (in TGT's units; never a debris
vertex); mean geodesic error ×100 on unit-area SRC. On a coarse variant that reading
includes the resolution's own error (its nearest vertex may be an edge away). Wall times
are within one process: the first call compiles.
"""
import argparse
import contextlib
import io
import sys
import tempfile
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
import common  # noqa: E402

ap = argparse.ArgumentParser()
ap.add_argument("--src", default="tr_reg_080")
ap.add_argument("--tgt", default="tr_reg_081")
ap.add_argument("--method", default="learned", choices=["learned", "axiomatic"])
ap.add_argument("--model", default=None, help="a saved model or run folder (default: shipped)")
args = ap.parse_args()
warnings.simplefilter("ignore")

import igl  # noqa: E402
import numpy as np  # noqa: E402
from scipy.spatial import cKDTree  # noqa: E402

from fmapjax import cli, evaluate, geodesics, mesh as M  # noqa: E402
from fmapjax.data import datasets as D, synthetic  # noqa: E402

root = common.data_root()
CACHE = common.cache_dir()
src, tgt = D.load_shape("FAUST_r", args.src, root), D.load_shape("FAUST_r", args.tgt, root)
vts1 = D.load_vts("FAUST_r", args.src, src.n_vertices, root)
vts2 = D.load_vts("FAUST_r", args.tgt, tgt.n_vertices, root)
dist1 = geodesics.source_rows(M.normalise(src), vts1)


def variants():
    """(label, vertices, faces, positions in TGT's units: inf where not on TGT)."""
    v, f = tgt.vertices, tgt.faces
    yield "as stored", v, f, v
    yield "in millimetres, moved 2 m", v * 1000 + [500.0, -2000.0, 30.0], f, v
    ball = synthetic.sphere(200, seed=3).mesh
    yield ("+ debris (200-vertex ball, 5% size)",
           np.concatenate([v, 0.05 * ball.vertices + [2.0, 0.0, 0.0]]),
           np.concatenate([f, ball.faces + len(v)]),
           np.concatenate([v, np.full((ball.n_vertices, 3), np.inf)]))
    soup = v[f].reshape(-1, 3)
    yield "triangle soup (unwelded)", soup, np.arange(len(soup)).reshape(-1, 3), soup
    for faces in (3000, 1500):
        U, G, _, _ = igl.decimate(v, f, faces)
        yield f"decimated to {faces} faces", U, G, U
    U, G = igl.upsample(v, f, 2)[:2]
    yield "subdivided twice", U, G, U


print(f"FAUST_r {args.src} → {args.tgt} variants, fmapjax match --method {args.method}"
      f"{' --checkpoint ' + args.model if args.model else ''}; {common.machine()}")
print("| TGT variant | vertices | error | wall s | what the CLI said |\n|---|---|---|---|---|")
with tempfile.TemporaryDirectory() as tmp:
    src_path = Path(tmp) / "src.off"
    M.write_mesh(src_path, src)
    for i, (label, v, f, pos) in enumerate(variants()):
        path = Path(tmp) / f"tgt{i}.ply"
        M.write_mesh(path, M.validate(v, f))
        printed = io.StringIO()
        t = time.perf_counter()
        with contextlib.redirect_stdout(printed):
            cli.main(["--cache-dir", str(CACHE), "match", str(src_path), str(path),
                      "--out", str(Path(tmp) / f"out{i}"), "--method", args.method,
                      *(["--checkpoint", args.model] if args.model else [])])
        wall = time.perf_counter() - t
        p2p = np.load(Path(tmp) / f"out{i}.npy")
        on = np.flatnonzero(np.isfinite(pos).all(1))
        corr2 = on[cKDTree(pos[on]).query(tgt.vertices[vts2])[1]]
        err = evaluate.geodesic_errors(p2p, vts1, corr2, dist1, 1.0).mean()
        notes = "; ".join(line.split(": ", 1)[1] for line in printed.getvalue().splitlines()
                          if line.startswith("  TGT ") and "rotation" not in line)
        print(f"| {label} | {len(v)} | {err:.2f} | {wall:.0f} | {notes} |",
              flush=True)
