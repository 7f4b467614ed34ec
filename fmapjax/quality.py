"""How good is a point map, without ground truth: intrinsic scores and a chooser.

Used where several candidate maps exist for one pair (the learned and the axiomatic map in
`fmapjax.matching.match`) to keep the better one. Two failure modes, two scores:

- `orientation_share`: the share of shape 2's area whose triangles the map sends onto
  shape 1 with their orientation kept. A left–right flipped map (the symmetric flip that
  spectral maps of humans and animals are prone to) is nearly an isometry, so no distance
  criterion sees it, but it reverses orientation: its share is near 0, a right map's near 1.
  Assumes both meshes are consistently oriented (as scans and the benchmarks are).
- `geodesic_distortion`: the mean relative change of geodesic distances between sample
  points under the map. A map right on part of the shape and wrong on the rest (legs
  swapped, a limb sent to another) distorts distances between the parts.
- `fmap_orthogonality` (full shapes): how far the map's functional map in the first
  eigenfunctions is from orthogonal; 0 for an area-preserving bijection. A map that
  piles part of one shape onto another part moves area and is far from it.

- `rigid_residual` (full shapes): how far the map is from moving the surface rigidly; it
  grows with the pose change and with the map's mistakes. Frame-free, but it favours maps
  read from the coordinates (a learned map sends points near where they are, right or
  wrong), so it is read beside orthogonality, never alone.

`choose` keeps the candidate of lowest distortion (or, `by="orthogonality"`, of the
lowest orthogonality residual) among those that keep orientation; `by="dominance"`
(`fmapjax.matching`'s full-shape chooser) keeps the first-named unless another is lower
on both orthogonality and rigid residual.
Conventions: p2p_21 (n2,) 0-based, vertex of shape 1 for each vertex of shape 2.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from fmapjax.geodesics import distances
from fmapjax.mesh import Mesh, face_areas, farthest_vertices, vertex_weights


def vertex_normals(mesh: Mesh) -> np.ndarray:
    """(n, 3) area-weighted vertex normals (unnormalised: the sum of adjacent face normals ×
    twice their area)."""
    v, f = mesh.vertices, mesh.faces
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    out = np.zeros_like(v)
    for c in range(3):
        np.add.at(out, f[:, c], fn)
    return out


def orientation_share(p2p_21: np.ndarray, mesh1: Mesh, mesh2: Mesh) -> float:
    """Share (by area of mesh2) of mesh2's triangles that p2p_21 maps onto mesh1 with their
    orientation kept, among those it does not collapse: 1 for an orientation-preserving
    map, 0 for a reflection. A mapped triangle keeps its orientation when its normal (from
    the mapped corners, in mesh2's vertex order) points along mesh1's surface normal there."""
    p2p_21 = np.asarray(p2p_21, dtype=np.int64)
    corners = p2p_21[mesh2.faces]  # (m2, 3) vertices of mesh1
    v = mesh1.vertices
    normal = np.cross(v[corners[:, 1]] - v[corners[:, 0]], v[corners[:, 2]] - v[corners[:, 0]])
    surface = vertex_normals(mesh1)[corners].sum(1)
    sign = np.sign((normal * surface).sum(1))
    area = face_areas(mesh2.vertices, mesh2.faces)
    kept, reversed_ = area[sign > 0].sum(), area[sign < 0].sum()
    return float(kept / max(kept + reversed_, 1e-300))


def distortion_of(mesh1: Mesh, mesh2: Mesh, samples: int = 100):
    """`p2p_21 ↦ geodesic_distortion(p2p_21, mesh1, mesh2, samples)`, with mesh2's side (its
    samples and their geodesics) computed once: for scoring many maps of one pair."""
    a = farthest_vertices(mesh2, samples)
    d2 = distances(mesh2, a)[:, a]

    def distortion(p2p_21: np.ndarray) -> float:
        b = np.asarray(p2p_21, dtype=np.int64)[a]
        d1 = distances(mesh1, b)[:, b]
        linked = np.isfinite(d2) & np.isfinite(d1)
        return float(np.abs(d2 - d1)[linked].mean() / max(d2[linked].mean(), 1e-300))

    return distortion


def geodesic_distortion(p2p_21: np.ndarray, mesh1: Mesh, mesh2: Mesh,
                        samples: int = 100) -> float:
    """Mean over pairs of `samples` spread points of mesh2 of |d2(a, b) − d1(p(a), p(b))|,
    divided by the mean d2(a, b): 0 for an isometry, ~0.1–0.2 for a good map between two
    poses of a body, more for a map that sends parts of it to other parts. Meshes at the
    same scale (e.g. both unit area); Dijkstra geodesics from the samples only. Pairs in
    different pieces of a mesh (no path: a partial scan split by holes) do not count."""
    return distortion_of(mesh1, mesh2, samples)(p2p_21)


def fmap_orthogonality(p2p_21: np.ndarray, evecs1: np.ndarray, evecs_trans2: np.ndarray,
                       k: int = 20) -> float:
    """‖CᵀC − I‖²_F / k for C = Φ2⁺ Φ1[p2p_21] (k, k), the functional map of p2p_21 in the
    first k eigenfunctions: evecs1 (n1, ≥k) of shape 1, evecs_trans2 (≥k, n2) = Φ2ᵀ M2 of
    shape 2 (both unit area). 0 where the map preserves area; it grows as the map moves
    area (many vertices of shape 2 sent to a small part of shape 1)."""
    C = evecs_trans2[:k] @ evecs1[np.asarray(p2p_21, dtype=np.int64), :k]
    return float(np.sum((C.T @ C - np.eye(k)) ** 2) / k)


def rigid_residual(p2p_21: np.ndarray, mesh1: Mesh, mesh2: Mesh) -> float:
    """RMS distance, over mesh2's area, between mesh2's vertices moved by the best rigid
    motion (Kabsch, vertices weighted by their areas) and their images p2p_21 on mesh1:
    0 where the map moves mesh2 onto mesh1 rigidly, in any frame. Meshes at the same scale
    (e.g. both unit area)."""
    w = vertex_weights(mesh2)
    x, y = mesh2.vertices, mesh1.vertices[np.asarray(p2p_21, dtype=np.int64)]
    x, y = x - w @ x, y - w @ y
    U, _, Vt = np.linalg.svd((x * w[:, None]).T @ y)
    d = np.sign(np.linalg.det(U @ Vt))  # a rotation, never a reflection
    R = U @ np.diag([1.0, 1.0, d]) @ Vt  # x R ≈ y
    return float(np.sqrt(w @ ((x @ R - y) ** 2).sum(1)))


@dataclasses.dataclass(frozen=True)
class Score:
    """The chooser's reading of one candidate map: `orientation_share`, and any of
    `geodesic_distortion`, `fmap_orthogonality` and `rigid_residual` (None: not computed;
    `choose` reads what it is asked by)."""

    orientation: float
    distortion: float | None = None
    orthogonality: float | None = None
    rigidity: float | None = None

    @property
    def keeps_orientation(self) -> bool:
        return self.orientation >= 0.5


def scorer(mesh1: Mesh, mesh2: Mesh, samples: int = 100):
    """`p2p_21 ↦ score(p2p_21, mesh1, mesh2, samples)`, mesh2's geodesics computed once."""
    distortion = distortion_of(mesh1, mesh2, samples)
    return lambda p2p_21: Score(orientation_share(p2p_21, mesh1, mesh2), distortion(p2p_21))


def score(p2p_21: np.ndarray, mesh1: Mesh, mesh2: Mesh, samples: int = 100) -> Score:
    return scorer(mesh1, mesh2, samples)(p2p_21)


def choose(scores: dict[str, Score], by: str = "distortion") -> str:
    """The name of the chosen candidate among {name: `score` of its map p2p_21}, among the
    candidates that keep orientation (all if none does): the lowest `by` ('distortion' or
    'orthogonality', which every score must then hold), ties to the first named; or, by
    'dominance', the first of them unless others are lower on both orthogonality and
    rigidity, then the most orthogonal of those."""
    if by not in ("distortion", "orthogonality", "dominance"):
        raise ValueError(f"by={by!r}: use 'distortion', 'orthogonality' or 'dominance'")
    pool = [n for n in scores if scores[n].keeps_orientation] or list(scores)
    if by != "dominance":
        return min(pool, key=lambda n: getattr(scores[n], by))
    first = scores[pool[0]]
    better = [n for n in pool[1:] if scores[n].orthogonality < first.orthogonality
              and scores[n].rigidity < first.rigidity]
    return min(better, key=lambda n: scores[n].orthogonality) if better else pool[0]
