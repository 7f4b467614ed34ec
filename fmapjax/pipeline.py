"""Matching pipelines on prepared shapes: from two meshes or two shapes' features to
functional and point maps. `fmapjax.matching.match` composes them with alignment and file
rows for users.

- `match_axiomatic`: WKS descriptors → regularised functional map → p2p → ZoomOut.
- `match_features` / `match_projections`: the learned pipeline from per-vertex features
  (or their spectral projections) → penalised fmap → p2p → ZoomOut, with the inference
  settings of an `EvalConfig`.
- `match_partial`: a partial shape into a full one from per-vertex features → C12 (r, k)
  → p2p → rank-aware ZoomOut (`fmapjax.partial`).
"""

from __future__ import annotations

import dataclasses
import functools
import time
from typing import Callable

import jax.numpy as jnp
import numpy as np

from fmapjax import descriptors, fmap, partial, programs, zoomout
from fmapjax.config import AxiomaticConfig, EvalConfig
from fmapjax.data.prepare import PartialPair, Shape, draw
from fmapjax.errors import InputError
from fmapjax.mesh import Mesh, area, normalise, spread_samples, vertex_weights
from fmapjax.nets.pointnet2 import features
from fmapjax.spectral import Spectrum, cached_eigenpairs


@dataclasses.dataclass(frozen=True, eq=False)
class Match:
    """Result of a pipeline. p2p_21 (n2,) 0-based maps shape 2's vertices to shape 1's;
    `C12` (k, k) is the fitted map, `C12_zo`/`p2p_21_zo` after ZoomOut (None if skipped);
    `seconds` the wall time of each stage. p2p_21, the fitted map's point map, is computed
    by `fitted()` when first read: `fmapjax match` reads it only where it keeps this
    candidate, and it costs a nearest-neighbour query over every vertex (0.1–0.4 s on
    5000 vertices in a new process, its program's loading included)."""

    C12: np.ndarray
    C12_zo: np.ndarray | None
    p2p_21_zo: np.ndarray | None
    seconds: dict
    fitted: Callable[[], np.ndarray] = dataclasses.field(repr=False)

    @functools.cached_property
    def p2p_21(self) -> np.ndarray:
        return np.asarray(self.fitted())

    @property
    def best(self) -> np.ndarray:
        return self.p2p_21 if self.p2p_21_zo is None else self.p2p_21_zo


def fit_terms(terms1: tuple, s1: Spectrum, terms2: tuple, s2: Spectrum,
              config: AxiomaticConfig) -> jnp.ndarray:
    """C12 (k, k) minimising the axiomatic energy of `config` (closed form, one solve) from
    each shape's `shape_terms` and spectrum; C21 is fit_terms(terms2, s2, terms1, s1,
    config), from the same terms."""
    return _fit_terms(*terms1, *terms2, s1.evals[:config.k], s2.evals[:config.k], config)


def shape_terms(mesh: Mesh, spec: Spectrum, config: AxiomaticConfig) -> tuple:
    """`_shape_terms` of one shape for `config`."""
    k, kd = config.k, config.k_descr
    grad, normals, face_area = descriptors.face_gradient_basis(mesh.vertices, mesh.faces)
    # Vertex and face rows padded to their `bucket`s, with zero mass, area and gradient,
    # which add nothing to any term: one program per bucket, not one per mesh size.
    pad = fmap.pad_rows
    return _shape_terms(spec.evals[:kd], pad(spec.evecs[:, :max(k, kd)]), pad(spec.mass),
                        pad(spec.evecs_trans[:k], axis=1), pad(grad), pad(normals),
                        pad(face_area), pad(mesh.faces), k=k, n_descr=config.n_descr,
                        step=config.descr_step)


