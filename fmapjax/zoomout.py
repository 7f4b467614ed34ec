"""ZoomOut (Melzi et al. 2019): refine a functional map by spectral upsampling.

From C12 (k0, k0), alternate p2p_21 = nearest neighbours of evecs2[:, :k] among
evecs1[:, :k] C12ᵀ, and C12 = evecs_trans2[:k'] evecs1[p2p_21, :k'], with k' = k + step,
up to k_final. One `jit` per (n1, n2, k0, k_final, step): the loop is unrolled over the
static sizes, so each step runs at its own size without masking.
"""

from __future__ import annotations

import jax

from fmapjax import programs
from fmapjax.errors import InputError
from fmapjax.fmap import check_finite, default_chunk, from_p2p, nn_query


@programs.kept(static_argnames=("k_final", "step", "chunk"))
def _zoomout(C12, evecs1, evecs2, evecs_trans2, k_final, step, chunk):
    k = C12.shape[0]
    while True:
        p2p_21 = nn_query(evecs1[:, :k] @ C12.T, evecs2[:, :k], chunk=chunk)
        if k >= k_final:
            return C12, p2p_21
        k = min(k + step, k_final)
        C12 = from_p2p(p2p_21, evecs1[:, :k], evecs_trans2[:k])


def zoomout(C12: jax.Array, evecs1: jax.Array, evecs2: jax.Array, evecs_trans2: jax.Array,
            k_final: int, step: int = 1) -> tuple[jax.Array, jax.Array]:
    """Refine a square C12 (k0, k0) to (k_final, k_final).

    evecs1 (n1, ≥k_final), evecs2 (n2, ≥k_final), evecs_trans2 (≥k_final, n2).
    Returns (C12 (k_final, k_final), p2p_21 (n2,), 0-based, from the final map).
    """
    k0 = C12.shape[0]
    if C12.shape != (k0, k0):
        raise InputError(f"zoomout needs a square C12, got {C12.shape}")
    if k_final < k0 or step < 1:
        raise InputError(f"need k_final ≥ {k0} and step ≥ 1, got {k_final}, {step}")
    check_finite("C12", C12)
    if min(evecs1.shape[1], evecs2.shape[1], evecs_trans2.shape[0]) < k_final:
        raise InputError(f"k_final={k_final} is larger than the bases "
                         f"({evecs1.shape[1]}, {evecs2.shape[1]} eigenvectors)")
    return _zoomout(C12, evecs1, evecs2, evecs_trans2, k_final=k_final, step=step,
                    chunk=default_chunk(evecs1.shape[0]))
