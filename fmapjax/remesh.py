"""Other triangulations of the same surface: what users' scans look like next to a benchmark.

Each function returns a new `Mesh` of (nearly) the same surface with another vertex list.
`nearest_vertices` reads a remeshed copy's vertices back on the original, the ground truth
for scoring maps to the copy. `refine`, `flip_edges` and `jitter` need NumPy alone;
`isotropic` uses gpytoolbox's Botsch–Kobbelt remesher (`pip install gpytoolbox`, the
`bench` extra) and `anisotropic` libigl's decimation.
"""

from __future__ import annotations

import numpy as np

from fmapjax.errors import InputError, MeshError
from fmapjax.mesh import (Mesh, area, edge_lengths, face_areas, largest_component,
                          nonmanifold_edge_count, validate)


def _edge_keys(faces: np.ndarray, n: int) -> np.ndarray:
    """(m, 3) one int64 key per undirected edge (0, 1), (1, 2), (2, 0) of each face."""
    a, b = faces, np.roll(faces, -1, axis=1)
    return np.minimum(a, b) * n + np.maximum(a, b)


def refine(mesh: Mesh, selected: np.ndarray) -> Mesh:
    """`mesh` with the faces `selected` (m,) bool split 1 → 4 at their edge midpoints, and
    the faces around them closed without T-junctions (red–green refinement: a face with
    two split edges is split 1 → 4 too, one with a single split edge 1 → 2). The original
    vertices keep their rows; the midpoints follow."""
    faces, n = mesh.faces, mesh.n_vertices
    keys = _edge_keys(faces, n)
    unique, inverse = np.unique(keys, return_inverse=True)
    inverse = inverse.reshape(faces.shape)
    split = np.zeros(len(unique), bool)
    split[inverse[np.asarray(selected, bool)].ravel()] = True
    while True:  # close: a face with two split edges gets its third
        count = split[inverse].sum(1)
        grow = count == 2
        if not grow.any():
            break
        split[inverse[grow].ravel()] = True
    # count: split edges per face, as the loop left it
    mid_row = np.full(len(unique), -1)
    mid_row[split] = n + np.arange(split.sum())
    ends = np.stack([unique // n, unique % n], 1)[split]
    vertices = np.concatenate([mesh.vertices, mesh.vertices[ends].mean(1)])
    mids = mid_row[inverse]  # (m, 3): midpoint of edge (0,1), (1,2), (2,0), or -1
    out = [faces[count == 0]]
    red = count == 3
    a, b, c = faces[red].T
    ab, bc, ca = mids[red].T
    out += [np.stack(t, 1) for t in ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))]
    green = np.flatnonzero(count == 1)
    which = np.argmax(mids[green] >= 0, axis=1)  # the split edge (j, j+1)
    rolled = np.stack([faces[green, (which + s) % 3] for s in range(3)], 1)
    m = mids[green, which]
    out += [np.stack([rolled[:, 0], m, rolled[:, 2]], 1), np.stack([m, rolled[:, 1], rolled[:, 2]], 1)]
    return validate(vertices, np.concatenate(out), name="refine")


def _angles_ok(v: np.ndarray, tri: tuple, normal: np.ndarray, min_angle: float) -> bool:
    p = v[list(tri)]
    n = np.cross(p[1] - p[0], p[2] - p[0])
    if n @ normal <= 0:
        return False
    for i in range(3):
        e1, e2 = p[(i + 1) % 3] - p[i], p[(i + 2) % 3] - p[i]
        cos = e1 @ e2 / (np.linalg.norm(e1) * np.linalg.norm(e2) + 1e-30)
        if np.degrees(np.arccos(np.clip(cos, -1, 1))) < min_angle:
            return False
    return True


def flip_edges(mesh: Mesh, fraction: float, rng: np.random.Generator,
               min_angle: float = 10.0) -> Mesh:
    """`mesh` with about `fraction` of its interior edges flipped, in random order: edge
    (a, b) of faces (a, b, c), (b, a, d) becomes (c, d), kept only where both new triangles
    face the old way and have no angle under `min_angle` degrees. The vertices do not
    move; the connectivity, and so the cotangent Laplacian, changes."""
    if not 0 <= fraction <= 1:
        raise InputError(f"fraction={fraction}: use a share in [0, 1]")
    faces = mesh.faces.copy()
    v = mesh.vertices
    owner = {}  # directed edge (i, j) -> face
    for f, (a, b, c) in enumerate(faces):
        owner[(a, b)], owner[(b, c)], owner[(c, a)] = f, f, f
    interior = [e for e in owner if e[0] < e[1] and (e[1], e[0]) in owner]
    order = rng.permutation(len(interior))[: int(round(fraction * len(interior)))]
    for i in order:
        a, b = interior[i]
        if (a, b) not in owner or (b, a) not in owner:
            continue  # flipped away earlier
        f1, f2 = owner[(a, b)], owner[(b, a)]
        c = next(x for x in faces[f1] if x not in (a, b))
        d = next(x for x in faces[f2] if x not in (a, b))
        if c == d or (c, d) in owner or (d, c) in owner:
            continue
        normal = np.cross(v[b] - v[a], v[c] - v[a]) + np.cross(v[a] - v[b], v[d] - v[b])
        t1, t2 = (c, a, d), (c, d, b)
        if not (_angles_ok(v, t1, normal, min_angle) and _angles_ok(v, t2, normal, min_angle)):
            continue
        for x, y in ((a, b), (b, c), (c, a), (b, a), (a, d), (d, b)):
            owner.pop((x, y), None)
        faces[f1], faces[f2] = t1, t2
        for f, (x, y, z) in ((f1, t1), (f2, t2)):
            owner[(x, y)], owner[(y, z)], owner[(z, x)] = f, f, f
    return validate(v, faces, name="flip_edges")


