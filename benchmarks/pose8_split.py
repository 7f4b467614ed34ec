"""FAUST_r evaluations split into the pairs with a pose-8 shape and the rest (issue 26).

    python benchmarks/pose8_split.py EVAL_DIR [EVAL_DIR ...]

Each EVAL_DIR is an `fmapjax eval --out` folder (its errors.json). Pose 8 of every FAUST_r
subject (`tr_reg_XX8`; `088`, `098` in the test split) is the pose that the alignment
files frame least alike (docs/LAB_NOTES.md) and where models trained longer lose most.
Prints one markdown row per folder: mean error before / after ZoomOut over all its pairs,
over those with a pose-8 shape, and over the others; and the median before ZoomOut.
"""
import argparse
import json
from pathlib import Path

import numpy as np

ap = argparse.ArgumentParser()
ap.add_argument("evals", nargs="+", metavar="EVAL_DIR")
args = ap.parse_args()


def pose8(name: str) -> bool:
    return name.startswith("tr_reg_") and name.endswith("8")


print("| evaluation | all | pairs with a pose-8 shape | the others | median |")
print("|---|---|---|---|---|")
for folder in args.evals:
    rows = json.loads((Path(folder) / "errors.json").read_text())["pairs"]
    e = np.array([[r["error"], r["error_zoomout"]] for r in rows])
    p8 = np.array([pose8(r["shape1"]) or pose8(r["shape2"]) for r in rows])

    def cell(mask) -> str:
        return f"{e[mask, 0].mean():.2f} / {e[mask, 1].mean():.2f} ({mask.sum()})" \
            if mask.any() else "–"

    print(f"| {folder} | {cell(np.ones(len(e), bool))} | {cell(p8)} | {cell(~p8)} | "
          f"{np.median(e[:, 0]):.2f} |")
