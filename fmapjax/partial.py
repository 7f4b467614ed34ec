"""Partial functional maps (the paper's §3.4): a partial shape matched into a full one.

Conventions as in the full pipeline, with shape 1 the full shape (the source of functions)
and shape 2 the partial one: C12 (r, k) maps coefficients on the full shape's first k
eigenfunctions to the partial shape's first r, and p2p_21[i] is the full shape's vertex
matched to vertex i of the partial shape (0-based).

The paper writes the same map as X = C12ᵀ (k, r): the partial shape's spectral descriptors
A_r (r, d) on its first r eigenfunctions are explained by the full shape's B (k, d) as
A_r ≈ Xᵀ B. A partial shape's spectrum is sparser than the full one's (its eigenvalues
grow faster: Weyl's law, area ratio), so only the r eigenfunctions of the partial shape
whose eigenvalues lie below the full basis's largest can be expressed in it: `rank`.
Where the map is right, X is "slanted diagonal" and XᵀΛX is diagonal (Rodolà et al.
2017); the training loss `losses.partial_loss` asks for that.

Shapes share one scale: the partial shape in the full shape's units (both scaled by the
full shape's factor to unit area), or the rank would be meaningless.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from fmapjax import fmap, programs
from fmapjax.errors import InputError
from fmapjax.fmap import check_finite, default_chunk, from_p2p, nn_query
from fmapjax.zoomout import sizes as zoomout_sizes

RANK_CAP = 40  # the paper's


def rank(evals_partial, evals_full, cap: int = RANK_CAP) -> int:
    """r = #{i : λ_partial_i < max_j λ_full_j}, at most `cap`: how many eigenfunctions of
    the partial shape the full shape's basis (evals_full (k,)) can express. Concrete arrays
    only (r sets static shapes). Raises `InputError` when r < 2: at most the constant
    function fits, which happens when the partial shape is far smaller than the full basis
    resolves or is not in the full shape's units."""
    r = int(min(cap, int((np.asarray(evals_partial) < np.max(np.asarray(evals_full))).sum())))
    if r < 2:
        raise InputError(f"partial rank r = {r}: no eigenvalue of the partial shape but "
                         "the constant's lies below the full shape's largest (is the partial "
                         "shape in the full shape's units?)")
    return r


def rank_mask(r, r_max: int) -> jax.Array:
    """(r_max,) 1.0 on the first r rows, 0.0 after: pads a batch of ranks to one size."""
    return (jnp.arange(r_max) < r).astype(jnp.float32)


def solve(A: jax.Array, B: jax.Array, mask: jax.Array | None = None,
          ridge: float = 0.0) -> jax.Array:
    """C12 (r, k) = argmin_C ‖C B − A‖² + μ‖C‖² for the partial shape's descriptors A (r, d)
    and the full shape's B (k, d): the transpose of the paper's X. ridge = 0 (the paper):
    least squares; ridge > 0: μ = ridge · tr(B Bᵀ) / k, a weight relative to the features'
    size, which keeps C bounded where B's rows are nearly dependent (as an untrained
    network's are). Rows of A where `mask` (r,) is 0 are dropped (their rows of C12 come
    out 0), so ranks padded to one size batch exactly."""
    if mask is not None:
        A = A * mask[:, None]
    if ridge == 0.0:
        return jnp.linalg.lstsq(B.T, A.T)[0].T
    G = B @ B.T
    G = G + ridge * jnp.trace(G) / B.shape[0] * jnp.eye(B.shape[0], dtype=B.dtype)
    return jnp.linalg.solve(G, B @ A.T).T


def solve_penalised(A: jax.Array, B: jax.Array, evals_full: jax.Array,
                    evals_partial: jax.Array, penalty: str = "resolvent", alpha: float = 1.0,
                    mask: jax.Array | None = None) -> jax.Array:
    """C12 (r, k) by `fmap.solve_penalised` from the partial shape's descriptors A (r, d)
    and the full shape's B (k, d), with the `penalty` mask on evals_full (k,) and
    evals_partial (r,): the resolvent mask, zero where the two eigenvalues match, runs
    along the slanted diagonal (a partial shape's eigenvalues grow faster), a soft form of
    Rodolà et al.'s prior. Rows where `mask` (r,) is 0 are padding: they come out 0, and
    their eigenvalues (past the rank, above the full basis's largest) count as 0, so the
    mask's scale (the joint maximum) is the unpadded pair's."""
    if mask is not None:
        A, evals_partial = A * mask[:, None], evals_partial * mask
    return fmap.solve_penalised(B, A, evals_full, evals_partial, penalty, alpha)


