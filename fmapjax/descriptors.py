"""Spectral point descriptors: heat and wave kernel signatures (HKS, WKS), in JAX.

Both take evals (k,) ascending and M-orthonormal evecs (n, k); the zero eigenpair carries
no information and is skipped. Output (n, t): one column per time or energy.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def hks(evals: jax.Array, evecs: jax.Array, times: jax.Array) -> jax.Array:
    """HKS(x, t) = Σ_i exp(−t λ_i) φ_i(x)², times (t,)."""
    ev, phi = evals[1:], evecs[:, 1:]
    return (phi ** 2) @ jnp.exp(-ev[:, None] * times[None, :])


def hks_times(evals: jax.Array, n_times: int = 100) -> jax.Array:
    """Log-spaced times from 4 ln10 / λ_max to 4 ln10 / λ_1 (Sun et al. 2009)."""
    lo, hi = 4 * jnp.log(10.0) / evals[-1], 4 * jnp.log(10.0) / evals[1]
    return jnp.geomspace(lo, hi, n_times)


def wks(evals: jax.Array, evecs: jax.Array, n_energies: int = 100,
        variance: float = 7.0) -> jax.Array:
    """WKS (Aubry et al. 2011): Σ_i g_e(log λ_i) φ_i(x)² / Σ_i g_e(log λ_i), with Gaussian
    g_e of width σ = variance · (log λ_max − log λ_1) / n_energies centred at energies
    e spread over [log λ_1 + 2σ, log λ_max − 2σ] (pyFM's settings)."""
    ev, phi = evals[1:], evecs[:, 1:]
    log_ev = jnp.log(jnp.maximum(ev, 1e-12))
    e_min, e_max = log_ev[0], log_ev[-1]
    sigma = variance * (e_max - e_min) / n_energies
    energies = jnp.linspace(e_min + 2 * sigma, e_max - 2 * sigma, n_energies)
    coefs = jnp.exp(-((energies[:, None] - log_ev[None, :]) ** 2) / (2 * sigma ** 2))  # (t, k)
    return (phi ** 2) @ (coefs / coefs.sum(1, keepdims=True)).T


def normalise(descr: jax.Array, mass: jax.Array) -> jax.Array:
    """Scale each column to unit L2(M) norm, so descriptors weigh alike in a fit."""
    return descr / jnp.sqrt((mass[:, None] * descr ** 2).sum(0, keepdims=True))


# --------------------------------------------------------------------------------------
# Operators of descriptors in the reduced basis (pyFM's descriptor-preservation terms)


def multiplication_operators(descr: jax.Array, evecs: jax.Array, mass: jax.Array) -> jax.Array:
    """(t, k, k) Φᵀ M diag(f) Φ for each descriptor column f of descr (n, t)."""
    return jnp.einsum("nk,nt,nl->tkl", evecs * mass[:, None], descr, evecs)


def face_gradient_basis(vertices, faces):
    """(grad (m, 3, 3), normals (m, 3), areas (m,)): the gradient of each face's three hat
    functions, the faces' unit normals and their areas.

    grad[t, a] is ∇φ of the a-th vertex of face t: n × (opposite edge) / (2 area).
    """
    import numpy as np

    v = vertices[faces]  # (m, 3, 3)
    n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    dbl_area = np.linalg.norm(n, axis=1, keepdims=True)
    n = n / dbl_area
    opposite = np.stack([v[:, 2] - v[:, 1], v[:, 0] - v[:, 2], v[:, 1] - v[:, 0]], 1)
    grad = np.cross(n[:, None, :], opposite) / dbl_area[:, :, None]
    return grad, n, dbl_area[:, 0] / 2


def orientation_operators(descr, evecs, vertices, faces) -> jax.Array:
    """(t, k, k) O_f[i, j] = ∫ φ_i ⟨n × ∇f, ∇φ_j⟩ dA for each descriptor column f (n, t).

    Its sign flips under a reflection, so `C O1_f ≈ O2_f C` prefers orientation-preserving
    maps (Ren et al. 2018, pyFM's `w_orient`). Integrated per face: face area × mean of φ_i
    over the face's vertices × the constant in-face inner product.
    """
    import numpy as np

    grad, n, face_area = face_gradient_basis(np.asarray(vertices), np.asarray(faces))
    return orientation_operators_on(descr, evecs, grad, n, face_area, faces)


def orientation_operators_on(descr, evecs, grad, normals, face_area, faces) -> jax.Array:
    """`orientation_operators` from the faces' gradient basis (`face_gradient_basis`):
    grad (m, 3, 3), normals (m, 3), face_area (m,), faces (m, 3). Pure JAX, so it traces."""
    phi_f = evecs[faces]  # (m, 3, k)
    grad_phi = jnp.einsum("mad,mak->mdk", grad, phi_f)  # (m, 3, k): ∇φ_j per face
    grad_f = jnp.einsum("mad,mat->mdt", grad, descr[faces])  # (m, 3, t)
    rot = jnp.cross(normals[:, :, None], grad_f, axisa=1, axisb=1, axisc=1)  # (m, 3, t)
    inner = jnp.einsum("mdt,mdk->mtk", rot, grad_phi)  # (m, t, k)
    weighted_phi = face_area[:, None] * phi_f.mean(1)  # (m, k)
    return jnp.einsum("mi,mtj->tij", weighted_phi, inner)
