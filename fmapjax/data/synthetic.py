"""Generated shapes whose correspondences are known exactly.

Every shape is the image of the unit sphere under a known map, sampled at its own random
points and triangulated by the convex hull of those points on the sphere, so two shapes
never share connectivity (as in the remeshed benchmarks). The sphere point behind each
vertex (`params`) is its ground truth: two vertices correspond when their params coincide.

- `sphere`: the unit sphere itself.
- `limb`: an elongated, asymmetric, bumpy body of height 1 (the scale the network's radii
  expect), bent at a joint by `angle` degrees: near-isometric poses of one shape.
- `cut`: a partial version of any shape, with its map into the full shape.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial import ConvexHull, cKDTree

from fmapjax.mesh import Mesh, validate


@dataclasses.dataclass(frozen=True, eq=False)
class Generated:
    """A generated mesh and the sphere point (n, 3) behind each of its vertices."""

    mesh: Mesh
    params: np.ndarray


def sphere_points(n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) near-uniform points on the unit sphere: a jittered, randomly turned Fibonacci
    lattice, so each seed gives another triangulation."""
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    theta = np.pi * (1 + 5 ** 0.5) * i
    p = np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], 1)
    p = p + rng.normal(scale=0.15 * np.sqrt(4 * np.pi / n), size=p.shape)
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return p @ q


def sphere_faces(points: np.ndarray) -> np.ndarray:
    """(m, 3) outward-oriented triangulation of points on the unit sphere."""
    faces = ConvexHull(points).simplices.astype(np.int64)
    v = points[faces]
    normal = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    flip = (normal * v.mean(1)).sum(1) < 0
    faces[flip] = faces[flip][:, [0, 2, 1]]
    return faces


def sphere(n: int = 2000, seed: int = 0) -> Generated:
    """The unit sphere with `n` vertices."""
    p = sphere_points(n, np.random.default_rng(seed))
    return Generated(validate(p, sphere_faces(p), name=f"sphere(n={n}, seed={seed})"), p)


# Bumps (centre direction, height, width) that break every symmetry of the ellipsoid:
# a "head" knob, a "heel", a "knee" on one side, a ridge on the back.
_BUMPS = (
    ((0.0, 1.0, 0.0), 0.6, 0.3),
    ((0.0, -0.8, 0.6), 0.8, 0.25),
    ((0.8, -0.1, 0.6), 0.6, 0.25),
    ((-0.6, 0.5, -0.6), 0.4, 0.3),
    ((-0.5, -0.6, -0.6), 0.3, 0.2),
)
_AXES = np.array([0.2, 0.5, 0.1])  # semi-axes: height 1 along +y
_JOINT_Y = 0.0


def limb_rest(params: np.ndarray) -> np.ndarray:
    """(n, 3) rest-pose position of the sphere points `params` on the limb."""
    r = 1.0 / np.sqrt(((params / _AXES) ** 2).sum(1))
    bump = np.zeros(len(params))
    for centre, height, width in _BUMPS:
        c = np.asarray(centre) / np.linalg.norm(centre)
        bump += height * np.exp(-((params - c) ** 2).sum(1) / width ** 2)
    return params * (r * (1 + bump))[:, None]


def bend(x: np.ndarray, angle: float, width: float = 0.08) -> np.ndarray:
    """Bend the part above the joint (y > 0) about the z axis by `angle` degrees, blended
    smoothly over |y| < width: near-isometric away from the joint."""
    t = np.clip((x[:, 1] - _JOINT_Y) / (2 * width) + 0.5, 0.0, 1.0)
    a = np.deg2rad(angle) * t * t * (3 - 2 * t)
    c, s = np.cos(a), np.sin(a)
    px, py = x[:, 0], x[:, 1] - _JOINT_Y
    return np.stack([c * px - s * py, s * px + c * py + _JOINT_Y, x[:, 2]], 1)


def anisotropic_sphere_points(n: int, density: float, rng: np.random.Generator) -> np.ndarray:
    """(about n, 3) points on the unit sphere whose density grows smoothly from the −x side
    to the +x side, where it is `density` times higher (1: `sphere_points`)."""
    if density == 1.0:
        return sphere_points(n, rng)
    p = sphere_points(int(n * 2 * density / (1 + density)), rng)
    keep = rng.random(len(p)) < (1 + (density - 1) * (p[:, 0] + 1) / 2) / density
    return p[keep]


def limb(n: int = 2000, angle: float = 0.0, seed: int = 0, density: float = 1.0) -> Generated:
    """The limb with about `n` vertices, bent by `angle` degrees at its joint; `density`:
    how many times denser its triangulation is on one side than on the other (as in an
    anisotropic remeshing; 1: near-uniform, exactly `n` vertices)."""
    p = anisotropic_sphere_points(n, density, np.random.default_rng(seed))
    v = bend(limb_rest(p), angle)
    return Generated(validate(v, sphere_faces(p), name=f"limb(n={n}, angle={angle}, "
                                                       f"seed={seed}, density={density})"), p)


def ground_truth_p2p(shape1: Generated, shape2: Generated) -> np.ndarray:
    """(n2,) p2p_21: for each vertex of shape 2, the vertex of shape 1 nearest in params."""
    return cKDTree(shape1.params).query(shape2.params)[1].astype(np.int64)


def cut(shape: Generated, normal=(0.0, 1.0, 0.0), offset: float = 0.3) -> Generated:
    """Remove the part of `shape` whose rest-pose sphere points satisfy params·normal >
    offset. The result's `mesh.kept` (n_partial,) is its map into `shape`'s vertices."""
    keep = shape.params @ np.asarray(normal, dtype=np.float64) <= offset
    faces = shape.mesh.faces[keep[shape.mesh.faces].all(1)]
    mesh = validate(shape.mesh.vertices, faces, name=f"cut({shape.mesh.name})")
    return Generated(mesh, shape.params[mesh.kept])


def write_dataset(folder, n_shapes: int = 6, n_vertices: int = 1200, n_test: int = 2,
                  n_reference: int = 500, seed: int = 0) -> list[str]:
    """Write limbs in several poses as a dataset folder in the benchmarks' format:
    off/NAME.off, corres/NAME.vts (1-based vertex nearest to each of `n_reference` shared
    sphere points), train.txt and test.txt. Returns the shape names."""
    from pathlib import Path

    from fmapjax.mesh import write_mesh

    folder = Path(folder)
    (folder / "off").mkdir(parents=True, exist_ok=True)
    (folder / "corres").mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    reference = sphere_points(n_reference, rng)
    names = []
    for i in range(n_shapes):
        shape = limb(n_vertices + 37 * i, angle=float(rng.uniform(-60, 60)), seed=seed + 100 + i)
        name = f"limb_{i:03d}"
        write_mesh(folder / "off" / f"{name}.off", shape.mesh)
        vts = cKDTree(shape.params).query(reference)[1] + 1
        np.savetxt(folder / "corres" / f"{name}.vts", vts, fmt="%d")
        names.append(name)
    (folder / "train.txt").write_text("\n".join(names[: n_shapes - n_test]) + "\n")
    (folder / "test.txt").write_text("\n".join(names[n_shapes - n_test:]) + "\n")
    return names
