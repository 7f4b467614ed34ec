"""Functional maps: projection, solvers, and conversion to and from point-to-point maps.

Conventions (pyFM's): shape 1 is the source of functions, shape 2 the target.
`C12` (k2, k1) maps spectral coefficients on shape 1 to shape 2: `C12 @ A1 ≈ A2`, where
`A = evecs_trans[:k] @ F` (k, d) projects per-vertex features F (n, d). `p2p_21` (n2,) is
0-based: `p2p_21[i]` is the vertex of shape 1 matched to vertex i of shape 2, and
`C12 = evecs_trans2 @ evecs1[p2p_21]`.

Every function handles one pair and is pure JAX: `jax.vmap` batches pairs, `jax.grad`
differentiates them. Inputs are checked where shapes are known (at trace time) and for
non-finite values where they are concrete.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from fmapjax import programs
from fmapjax.errors import InputError


def on_device(x) -> jax.Array:
    """`x` (a NumPy or JAX array) as a JAX array, float64 as float32 unless x64 is on. By
    `jax.device_put`, not `jnp.asarray`: for a NumPy array jax 0.10's asarray runs a compiled
    identity (`lax.stage`) per shape and dtype, which a new process compiles or loads from
    the cache (25-60 ms each, 23 of them in one `fmapjax match`); device_put only copies."""
    return jax.device_put(x)


def check_finite(name: str, x) -> None:
    """Raise on NaN/inf in a concrete array; tracers (inside jit/grad) pass unchecked."""
    if isinstance(x, jax.core.Tracer):
        return
    if not np.isfinite(np.asarray(x)).all():
        raise InputError(f"{name} contains NaN or inf values")


def project(evecs_trans: jax.Array, feats: jax.Array, k: int | None = None) -> jax.Array:
    """Spectral coefficients A (k, d) = evecs_trans[:k] (k, n) @ feats (n, d)."""
    kk = evecs_trans.shape[-2] if k is None else k
    if evecs_trans.ndim != 2 or feats.ndim != 2:
        raise InputError(f"project expects evecs_trans (k, n) and feats (n, d), got "
                         f"{evecs_trans.shape} and {feats.shape}")
    if kk > evecs_trans.shape[0]:
        raise InputError(f"k={kk} is larger than the basis ({evecs_trans.shape[0]} eigenvectors)")
    if evecs_trans.shape[1] != feats.shape[0]:
        raise InputError(f"evecs_trans has {evecs_trans.shape[1]} points but feats has "
                         f"{feats.shape[0]}")
    check_finite("feats", feats)
    # n padded to its `bucket` (zero columns and rows add nothing): a program per bucket
    return _project(pad_rows(evecs_trans, axis=1), pad_rows(feats), kk)


@programs.kept(static_argnums=2)  # one program, not an eager slice and an eager product
def _project(evecs_trans, feats, k):
    return evecs_trans[:k] @ feats


def _check_pair(A, B):
    if A.ndim != 2 or B.ndim != 2 or A.shape[1] != B.shape[1]:
        raise InputError(f"A (k1, d) and B (k2, d) must share d, got {A.shape} and {B.shape}")
    check_finite("A", A)
    check_finite("B", B)


def solve(A: jax.Array, B: jax.Array) -> jax.Array:
    """C12 (k2, k1) = argmin_C ‖C A − B‖² for A (k1, d), B (k2, d), by least squares.
    Its gradient is `jnp.linalg.lstsq`'s (through the SVD): NaN where A has repeated
    singular values (docs/LAB_NOTES.md)."""
    _check_pair(A, B)
    return jnp.linalg.lstsq(A.T, B.T)[0].T


def laplacian_mask(evals1: jax.Array, evals2: jax.Array) -> jax.Array:
    """(k2, k1) mask (λ2_i − λ1_j)²: the Laplacian-commutativity penalty of GeomFmaps."""
    return (evals2[:, None] - evals1[None, :]) ** 2


def resolvent_mask(evals1: jax.Array, evals2: jax.Array, gamma: float = 0.5) -> jax.Array:
    """(k2, k1) resolvent mask (DPFM, ULRSSM) on eigenvalues scaled by their joint max."""
    scale = jnp.maximum(evals1.max(), evals2.max())
    g1 = (evals1 / scale) ** gamma
    g2 = (evals2 / scale) ** gamma
    g1, g2 = g1[None, :], g2[:, None]
    re = g2 / (g2 ** 2 + 1) - g1 / (g1 ** 2 + 1)
    im = 1 / (g2 ** 2 + 1) - 1 / (g1 ** 2 + 1)
    return re ** 2 + im ** 2


def solve_regularised(A: jax.Array, B: jax.Array, mask: jax.Array, alpha: float) -> jax.Array:
    """C12 (k2, k1) = argmin_C ‖C A − B‖² + α Σ_ij mask_ij C_ij², exactly.

    The penalty is separable by rows, so row i solves (A Aᵀ + α diag(mask_i)) c_i = A b_i:
    k2 small systems, vectorised.
    """
    _check_pair(A, B)
    if mask.shape != (B.shape[0], A.shape[0]):
        raise InputError(f"mask must be (k2, k1) = {(B.shape[0], A.shape[0])}, got {mask.shape}")
    gram = A @ A.T  # (k1, k1)
    rhs = B @ A.T  # (k2, k1): row i is A b_i
    systems = gram[None] + alpha * jax.vmap(jnp.diag)(mask)  # (k2, k1, k1)
    return spd_solve(systems, rhs)


@programs.kept  # one compile per shape: the loop body is a new closure at each trace
def spd_solve(M: jax.Array, b: jax.Array) -> jax.Array:
    """x (..., n) with M x = b for symmetric positive definite M (..., n, n), by Gauss–Jordan
    elimination without pivoting (stable for SPD), in plain XLA ops.

    Why not `jnp.linalg.solve`: its LAPACK custom calls, batched inside a jitted training
    step beside the network, deadlocked XLA's CPU runtime here (jax 0.10.2, 2 cores); this
    loop has no custom call and differentiates like any other.
    """
    n = M.shape[-1]
    aug = jnp.concatenate([M, b[..., None]], axis=-1)  # (..., n, n + 1)

    def eliminate(i, aug):
        row = jnp.take(aug, i, axis=-2)  # (..., n + 1)
        row = row / jnp.take(row, i, axis=-1)[..., None]
        col = jnp.take(aug, i, axis=-1)  # (..., n)
        aug = aug - col[..., :, None] * row[..., None, :]
        return aug + (jnp.arange(n) == i)[:, None] * row[..., None, :]

    return jax.lax.fori_loop(0, n, eliminate, aug)[..., -1]


def solve_penalised(A: jax.Array, B: jax.Array, evals1: jax.Array, evals2: jax.Array,
                    mask: str = "resolvent", alpha: float = 1.0) -> jax.Array:
    """C12 (k2, k1) = argmin ‖C A − B‖² + α' Σ_ij mask_ij C_ij², the layer used for the
    learned pipeline. mask: 'resolvent', 'laplacian' (on evals1[:k1], evals2[:k2]) or 'none'
    (plain `solve`); α' = alpha ‖A‖² / k1, so `alpha` does not depend on the features' scale.
    """
    _check_pair(A, B)
    if mask != "none" and mask not in MASKS:
        penalty_mask(mask, evals1, evals2)  # the error that names the masks
    return _solve_penalised(A, B, evals1, evals2, mask, alpha)


@programs.kept(static_argnames="mask")  # eager, it was ~40 small dispatches
def _solve_penalised(A, B, evals1, evals2, mask: str, alpha):
    if mask == "none":
        return solve(A, B)
    k1, k2 = A.shape[0], B.shape[0]
    penalty = penalty_mask(mask, evals1[:k1], evals2[:k2])
    return solve_regularised(A, B, penalty, alpha * (A ** 2).sum() / k1)


MASKS = {"resolvent": resolvent_mask, "laplacian": laplacian_mask}


def penalty_mask(name: str, evals1: jax.Array, evals2: jax.Array) -> jax.Array:
    """(k2, k1) penalty mask by name: 'resolvent' or 'laplacian'; any other name is an
    InputError (so a typo is never read as another mask)."""
    if name not in MASKS:
        raise InputError(f"mask={name!r}: use 'resolvent', 'laplacian' or 'none'")
    return MASKS[name](evals1, evals2)


def solve_quadratic(A, B, mask=None, alpha=0.0, ops1=None, ops2=None, beta=0.0):
    """C12 (k2, k1) = argmin ‖C A − B‖² + α Σ mask_ij C_ij² + β Σ_f ‖C X_f − Y_f C‖², exactly.

    X_f = ops1 (t, k1, k1), Y_f = ops2 (t, k2, k2) are operators that the map should
    commute with (descriptor multiplication or orientation operators, Nogneng &
    Ovsjanikov 2017, Ren et al. 2018). Every term is quadratic in C, so the minimiser solves
    one (k2 k1)-square linear system (900 unknowns at k = 30) instead of an iterative fit.
    """
    _check_pair(A, B)
    k1, k2 = A.shape[0], B.shape[0]
    I1, I2 = jnp.eye(k1, dtype=A.dtype), jnp.eye(k2, dtype=A.dtype)
    # Row-major vec: vec(C X) = (I ⊗ Xᵀ) vec C and vec(Y C) = (Y ⊗ I) vec C.
    H = jnp.kron(I2, A @ A.T)
    g = (B @ A.T).ravel()
    if mask is not None:
        H = H + alpha * jnp.diag(mask.ravel())
    if ops1 is not None:
        X, Y = ops1, ops2
        XXt = jnp.einsum("tab,tcb->ac", X, X)
        YtY = jnp.einsum("tba,tbc->ac", Y, Y)
        YX = jnp.einsum("tab,tcd->acbd", Y, X).reshape(k2 * k1, k2 * k1)
        YtXt = jnp.einsum("tba,tdc->acbd", Y, X).reshape(k2 * k1, k2 * k1)
        H = H + beta * (jnp.kron(I2, XXt) + jnp.kron(YtY, I1) - YX - YtXt)
    return jnp.linalg.solve(H, g).reshape(k2, k1)


# --------------------------------------------------------------------------------------
# Point-to-point maps


@programs.kept(static_argnames=("chunk", "block"))
def nn_query(x: jax.Array, y: jax.Array, chunk: int = 1024, block: int = 128,
             n_valid=None) -> jax.Array:
    """(m,) index of the nearest row of x (n, k) for each row of y (m, k), Euclidean; the
    lowest index among equally near rows. n_valid (a scalar, may be traced): only x's first
    n_valid rows are candidates, the rest is padding (`pad_rows`).

    Brute force on ‖x‖² − 2 y·x, in chunks of at most `chunk` query rows so memory stays
    O(chunk · n); the chunks split m evenly, so no work is wasted on padding.
    """
    m, n = y.shape[0], x.shape[0]
    n_chunks = -(-m // min(chunk, m))
    size = -(-m // n_chunks)
    yp = jnp.pad(y, ((0, n_chunks * size - m), (0, 0))).reshape(n_chunks, size, y.shape[1])
    nb = -(-n // block)  # x's rows in nb blocks; padded rows are infinitely far
    xx = (x * x).sum(1)
    if n_valid is not None:
        xx = jnp.where(jnp.arange(n) < n_valid, xx, jnp.inf)
    xx = jnp.pad(xx, (0, nb * block - n), constant_values=jnp.inf)
    xx = xx.reshape(nb, block)
    xt = jnp.pad(-2.0 * x.T, ((0, 0), (0, nb * block - n)))

    def one(yc):
        # XLA:CPU vectorises plain min-reductions but not argmin's (value, index) pair. So:
        # the minimum of each block and overall in one fused pass over the distances, the
        # lowest block holding it, then the lowest index within that block's `block`
        # values. A FAUST_r ZoomOut ran 2.0-2.3x faster than with argmin (benchmarks/RESULTS.md).
        xy = (yc @ xt).reshape(-1, nb, block)
        block_min = (xx[None] + xy).min(axis=2)
        best = block_min.min(axis=1, keepdims=True)
        b = jnp.where(block_min == best, jnp.arange(nb, dtype=jnp.int32), nb).min(axis=1)
        d = jnp.take_along_axis(xy, b[:, None, None], axis=1)[:, 0] + xx[b]
        i = jnp.where(d == best, jnp.arange(block, dtype=jnp.int32), block).min(axis=1)
        return b * block + i

    return jax.lax.map(one, yp).reshape(-1)[:m]


def default_chunk(n1: int) -> int:
    """Query rows per chunk so one chunk's distance block (chunk, n1) stays near 8 MB of
    float32: on a FAUST_r ZoomOut (n1 ≈ 5000), chunks of 256–2048 rows ran 0.48–0.53 s,
    the smallest and largest blocks slowest (benchmarks/RESULTS.md)."""
    return int(max(64, min(4096, 2 ** 21 // max(n1, 1))))


def bucket(n: int) -> int:
    """`n` rounded up to a multiple of 2^(⌊log2 n⌋ − 3): 8 sizes an octave, at most 12.5%
    padding. The programs over vertex rows (`to_p2p`, ZoomOut, `project`, the axiomatic
    terms) are compiled for the buckets of the vertex (and face) counts, so meshes of 4999,
    5000 and 5002 vertices share them, in one process and, through the kept programs,
    between processes."""
    step = 1 << max(int(n).bit_length() - 4, 0)
    return -(-int(n) // step) * step


def pad_rows(a, axis: int = 0) -> jax.Array:
    """`a` with zeros appended along `axis` up to the `bucket` of its length; padded on the
    host where `a` is concrete, so that no program is compiled for its own size."""
    extra = bucket(a.shape[axis]) - a.shape[axis]
    widths = [(0, 0)] * a.ndim
    widths[axis] = (0, extra)
    if isinstance(a, jax.core.Tracer):
        return jnp.pad(a, widths)
    return on_device(np.pad(np.asarray(a), widths) if extra else a)


def unpad_rows(a, n: int) -> jax.Array:
    """`a`'s first n rows, cut on the host where `a` is concrete (an eager slice would
    compile a program for each n)."""
    if isinstance(a, jax.core.Tracer) or a.shape[0] == n:
        return a[:n]
    return on_device(np.asarray(a)[:n])


@programs.kept(static_argnames="chunk")
def _to_p2p(C12, evecs1, evecs2, n1, chunk):
    k2, k1 = C12.shape
    return nn_query(evecs1[:, :k1] @ C12.T, evecs2[:, :k2], chunk=chunk, n_valid=n1)


def to_p2p(C12: jax.Array, evecs1: jax.Array, evecs2: jax.Array) -> jax.Array:
    """p2p_21 (n2,): each vertex of shape 2 → nearest row of evecs1[:, :k1] C12ᵀ (n1, k2).

    C12 (k2, k1); evecs1 (n1, ≥k1), evecs2 (n2, ≥k2). Compiled once per `bucket` of n1, n2.
    """
    k2, k1 = C12.shape
    if k1 > evecs1.shape[1] or k2 > evecs2.shape[1]:
        raise InputError(f"C12 {C12.shape} needs at least {k1} and {k2} eigenvectors, "
                         f"got {evecs1.shape[1]} and {evecs2.shape[1]}")
    check_finite("C12", C12)  # a NaN row would have no nearest neighbour
    n1, n2 = evecs1.shape[0], evecs2.shape[0]
    e1, e2 = pad_rows(evecs1), pad_rows(evecs2)
    # n1 as an array: a Python number would be compiled in as a constant
    p2p_21 = _to_p2p(C12, e1, e2, jnp.int32(n1), chunk=default_chunk(e1.shape[0]))
    return unpad_rows(p2p_21, n2)


def from_p2p(p2p_21: jax.Array, evecs1: jax.Array, evecs_trans2: jax.Array) -> jax.Array:
    """C12 (k2, k1) = evecs_trans2 (k2, n2) @ evecs1[p2p_21] (n2, k1): the map's pullback
    projected with shape 2's mass matrix."""
    return evecs_trans2 @ evecs1[p2p_21]


