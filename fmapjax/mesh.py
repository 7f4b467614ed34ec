"""Triangle meshes: an immutable type, validated file I/O, normalisation, rigid transforms.

Everything here is NumPy (float64 geometry). File I/O goes through libigl and is the only
side effect; every other function returns a new `Mesh`.
"""

from __future__ import annotations

import collections
import dataclasses
import hashlib
import os
import warnings
from pathlib import Path

import numpy as np

from fmapjax.errors import MeshError

SUPPORTED_SUFFIXES = (".off", ".obj", ".ply")


@dataclasses.dataclass(frozen=True, eq=False)
class Mesh:
    """A triangle mesh.

    Attributes:
      vertices: (n, 3) float64 positions.
      faces: (m, 3) int64, 0-based vertex indices.
      name: where the mesh came from (a file path or a generator's name), used in errors.
      kept: (n,) int64, row of each vertex in the source file (after unreferenced vertices
        were dropped, coincident ones welded into their first row, or other pieces left out:
        `validate`, `one_piece`), or None when the rows are the file's own. Outputs that
        promise "one line per vertex of the file" use it to map back.
      file_vertices: (N, 3) positions of every row of the source file, as read, when
        `kept` is not None (else None): where the left-out rows lie, so they can take the
        match of their nearest kept vertex without reading the file again.
    """

    vertices: np.ndarray
    faces: np.ndarray
    name: str = ""
    kept: np.ndarray | None = None
    file_vertices: np.ndarray | None = None

    @property
    def n_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    def replace(self, **changes) -> "Mesh":
        return dataclasses.replace(self, **changes)


# --------------------------------------------------------------------------------------
# Geometry helpers


def face_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(m,) area of each triangle."""
    e1 = vertices[faces[:, 1]] - vertices[faces[:, 0]]
    e2 = vertices[faces[:, 2]] - vertices[faces[:, 0]]
    return 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1)


def edge_lengths(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(m, 3) length of each triangle's edges (j, j + 1), j = 0, 1, 2; every interior edge
    counted once per face it bounds."""
    return np.linalg.norm(vertices[faces] - vertices[np.roll(faces, -1, axis=1)], axis=2)


def area(mesh: Mesh) -> float:
    """Total surface area."""
    return float(face_areas(mesh.vertices, mesh.faces).sum())