def off_diagonal(C12: jax.Array, evals_full: jax.Array, relative: bool = False) -> jax.Array:
    """off(XᵀΛX) = Σ_{i≠j} (C12 Λ C12ᵀ)_ij², X = C12ᵀ (k, r), evals_full (k,); relative:
    divided by ‖XᵀΛX‖², so that the size of X does not count (a small X is not a good one)."""
    G = C12 @ (evals_full[:, None] * C12.T)
    total = (G ** 2).sum()
    off = total - (jnp.diag(G) ** 2).sum()
    return off / (total + 1e-30) if relative else off


def orthogonality_energy(C12: jax.Array, mask: jax.Array | None = None) -> jax.Array:
    """‖C12 C12ᵀ − I_r‖², C12 (r, k): zero when the partial shape's first r eigenfunctions
    stay orthonormal pulled back from the full shape, as under a true partial map whose r
    fits the basis; rows where `mask` (r,) is 0 are padding (their target is 0)."""
    eye = jnp.eye(C12.shape[0]) if mask is None else jnp.diag(mask)
    return ((C12 @ C12.T - eye) ** 2).sum()


def to_p2p(C12: jax.Array, evecs_full: jax.Array, evecs_partial: jax.Array) -> jax.Array:
    """p2p_21 (n2,): each vertex of the partial shape → nearest row of evecs_full[:, :k] C12ᵀ,
    the full shape's eigenfunctions combined by X, in the partial shape's first r
    coordinates. C12 (r, k); evecs_full (n1, ≥k); evecs_partial (n2, ≥r)."""
    r, k = C12.shape
    if k > evecs_full.shape[1] or r > evecs_partial.shape[1]:
        raise InputError(f"C12 {C12.shape} needs {k} full and {r} partial eigenvectors, got "
                         f"{evecs_full.shape[1]} and {evecs_partial.shape[1]}")
    check_finite("C12", C12)
    return nn_query(evecs_full[:, :k] @ C12.T, evecs_partial[:, :r],
                    chunk=default_chunk(evecs_full.shape[0]))


def zoomout_schedule(evals_partial, evals_full, k0: int, k_final: int, step,
                     cap: int | None = None) -> tuple[tuple[int, int], ...]:
    """((k, r), ...): the sizes of a rank-aware ZoomOut from k0 to k_final full
    eigenpairs through `fmapjax.zoomout.sizes(k0, k_final, step)` (k0 first), each with
    its rank r = `rank` against the first k full eigenvalues (capped by `cap` and by the
    partial basis's size): the map grows along its slanted diagonal instead of as a
    square."""
    evals_partial, evals_full = np.asarray(evals_partial), np.asarray(evals_full)
    if k_final > len(evals_full):
        raise InputError(f"zoomout to k={k_final} needs {k_final} full eigenpairs, got "
                         f"{len(evals_full)}")
    cap = len(evals_partial) if cap is None else min(cap, len(evals_partial))
    return tuple((k, rank(evals_partial, evals_full[:k], cap))
                 for k in (k0, *zoomout_sizes(k0, k_final, step)))


@programs.kept(static_argnames=("schedule", "chunk"))
def _zoomout(C12, evecs_full, evecs_partial, evecs_trans_partial, schedule, chunk):
    p2p_21 = nn_query(evecs_full[:, : C12.shape[1]] @ C12.T, evecs_partial[:, : C12.shape[0]],
                      chunk=chunk)
    for k, r in schedule[1:]:
        C12 = from_p2p(p2p_21, evecs_full[:, :k], evecs_trans_partial[:r])
        p2p_21 = nn_query(evecs_full[:, :k] @ C12.T, evecs_partial[:, :r], chunk=chunk)
    return C12, p2p_21


def zoomout(C12: jax.Array, evecs_full: jax.Array, evecs_partial: jax.Array,
            evecs_trans_partial: jax.Array, schedule) -> tuple[jax.Array, jax.Array]:
    """Refine C12 (r0, k0) through the sizes of `schedule` (`zoomout_schedule`; its first
    entry is C12's shape): alternately the point map of the current C12 (`to_p2p`) and
    C12 = evecs_trans_partial[:r] evecs_full[p2p_21, :k] at the next size. Returns
    (C12 (r, k) at the last size, p2p_21 (n2,) from it). One compile per schedule and mesh
    sizes."""
    schedule = tuple((int(k), int(r)) for k, r in schedule)
    if not schedule or tuple(C12.shape) != schedule[0][::-1]:
        raise InputError(f"the schedule must start at C12's shape (r, k) = {C12.shape}")
    k_max, r_max = max(k for k, _ in schedule), max(r for _, r in schedule)
    if k_max > evecs_full.shape[1] or r_max > min(evecs_partial.shape[1],
                                                  evecs_trans_partial.shape[0]):
        raise InputError(f"the schedule needs {k_max} full and {r_max} partial eigenvectors")
    check_finite("C12", C12)
    return _zoomout(C12, evecs_full, evecs_partial, evecs_trans_partial, schedule=schedule,
                    chunk=default_chunk(evecs_full.shape[0]))
