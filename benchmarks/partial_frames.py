"""The partial model's frame search (`pipeline.search_partial_frame`), candidate by
candidate: for every SHREC'16 partial shape of a split, the error after rank-aware ZoomOut
and the geodesic distortion of the map from each turn of PARTIAL's network input
(`PartialFrame.candidates`), and what the search keeps (the least distorted) against the
input as given and the best candidate (an oracle that reads the ground truth).

    python benchmarks/partial_frames.py [--split val] [--angles 30 60] [--checkpoint MODEL]
        [--json runs/partial_frames_val.json]

Errors as `fmapjax eval` scores a partial model (`evaluate.partial_errors`), × 100.
"""
import argparse
import json
import sys
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
import common  # noqa: E402

ap = argparse.ArgumentParser()
ap.add_argument("--split", default="val")
ap.add_argument("--angles", type=float, nargs="+", default=[30.0, 60.0])
ap.add_argument("--checkpoint", default=None, help="default: the shipped partial model")
ap.add_argument("--json", default=None, help="write every candidate's figures here")
args = ap.parse_args()
warnings.simplefilter("ignore")

from fmapjax import evaluate, geodesics, matching  # noqa: E402
from fmapjax.data import datasets, prepare  # noqa: E402
from fmapjax.frames import rotation_angle  # noqa: E402
from fmapjax.mesh import area  # noqa: E402
from fmapjax.pipeline import frame_candidates  # noqa: E402

root, cache = common.data_root(), common.cache_dir()
model = matching.resolve_partial_model(args.checkpoint).with_eval(frame_angles=tuple(args.angles))
cfg = model.config
p = cfg.partial
pairs = prepare.prepare_shrec16(cfg.inference_data(), p.kinds, args.split, p.seed, p.test_share,
                                p.val_share, p.rank_cap, root, cache, rank_k=cfg.data.k)
print(f"benchmarks/partial_frames.py {' '.join(sys.argv[1:])}; {common.machine()}; "
      f"{len(frame_candidates(args.angles))} candidates")
print("| partial shape | as given | kept (its turn) | best candidate |\n|---|---|---|---|")
nulls, rows = {}, []
for pair in pairs:
    name, cls = pair.partial.name, datasets.shrec16_class(pair.partial.name)
    if cls not in nulls:
        null = datasets.load_shrec16(f"null_{cls}", root)
        nulls[cls] = (null, geodesics.distance_matrix(null, cache_dir=cache),
                      np.sqrt(area(null)), model.features(pair.full))
    null, dist, sqrt_area, feats_full = nulls[cls]
    gt = datasets.load_baryc(name, pair.partial.mesh.n_vertices, null, root)
    frame = model.match_partial(pair, feats_full=feats_full)[3]
    cands = [{"degrees": round(rotation_angle(R), 2), "distortion": s.distortion,
              "orientation": s.orientation,
              "error": float(evaluate.partial_errors(p2p, *gt, null.faces, dist, sqrt_area).mean())}
             for R, p2p, s in frame.candidates]
    kept = frame.kept
    rows.append({"shape": name, "kind": name.split("_")[0], "n_vertices": pair.partial.mesh.n_vertices,
                 "kept": kept, "candidates": cands})
    best = min(c["error"] for c in cands)
    print(f"| {name} | {cands[0]['error']:.2f} | {cands[kept]['error']:.2f} "
          f"({cands[kept]['degrees']:g}°) | {best:.2f} |", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
for kind in ("cuts", "holes"):
    rr = [r for r in rows if r["kind"] == kind]
    if not rr:
        continue
    w = np.array([r["n_vertices"] for r in rr], float)
    cols = {"as given": [r["candidates"][0]["error"] for r in rr],
            "kept": [r["candidates"][r["kept"]]["error"] for r in rr],
            "best candidate": [min(c["error"] for c in r["candidates"]) for r in rr]}
    print(f"{kind} ({len(rr)} pairs), mean over vertices / of per-pair means: " + "; ".join(
        f"{k} {np.dot(w, v) / w.sum():.2f} / {np.mean(v):.2f}" for k, v in cols.items()))
