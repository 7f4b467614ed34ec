"""Would the learned map's orthogonality find TGT's frame where the CLI's chain misses it?
(issue 23: SCAPE_a's kneeling `mesh070`, whose axiomatic maps are wrong, so the agreement
check, which trusts them, cannot turn it.)

    python benchmarks/yaw_orthogonality.py DATASET SPLIT PAIRS OUT.json
                                           [--yaws 0 30 60 90 270 300 330]

For seeded pairs of SPLIT, the default `fmapjax.match` (the CLI's path) gives the frames;
then TGT is turned about up by each yaw from its frame, and the shipped model's refined
map is made there (features, solve, ZoomOut over every vertex). Per yaw: the learned
energy against SRC (`align.learned_energies`), the map's orthogonality and orientation
share (`quality`: what the chooser reads) and, to score only, its mean geodesic error ×100.
Prints each pair with the yaw the lowest energy and the lowest orthogonality (among the
maps keeping orientation) would pick; writes every value to OUT.json.
"""
import argparse
import json
import sys
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
import common  # noqa: E402

ap = argparse.ArgumentParser()
ap.add_argument("dataset")
ap.add_argument("split", choices=["train", "test"])
ap.add_argument("pairs", type=int)
ap.add_argument("out")
ap.add_argument("--yaws", type=float, nargs="+", default=[0, 30, 60, 90, 270, 300, 330])
ap.add_argument("--seed", type=int, default=0)
args = ap.parse_args()
warnings.simplefilter("ignore")

import numpy as np  # noqa: E402

import fmapjax  # noqa: E402
from fmapjax import align, evaluate, frames, geodesics, matching, mesh as M, quality  # noqa: E402
from fmapjax import model as Mdl  # noqa: E402
from fmapjax.data import datasets as D  # noqa: E402

root, cache = common.data_root(), common.cache_dir()
names = D.shape_names(args.dataset, args.split, root)
every = [(a, b) for k, a in enumerate(names) for b in names[k + 1:]]
rng = np.random.default_rng(args.seed)
chosen = [every[k] for k in sorted(rng.choice(len(every), min(args.pairs, len(every)),
                                              replace=False))]
model = Mdl.load()
yaws = np.asarray(args.yaws)
print(f"benchmarks/yaw_orthogonality.py {' '.join(sys.argv[1:])}; {common.machine()}")
rows = []
for a, b in chosen:
    src, tgt = D.load_shape(args.dataset, a, root), D.load_shape(args.dataset, b, root)
    v1, v2 = (D.load_vts(args.dataset, n, m.n_vertices, root) for n, m in ((a, src), (b, tgt)))
    dist1 = geodesics.source_rows(M.normalise(src), v1)
    r = fmapjax.match(src, tgt, cache_dir=cache)
    err_cli = evaluate.geodesic_errors(r.p2p_21, v1, v2, dist1, 1.0).mean()
    rots = [M.rotation_matrix("y", float(y)) @ r.alignment_tgt.rotation for y in yaws]
    energy = align.learned_energies(tgt, rots, [("SRC", src, r.alignment_src)], model,
                                    cache_dir=cache)[:, 0]
    s1 = model.prepare("SRC", src, r.alignment_src, cache)
    f1 = model.features(s1)
    err, orth, orient = [], [], []
    for R in rots:
        s2 = model.prepare("TGT", tgt, frames.Alignment(R, 1.0, ""), cache)
        _, _, refined = model.match(s1, s2, feats=(f1, None))
        err.append(float(evaluate.geodesic_errors(matching.to_file_indices(refined, src, tgt),
                                                  v1, v2, dist1, 1.0).mean()))
        orth.append(float(quality.fmap_orthogonality(refined, s1.evecs, s2.evecs_trans)))
        orient.append(float(quality.orientation_share(refined, s1.mesh, s2.mesh)))
    keeps = [k for k in range(len(yaws)) if orient[k] >= 0.5] or [0]
    j = min(keeps, key=lambda k: orth[k])
    i = int(np.argmin(energy))
    rows.append(dict(pair=f"{a}->{b}", method=r.method, confidence=r.alignment_tgt.confidence,
                     frame=r.alignment_tgt.method, err_cli=float(err_cli), yaws=yaws.tolist(),
                     energy=energy.tolist(), err=err, orth=orth, orient=orient))
    print(f"{a} -> {b}: CLI {err_cli:.2f} ({r.method}); learned at yaw 0 {err[0]:.2f}; "
          f"lowest energy at {yaws[i]:+.0f}: {err[i]:.2f}; lowest orthogonality at "
          f"{yaws[j]:+.0f}: {err[j]:.2f} (yaw 0's / its {orth[0] / orth[j]:.2f}); "
          f"best {yaws[int(np.argmin(err))]:+.0f}: {min(err):.2f}", flush=True)
    Path(args.out).write_text(json.dumps(rows))
