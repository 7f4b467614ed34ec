"""The issue's test-time search, read against the ground truth: a SCAPE_a shape turned about
up in 15° steps from its shipped alignment, each turn scored against the shape's 5
learned-consensus partners (`align.confident_partners`) by the two criteria the issue
names, with the shipped model.

    python benchmarks/yaw_sweep.py mesh059 [mesh060 ...]

- energy: the mean unsupervised energy E1 + E2 + E3 of the learned maps
  (`pipeline.fmap_energy`, the inference solve), as `align.learned_energies` scores;
- residual: the mean relative descriptor residual ‖C A − B‖² / ‖B‖² of the lstsq fmap.
The ground truth (Kabsch against `mesh052` on the .vts points, as `benchmarks/alignment.py`
measures) is read only to print each turn's angular error.
"""
import sys
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
import common  # noqa: E402

warnings.simplefilter("ignore")

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from fmapjax import align, fmap, pretrained  # noqa: E402
from fmapjax.data import datasets as D  # noqa: E402
from fmapjax.data.prepare import alignment_file, prepare_shape, turned  # noqa: E402
from fmapjax.mesh import rotation_matrix  # noqa: E402
from fmapjax.pipeline import fmap_energy, sampled_projection  # noqa: E402

root = common.data_root()
stored = align.load_alignments(alignment_file("SCAPE_a"))
params, cfg = pretrained.load()
k = cfg.data.k
meshes = {s: D.load_shape("SCAPE_a", s, root) for s in D.shape_names("SCAPE_a", root=root)}
ref = "mesh052"
ref_points = align.apply(meshes[ref], stored[ref]).vertices[
    D.load_vts("SCAPE_a", ref, meshes[ref].n_vertices, root)]
print(f"SCAPE_a yaw sweep, shipped model; {common.machine()}")
for name in sys.argv[1:]:
    partners = [prepare_shape(p, meshes[p], stored[p], cfg.data)
                for p in align.confident_partners(stored, name, 5)]
    A_partners = [sampled_projection(cfg.net, params, p, k) for p in partners]
    start = prepare_shape(name, meshes[name], stored[name], cfg.data)
    vts = D.load_vts("SCAPE_a", name, meshes[name].n_vertices, root)
    rows = []
    for yaw in range(-180, 180, 15):
        R = rotation_matrix("y", yaw)
        shape = turned(start, R)
        A = sampled_projection(cfg.net, params, shape, k)
        energy = np.mean([fmap_energy(A, shape, B, p, cfg.eval.mask, cfg.eval.alpha)
                          for B, p in zip(A_partners, partners)])
        residual = np.mean([float(jnp.sum((fmap.solve(A, B) @ A - B) ** 2) / jnp.sum(B ** 2))
                            for B in A_partners])
        moved = align.apply(meshes[name], align.Alignment(R @ stored[name].rotation, 1.0, ""))
        error = align.rotation_angle(align.kabsch(moved.vertices[vts], ref_points))
        rows.append((yaw, error, energy, residual))
    rows = np.array(rows)
    print(f"\n{name}: | yaw | error vs ground truth | energy | residual |\n|---|---|---|---|")
    for yaw, error, energy, residual in rows:
        print(f"| {yaw:+.0f} | {error:.1f} | {energy:.2f} | {residual:.2e} |")
    for label, col in (("energy", 2), ("residual", 3)):
        i = int(rows[:, col].argmin())
        print(f"{name}: lowest {label} at yaw {rows[i, 0]:+.0f}, {rows[i, 1]:.1f} deg from the "
              f"ground truth (stored: {rows[rows[:, 0] == 0, 1][0]:.1f}; best turn "
              f"{rows[rows[:, 1].argmin(), 0]:+.0f}, {rows[:, 1].min():.1f})")