def surface_barycentric(vertices: np.ndarray, faces: np.ndarray, count: int,
                        rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(face (count,), bary (count, 3)): points drawn uniformly by area on the triangles
    (vertices (n, 3), faces (m, 3)), as a face by its area and a uniform point in it; the
    point is bary @ vertices[faces[face]]. The same points for the same surface however
    finely it is triangulated, in distribution."""
    fa = face_areas(vertices, faces)
    face = rng.choice(len(faces), count, p=fa / fa.sum())
    u, v = rng.random(count), rng.random(count)
    flip = u + v > 1  # fold the unit square onto the triangle
    u, v = np.where(flip, 1 - u, u), np.where(flip, 1 - v, v)
    return face, np.stack([1 - u - v, u, v], axis=1)


def sample_surface(vertices: np.ndarray, faces: np.ndarray, count: int,
                   rng: np.random.Generator) -> np.ndarray:
    """(count, 3) points drawn uniformly by area on the triangles (`surface_barycentric`)."""
    face, bary = surface_barycentric(vertices, faces, count, rng)
    return np.einsum("pc,pcd->pd", bary, vertices[faces[face]])


def vertex_weights(mesh: Mesh) -> np.ndarray:
    """(n,) lumped (barycentric) vertex areas, summing to 1."""
    w = np.zeros(mesh.n_vertices)
    np.add.at(w, mesh.faces.ravel(), np.repeat(face_areas(mesh.vertices, mesh.faces) / 3, 3))
    return w / w.sum()


def farthest_vertices(mesh: Mesh, count: int, start: int = 0) -> np.ndarray:
    """(count,) vertex indices spread over the surface: farthest-point sampling in the
    embedding, from vertex `start`."""
    count = max(1, min(count, mesh.n_vertices))
    # coordinate columns and preallocated buffers: 7x faster than ((x - p) ** 2).sum(1)
    # for 1000 samples of 5000 vertices, the same sums in the same order
    x, y, z = np.ascontiguousarray(np.asarray(mesh.vertices, dtype=np.float64).T)
    idx = np.empty(count, dtype=np.int64)
    idx[0] = start
    dist = np.full(len(x), np.inf)
    d, t = np.empty_like(dist), np.empty_like(dist)
    for j in range(1, count):
        i = idx[j - 1]
        np.subtract(x, x[i], out=d)
        np.multiply(d, d, out=d)
        for c in (y, z):
            np.subtract(c, c[i], out=t)
            np.multiply(t, t, out=t)
            np.add(d, t, out=d)
        np.minimum(dist, d, out=dist)
        idx[j] = dist.argmax()
    return idx


def spread_samples(mesh: Mesh, count: int) -> tuple[np.ndarray, np.ndarray]:
    """(idx (m,), owner (n,)): m = min(count, n) vertices spread over the surface
    (`farthest_vertices`) and, for every vertex, the position in idx of the sample nearest
    it (the samples' cells). The same for any rigid turn, mirror image or scaling of the
    mesh, so the last few meshes' samples are kept in memory under `_rigid_key` and a
    turned copy reads them (read-only arrays); fewer samples are the first of more, as
    farthest-point sampling is greedy."""
    from scipy.spatial import cKDTree

    rkey = _rigid_key(mesh)
    kept = _SPREAD.pop(rkey, {})
    m = max(1, min(count, mesh.n_vertices))
    if len(kept.get("idx", ())) < m:
        kept = {"idx": farthest_vertices(mesh, m)}
    idx = kept["idx"][:m]
    if m not in kept:
        kept[m] = cKDTree(mesh.vertices[idx]).query(mesh.vertices)[1]
    for a in (idx, kept[m]):
        a.flags.writeable = False
    _SPREAD[rkey] = kept
    while len(_SPREAD) > SPREAD_KEPT:
        _SPREAD.popitem(last=False)
    return idx, kept[m]


# A match samples each of its two meshes 4 times, turned and scaled (ZoomOut of both
# candidates, the frame refit, the agreement check): ~0.06 s each on 5000 vertices.
SPREAD_KEPT = 8
_SPREAD: collections.OrderedDict[str, dict] = collections.OrderedDict()


def _rigid_key(mesh: Mesh) -> str:
    """Digest of `mesh` up to a rigid motion, a mirror image and a scale: its faces, and
    its edge lengths and second moments relative to the mean edge length, read to ~1e-6
    (a turn's rounding moves them by ~1e-13, so it seldom crosses a step, and a crossing
    only misses the memo). The moments tell apart an isometric fold of an open mesh."""
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.ascontiguousarray(mesh.faces, dtype=np.int64)
    lengths = edge_lengths(v, f)
    scale = float(lengths.mean()) or 1.0
    c = (v - v.mean(axis=0)) / scale
    moments = np.linalg.eigvalsh(c.T @ c / len(v))
    h = hashlib.blake2b(f.tobytes(), digest_size=16)
    for x in (lengths / scale, moments):
        h.update(np.round(x * 2.0 ** 20).astype(np.int64).tobytes())
    return f"{mesh.n_vertices}:{h.hexdigest()}"


def edges(faces: np.ndarray) -> np.ndarray:
    """(3m, 2) directed half-edges (i, j) of every face, in face order."""
    return np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]], axis=0)


def nonmanifold_edge_count(faces: np.ndarray) -> int:
    """Number of undirected edges shared by more than two faces."""
    e = np.sort(edges(faces), axis=1)
    # one int64 key per edge: a 1-D unique is ~10x faster than unique rows (axis=0)
    _, counts = np.unique(e[:, 0] * (int(faces.max()) + 1) + e[:, 1], return_counts=True)
    return int((counts > 2).sum())


def weld(mesh: Mesh) -> tuple[Mesh, int]:
    """(`mesh` with vertices at exactly the same position merged into their first row,
    number merged). `kept` maps each row to that first row of the file (composed with
    `mesh.kept`). `mesh` itself when no two vertices coincide.

    Why: files converted from STL store every triangle with its own three corners, a
    "soup" that is as many components as triangles to the Laplacian."""
    _, first, inverse = np.unique(mesh.vertices, axis=0, return_index=True,
                                  return_inverse=True)
    merged = mesh.n_vertices - len(first)
    if merged == 0:
        return mesh, 0
    order = np.argsort(first)  # keep the rows in file order
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    rows = first[order]
    faces = rank[inverse.ravel()][mesh.faces]
    return _keep_rows(mesh, rows, faces), merged


def _keep_rows(mesh: Mesh, rows: np.ndarray, faces: np.ndarray) -> Mesh:
    """`mesh` reduced to its vertices `rows` with new `faces`; `kept` and `file_vertices`
    still lead back to the file's rows."""
    if mesh.kept is None:
        kept, file_vertices = rows, mesh.vertices
    else:
        kept, file_vertices = mesh.kept[rows], mesh.file_vertices
    return mesh.replace(vertices=mesh.vertices[rows], faces=faces, kept=kept,
                        file_vertices=file_vertices)


def components(mesh: Mesh) -> np.ndarray:
    """(n,) int64 label of each vertex's connected component (vertices joined by edges)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    e = edges(mesh.faces)
    n = mesh.n_vertices
    graph = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    return connected_components(graph, directed=False)[1].astype(np.int64)


def _component_areas(mesh: Mesh) -> tuple[np.ndarray, np.ndarray]:
    """((n,) component label of each vertex, (count,) area of each component)."""
    label = components(mesh)
    per = np.bincount(label[mesh.faces[:, 0]], weights=face_areas(mesh.vertices, mesh.faces),
                      minlength=int(label.max()) + 1)
    return label, per


def _keep_vertices(mesh: Mesh, keep: np.ndarray) -> Mesh:
    """`mesh` restricted to whole components: the vertices where `keep` (n,) is True."""
    rows = np.flatnonzero(keep)
    remap = np.full(mesh.n_vertices, -1, dtype=np.int64)
    remap[rows] = np.arange(rows.size)
    faces = remap[mesh.faces[keep[mesh.faces[:, 0]]]]
    return _keep_rows(mesh, rows, faces)


def largest_component(mesh: Mesh) -> tuple[Mesh, int]:
    """(the connected component of largest area, number of components). The component's
    `kept` maps its rows to the rows of `mesh`'s file (composed with `mesh.kept`), so
    outputs promising a line per file vertex still map back; its vertices keep their
    order. `mesh` itself when it is connected.

    Why: a scan's floating debris, even a few faces, adds zero eigenvalues and eigenvectors
    supported on the debris alone, so a spectral map of the whole file is wrong everywhere.
    """
    label, per = _component_areas(mesh)
    if len(per) == 1:
        return mesh, 1
    return _keep_vertices(mesh, label == int(per.argmax())), len(per)


def pieces_above(mesh: Mesh, min_area: float) -> tuple[Mesh, int, int]:
    """(`mesh` without its connected components of area below `min_area`, pieces kept,
    pieces left out), `kept` leading back to the file's rows as in `largest_component`.
    A partial scan may be in several true pieces (holes can split a shape); its debris
    still has to go, for the reason `largest_component` gives."""
    label, per = _component_areas(mesh)
    big = per >= min_area
    if big.all():
        return mesh, len(per), 0
    return _keep_vertices(mesh, big[label]), int(big.sum()), int((~big).sum())


def one_piece(mesh: Mesh) -> tuple[Mesh, str, int]:
    """(`mesh` as the spectral pipeline needs it, a note of what was done or '', number
    of vertices left out). A mesh in several pieces first has its coincident vertices
    merged (`weld`: a triangle soup), then keeps its piece of largest area
    (`largest_component`: a scan's debris). `kept` maps the rows back to the file's. A
    connected mesh is returned as it is."""
    part, count = largest_component(mesh)
    if count == 1:
        return mesh, "", 0
    notes = []
    welded, merged = weld(mesh)
    if merged:
        what = "vertex that repeats" if merged == 1 else "vertices that repeat"
        notes.append(f"{count} pieces as stored; merged {merged} {what} another's position")
        mesh = welded
        part, count = largest_component(mesh)
    if count > 1:
        notes.append(f"{count} connected components; kept the largest ({part.n_vertices} "
                     f"of {mesh.n_vertices} vertices, {area(part) / area(mesh):.1%} of the area)")
    return part, "; ".join(notes), mesh.n_vertices - part.n_vertices


# --------------------------------------------------------------------------------------
# Validation and I/O


def validate(vertices, faces, name: str = "<array>") -> Mesh:
    """Check raw arrays and return a clean `Mesh`.

    Errors (`MeshError`, naming `name`): no faces (point clouds are not supported),
    non-finite coordinates, face indices out of range, zero-area faces. Unreferenced vertices
    are dropped; `Mesh.kept` then maps the kept rows back to the input's rows. Non-manifold
    edges only warn: the cotangent Laplacian is still defined on them.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or vertices.shape[0] == 0:
        raise MeshError(f"{name}: expected vertices of shape (n, 3), got {vertices.shape}")
    if faces.size == 0:
        raise MeshError(
            f"{name}: the file has no faces; point clouds are not supported "
            "(the cotangent Laplacian needs a triangle mesh)"
        )
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise MeshError(f"{name}: expected triangular faces of shape (m, 3), got {faces.shape}")
    if not np.issubdtype(faces.dtype, np.integer):
        raise MeshError(f"{name}: face indices must be integers, got {faces.dtype}")
    faces = faces.astype(np.int64)
    if not np.isfinite(vertices).all():
        bad = int((~np.isfinite(vertices).all(axis=1)).sum())
        raise MeshError(f"{name}: {bad} vertices have non-finite (NaN or inf) coordinates")
    n = vertices.shape[0]
    if faces.min() < 0 or faces.max() >= n:
        bad = int(((faces < 0) | (faces >= n)).any(axis=1).sum())
        raise MeshError(
            f"{name}: {bad} faces index vertices outside 0..{n - 1} "
            f"(indices range {faces.min()}..{faces.max()})"
        )
    fa = face_areas(vertices, faces)
    scale = np.ptp(vertices, axis=0).max() ** 2
    degenerate = fa <= 1e-14 * max(scale, 1e-300)
    if degenerate.any():
        first = int(np.flatnonzero(degenerate)[0])
        raise MeshError(
            f"{name}: {int(degenerate.sum())} degenerate (zero-area) faces, "
            f"the first is face {first} = {faces[first].tolist()}"
        )
    used = np.zeros(n, dtype=bool)
    used[faces.ravel()] = True
    nm = nonmanifold_edge_count(faces)
    if nm:
        warnings.warn(f"{name}: {nm} non-manifold edges (kept; results may degrade there)",
                      stacklevel=2)
    mesh = Mesh(vertices=vertices, faces=faces, name=name)
    if used.all():
        return mesh
    rows = np.flatnonzero(used)
    remap = np.full(n, -1, dtype=np.int64)
    remap[rows] = np.arange(rows.size)
    return _keep_rows(mesh, rows, remap[faces])


def read_mesh(path: str | os.PathLike) -> Mesh:
    """Read and validate an `.off`, `.obj` or `.ply` triangle mesh (see `validate`)."""
    import igl

    path = Path(path)
    if not path.is_file():
        raise MeshError(f"{path}: no such file")
    if path.suffix.lower() not in SUPPORTED_SUFFIXES:
        raise MeshError(f"{path}: unsupported format {path.suffix!r}; use one of "
                        f"{', '.join(SUPPORTED_SUFFIXES)}")
    if path.stat().st_size == 0:  # libigl would print uninitialised bytes for it
        raise MeshError(f"{path}: empty file")
    try:
        vertices, faces = igl.read_triangle_mesh(str(path))
    except Exception as exc:  # libigl raises RuntimeError with no detail worth keeping
        raise MeshError(f"{path}: unreadable as a {path.suffix} mesh ({exc})") from None
    if vertices.size == 0:
        raise MeshError(f"{path}: unreadable or empty (no vertices)")
    return validate(vertices, faces, name=str(path))


def write_mesh(path: str | os.PathLike, mesh: Mesh) -> None:
    """Write `mesh` as `.off`, `.obj` or `.ply` (by suffix); the parent folder must exist."""
    import igl

    path = Path(path)
    if path.suffix.lower() not in SUPPORTED_SUFFIXES:
        raise MeshError(f"{path}: unsupported format {path.suffix!r}")
    try:
        ok = igl.write_triangle_mesh(str(path), mesh.vertices, mesh.faces)
    except Exception as exc:
        raise MeshError(f"{path}: could not write ({exc})") from None
    if ok is False:
        raise MeshError(f"{path}: could not write")


# --------------------------------------------------------------------------------------
# Normalisation and rigid transforms


def centroid(mesh: Mesh) -> np.ndarray:
    """(3,) area-weighted centroid of the surface."""
    fa = face_areas(mesh.vertices, mesh.faces)
    centres = mesh.vertices[mesh.faces].mean(axis=1)
    return (fa[:, None] * centres).sum(0) / fa.sum()


def center(mesh: Mesh) -> Mesh:
    """Translate so that the area-weighted centroid is at the origin."""
    return mesh.replace(vertices=mesh.vertices - centroid(mesh))


def scale_to_area(mesh: Mesh, target: float = 1.0) -> Mesh:
    """Scale uniformly about the origin so the total area is `target`."""
    return mesh.replace(vertices=mesh.vertices * np.sqrt(target / area(mesh)))


def normalise(mesh: Mesh, target_area: float = 1.0) -> Mesh:
    """Centre, then scale to `target_area` (the convention of the datasets' loaders)."""
    return scale_to_area(center(mesh), target_area)


def rotation_matrix(axis: str | np.ndarray, degrees: float) -> np.ndarray:
    """(3, 3) right-handed rotation by `degrees` about `axis` ('x', 'y', 'z' or a 3-vector)."""
    if isinstance(axis, str):
        axis = {"x": [1.0, 0, 0], "y": [0, 1.0, 0], "z": [0, 0, 1.0]}[axis.lower()]
    u = np.asarray(axis, dtype=np.float64)
    u = u / np.linalg.norm(u)
    t = np.deg2rad(degrees)
    k = np.array([[0, -u[2], u[1]], [u[2], 0, -u[0]], [-u[1], u[0], 0]])
    return np.eye(3) + np.sin(t) * k + (1 - np.cos(t)) * (k @ k)


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """(3, 3) rotation drawn uniformly from SO(3)."""
    q = rng.normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def rotate(mesh: Mesh, rotation: np.ndarray, about: np.ndarray | None = None) -> Mesh:
    """Apply `rotation` (3, 3) to every vertex (x ↦ R (x − about) + about; about = origin)."""
    rotation = np.asarray(rotation, dtype=np.float64)
    about = np.zeros(3) if about is None else np.asarray(about, dtype=np.float64)
    return mesh.replace(vertices=(mesh.vertices - about) @ rotation.T + about)
