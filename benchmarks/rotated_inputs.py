"""The default `fmapjax.match` on seeded test pairs as stored and with both meshes turned by
seeded random rotations: are the maps the same, and what do they score? The README
promises meshes "in any frame"; the chain (automatic alignment) is what has to hold.
Ground truth is read only to score: mean geodesic error ×100 on unit-area SRC, after
ZoomOut.

    python benchmarks/rotated_inputs.py [--faust 8] [--scape 6] [--seed 0]
"""
import argparse
import dataclasses
import sys
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
import common  # noqa: E402

ap = argparse.ArgumentParser()
ap.add_argument("--faust", type=int, default=8, help="FAUST_r test pairs")
ap.add_argument("--scape", type=int, default=6, help="SCAPE_a test pairs")
ap.add_argument("--seed", type=int, default=0)
args = ap.parse_args()
warnings.simplefilter("ignore")

import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

import fmapjax  # noqa: E402
from fmapjax import evaluate, geodesics, mesh as M  # noqa: E402
from fmapjax.data import datasets as D  # noqa: E402

root, cache = common.data_root(), common.cache_dir()
rng = np.random.default_rng(args.seed)


def pairs(dataset: str, count: int) -> list[tuple[str, str]]:
    names = D.shape_names(dataset, "test", root)
    every = [(a, b) for k, a in enumerate(names) for b in names[k + 1:]]
    return [every[k] for k in sorted(rng.choice(len(every), count, replace=False))]


def turned(mesh: M.Mesh, R: np.ndarray) -> M.Mesh:
    return dataclasses.replace(mesh, vertices=mesh.vertices @ R.T)


print(f"benchmarks/rotated_inputs.py {' '.join(sys.argv[1:])}; {common.machine()}")
print("| pair | as stored | turned | same map |\n|---|---|---|---|")
for dataset, count in (("FAUST_r", args.faust), ("SCAPE_a", args.scape)):
    errors = []
    for a, b in pairs(dataset, count):
        src, tgt = D.load_shape(dataset, a, root), D.load_shape(dataset, b, root)
        v1, v2 = (D.load_vts(dataset, n, m.n_vertices, root) for n, m in ((a, src), (b, tgt)))
        dist1 = geodesics.source_rows(M.normalise(src), v1)
        R1, R2 = Rotation.random(2, random_state=rng.integers(2 ** 31)).as_matrix()
        maps = [fmapjax.match(s, t, cache_dir=cache).p2p_21
                for s, t in ((src, tgt), (turned(src, R1), turned(tgt, R2)))]
        e = [evaluate.geodesic_errors(p, v1, v2, dist1, 1.0).mean() for p in maps]
        errors.append(e)
        print(f"| {dataset} {a} → {b} | {e[0]:.2f} | {e[1]:.2f} | "
              f"{'yes' if np.array_equal(*maps) else f'{(maps[0] == maps[1]).mean():.1%} equal'} |",
              flush=True)
    e = np.array(errors)
    print(f"{dataset}: {len(e)} pairs, mean {e[:, 0].mean():.3f} as stored, "
          f"{e[:, 1].mean():.3f} turned")