def manifold(mesh: Mesh) -> Mesh:
    """`mesh` without the faces at its non-manifold edges (edges of more than two faces),
    then its largest piece: what the remeshers need (scans and SCAPE_a have a few such
    edges). The vertices keep their order (`kept` maps them to `mesh`'s rows); `mesh`
    itself when there is no such edge."""
    if nonmanifold_edge_count(mesh.faces) == 0:
        return mesh
    n = mesh.n_vertices
    keys = _edge_keys(mesh.faces, n)
    _, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
    bad = (counts[inverse.reshape(keys.shape)] > 2).any(1)
    kept = validate(mesh.vertices, mesh.faces[~bad], name=mesh.name)
    return largest_component(kept)[0]


def mean_edge_length(mesh: Mesh) -> float:
    return float(edge_lengths(mesh.vertices, mesh.faces).mean())


def jitter(mesh: Mesh, scale: float, rng: np.random.Generator) -> Mesh:
    """`mesh` with Gaussian noise of standard deviation `scale` × the mean edge length added
    to each vertex coordinate (a scanner's noise)."""
    noise = rng.normal(0.0, scale * mean_edge_length(mesh), mesh.vertices.shape)
    return validate(mesh.vertices + noise, mesh.faces, name="jitter")


def isotropic(mesh: Mesh, n_vertices: int, iterations: int = 10) -> Mesh:
    """`mesh` remeshed to near-equilateral triangles of one edge length, chosen for about
    `n_vertices` vertices (gpytoolbox.remesh_botsch, projected back on the surface)."""
    try:
        import gpytoolbox
    except ImportError:
        raise InputError("isotropic remeshing needs gpytoolbox: pip install gpytoolbox "
                         "(or the fmapjax[bench] extra)") from None
    # an equilateral mesh of edge h has about 2n faces of area sqrt(3)/4 h^2
    h = float(np.sqrt(2 * area(mesh) / (np.sqrt(3) * n_vertices)))
    try:
        V, F = gpytoolbox.remesh_botsch(mesh.vertices.astype(np.float64),
                                        mesh.faces.astype(np.int32), iterations, h, True)
    except ValueError as exc:  # e.g. "Input mesh is non-manifold."
        raise MeshError(f"{mesh.name or 'mesh'}: gpytoolbox's remesher failed ({exc}); "
                        "remesh.manifold(mesh) drops the faces at non-manifold edges") from None
    return validate(V, F, name=f"isotropic({n_vertices})")


def anisotropic(mesh: Mesh, coarse_faces: int, axis: int = 0, times: int = 2) -> Mesh:
    """`mesh` coarse on one side and dense on the other: decimated to `coarse_faces`
    faces (libigl, edge collapses), then the faces whose centroid lies above the median
    along `axis` refined `times` times (`refine`): 4**times denser there. Where libigl's
    decimation fails, the coarse mesh is `isotropic`'s at coarse_faces / 2 vertices."""
    import igl

    V, F, _, _ = igl.decimate(mesh.vertices.astype(np.float64), mesh.faces.astype(np.int64),
                              int(coarse_faces))
    # libigl gives up on some meshes and says nothing: empty arrays (4 of SCAPE_a's 20
    # shapes, even without their non-manifold edges: docs/RESULTS.md)
    out = (validate(V, F, name=f"anisotropic({coarse_faces})") if len(F) else
           isotropic(mesh, coarse_faces // 2))
    cut = np.median(out.vertices[:, axis])
    for _ in range(times):
        centroid = out.vertices[out.faces].mean(1)[:, axis]
        out = refine(out, centroid > cut)
    return out


def nearest_vertices(points: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """(p,) for each of `points` (p, 3), the row of the nearest of `vertices` (n, 3),
    0-based: e.g. a benchmark's ground-truth points read on a remeshed copy's vertices."""
    from scipy.spatial import cKDTree

    return cKDTree(vertices).query(points)[1]


def density_ratio(mesh: Mesh, axis: int = 0) -> float:
    """Mean face area on the lower half of the surface along `axis` over that on the upper
    half (halves of equal area): how anisotropic a triangulation is (≈ 1 when uniform)."""
    fa = face_areas(mesh.vertices, mesh.faces)
    c = mesh.vertices[mesh.faces].mean(1)[:, axis]
    order = np.argsort(c)
    lower = np.zeros(len(c), bool)
    lower[order[np.cumsum(fa[order]) <= fa.sum() / 2]] = True
    return float(fa[lower].mean() / fa[~lower].mean())
