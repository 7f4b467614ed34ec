"""Partial models pooled, from their frame searches on one split: each model alone, the
pool (`matching.pooled_partial`'s rule: `quality.choose` over each model's kept map) and
the oracle over the models' kept maps (it reads the ground truth).

    python benchmarks/partial_frames.py --split val --json runs/frames_a.json
    python benchmarks/partial_frames.py --split val --checkpoint B --json runs/frames_b.json
    python benchmarks/partial_pool.py runs/frames_a.json runs/frames_b.json [--pairs]

Reads what `benchmarks/partial_frames.py --json` wrote (every candidate's error,
distortion and orientation; the kept index), so nothing is matched again. Errors after
rank-aware ZoomOut, x100, mean over vertices / mean of per-pair means.
"""
import argparse
import json
from pathlib import Path

import numpy as np

from fmapjax import quality

ap = argparse.ArgumentParser()
ap.add_argument("runs", nargs="+", help="partial_frames.py JSON files, one per model, in pool order")
ap.add_argument("--pairs", action="store_true", help="also print every pair")
args = ap.parse_args()

runs = [{r["shape"]: r for r in json.loads(Path(p).read_text())} for p in args.runs]
shapes = [s for s in runs[0] if all(s in r for r in runs)]
names = [Path(p).stem for p in args.runs]
rows = []
for s in shapes:
    kept = [r[s]["candidates"][r[s]["kept"]] for r in runs]
    scores = {n: quality.Score(c["orientation"], c["distortion"]) for n, c in zip(names, kept)}
    chosen = quality.choose(scores)
    rows.append({"shape": s, "kind": runs[0][s]["kind"], "n": runs[0][s]["n_vertices"],
                 **{n: c["error"] for n, c in zip(names, kept)},
                 "pool": kept[names.index(chosen)]["error"], "chosen": chosen,
                 "oracle": min(c["error"] for c in kept)})
    if args.pairs:
        print(f"{s}: " + ", ".join(f"{n} {c['error']:.2f} ({c['distortion']:.3f})"
                                   for n, c in zip(names, kept)) + f" -> {chosen}")
print(f"| kind | pairs | {' | '.join(names)} | pool | oracle of the kept | pool kept |")
print("|---|---|" + "---|" * (len(names) + 3))
for kind in sorted({r["kind"] for r in rows}):
    rr = [r for r in rows if r["kind"] == kind]
    w = np.array([r["n"] for r in rr], float)

    def cell(key):
        v = np.array([r[key] for r in rr])
        return f"{w @ v / w.sum():.2f} / {v.mean():.2f}"

    counts = ", ".join(f"{n} {sum(r['chosen'] == n for r in rr)}" for n in names)
    print(f"| {kind} | {len(rr)} | " + " | ".join(cell(n) for n in names)
          + f" | **{cell('pool')}** | {cell('oracle')} | {counts} |")
