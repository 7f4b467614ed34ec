"""Library calls behind the CLI: whole matching pipelines from two meshes to a point map.

`match_axiomatic`: WKS descriptors → regularised functional map → p2p → ZoomOut.
"""

from __future__ import annotations

import dataclasses
import time

import jax.numpy as jnp
import numpy as np

from fmapjax import descriptors, fmap, zoomout
from fmapjax.mesh import Mesh, normalise
from fmapjax.spectral import Spectrum, cached_eigenpairs


@dataclasses.dataclass(frozen=True)
class AxiomaticConfig:
    """Settings of the axiomatic pipeline (pyFM Quickstart's where they exist).

    k: size of the fitted map; k_descr: eigenpairs behind the WKS; n_descr energies, every
    `descr_step`-th kept; alpha: weight of the Laplacian penalty of `mask`
    ('resolvent' or 'laplacian'); ZoomOut from k to `zoomout_k` in steps of `zoomout_step`.
    """

    k: int = 30
    k_descr: int = 100
    n_descr: int = 100
    descr_step: int = 2
    alpha: float = 1e-1
    mask: str = "resolvent"
    zoomout_k: int = 110
    zoomout_step: int = 5

    @property
    def k_spectrum(self) -> int:
        return max(self.k, self.k_descr, self.zoomout_k)


@dataclasses.dataclass(frozen=True, eq=False)
class Match:
    """Result of a pipeline. p2p_21 (n2,) 0-based maps shape 2's vertices to shape 1's;
    `C12` (k, k) is the fitted map, `C12_zo`/`p2p_21_zo` after ZoomOut (None if skipped);
    `seconds` the wall time of each stage."""

    C12: np.ndarray
    p2p_21: np.ndarray
    C12_zo: np.ndarray | None
    p2p_21_zo: np.ndarray | None
    seconds: dict

    @property
    def best(self) -> np.ndarray:
        return self.p2p_21 if self.p2p_21_zo is None else self.p2p_21_zo


def spectrum(mesh: Mesh, k: int, cache_dir=None) -> Spectrum:
    """Eigenpairs of `mesh` after centring and scaling to unit area (the pipelines' frame)."""
    return cached_eigenpairs(normalise(mesh), k, cache_dir)


def wks_coefficients(spec: Spectrum, config: AxiomaticConfig) -> jnp.ndarray:
    """(k, d) WKS descriptors (area-normalised) projected on the first k eigenvectors."""
    kd = config.k_descr
    d = descriptors.wks(jnp.asarray(spec.evals[:kd]), jnp.asarray(spec.evecs[:, :kd]),
                        config.n_descr)[:, :: config.descr_step]
    d = descriptors.normalise(d, jnp.asarray(spec.mass))
    return fmap.project(jnp.asarray(spec.evecs_trans), d, config.k)


def match_axiomatic(mesh1: Mesh, mesh2: Mesh, config: AxiomaticConfig = AxiomaticConfig(),
                    refine: bool = True, cache_dir=None) -> Match:
    """Match two meshes with no learning: p2p_21 maps mesh2's vertices to mesh1's."""
    t = {}
    t0 = time.perf_counter()
    s1 = spectrum(mesh1, config.k_spectrum, cache_dir)
    s2 = spectrum(mesh2, config.k_spectrum, cache_dir)
    t["spectrum"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    A, B = wks_coefficients(s1, config), wks_coefficients(s2, config)
    ev1, ev2 = jnp.asarray(s1.evals[: config.k]), jnp.asarray(s2.evals[: config.k])
    mask = (fmap.resolvent_mask(ev1, ev2) if config.mask == "resolvent"
            else fmap.laplacian_mask(ev1, ev2))
    C12 = fmap.solve_regularised(A, B, mask, config.alpha)
    evecs1, evecs2 = jnp.asarray(s1.evecs), jnp.asarray(s2.evecs)
    p2p_21 = fmap.to_p2p(C12, evecs1, evecs2).block_until_ready()
    t["fit"] = time.perf_counter() - t0

    C12_zo = p2p_21_zo = None
    if refine:
        t0 = time.perf_counter()
        C12_zo, p2p_21_zo = zoomout.zoomout(C12, evecs1, evecs2, jnp.asarray(s2.evecs_trans),
                                            config.zoomout_k, config.zoomout_step)
        p2p_21_zo = np.asarray(p2p_21_zo)
        C12_zo = np.asarray(C12_zo)
        t["zoomout"] = time.perf_counter() - t0
    return Match(np.asarray(C12), np.asarray(p2p_21), C12_zo, p2p_21_zo, t)
