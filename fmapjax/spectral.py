"""Cotangent Laplacian, lumped mass, the Laplace–Beltrami eigenbasis and its on-disk cache.

Conventions: the stiffness matrix `L` is positive semi-definite (libigl's `cotmatrix` is
negative, so it is negated); `mass` is the lumped Voronoi mass (libigl's
`MASSMATRIX_TYPE_VORONOI`), a vector. Eigenpairs solve `L φ = λ M φ`, ascending, with
`φᵀ M φ = I`. Computation is float64; cached arrays are stored float32.
"""

from __future__ import annotations

import collections
import dataclasses
import hashlib
import os
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from fmapjax.errors import InputError
from fmapjax.files import atomic_write
from fmapjax.mesh import Mesh, edge_lengths

CACHE_VERSION = 2


@dataclasses.dataclass(frozen=True, eq=False)
class Spectrum:
    """First k eigenpairs of one shape.

    Attributes:
      evals: (k,) ascending eigenvalues, evals[0] ≈ 0.
      evecs: (n, k) M-orthonormal eigenvectors.
      mass: (n,) lumped mass (vertex areas).
    """

    evals: np.ndarray
    evecs: np.ndarray
    mass: np.ndarray

    @property
    def k(self) -> int:
        return int(self.evals.shape[0])

    @property
    def evecs_trans(self) -> np.ndarray:
        """(k, n) evecsᵀ M: projects a per-vertex function onto the basis."""
        return (self.evecs * self.mass[:, None]).T

    def truncate(self, k: int) -> "Spectrum":
        if k > self.k:
            raise InputError(f"k={k} exceeds the {self.k} eigenpairs available")
        return Spectrum(self.evals[:k], self.evecs[:, :k], self.mass)


def laplacian(mesh: Mesh) -> tuple[sp.csc_matrix, np.ndarray]:
    """Cotangent stiffness L (n, n), PSD with zero row sums, and Voronoi mass (n,)."""
    import igl

    stiffness = -igl.cotmatrix(mesh.vertices, mesh.faces)
    mass = igl.massmatrix(mesh.vertices, mesh.faces, igl.MASSMATRIX_TYPE_VORONOI)
    return sp.csc_matrix(stiffness), np.asarray(mass.diagonal(), dtype=np.float64)


def arpack_ncv(n: int, k: int) -> int:
    """ARPACK's Lanczos basis size for k eigenpairs of an n-vertex mesh: scipy's 2k+1,
    capped at k + 64."""
    # Each restart costs O(n ncv²): for large k the default basis spends more flops than it
    # saves in restarts (5–25% faster at k = 200 on FAUST_r, benchmarks/RESULTS.md).
    return min(n - 1, max(20, min(2 * k + 1, k + 64)))


def _shift_invert(stiffness, mass: np.ndarray, k: int, ncv: int, name: str):
    """(evals, evecs) of ARPACK's shift-invert Lanczos; the shift starts just below zero
    (L is singular) and grows tenfold on each failure."""
    m = sp.diags(mass).tocsc()
    # The shift scales with the spectrum: λ ~ 1/area, so a unit-free relative shift.
    scale = 1.0 / mass.sum()
    # A fixed start vector: ARPACK's default is random, which made repeated solves (and
    # everything trained on them) differ in the last digits.
    v0 = np.random.default_rng(0).uniform(0.5, 1.5, len(mass))
    last = None
    for shift in (1e-5, 1e-4, 1e-3, 1e-2):
        try:
            # tol 1e-8 rather than 1e-10: the same eigenvalues to 3e-15 and residuals of
            # 6e-9 on FAUST_r, 14% faster at k = 200 (benchmarks/RESULTS.md).
            return spla.eigsh(stiffness, k=k, M=m, sigma=-shift * scale, which="LM",
                              tol=1e-8, v0=v0, ncv=ncv)
        except (RuntimeError, spla.ArpackError, spla.ArpackNoConvergence) as exc:
            last = exc
    raise RuntimeError(f"{name}: eigsh failed for every shift ({last})")


def eigenpairs(mesh: Mesh, k: int) -> Spectrum:
    """First `k` eigenpairs of L φ = λ M φ (float64): shift-invert Lanczos, or a dense
    solve where the mesh is too small for ARPACK's basis (k ≥ n − 1)."""
    if k < 1 or k >= mesh.n_vertices:
        raise InputError(f"{mesh.name or 'mesh'}: {mesh.n_vertices} vertices, too few for "
                         f"{k} eigenpairs (k must be in 1..{mesh.n_vertices - 1}); "
                         "use a finer mesh")
    stiffness, mass = laplacian(mesh)
    ncv = arpack_ncv(mesh.n_vertices, k)
    if ncv <= k:  # ARPACK needs k < ncv < n
        import scipy.linalg as la

        evals, evecs = la.eigh(stiffness.toarray(), np.diag(mass), subset_by_index=[0, k - 1])
    else:
        evals, evecs = _shift_invert(stiffness, mass, k, ncv, mesh.name)
    order = np.argsort(evals)
    evals, evecs = np.clip(evals[order], 0.0, None), evecs[:, order]
    # Fix each vector's sign so cached and recomputed bases agree.
    signs = np.sign(evecs[np.abs(evecs).argmax(axis=0), np.arange(k)])
    return Spectrum(evals, evecs * signs, mass)


