"""Geodesic distances from source vertices: Dijkstra on the edge graph, or exact (MMP).

Dijkstra (`scipy.sparse.csgraph`) is the default: ~1000× faster than libigl's exact
geodesics and never below them (~5% over on FAUST_r); it is what the published benchmarks
(GeomFmaps, ULRSSM) evaluate with. See benchmarks/RESULTS.md.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph

from fmapjax.errors import InputError
from fmapjax.files import atomic_path
from fmapjax.mesh import Mesh, edges
from fmapjax.spectral import mesh_key

METHODS = ("dijkstra", "exact")


def edge_graph(mesh: Mesh) -> sp.csr_matrix:
    """(n, n) symmetric sparse matrix of edge lengths."""
    e = np.unique(np.sort(edges(mesh.faces), axis=1), axis=0)
    w = np.linalg.norm(mesh.vertices[e[:, 0]] - mesh.vertices[e[:, 1]], axis=1)
    n = mesh.n_vertices
    g = sp.coo_matrix((w, (e[:, 0], e[:, 1])), shape=(n, n))
    return (g + g.T).tocsr()


def distances(mesh: Mesh, sources, method: str = "dijkstra") -> np.ndarray:
    """(s, n) float64 geodesic distance from each of `sources` (s,) to every vertex."""
    sources = np.atleast_1d(np.asarray(sources, dtype=np.int64))
    if method not in METHODS:
        raise InputError(f"method={method!r}: use one of {METHODS}")
    if sources.size and (sources.min() < 0 or sources.max() >= mesh.n_vertices):
        raise InputError(f"sources must lie in 0..{mesh.n_vertices - 1}")
    if method == "dijkstra":
        return csgraph.dijkstra(edge_graph(mesh), directed=False, indices=sources)
    import igl

    targets = np.arange(mesh.n_vertices, dtype=np.int64)
    out = np.empty((sources.size, mesh.n_vertices))
    for i, s in enumerate(sources):
        out[i] = igl.exact_geodesic(mesh.vertices, mesh.faces, np.array([s]), VT=targets)
    return out


def _cache_path(mesh: Mesh, method: str, cache_dir) -> Path:
    return Path(cache_dir) / "geodesics" / f"{mesh_key(mesh, method)}.npy"


def _load_cached(path: Path, n: int) -> np.ndarray | None:
    if not path.exists():
        return None
    try:
        d = np.load(path, mmap_mode="r")
    except Exception:  # truncated or corrupt: to be recomputed
        return None
    return d if d.shape == (n, n) and d.dtype == np.float32 else None


def is_cached(mesh: Mesh, cache_dir, method: str = "dijkstra") -> bool:
    """True if `cache_dir` holds a sound geodesic matrix of `mesh` (what `distance_matrix`
    would read rather than compute)."""
    return _load_cached(_cache_path(mesh, method, cache_dir), mesh.n_vertices) is not None


def distance_matrix(mesh: Mesh, method: str = "dijkstra",
                    cache_dir: str | os.PathLike | None = None, chunk: int = 256) -> np.ndarray:
    """(n, n) float32 all-pairs geodesic matrix, cached per shape as `.npy` in
    `cache_dir`/geodesics (None: computed in memory and not stored).

    A cached matrix is returned memory-mapped read-only, so row access stays bounded in
    memory; it is computed `chunk` sources at a time into the cache file.
    """
    n = mesh.n_vertices
    if cache_dir is None:
        return distances(mesh, np.arange(n), method).astype(np.float32)
    path = _cache_path(mesh, method, cache_dir)
    d = _load_cached(path, n)
    if d is not None:
        return d
    with atomic_path(path) as tmp:
        out = np.lib.format.open_memmap(tmp, mode="w+", dtype=np.float32, shape=(n, n))
        for start in range(0, n, chunk):
            rows = np.arange(start, min(start + chunk, n))
            out[rows] = distances(mesh, rows, method)
        out.flush()
        del out
    return np.load(path, mmap_mode="r")


def source_rows(mesh: Mesh, sources) -> np.ndarray:
    """(n, n) float32 array whose rows `sources` hold the geodesic distances from those
    vertices and every other row is NaN: what `evaluate.geodesic_errors` reads when only
    the ground truth's vertices are sources (generated pairs), at a fraction of the cost
    of the full matrix. A read of another row shows as NaN, not as a silent zero."""
    sources = np.unique(np.asarray(sources, dtype=np.int64))
    out = np.full((mesh.n_vertices, mesh.n_vertices), np.nan, np.float32)
    out[sources] = distances(mesh, sources)
    return out
