"""Unsupervised, supervised and partial functional-map losses, one pair at a time.

Each function takes one pair's maps and returns a scalar; `jax.vmap` over a batch of pairs
and a mean give the batch loss. Norms are squared Frobenius norms (sums, not means), as in
the paper; the one exception is `unsup_fmnet`, a mean over point pairs as in Halimi et al.

Eigenvalue scaling (E3): the paper uses raw eigenvalues of its shapes. Raw eigenvalues
scale as 1/area, so the weight 0.001 only means something at a fixed scale; `fmap_loss`
takes whichever eigenvalues it is given, and the training config states which (raw on
unit-area shapes, or divided by their maximum).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from fmapjax import partial
from fmapjax.config import LossWeights
from fmapjax.fmap import (bijectivity_energy, commutativity_energy, from_p2p,
                          orthogonality_energy, solve_penalised)


def bijectivity(C12: jax.Array, C21: jax.Array) -> jax.Array:
    """E1 = ‖C12 C21 − I‖² + ‖C21 C12 − I‖²."""
    return bijectivity_energy(C12, C21) + bijectivity_energy(C21, C12)


def orthogonality(C12: jax.Array, C21: jax.Array) -> jax.Array:
    """E2 = ‖C12ᵀ C12 − I‖² + ‖C21ᵀ C21 − I‖²."""
    return orthogonality_energy(C12) + orthogonality_energy(C21)


def laplacian_commutativity(C12, C21, evals1, evals2) -> jax.Array:
    """E3 = ‖C12 Λ1 − Λ2 C12‖² + ‖C21 Λ2 − Λ1 C21‖²; evals1 (k1,), evals2 (k2,)."""
    return commutativity_energy(C12, evals1, evals2) + commutativity_energy(C21, evals2, evals1)


def fmap_loss(C12, C21, evals1, evals2, weights: LossWeights = LossWeights()):
    """(L, terms) for one pair: L the weighted sum of E1, E2, E3 (`weights`' first three),
    terms a dict of the three."""
    terms = {
        "bijectivity": bijectivity(C12, C21),
        "orthogonality": orthogonality(C12, C21),
        "laplacian": laplacian_commutativity(C12, C21, evals1, evals2),
    }
    total = sum(getattr(weights, name) * value for name, value in terms.items())
    return total, terms


def pair_loss(A, B, evals1, evals2, weights: LossWeights = LossWeights(),
              solver: str = "none", alpha: float = 1.0, extras=None):
    """(L, terms) of `fmap_loss` for the maps C12, C21 solved from one pair's projected
    features A (k1, d), B (k2, d) by `fmap.solve_penalised(solver, alpha)` ('none': the
    paper's lstsq), each direction solved alike: the training loss and the energy used
    to compare candidate frames are this one function.

    With `weights.unsup_fmnet` or `weights.supervised` set, the loss table's other terms
    are added, each summed over both directions, from `extras` (one pair's arrays of
    `prepare.sample_batch`): evecs1 (N1, k1), evecs2 (N2, k2), dist1 (N1, N1),
    dist2 (N2, N2) for `unsup_fmnet`; C12_gt (k2, k1), C21_gt (k1, k2) for `supervised`."""
    C12 = solve_penalised(A, B, evals1, evals2, solver, alpha)
    C21 = solve_penalised(B, A, evals2, evals1, solver, alpha)
    total, terms = fmap_loss(C12, C21, evals1, evals2, weights)
    if weights.unsup_fmnet:
        e = extras
        terms["unsup_fmnet"] = (unsup_fmnet(C12, e["evecs1"], e["evecs2"], e["dist1"], e["dist2"])
                                + unsup_fmnet(C21, e["evecs2"], e["evecs1"], e["dist2"],
                                              e["dist1"]))
        total = total + weights.unsup_fmnet * terms["unsup_fmnet"]
    if weights.supervised:
        terms["supervised"] = (supervised(C12, extras["C12_gt"])
                               + supervised(C21, extras["C21_gt"]))
        total = total + weights.supervised * terms["supervised"]
    return total, terms


def supervised(C12: jax.Array, C12_gt: jax.Array) -> jax.Array:
    """GeomFmaps' supervised loss ‖C12 − C12_gt‖²; C12_gt from `fmap.from_p2p` of the GT."""
    return ((C12 - C12_gt) ** 2).sum()


def soft_p2p(C12: jax.Array, evecs1: jax.Array, evecs2: jax.Array) -> jax.Array:
    """P21 (n2, n1) soft map of Unsup-FMNet: |Φ2 C12 Φ1ᵀ| with rows normalised to sum 1."""
    P = jnp.abs(evecs2[:, : C12.shape[0]] @ C12 @ evecs1[:, : C12.shape[1]].T)
    return P / (P.sum(1, keepdims=True) + 1e-12)


def unsup_fmnet(C12, evecs1, evecs2, dist1, dist2) -> jax.Array:
    """Unsup-FMNet's geodesic-distortion loss mean((P21 D1 P21ᵀ − D2)²) (Halimi et al. 2019),
    on sampled points: evecs (n, k) rows and geodesic matrices dist1 (n1, n1), dist2 (n2, n2)
    of those points."""
    P = soft_p2p(C12, evecs1, evecs2)
    return ((P @ dist1 @ P.T - dist2) ** 2).mean()


def supervised_from_p2p(C12, p2p_21, evecs1, evecs_trans2) -> jax.Array:
    """`supervised` with the ground truth given as a point map p2p_21 (n2,)."""
    k2, k1 = C12.shape
    return supervised(C12, from_p2p(p2p_21, evecs1[:, :k1], evecs_trans2[:k2]))


# --------------------------------------------------------------------------------------
# Partial shapes


def partial_loss(A_partial, B_full, evals_full, mask=None, ridge: float = 0.0,
                 relative: bool = False, orthogonality: float = 0.0,
                 evals_partial=None, alpha: float = 0.0) -> jax.Array:
    """The paper's partial-matching loss off(XᵀΛX) (`partial.off_diagonal`, `relative` to
    ‖XᵀΛX‖² or not), X solved from the partial shape's descriptors A_partial (r, d) and the
    full shape's B_full (k, d) (`partial.solve` with `ridge`; rows of A where `mask` (r,)
    is 0 are padding), plus `orthogonality` · `partial.orthogonality_energy` (the partial
    shape's first r eigenfunctions stay orthonormal when pulled back from the full shape).

    The paper's loss is the first term alone (ridge 0, not relative, orthogonality 0). On
    SHREC'16 it is minimised by features that are nearly constant: A and B then live in
    their first row, C12 has rank one, and XᵀΛX is diagonal for a meaningless map
    (docs/LAB_NOTES.md); the orthogonality term rules that out.

    alpha > 0: X solved instead as inference solves it (`pipeline.match_partial`):
    `partial.solve_penalised` with the resolvent mask on evals_full (k,) and evals_partial
    (r,) at that weight."""
    if alpha > 0:
        C12 = partial.solve_penalised(A_partial, B_full, evals_full, evals_partial,
                                      "resolvent", alpha, mask)
    else:
        C12 = partial.solve(A_partial, B_full, mask, ridge)
    loss = partial.off_diagonal(C12, evals_full, relative)
    if orthogonality:
        loss = loss + orthogonality * partial.orthogonality_energy(C12, mask)
    return loss