# --------------------------------------------------------------------------------------
# Regularised solve with implicit differentiation (jaxopt, imported only here)


def orthogonality_energy(C: jax.Array) -> jax.Array:
    """‖CᵀC − I‖²."""
    return ((C.T @ C - jnp.eye(C.shape[1], dtype=C.dtype)) ** 2).sum()


def bijectivity_energy(C12: jax.Array, C21: jax.Array) -> jax.Array:
    """‖C12 C21 − I‖² for a given reverse map C21 (k1, k2)."""
    return ((C12 @ C21 - jnp.eye(C12.shape[0], dtype=C12.dtype)) ** 2).sum()


def commutativity_energy(C12: jax.Array, evals1: jax.Array, evals2: jax.Array) -> jax.Array:
    """‖C12 Λ1 − Λ2 C12‖² = Σ_ij (λ2_i − λ1_j)² C_ij²."""
    return (laplacian_mask(evals1, evals2) * C12 ** 2).sum()


def solve_implicit(A: jax.Array, B: jax.Array, reg, alpha: float, *reg_args,
                   init: jax.Array | None = None, maxiter: int = 500,
                   tol: float = 1e-9) -> jax.Array:
    """C12 = argmin_C ‖C A − B‖² + α reg(C, *reg_args), by L-BFGS (jaxopt), differentiable
    in A, B, α and reg_args through the optimality conditions (implicit function theorem),
    not through the iterations. `reg` is any smooth energy, e.g. `commutativity_energy`
    (with evals1, evals2), `orthogonality_energy`, `bijectivity_energy` (with C21).
    Call it under `jax.jit`: eager jaxopt is very slow. Starts from the closed form of the
    unregularised problem unless `init` is given.
    """
    import warnings

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*JAXopt is no longer maintained.*",
                                category=DeprecationWarning)
        import jaxopt

    _check_pair(A, B)
    C0_size = A.shape[0] * B.shape[0]

    def objective(C, A, B, alpha, *reg_args):
        return ((C @ A - B) ** 2).sum() + alpha * reg(C, *reg_args)

    # The backward pass solves a linear system with the (SPD) Hessian of the objective; CG
    # at jaxopt's default tolerance leaves gradients ~1e-3 off, so it is tightened.
    backward = functools.partial(jaxopt.linear_solve.solve_cg, tol=1e-12, maxiter=10 * C0_size)
    solver = jaxopt.LBFGS(fun=objective, maxiter=maxiter, tol=tol, implicit_diff=True,
                          implicit_diff_solve=backward)
    C0 = solve(A, B) if init is None else init
    return solver.run(C0, A, B, alpha, *reg_args).params

