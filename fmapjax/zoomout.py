"""ZoomOut (Melzi et al. 2019): refine a functional map by spectral upsampling; and the
bijective steps of Ren et al.'s discrete optimisation (2021) that can follow it.

`zoomout`: from C12 (k0, k0), alternate p2p_21 = nearest neighbours of evecs2[:, :k] among
evecs1[:, :k] C12ᵀ, and C12 = evecs_trans2[:k'] evecs1[p2p_21, :k'], with k' the next of
`sizes(k0, k_final, step)`. One `jit` per (bucket of n1, bucket of n2, k0, sizes): the
rows are padded to `fmap.bucket` sizes (padded rows of shape 1 are never matched, those of
shape 2 carry no mass), and the loop is unrolled over the static sizes, so each step runs
at its own k without masking. Given `samples` (spread vertices of each shape), the steps
run between those rows and only the final map over every vertex.

`bijective`: both point maps, p2p_21 and p2p_12, refined together at one size, each
asked to agree with its own functional map and with the inverse of the other's.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from fmapjax import programs
from fmapjax.errors import InputError
from fmapjax.fmap import (check_finite, default_chunk, from_p2p, nn_query, on_device, pad_rows,
                         to_p2p, unpad_rows)


def sizes(k0: int, k_final: int, step) -> tuple[int, ...]:
    """The sizes ZoomOut grows a (k0, k0) map through, k0 left out, ending at k_final.

    step: an int, or legs ((k1, s1), (k2, s2), ...): steps of s1 up to k1, then of s2 up
    to k2, and so on, then steps of the last s up to k_final. From k0 = 30, ((60, 2),
    (110, 10)) gives 32, 34, ..., 60, 70, ..., 110: small steps where the map is coarse
    and each step moves it most, larger ones where a step costs most (docs/RESULTS.md).
    """
    def positive(x) -> bool:
        return isinstance(x, int) and not isinstance(x, bool) and x >= 1

    legs = ((k_final, step),) if positive(step) else step
    if (not isinstance(legs, (tuple, list)) or not legs
            or not all(isinstance(g, (tuple, list)) and len(g) == 2 and all(map(positive, g))
                       for g in legs)):
        raise InputError(f"a ZoomOut step is an int ≥ 1 or legs [[k, step], ...] of ints "
                         f"≥ 1, got {step!r}")
    if k_final < k0:
        raise InputError(f"need k_final ≥ {k0}, got {k_final}")
    out, k = [], k0
    for until, s in (*legs, (k_final, legs[-1][1])):
        until = min(until, k_final)
        while k < until:
            k = min(k + s, until)
            out.append(k)
    return tuple(out)


@programs.kept(static_argnames=("sizes", "chunk"))
def _zoomout(C12, evecs1, evecs2, evecs_trans2, n1, sizes, chunk):
    k = C12.shape[0]
    p2p_21 = nn_query(evecs1[:, :k] @ C12.T, evecs2[:, :k], chunk=chunk, n_valid=n1)
    for k in sizes:
        C12 = from_p2p(p2p_21, evecs1[:, :k], evecs_trans2[:k])
        p2p_21 = nn_query(evecs1[:, :k] @ C12.T, evecs2[:, :k], chunk=chunk, n_valid=n1)
    return C12, p2p_21


def zoomout(C12: jax.Array, evecs1: jax.Array, evecs2: jax.Array, evecs_trans2: jax.Array,
            k_final: int, step=1, samples=None) -> tuple[jax.Array, jax.Array]:
    """Refine a square C12 (k0, k0) to (k_final, k_final) through `sizes(k0, k_final,
    step)`: step an int, or legs ((k1, s1), ...) as `sizes` reads them.

    evecs1 (n1, ≥k_final), evecs2 (n2, ≥k_final), evecs_trans2 (≥k_final, n2).
    samples: None (every step over all vertices), or (idx1 (m1,), idx2 (m2,), mass2 (m2,)):
    the steps between those rows of the two bases (vertices spread over each surface,
    `mesh.spread_samples`; mass2 the area each sample of shape 2 stands for, so that the
    maps integrate over the surface), and only the final p2p_21 over every vertex. A step
    costs m1·m2 distances instead of n1·n2: on FAUST_r (5000 vertices) 2000 samples ran
    about 3x faster at the same error (docs/RESULTS.md).
    Returns (C12 (k_final, k_final), p2p_21 (n2,), 0-based, from the final map).
    """
    if samples is not None:
        idx1, idx2, mass2 = (np.asarray(a) for a in samples)
        e2 = np.asarray(evecs2)[idx2]
        C12 = zoomout(C12, np.asarray(evecs1)[idx1], e2, (e2 * mass2[:, None]).T, k_final,
                      step)[0]
        return C12, to_p2p(C12, evecs1, evecs2)
    k0 = C12.shape[0]
    if C12.shape != (k0, k0):
        raise InputError(f"zoomout needs a square C12, got {C12.shape}")
    grow = sizes(k0, k_final, step)
    check_finite("C12", C12)
    if min(evecs1.shape[1], evecs2.shape[1], evecs_trans2.shape[0]) < k_final:
        raise InputError(f"k_final={k_final} is larger than the bases "
                         f"({evecs1.shape[1]}, {evecs2.shape[1]} eigenvectors)")
    n1, n2 = evecs1.shape[0], evecs2.shape[0]
    e1, e2 = pad_rows(evecs1), pad_rows(evecs2)
    C12, p2p_21 = _zoomout(C12, e1, e2, pad_rows(evecs_trans2, axis=1),
                           jnp.int32(n1), sizes=grow, chunk=default_chunk(e1.shape[0]))
    return C12, unpad_rows(p2p_21, n2)


@programs.kept(static_argnames=("iterations", "chunk1", "chunk2"))
def _bijective(C12, C21, evecs1, evecs2, evecs_trans1, evecs_trans2, root_w, n1, n2,
               iterations, chunk1, chunk2):
    # from the maps' C12, C21: `iterations` rounds of the two queries, the maps' Cs taken
    # again between rounds; rows past n1, n2 are padding (`pad_rows`), never matched
    for i in range(iterations):
        p2p_21 = nn_query(jnp.concatenate([evecs1 @ C12.T, root_w * (evecs1 @ C21)], 1),
                          jnp.concatenate([evecs2, root_w * evecs2], 1), chunk=chunk1,
                          n_valid=n1)
        p2p_12 = nn_query(jnp.concatenate([evecs2 @ C21.T, root_w * (evecs2 @ C12)], 1),
                          jnp.concatenate([evecs1, root_w * evecs1], 1), chunk=chunk2,
                          n_valid=n2)
        if i + 1 < iterations:
            C12 = from_p2p(p2p_21, evecs1, evecs_trans2)
            C21 = from_p2p(p2p_12, evecs2, evecs_trans1)
    return p2p_21, p2p_12


def _bijective_rounds(C12, C21, evecs1, evecs2, evecs_trans1, evecs_trans2, root_w,
                      iterations):
    n1, n2 = evecs1.shape[0], evecs2.shape[0]
    e1, e2 = pad_rows(evecs1), pad_rows(evecs2)
    p2p_21, p2p_12 = _bijective(C12, C21, e1, e2, pad_rows(evecs_trans1, axis=1),
                                pad_rows(evecs_trans2, axis=1), root_w, jnp.int32(n1),
                                jnp.int32(n2), iterations=iterations,
                                chunk1=default_chunk(e1.shape[0]),
                                chunk2=default_chunk(e2.shape[0]))
    return unpad_rows(p2p_21, n2), unpad_rows(p2p_12, n1)


def bijective(p2p_21: jax.Array, p2p_12: jax.Array, evecs1: jax.Array, evecs2: jax.Array,
              evecs_trans1: jax.Array, evecs_trans2: jax.Array, iterations: int,
              weight: float = 1.0, samples=None) -> tuple[jax.Array, jax.Array]:
    """Refine the two point maps p2p_21 (n2,) and p2p_12 (n1,) (0-based) together at the
    bases' size k: evecs1 (n1, k), evecs2 (n2, k), evecs_trans1 (k, n1), evecs_trans2
    (k, n2).

    Each of `iterations` steps takes C12 = evecs_trans2 evecs1[p2p_21] and C21 likewise,
    then p2p_21[i] = argmin_j ‖Φ1_j C12ᵀ − Φ2_i‖² + weight ‖Φ1_j C21 − Φ2_i‖² (ZoomOut's
    coupling, and bijectivity: Π21 Φ1 C21 = Φ2 C12 C21 ≈ Φ2), and p2p_12 symmetrically:
    Ren et al. 2021's coupling and bijectivity energies.
    samples: None (every step over all vertices), or (idx1 (m1,), idx2 (m2,), mass1 (m1,),
    mass2 (m2,)): the steps between those rows (spread vertices, each weighing the area it
    stands for, as `zoomout` takes them), the given maps read at them first, and one
    last step over every vertex from the samples' maps.
    Returns (p2p_21, p2p_12).
    """
    k = evecs1.shape[1]
    if evecs2.shape[1] != k or evecs_trans1.shape[0] != k or evecs_trans2.shape[0] != k:
        raise InputError(f"bases of one size k needed, got {evecs1.shape[1]}, "
                         f"{evecs2.shape[1]}, {evecs_trans1.shape[0]}, {evecs_trans2.shape[0]}")
    if iterations < 1 or weight < 0:
        raise InputError(f"need iterations ≥ 1 and weight ≥ 0, got {iterations}, {weight}")
    root_w = jnp.sqrt(jnp.float32(weight))
    p2p_21, p2p_12 = np.asarray(p2p_21), np.asarray(p2p_12)
    if samples is None:
        return _bijective_rounds(from_p2p(on_device(p2p_21), evecs1, evecs_trans2),
                                 from_p2p(on_device(p2p_12), evecs2, evecs_trans1), evecs1,
                                 evecs2, evecs_trans1, evecs_trans2, root_w, iterations)
    idx1, idx2, mass1, mass2 = (np.asarray(a) for a in samples)
    e1, e2 = np.asarray(evecs1), np.asarray(evecs2)
    st1, st2 = (e1[idx1] * mass1[:, None]).T, (e2[idx2] * mass2[:, None]).T
    # the given maps read at the samples (landing on any vertex), then rounds between them
    q21, q12 = _bijective_rounds(on_device(st2 @ e1[p2p_21[idx2]]),
                                 on_device(st1 @ e2[p2p_12[idx1]]), on_device(e1[idx1]),
                                 on_device(e2[idx2]), on_device(st1), on_device(st2), root_w,
                                 iterations)
    q21, q12 = idx1[np.asarray(q21)], idx2[np.asarray(q12)]  # as vertices of each shape
    return _bijective_rounds(on_device(st2 @ e1[q21]), on_device(st1 @ e2[q12]), evecs1,
                             evecs2, evecs_trans1, evecs_trans2, root_w, 1)