# --------------------------------------------------------------------------------------
# Cache


def mesh_key(mesh: Mesh, *extra) -> str:
    """Hex digest of what intrinsic quantities (spectra, geodesics) depend on: the
    connectivity and the edge lengths, and any settings in `extra`. Lengths are read to
    ~1e-9 of their mean, so a shifted or turned copy mostly has the same key; but a turn's
    rounding moves a length across a step often enough (2 of 15,000 edges on FAUST_r's
    tr_reg_090 under its automatic frame) that callers key a mesh as given, before turning
    it (`prepare.prepare_shape`; `prepare.turned` for the frames a search tries)."""
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.ascontiguousarray(mesh.faces, dtype=np.int64)
    lengths = edge_lengths(v, f)
    scale = float(lengths.mean())
    h = hashlib.sha256()
    h.update(f.tobytes())
    h.update(np.round(lengths / scale * 2.0 ** 30).astype(np.int64).tobytes())
    h.update(repr((CACHE_VERSION, mesh.n_vertices, f"{scale:.9e}") + extra).encode())
    return h.hexdigest()[:32]


def _cache_path(key: str, cache_dir) -> Path:
    return Path(cache_dir) / "spectra" / f"{key}.npz"


def is_cached(mesh: Mesh, k: int, cache_dir) -> bool:
    """True if `cache_dir` holds at least `k` sound eigenpairs of `mesh` (what
    `cached_eigenpairs` would read rather than compute)."""
    path = _cache_path(mesh_key(mesh, "voronoi"), cache_dir)
    hit = _load_cached(path, mesh.n_vertices) if path.exists() else None
    return hit is not None and hit.k >= k


def _load_cached(path: Path, n: int) -> Spectrum | None:
    try:
        with np.load(path) as z:
            evals, evecs, mass = z["evals"], z["evecs"], z["mass"]
    except Exception:  # truncated, corrupt, or written by something else
        return None
    ok = (evals.ndim == 1 and evecs.shape == (n, evals.shape[0]) and mass.shape == (n,)
          and np.isfinite(evals).all() and np.isfinite(evecs).all() and np.isfinite(mass).all())
    return Spectrum(evals, evecs, mass) if ok else None


# The last spectra computed or read, by `mesh_key`: a bounded memo of a pure function, so
# that one process matching many pairs, or one shape in many frames, decomposes each
# surface once even without a disk cache. Arrays are read-only so no caller can alter it.
_RECENT: collections.OrderedDict[str, Spectrum] = collections.OrderedDict()
RECENT_BYTES = 256 * 2 ** 20


def _remember(key: str, spec: Spectrum) -> None:
    for a in (spec.evals, spec.evecs, spec.mass):
        a.flags.writeable = False
    _RECENT[key] = spec
    _RECENT.move_to_end(key)
    while len(_RECENT) > 1 and sum(s.evecs.nbytes for s in _RECENT.values()) > RECENT_BYTES:
        _RECENT.popitem(last=False)


def clear_memo() -> None:
    """Forget the spectra held in memory (the disk cache is untouched): the next
    `cached_eigenpairs` reads the disk or decomposes again, e.g. to time it."""
    _RECENT.clear()


def cached_eigenpairs(mesh: Mesh, k: int, cache_dir: str | os.PathLike | None = None,
                      ) -> Spectrum:
    """`eigenpairs(mesh, k)` as float32 (read-only arrays), through an in-memory memo of
    the last spectra and a per-shape `.npz` cache in `cache_dir`/spectra (None: not
    stored on disk).

    The key (`mesh_key`) reads connectivity and edge lengths, so a turned or shifted copy
    hits; a cache holding fewer than `k` pairs, or a corrupt or truncated file, is
    recomputed and replaced.
    """
    key = mesh_key(mesh, "voronoi")
    hit = _RECENT.get(key)
    if hit is not None and hit.k >= k:
        _RECENT.move_to_end(key)
        return hit.truncate(k)
    path = None
    if cache_dir is not None:
        path = _cache_path(key, cache_dir)
        hit = _load_cached(path, mesh.n_vertices) if path.exists() else None
        if hit is not None and hit.k >= k:
            _remember(key, hit)
            return hit.truncate(k)
    spec = eigenpairs(mesh, k)
    spec = Spectrum(spec.evals.astype(np.float32), spec.evecs.astype(np.float32),
                    spec.mass.astype(np.float32))
    if path is not None:
        atomic_write(path, lambda f: np.savez(f, evals=spec.evals, evecs=spec.evecs,
                                              mass=spec.mass))
    _remember(key, spec)
    return spec
