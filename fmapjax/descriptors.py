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
