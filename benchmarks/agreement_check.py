"""What the agreement check (`align.agreement_rotation`) does to `fmapjax match`: each pair
is aligned as the CLI aligns it (SRC by `geometric_rotation`; TGT by `reference_rotation`
then `learned_rotation` against SRC), then matched through the CLI twice, with TGT's
rotation before and after the check passed as --rotation-tgt (SRC's as --rotation-src),
so that only the check differs. Ground truth is read only to score the maps: mean geodesic
error ×100 on unit-area SRC, after ZoomOut (the CLI's default).

    python benchmarks/agreement_check.py [--pairs FAUST_r:tr_reg_080:tr_reg_088 ...]
"""
import argparse
import contextlib
import io
import json
import sys
import tempfile
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
import common  # noqa: E402

DEFAULT = ([f"FAUST_r:tr_reg_080:tr_reg_08{i}" for i in range(1, 10)]
           + ["FAUST_r:tr_reg_090:tr_reg_098"]
           + [f"SCAPE_a:mesh052:mesh0{i}" for i in (59, 62, 70)])
ap = argparse.ArgumentParser()
ap.add_argument("--pairs", nargs="+", default=DEFAULT, metavar="DATASET:SRC:TGT")
args = ap.parse_args()
common.pin_threads(2)
warnings.simplefilter("ignore")

import numpy as np  # noqa: E402

from fmapjax import align, cli, evaluate, geodesics, mesh as M, pretrained  # noqa: E402
from fmapjax.data import datasets as D  # noqa: E402

root = common.data_root()
CACHE = common.cache_dir()
model = pretrained.load()
print(f"fmapjax match, TGT's rotation before / after align.agreement_rotation; {common.machine()}")
print("| pair | error before | error after | check | check s |\n|---|---|---|---|---|")
rows = []
with tempfile.TemporaryDirectory() as tmp:
    for pair in args.pairs:
        ds, a, b = pair.split(":")
        src, tgt = D.load_shape(ds, a, root), D.load_shape(ds, b, root)
        a_src = align.geometric_rotation(src)
        a_tgt = align.learned_rotation(tgt, align.reference_rotation(tgt, src, a_src, "SRC", CACHE),
                                       src, a_src, model, "SRC", cache_dir=CACHE)
        t = time.perf_counter()
        checked = align.agreement_rotation(tgt, a_tgt, [("SRC", src, a_src)], model,
                                           cache_dir=CACHE)[0]
        seconds = time.perf_counter() - t
        v1 = D.load_vts(ds, a, src.n_vertices, root)
        v2 = D.load_vts(ds, b, tgt.n_vertices, root)
        dist1 = geodesics.source_rows(M.normalise(src), v1)
        errors = []
        for rotation in (a_tgt, checked):
            with contextlib.redirect_stdout(io.StringIO()):
                cli.main(["--cache-dir", str(CACHE), "match", str(root / ds / "off" / f"{a}.off"),
                          str(root / ds / "off" / f"{b}.off"), "--out", f"{tmp}/out",
                          "--rotation-src", json.dumps(a_src.to_json()["rotation"]),
                          "--rotation-tgt", json.dumps(rotation.to_json()["rotation"])])
            p2p = np.load(f"{tmp}/out.npy")
            errors.append(evaluate.geodesic_errors(p2p, v1, v2, dist1, 1.0).mean())
        turned = checked.method.split("+agreement:")[1] + "°" if checked is not a_tgt else "kept"
        rows.append((ds, *errors))
        print(f"| {ds} {a}→{b} | {errors[0]:.2f} | {errors[1]:.2f} | {turned} | {seconds:.1f} |",
              flush=True)
for ds in sorted({r[0] for r in rows}):
    e = np.array([r[1:] for r in rows if r[0] == ds])
    print(f"{ds}: {len(e)} pairs, mean error {e[:, 0].mean():.2f} before the check, "
          f"{e[:, 1].mean():.2f} after")