# One program each (kept between processes): eagerly, these were ~110 small programs, each
# compiled, or read from XLA's cache, in every new process.
@programs.kept(static_argnames=("k", "n_descr", "step"))
def _shape_terms(evals, evecs, mass, evecs_trans, grad, normals, face_area, faces, *, k: int,
                 n_descr: int, step: int):
    """(coefs (k, t), multiplication operators (t, k, k), orientation operators (t, k, k)) of
    one shape's normalised WKS: evals (kd,), evecs (n, ≥ max(k, kd)), mass (n,), evecs_trans
    (k, n), the faces' gradient basis (`descriptors.face_gradient_basis`), faces (m, 3)."""
    d = descriptors.wks(evals, evecs[:, :len(evals)], n_descr)[:, ::step]
    d = descriptors.normalise(d, mass)
    return (evecs_trans @ d, descriptors.multiplication_operators(d, evecs[:, :k], mass),
            descriptors.orientation_operators_on(d, evecs[:, :k], grad, normals, face_area,
                                                 faces))


@programs.kept(static_argnums=8)
def _fit_terms(A, X_d, X_o, B, Y_d, Y_o, ev1, ev2, config: AxiomaticConfig):
    mask = fmap.penalty_mask(config.mask, ev1, ev2)
    w = jnp.array([config.w_descr, config.w_lap, config.w_dcomm, config.w_orient])
    w = w / w.sum() / term_scales(A, B, mask, (X_d, Y_d), (X_o, Y_o))
    root_d = jnp.sqrt(w[2]) * jnp.ones(len(X_d))
    root = jnp.concatenate([root_d, jnp.sqrt(w[3]) * jnp.ones(len(X_o))])[:, None, None]
    return fmap.solve_quadratic(jnp.sqrt(w[0]) * A, jnp.sqrt(w[0]) * B, mask, w[1],
                                root * jnp.concatenate([X_d, X_o]),
                                root * jnp.concatenate([Y_d, Y_o]), 1.0)


def term_scales(A, B, mask, descr_ops, orient_ops) -> jnp.ndarray:
    """(4,) typical sizes of the descriptor, Laplacian, descriptor-commutativity and
    orientation terms, by which they are divided so that only the weights' ratios matter.

    The same normalisers as pyFM 1.3's `canonical_taus` (so its weights carry over): with
    m = min(k1, k2) and p_eff = (tr G)² / ‖G‖² the effective number of descriptors
    (G = Aᵀ A without the constant mode),
    descr ‖A‖² m / k1 / p_eff; lap m Σ mask / (k1 k2);
    ops m / (k1 k2) Σ_f (k2 ‖X_f‖² + k1 ‖Y_f‖² − 2 tr X_f tr Y_f) / p_eff (no trace term
    for the skew orientation operators).
    """
    k1, k2 = A.shape[0], B.shape[0]
    m = min(k1, k2)

    def p_eff(F):
        G = F[1:].T @ F[1:]
        return jnp.trace(G) ** 2 / (G ** 2).sum()

    pe = (p_eff(A) + p_eff(B)) / 2

    def ops(X, Y, skew):
        total = k2 * (X ** 2).sum() + k1 * (Y ** 2).sum()
        if not skew:
            total = total - 2 * (jnp.trace(X, axis1=1, axis2=2) * jnp.trace(Y, axis1=1, axis2=2)).sum()
        return total * m / (k1 * k2) / pe

    return jnp.stack([m * (A[1:] ** 2).sum() / k1 / pe, m * mask.sum() / (k1 * k2),
                      ops(*descr_ops, False), ops(*orient_ops, True)])


def zoomout_samples(mesh1: Mesh, mesh2: Mesh, count: int) -> tuple | None:
    """`zoomout.zoomout`'s samples for a map from mesh1 to mesh2: (idx1, idx2, mass2),
    `count` vertices spread over each (`mesh.spread_samples`), each of mesh2's weighing the
    share of its area nearest it (`vertex_weights` of its cell) times mesh2's area; None
    (every vertex) where count is 0 or neither mesh has more vertices."""
    if not count or max(mesh1.n_vertices, mesh2.n_vertices) <= count:
        return None
    idx2, owner = spread_samples(mesh2, count)
    mass2 = np.bincount(owner, vertex_weights(mesh2), minlength=len(idx2)) * area(mesh2)
    return spread_samples(mesh1, count)[0], idx2, mass2


