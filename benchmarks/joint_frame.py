"""Does the shipped model need the common frame, or only two shapes in the same frame?

Each pair is aligned by the shipped alignment files, then both shapes are turned together:
not at all, a half turn about up (+y), or upside down (a half turn about +x). For each
setting: the unsupervised energy E1 + E2 + E3 of the pair and the map's mean geodesic error
(before ZoomOut, default inference). Ground truth is read only to score.

    python benchmarks/joint_frame.py
"""
import sys
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
import common  # noqa: E402

common.pin_threads(2)
warnings.simplefilter("ignore")

import numpy as np  # noqa: E402

from fmapjax import align, evaluate, geodesics, pretrained  # noqa: E402
from fmapjax.data import datasets as D  # noqa: E402
from fmapjax.data.prepare import alignment_file, prepare_shape, turned  # noqa: E402
from fmapjax.pipeline import fmap_energy, match_projections, sampled_projection  # noqa: E402

PAIRS = {"FAUST_r": [(80, 81), (82, 95), (84, 88), (90, 97), (91, 99), (85, 93)],
         "SCAPE_a": [(62, 63), (64, 66), (65, 68), (52, 57), (60, 61), (67, 69)]}
TURNS = {"as aligned": np.eye(3), "half turn about up": align.HALF_TURN,
         "upside down": np.diag([1.0, -1.0, -1.0])}
root = common.data_root()
params, cfg = pretrained.load()
k = cfg.data.k


def energy_and_error(s1, s2, vts1, vts2, dist1):
    A, B = (sampled_projection(cfg.net, params, s, k) for s in (s1, s2))
    p2p_21 = match_projections(A, s1, B, s2, cfg.eval.mask, cfg.eval.alpha)[1]
    energy = fmap_energy(A, s1, B, s2, cfg.eval.mask, cfg.eval.alpha)
    return energy, evaluate.geodesic_errors(np.asarray(p2p_21), vts1, vts2, dist1, 1.0).mean()


print(f"shipped model, {common.machine()}; mean over the pairs of energy / error")
print("| dataset (pairs) | " + " | ".join(TURNS) + " |\n" + "|---" * (len(TURNS) + 1) + "|")
for ds, pairs in PAIRS.items():
    table = align.load_alignments(alignment_file(ds))
    fmt = "tr_reg_{:03d}" if ds == "FAUST_r" else "mesh{:03d}"
    rows = []
    for i, j in pairs:
        n1, n2 = fmt.format(i), fmt.format(j)
        m1, m2 = D.load_shape(ds, n1, root), D.load_shape(ds, n2, root)
        s1, s2 = (prepare_shape(n, m, table[n], cfg.data) for n, m in ((n1, m1), (n2, m2)))
        vts1, vts2 = D.load_vts(ds, n1, m1.n_vertices, root), D.load_vts(ds, n2, m2.n_vertices, root)
        dist1 = geodesics.distance_matrix(s1.mesh)
        rows.append([energy_and_error(turned(s1, R), turned(s2, R), vts1, vts2, dist1)
                     for R in TURNS.values()])
    mean = np.array(rows).mean(0)
    print(f"| {ds} ({len(pairs)}) | " + " | ".join(f"{e:.1f} / {err:.2f}" for e, err in mean) + " |",
          flush=True)