def match_axiomatic(mesh1: Mesh, mesh2: Mesh, config: AxiomaticConfig = AxiomaticConfig(),
                    refine: bool = True, cache_dir=None) -> Match:
    """Match two meshes with no learning: p2p_21 maps mesh2's vertices to mesh1's (both
    taken at unit area; spectra cached in `cache_dir` if given)."""
    t = {}
    t0 = time.perf_counter()
    mesh1, mesh2 = normalise(mesh1), normalise(mesh2)
    s1 = cached_eigenpairs(mesh1, config.k_spectrum, cache_dir)
    s2 = cached_eigenpairs(mesh2, config.k_spectrum, cache_dir)
    t["spectrum"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    t1, t2 = shape_terms(mesh1, s1, config), shape_terms(mesh2, s2, config)
    C12 = fit_terms(t1, s1, t2, s2, config)
    C21 = fit_terms(t2, s2, t1, s1, config) if refine and config.bijective_steps else None
    evecs1, evecs2 = fmap.on_device(s1.evecs), fmap.on_device(s2.evecs)
    C12.block_until_ready()
    t["fit"] = time.perf_counter() - t0

    C12_zo = p2p_21_zo = None
    if refine:
        t0 = time.perf_counter()
        ab = zoomout_samples(mesh1, mesh2, config.zoomout_samples)
        C12_zo, p2p_21_zo = zoomout.zoomout(
            C12, evecs1, evecs2, fmap.on_device(s2.evecs_trans), config.zoomout_k,
            config.zoomout_step, ab)
        if C21 is not None:
            ba = zoomout_samples(mesh2, mesh1, config.zoomout_samples)
            p2p_12_zo = zoomout.zoomout(
                C21, evecs2, evecs1, fmap.on_device(s1.evecs_trans), config.zoomout_k,
                config.zoomout_step, ba)[1]
            p2p_21_zo = refine_bijective(p2p_21_zo, p2p_12_zo, s1, s2, config.zoomout_k,
                                         config.bijective_steps, bijective_samples(ab, ba))
            C12_zo = fmap.from_p2p(fmap.on_device(p2p_21_zo), evecs1[:, :config.zoomout_k],
                                   fmap.on_device(s2.evecs_trans[:config.zoomout_k]))
        p2p_21_zo = np.asarray(p2p_21_zo)
        C12_zo = np.asarray(C12_zo)
        t["zoomout"] = time.perf_counter() - t0
    return Match(np.asarray(C12), C12_zo, p2p_21_zo, t,
                 functools.partial(fmap.to_p2p, C12, evecs1, evecs2))


# --------------------------------------------------------------------------------------
# Learned pipeline


def sampled_projection(net_config, params, shape: Shape, k: int, n_points: int = 2048,
                       samples: int = 4, seed: int = 0, points: str = "vertices") -> jnp.ndarray:
    """(k, d) spectral projection evecs_trans[:k] F of a prepared shape's features,
    estimated as training does: the mean over `samples` seeded draws of `n_points` points
    (`prepare.draw`: vertices or points on the surface) of the drawn basis times the
    drawn points' features.

    One compile per `n_points`, whatever the mesh size, so it is the cheap projection for
    searches that evaluate many rotations of one shape (`align.learned_rotation`).
    """
    draws = [draw(np.random.default_rng([seed, r]), shape, n_points, points)
             for r in range(samples)]
    xyz = np.stack([x for x, _ in draws])  # (samples, n_points, 3): one network call
    evecs_trans = np.stack([e[:k] for _, e in draws])  # (samples, k, n_points)
    F = features(net_config, params, fmap.on_device(xyz))
    return _mean_projection(fmap.on_device(evecs_trans), F)


@programs.kept  # kept: eager ops would each load a program of their own in a new process
def _mean_projection(evecs_trans, F):
    """(k, d) mean over draws s of evecs_trans[s] (k, n) @ F[s] (n, d)."""
    return jnp.einsum("skn,snd->kd", evecs_trans, F) / evecs_trans.shape[0]


def match_features(feats1, spec1, feats2, spec2, k: int, options: EvalConfig = EvalConfig(),
                   refine: bool = True):
    """(C12 (k, k), p2p_21, p2p_21 after ZoomOut or None) from per-vertex features (n, d) of
    two shapes and their spectra `spec1`, `spec2` (a `Spectrum` or a prepared `Shape`: evals
    (≥k,), evecs (n, ≥k, or ≥options.zoomout_k to refine), evecs_trans (same, n)).

    C12 by `fmap.solve_penalised(options.mask, options.alpha)` ('none': plain lstsq); ZoomOut
    to `options.zoomout_k` in steps of `options.zoomout_step` (between
    `options.zoomout_samples` spread vertices of each shape where both are `Shape`s, whose
    meshes place them; between all vertices for `Spectrum`s) unless `refine` is False. The
    penalty matters: on FAUST_r (docs/LAB_NOTES.md) the CPU model scored 16.9 with lstsq and
    6.1 with the resolvent mask at alpha = 1.
    """
    A = fmap.project(fmap.on_device(spec1.evecs_trans), feats1, k)
    B = fmap.project(fmap.on_device(spec2.evecs_trans), feats2, k)
    meshes = isinstance(spec1, Shape) and isinstance(spec2, Shape)
    count = options.zoomout_samples if refine and meshes else 0

    def samples(a, b):
        return zoomout_samples(a.mesh, b.mesh, count) if count else None

    ab = samples(spec1, spec2)
    C12, p2p, p2p_zo = match_projections(A, spec1, B, spec2, options,
                                         options.zoomout_k if refine else None, samples=ab)
    if refine and options.bijective_steps:  # C21 from the same features, the other way
        ba = samples(spec2, spec1)
        p2p_12_zo = match_projections(B, spec2, A, spec1, options, options.zoomout_k,
                                      samples=ba)[2]
        p2p_zo = refine_bijective(p2p_zo, p2p_12_zo, spec1, spec2, options.zoomout_k,
                                  options.bijective_steps, bijective_samples(ab, ba))
    return C12, p2p, p2p_zo


def bijective_samples(ab: tuple | None, ba: tuple | None) -> tuple | None:
    """`zoomout.bijective`'s samples (idx1, idx2, mass1, mass2) from the two ZoomOuts'
    `zoomout_samples`: ab of mesh1 → mesh2 (idx1, idx2, mass2), ba of mesh2 → mesh1
    (idx2, idx1, mass1); None where they are None (every vertex)."""
    return None if ab is None else (ab[0], ab[1], ba[2], ab[2])


def refine_bijective(p2p_21, p2p_12, spec1, spec2, k: int, steps: int,
                     samples: tuple | None = None) -> np.ndarray:
    """p2p_21 (n2,) after `steps` of `zoomout.bijective` at size k with p2p_12 (n1,), both
    0-based and ZoomOut's results each way; spec1, spec2: `Spectrum`s or `Shape`s with at
    least k eigenpairs; samples: as `bijective_samples` gives them, or None (every
    vertex)."""
    return np.asarray(zoomout.bijective(
        p2p_21, p2p_12, fmap.on_device(spec1.evecs[:, :k]), fmap.on_device(spec2.evecs[:, :k]),
        fmap.on_device(spec1.evecs_trans[:k]), fmap.on_device(spec2.evecs_trans[:k]), steps,
        samples=samples)[0])


def fmap_energy(A, spec1, B, spec2, options: EvalConfig = EvalConfig()) -> float:
    """The unsupervised energy E1 + E2 + E3 (`losses.pair_loss`) of the pair's maps C12
    and C21, each solved from the projections A (k, d), B (k, d) as `match_projections`
    solves them."""
    k = A.shape[0]
    return float(_energy(A, B, fmap.on_device(spec1.evals[:k]), fmap.on_device(spec2.evals[:k]),
                         solver=options.mask, alpha=options.alpha))


@programs.kept(static_argnames=("solver", "alpha"))  # one program, not ~14 eager ones
def _energy(A, B, evals1, evals2, solver, alpha):
    from fmapjax.losses import pair_loss

    return pair_loss(A, B, evals1, evals2, solver=solver, alpha=alpha)[0]


def match_projections(A, spec1, B, spec2, options: EvalConfig = EvalConfig(),
                      zoomout_k: int | None = None, zoomout_step: int | tuple | None = None,
                      samples: tuple | None = None):
    """`match_features` from the projections A (k1, d), B (k2, d) of the two shapes'
    features: (C12 (k2, k1), p2p_21, p2p_21 after ZoomOut to `zoomout_k` or None), in
    steps of `zoomout_step` (None: `options.zoomout_step`), between `samples` (as
    `zoomout.zoomout` takes them: `zoomout_samples`; None: every vertex)."""
    k1, k2 = A.shape[0], B.shape[0]
    C12 = fmap.solve_penalised(A, B, fmap.on_device(spec1.evals[:k1]),
                               fmap.on_device(spec2.evals[:k2]), options.mask, options.alpha)
    e1, e2 = fmap.on_device(spec1.evecs), fmap.on_device(spec2.evecs)
    p2p = np.asarray(fmap.to_p2p(C12, e1, e2))
    p2p_zo = None
    if zoomout_k:
        step = options.zoomout_step if zoomout_step is None else zoomout_step
        p2p_zo = np.asarray(zoomout.zoomout(C12, e1, e2, fmap.on_device(spec2.evecs_trans),
                                            zoomout_k, step, samples)[1])
    return np.asarray(C12), p2p, p2p_zo


def match_partial(feats_full, feats_partial, pair: PartialPair, k: int,
                  options: EvalConfig = EvalConfig(), ridge: float = 0.0, refine: bool = True):
    """(C12 (r, k), p2p_21, p2p_21 after ZoomOut or None) of a prepared partial pair from
    per-vertex features (n1, d) of its full shape (shape 1) and (n2, d) of its partial shape
    (shape 2): p2p_21 maps the partial shape's vertices to the full one's, 0-based.

    C12 from the full shape's first k eigenfunctions and the partial shape's first r =
    `pair.rank`: by `partial.solve_penalised` with `options.mask` and `options.alpha` (the
    resolvent mask on the two spectra, slanted), or for mask 'none' by the training loss's
    `partial.solve` (with `ridge`). ZoomOut along the
    rank (`partial.zoomout`) to `options.zoomout_k` full eigenfunctions in steps of
    `options.zoomout_step`."""
    full, part = pair.full, pair.partial
    B = fmap.project(fmap.on_device(full.evecs_trans), feats_full, k)
    A = fmap.project(fmap.on_device(part.evecs_trans), feats_partial, pair.rank)
    if options.mask == "none":
        C12 = partial.solve(A, B, ridge=ridge)
    else:
        C12 = partial.solve_penalised(A, B, fmap.on_device(full.evals[:k]),
                                      fmap.on_device(part.evals[:pair.rank]), options.mask,
                                      options.alpha)
    e1, e2 = fmap.on_device(full.evecs), fmap.on_device(part.evecs)
    p2p = np.asarray(partial.to_p2p(C12, e1, e2))
    p2p_zo = None
    if refine:
        schedule = partial.zoomout_schedule(part.evals, full.evals, k, options.zoomout_k,
                                            options.zoomout_step)
        schedule = ((k, pair.rank),) + schedule[1:]  # starts where C12 is
        p2p_zo = np.asarray(partial.zoomout(C12, e1, e2, fmap.on_device(part.evecs_trans),
                                            schedule)[1])
    return np.asarray(C12), p2p, p2p_zo


@dataclasses.dataclass(frozen=True, eq=False)
class PartialFrame:
    """The outcome of `search_partial_frame`. candidates: one entry per frame tried, in the
    order tried, the input as given first, (rotation (3, 3), the turn applied to the partial
    shape's network input (xyz ↦ R xyz about its centroid); p2p_21 (n2,), the map scored;
    `quality.Score`); kept: the index of the one kept."""

    candidates: tuple
    kept: int

    @property
    def rotation(self) -> np.ndarray:
        return self.candidates[self.kept][0]

    @property
    def distortion(self) -> float:
        """The kept map's `quality.geodesic_distortion`."""
        return self.candidates[self.kept][2].distortion

    @property
    def distortion_as_given(self) -> float:
        return self.candidates[0][2].distortion

    @property
    def tried(self) -> int:
        return len(self.candidates)

    @property
    def degrees(self) -> float:
        from fmapjax.frames import rotation_angle

        return rotation_angle(self.rotation)


def frame_candidates(angles) -> list[np.ndarray]:
    """The turns (3, 3) `search_partial_frame` tries: the identity first, then ±a about x,
    y and z for each angle a (degrees, each in (0, 180]; ±180° counted once)."""
    from fmapjax.mesh import rotation_matrix

    try:
        angles = tuple(float(a) for a in angles)
    except (TypeError, ValueError):
        angles = ()
    if not angles or not all(np.isfinite(a) and 0 < a <= 180 for a in angles):
        raise InputError(f"eval.frame_angles={angles!r}: give one or more angles in "
                         "degrees, each in (0, 180]")
    pool = {}
    for R in [np.eye(3)] + [rotation_matrix(axis, sign * a) for a in angles
                            for axis in "xyz" for sign in (1, -1)]:
        pool.setdefault((np.round(R, 9) + 0.0).tobytes(), R)  # + 0.0: no -0.0
    return list(pool.values())


def axis_turns() -> list[np.ndarray]:
    """The 24 rotations (3, 3) that take the coordinate axes onto axes (the cube's turns),
    the identity first: every frame of a shape lies within 63° of one of them."""
    import itertools

    turns = [np.eye(3)]
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            R = np.zeros((3, 3))
            R[range(3), perm] = signs
            if np.linalg.det(R) > 0 and not np.array_equal(R, np.eye(3)):
                turns.append(R)
    return turns


def search_partial_frame(features_of, feats_full, pair: PartialPair, k: int,
                         options: EvalConfig = EvalConfig(), ridge: float = 0.0,
                         refine: bool = True):
    """`match_partial` with the partial shape's network input turned to the frame, among
    candidates, whose map is least distorted: (C12, p2p_21, p2p_21 after ZoomOut or None,
    `PartialFrame`). features_of: xyz (n2, 3) ↦ (n2, d) per-vertex features (the network on
    the partial shape's input, turned); feats_full (n1, d).

    Why: a network on raw xyz reads the frame, and a partial scan is rarely in the frame of
    its full shape (SHREC'16's are turned from their null shape's by a median 26°), while a
    map read in a wrong frame sends parts of the surface to the wrong parts, which
    distorts geodesic distances. The candidates: the input as given and its turns by ±a
    about x, y and z for each angle a of `options.frame_angles` (degrees); with
    `options.frame_any`, first the 24 `axis_turns`, then those turns about the one kept.
    Kept: the one whose map (after ZoomOut when `refine`) has the lowest geodesic
    distortion among those that keep orientation (`quality.choose`; a tie keeps the
    first). No ground truth."""
    from fmapjax import quality

    xyz = np.asarray(pair.partial.xyz, np.float64)
    score = quality.scorer(pair.full.mesh, pair.partial.mesh)
    maps, candidates = [], []

    def best_of(rotations, also=()) -> int:
        """Each turn's map scored; the index of the best of them and of `also`, earlier
        candidates (named first: a tie keeps them)."""
        first = len(candidates)
        for R in rotations:
            maps.append(match_partial(feats_full, features_of((xyz @ R.T).astype(np.float32)),
                                      pair, k, options, ridge, refine))
            p2p = maps[-1][1] if maps[-1][2] is None else maps[-1][2]
            candidates.append((R, p2p, score(p2p)))
        pool = (*also, *range(first, len(candidates)))
        return int(quality.choose({str(i): candidates[i][2] for i in pool}))

    if options.frame_any:
        kept = best_of(axis_turns())
        if options.frame_angles:
            around = candidates[kept][0]
            kept = best_of([L @ around for L in frame_candidates(options.frame_angles)[1:]],
                           also=(kept,))
    else:
        kept = best_of(frame_candidates(options.frame_angles))
    return (*maps[kept], PartialFrame(tuple(candidates), kept))
