"""Per-shape canonical orientation, found without ground-truth correspondences.

The common frame is the paper's weak supervision: up +y, facing +z (FAUST_r's own frame).
Two methods, composable:

- `geometric_rotation` (absolute, no reference): the up axis is the principal axis of
  largest variance of the surface (true of every FAUST_r and SCAPE_a shape, standing or
  crouching); its sign and the facing direction come from votes of simple shape statistics
  (mass skew along up, toes ahead of ankles). Fast, but the sign votes fail on some poses.
- `reference_rotation` (relative): match the shape to a reference shape already in the
  frame with the axiomatic pipeline (intrinsic, so blind to how the shape is turned), then
  fit the rotation to the matched points (robust Kabsch on the best-matched half). It
  recovers any rotation in SO(3).
- `learned_rotation` (refinement): the same fit on the map of a trained network, which is
  good on the whole body, so it removes the torso bias of the axiomatic fit on twisted poses.
- `learned_consensus_rotation` (several references): the axiomatic fit and learned pass
  against each, the estimates and their half turns scored by the learned energy against
  all of them; outvotes a reference that maps the shape flipped or in a bad pose.
- `agreement_rotation` (a veto): the learned maps in turns about up compared with the
  intrinsic axiomatic maps; turns a frame in which they clearly disagree (a twisted pose
  fitted in the frame of one part of the body).

`align_to` is the chain `fmapjax match` and `fmapjax align` run: `reference_rotation`, then
with a model `learned_rotation` and `agreement_rotation`. The rigid-frame type
(`Alignment`), rigid fits and alignment files live in `fmapjax.frames`.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from fmapjax.config import AxiomaticConfig
from fmapjax.errors import InputError
from fmapjax.frames import (HALF_TURN, IDENTITY, Alignment, apply, kabsch, nearest_rotation,
                            rotation_angle)
from fmapjax.mesh import Mesh, rotation_matrix, spread_samples, vertex_weights
from fmapjax.model import Model
from fmapjax.pipeline import fmap_energy, match_axiomatic, match_projections
from fmapjax.quality import orientation_share
from fmapjax.spectral import Spectrum
from fmapjax.data.prepare import Shape, turned

# Vertices the frame searches read their maps on (`on_samples`): ZoomOut between two 5k-vertex
# meshes costs (5000 / 1000)² = 25× the nearest-neighbour work of one between their samples,
# and a rigid fit or a mean gap over 1000 spread points moves little.
SAMPLES = 1000
# Their ZoomOuts' step, whatever the final refinement's (`eval.zoomout_step`): the chain was
# measured with it, and a search runs ZoomOut many times.
SEARCH_ZOOMOUT_STEP = 5
# The agreement check turns a frame where its disagreement is over this many times the
# lowest found, and, past one step, over it by this margin (√area): `refuting_yaw`.
AGREEMENT_RATIO, AGREEMENT_MARGIN = 1.25, 0.03


@dataclasses.dataclass(frozen=True, eq=False)
class Samples:
    """A prepared shape read at `SAMPLES` of its vertices (`on_samples`).

    idx: (m,) the vertices, spread over the surface (farthest points); spectrum: the
    shape's eigenpairs at those vertices (evals as the shape has them, evecs (m, k)), each
    sample standing for the vertices nearest it, its mass their area, so that
    `spectrum.evecs_trans` integrates over the surface; counts: (m,) how many vertices
    each stands for (a fit weighted by them counts vertices, as the full one did); areas:
    (m,) their area, summing to the shape's."""

    idx: np.ndarray
    spectrum: Spectrum
    counts: np.ndarray
    areas: np.ndarray


def on_samples(shape: Shape, count: int = SAMPLES) -> Samples:
    """`shape` (prepared, unit area) read at `count` spread vertices (all of a smaller
    mesh); the same for any rigid turn of it."""
    mesh = shape.mesh
    idx, owner = spread_samples(mesh, count)
    areas = np.bincount(owner, vertex_weights(mesh), minlength=len(idx))
    counts = np.bincount(owner, minlength=len(idx)).astype(np.float64)
    return Samples(idx, Spectrum(shape.evals, shape.evecs[idx], areas), counts, areas)


# --------------------------------------------------------------------------------------
# Absolute: principal axes and sign votes


def principal_axes(mesh: Mesh) -> tuple[np.ndarray, np.ndarray]:
    """(eigenvalues (3,) descending, axes (3, 3) as columns) of the area-weighted
    covariance of the surface."""
    w = vertex_weights(mesh)
    x = mesh.vertices - (w[:, None] * mesh.vertices).sum(0)
    cov = (w[:, None, None] * x[:, :, None] * x[:, None, :]).sum(0)
    ev, axes = np.linalg.eigh(cov)
    return ev[::-1], axes[:, ::-1]


def _frame(up: np.ndarray, forward: np.ndarray) -> np.ndarray:
    """Rotation whose rows are (x, y = up, z = forward), orthonormalised, det +1."""
    up = up / np.linalg.norm(up)
    forward = forward - (forward @ up) * up
    forward /= np.linalg.norm(forward)
    return np.stack([np.cross(up, forward), up, forward])


def toe_offset(x: np.ndarray, w: np.ndarray, up: np.ndarray, forward: np.ndarray) -> float:
    """How far the lowest 4% of the height (the feet) lies ahead, along `forward`, of the
    slice at 6–12% (the ankles): positive when toes point forward. x (n, 3) centred
    positions, w (n,) vertex weights. On FAUST_r in its true frame it is positive for all
    90 consistently faced shapes."""
    h = x @ up
    t = (h - h.min()) / np.ptp(h)
    foot, ankle = t < 0.04, (t > 0.06) & (t < 0.12)
    if w[foot].sum() == 0 or w[ankle].sum() == 0:
        return 0.0
    f = x @ forward
    return float((w[foot] * f[foot]).sum() / w[foot].sum()
                 - (w[ankle] * f[ankle]).sum() / w[ankle].sum())


def toes_ahead(mesh: Mesh) -> float:
    """`toe_offset` of `mesh` as it stands (up +y, facing +z), as a share of its height:
    > 0 when its feet point forward. FAUST_r's 100 shapes in their alignment file's frames
    give 0.014–0.122; SCAPE_a's 20 test shapes −0.051–0.30 (4 below 0; 2026-12-25)."""
    w = vertex_weights(mesh)
    x = mesh.vertices - (w[:, None] * mesh.vertices).sum(0)
    up = np.array([0.0, 1, 0])
    return toe_offset(x, w, up, np.array([0.0, 0, 1])) / max(float(np.ptp(x @ up)), 1e-12)


def geometric_rotation(mesh: Mesh) -> Alignment:
    """Absolute orientation from shape statistics alone (see the module docstring).

    Up = the principal axis of largest variance; its sign: the surface's mass skews
    towards the head (long legs below). Facing: of the two horizontal principal axes the
    one of smaller variance (shoulders span the larger), signed so that the lowest slice
    (the feet) lies ahead of the slice above it (toes ahead of ankles).
    Confidence: the product of how distinct the axes are and how clear the votes are.
    """
    ev, axes = principal_axes(mesh)
    w = vertex_weights(mesh)
    x = mesh.vertices - (w[:, None] * mesh.vertices).sum(0)
    up = axes[:, 0]
    h = x @ up
    skew = (w * h ** 3).sum() / (w * h ** 2).sum() ** 1.5
    if skew > 0:  # mass towards +h means a long tail (legs) towards −h: flip
        up, h = -up, -h
    fwd = axes[:, 2]
    toe = toe_offset(x, w, up, fwd)
    if toe < 0:
        fwd = -fwd
    distinct = min(1.0, (ev[0] / ev[1] - 1)) * min(1.0, 4 * (ev[1] / ev[2] - 1))
    clarity = min(1.0, abs(skew) / 0.2) * min(1.0, abs(toe) / (0.02 * np.ptp(h)))
    return Alignment(_frame(up, fwd), float(np.clip(distinct * clarity, 0, 1)), "geometric")


# --------------------------------------------------------------------------------------
# Relative: intrinsic matching to a reference, then a robust rigid fit


def weighted_quantile(x: np.ndarray, w: np.ndarray, q: float) -> float:
    """The value below which the share `q` of the total weight w (n,) of x (n,) lies."""
    order = np.argsort(x)
    cum = np.cumsum(w[order])
    return float(x[order][min(np.searchsorted(cum, q * cum[-1]), len(x) - 1)])


def robust_kabsch(src: np.ndarray, dst: np.ndarray, keep: float = 0.5, iterations: int = 5,
                  weights: np.ndarray | None = None):
    """Kabsch refit on the `keep` share (by weight) of pairs with the smallest residuals,
    repeated. src, dst (n, 3); weights (n,) or None (equal): with the source's vertex areas
    (`vertex_weights`) the fit is one of surfaces, not of vertex lists, so a mesh dense on
    one side does not pull it. Returns (R, weighted share of pairs within 10% of the
    shape's size after the fit)."""
    w = np.ones(len(src)) if weights is None else np.asarray(weights, dtype=np.float64)
    w = w / w.sum()
    R = kabsch(src, dst, w)
    a = src - (w[:, None] * src).sum(0)
    b = dst - (w[:, None] * dst).sum(0)
    for _ in range(iterations):
        res = np.linalg.norm(a @ R.T - b, axis=1)
        inliers = res <= weighted_quantile(res, w, keep)
        R = kabsch(src[inliers], dst[inliers], w[inliers])
    size = np.sqrt((w * (b ** 2).sum(1)).sum())
    res = np.linalg.norm(a @ R.T - b, axis=1)
    return R, float(w[res < 0.1 * size].sum())


def reference_rotation(mesh: Mesh, reference: Mesh, reference_alignment: Alignment = IDENTITY,
                       name: str = "reference", cache_dir=None,
                       resolve_facing: bool = True, config=None,
                       intrinsic: np.ndarray | None = None) -> Alignment:
    """Rotation putting `mesh` in the frame of `reference` (itself put in the common frame
    by `reference_alignment`), from an axiomatic point map between the two.

    resolve_facing: settle the facing sign of a fit to a left–right flipped map (for
    humans; turn off for other classes): the half turn about up where `toe_offset` says the
    fitted shape faces backwards *and* the map reverses orientation
    (`quality.orientation_share` < 0.5). Confidence: the share of matched points within 10%
    of the shape's size after the fit. `config`: the `AxiomaticConfig` of the map (default
    settings).
    intrinsic: that map, (n,) vertex of `reference` for each vertex of `mesh`, if already
    computed (`match_axiomatic(reference, mesh).best`: it does not depend on the frames)."""
    ref = apply(reference, reference_alignment)
    p2p = intrinsic
    if p2p is None:  # mesh's vertex i ↔ ref's vertex p2p[i]
        p2p = match_axiomatic(ref, mesh, config or AxiomaticConfig(), cache_dir=cache_dir).best
    w = vertex_weights(mesh)  # a fit of the surface, however it is triangulated
    R, inlier_share = robust_kabsch(mesh.vertices, ref.vertices[p2p], weights=w)
    method = f"reference:{name}"
    if resolve_facing:
        # A left–right flipped map (the symmetric flip intrinsic maps are prone to) fits
        # best as a half turn about the up axis: the feet decide which way is forward. The
        # feet alone are no judge: on 55 FAUST_r and SCAPE_a test pairs they turned 12 right
        # fits around and 1 wrong one, while no map there reversed orientation
        # (docs/LAB_NOTES.md, "The toe flip").
        if toes_ahead(mesh.replace(vertices=mesh.vertices @ R.T)) < 0 \
                and orientation_share(p2p, ref, mesh) < 0.5:
            R = HALF_TURN @ R
            method += "+toe-flip"
    return Alignment(R, inlier_share, method)


def learned_rotation(mesh: Mesh, alignment: Alignment, reference: Mesh,
                     reference_alignment: Alignment, model: Model, name: str = "reference",
                     iterations: int = 2, flip_check: bool = False, zoomout_k: int = 60,
                     cache_dir=None) -> Alignment:
    """Refine `alignment` (from `reference_rotation`, say) with a trained feature network:
    map the shape to the aligned reference with the learned pipeline (sampled features on
    the shape as currently turned, the model's fmap solve, ZoomOut to `zoomout_k` between
    the two shapes' `SAMPLES` spread vertices), fit a rotation by Kabsch on the matched
    samples, each weighted by its area times the reference's vertex density at its match,
    and repeat `iterations` times.

    Why: the axiomatic map behind `reference_rotation` is good on the torso but not on the
    limbs, so it is fitted on the best-matched half and is biased on twisted poses (FAUST_r's
    pose 8 came out ~35° off). The learned map is good on the whole body, so the whole-body
    fit is safe. flip_check: also refine from the half turn about up and keep the result
    with the lower unsupervised energy (E1 + E2 + E3 against the reference); right on
    FAUST_r, unreliable on other classes (docs/LAB_NOTES.md). Confidence: 1 − E / E_half_turned
    (0: no margin).
    """
    options = model.config.eval
    ref = model.prepare(name, reference, reference_alignment, cache_dir, zoomout_k)
    A_ref = model.projection(ref)
    start = model.prepare("shape", mesh, alignment, cache_dir, zoomout_k)  # decomposed once
    ref_at, at = on_samples(ref), on_samples(start)
    density = ref_at.counts / ref_at.areas  # the reference's vertices per unit area

    def project(a: Alignment):
        shape = turned(start, a.rotation @ alignment.rotation.T)
        return shape, model.projection(shape)

    def energy_at(a: Alignment) -> float:
        shape, A = project(a)
        return fmap_energy(A_ref, ref, A, shape, options)

    def refine(a: Alignment) -> tuple[Alignment, float]:
        for _ in range(iterations):
            shape, A = project(a)
            p2p = match_projections(A_ref, ref_at.spectrum, A, at.spectrum, options,
                                    zoomout_k, SEARCH_ZOOMOUT_STEP)[2]
            # Each sample weighs its area times the reference's vertex density at its
            # match: as many vertices as it stands for where the two are triangulated
            # alike (the fits the models learned their frames from; weighted by area
            # alone, FAUST_r's twisted pose 8 lands 12° from that frame), and blind to
            # how the shape is triangulated (by its own vertex counts, SCAPE_a mesh069
            # and its 16x-denser-on-one-side copy were framed 39° apart)
            # (docs/LAB_NOTES.md).
            R = kabsch(shape.mesh.vertices[at.idx], ref.mesh.vertices[ref_at.idx[p2p]],
                       at.areas * density[p2p])
            a = Alignment(R @ a.rotation, a.confidence, a.method)
        return a, energy_at(a)

    best, energy = refine(alignment)
    method = f"learned:{name}"
    if flip_check:
        flipped, energy_turned = refine(Alignment(HALF_TURN @ alignment.rotation, 0.0, ""))
        if energy_turned < energy:
            best, energy, energy_turned, method = flipped, energy_turned, energy, method + "+flip"
    else:
        energy_turned = energy_at(Alignment(HALF_TURN @ best.rotation, 0.0, ""))
    confidence = float(np.clip(1.0 - energy / max(energy_turned, 1e-12), 0.0, 1.0))
    return Alignment(best.rotation, confidence, method)


def learned_energies(mesh: Mesh, rotations: list[np.ndarray],
                     references: list[tuple[str, Mesh, Alignment]], model: Model,
                     cache_dir=None) -> np.ndarray:
    """(len(rotations), len(references)) unsupervised energies E1 + E2 + E3
    (`pipeline.fmap_energy`) of the learned maps between `mesh` turned by each rotation and
    each aligned reference. The shape is decomposed once; each rotation costs one feature
    pass."""
    refs = [model.prepare(name, ref, a, cache_dir) for name, ref, a in references]
    A_refs = [model.projection(r) for r in refs]
    start = model.prepare("shape", mesh, IDENTITY, cache_dir)
    out = np.zeros((len(rotations), len(refs)))
    for i, R in enumerate(rotations):
        shape = turned(start, R)
        A = model.projection(shape)
        out[i] = [fmap_energy(A_ref, ref, A, shape, model.config.eval)
                  for A_ref, ref in zip(A_refs, refs)]
    return out


def learned_consensus_rotation(mesh: Mesh, references: list[tuple[str, Mesh, Alignment]],
                               model: Model, cache_dir=None, tolerance: float = 20.0) -> Alignment:
    """`reference_rotation` then `learned_rotation` against each aligned reference; each
    estimate and its half turn about up are scored by their mean learned energy against all
    the references (`learned_energies`). The lowest wins; the result is `consensus` over the
    candidates within `tolerance` degrees of it (their medoid's chordal mean).

    Why: each estimate starts from the intrinsic axiomatic map, so it does not depend on
    how the shape is turned, but a reference that maps the shape flipped or in a bad pose
    gives a wrong one, and on hard poses the wrong ones can outnumber the right. The
    energy against several references tells them apart where one reference's energy does
    not (docs/RESULTS.md). Confidence: 1 − E_best / E_rival, E_rival the lowest energy of a
    candidate more than 30° from the winner (0: no margin).
    """
    found = []
    for name, ref, a in references:
        start = reference_rotation(mesh, ref, a, name, cache_dir)
        found.append(learned_rotation(mesh, start, ref, a, model, name,
                                      cache_dir=cache_dir).rotation)
    candidates = found + [HALF_TURN @ R for R in found]
    energy = learned_energies(mesh, candidates, references, model, cache_dir).mean(1)
    best = candidates[int(energy.argmin())]
    off = np.array([rotation_angle(R @ best.T) for R in candidates])
    R, _ = consensus([R for R, d in zip(candidates, off) if d <= tolerance], tolerance)
    rivals = energy[off > 30.0]
    confidence = 1.0 - energy.min() / rivals.min() if len(rivals) else 0.0
    names = ",".join(name for name, _, _ in references)
    return Alignment(R, float(np.clip(confidence, 0.0, 1.0)), f"learned-consensus:{names}")


def map_disagreement(p2p_a: np.ndarray, p2p_b: np.ndarray, target_vertices: np.ndarray,
                     weights: np.ndarray | None = None) -> float:
    """Mean distance between where two maps send each vertex: p2p_a, p2p_b (n,) 0-based,
    both from one shape to the same target; target_vertices (m, 3), in the target's units;
    weights (n,) the shape's vertex areas (`vertex_weights`: a mean over its surface) or
    None (over its vertices)."""
    gap = np.linalg.norm(target_vertices[p2p_a] - target_vertices[p2p_b], axis=1)
    return float(np.average(gap, weights=weights))


def downhill(value, n: int) -> dict[int, float]:
    """{i: value(i)} at the integer steps tried going downhill from 0 within ±n (n ≥ 1):
    0 and ±1, then on along the lower side while each new step is the lowest yet. A lower
    value behind a rise is not found."""
    curve = {i: value(i) for i in (0, -1, 1)}
    side = -1 if curve[-1] < curve[1] else 1
    i = side
    while abs(i + side) <= n and curve[i] < min(v for j, v in curve.items() if j != i):
        i += side
        curve[i] = value(i)
    return curve


def agreement_rotation(mesh: Mesh, alignment: Alignment,
                       references: list[tuple[str, Mesh, Alignment]], model: Model,
                       span: float = 90.0, step: float = 30.0,
                       ratio: float = AGREEMENT_RATIO, margin: float = AGREEMENT_MARGIN,
                       zoomout_k: int = 60, cache_dir=None,
                       intrinsic: list[np.ndarray] | None = None) -> tuple[Alignment, np.ndarray]:
    """Check `alignment` (from `learned_consensus_rotation`, say) against the intrinsic maps,
    and turn it about up where they refute it.

    At yaws about up from `alignment`, in `step`° steps, the learned maps (features on the
    shape so turned, ZoomOut to `zoomout_k` between `SAMPLES` spread vertices,
    `on_samples`) to each aligned reference are compared with the axiomatic maps to the same
    references (`map_disagreement` on the unit-area reference, averaged over the
    references). The yaws go downhill from the alignment: 0 and ±`step`, then on along the
    lower side while each new yaw is the lowest yet, at most ±`span`° (`downhill`). The
    alignment is kept unless its disagreement exceeds `ratio` × the lowest found and, for a
    turn of more than one step, the lowest by `margin` too (in units of √area of the
    reference); then the yaw of the lowest wins (`refuting_yaw`).

    Why: the features are extrinsic, so in a wrong frame a learned map can be right on part
    of the body and turned on the rest. On SCAPE_a's twisted `mesh059`, in the frame of its
    torso, the map to `mesh052` sends each leg to the other one (geodesic error 60 on the
    lower half, 4.7 on the upper), and neither the energy nor the descriptor residual sees
    it (docs/RESULTS.md). The axiomatic map does not depend on the frame. Inside the right
    basin the disagreement is flat over 30–60°, so it judges the basin, not the yaw: hence
    the veto, not an argmin. The margin: one step stays within that basin, but a turn
    past it needs a fall larger than the maps' own errors (~0.03 √area), since the
    axiomatic map the check reads can be as wrong as the learned one. Without it, SCAPE_a
    `mesh064 → 069` with 30% of TGT's edges flipped fell from 0.062 to 0.038 at +60° and
    was turned there (learned map 3.4 → 15.1, where the original mesh is not turned); the
    ten turns of two or three steps measured on 145 pairs through `fmapjax match`'s path
    fell by 0.032–0.12, each bettering the learned map, and the eight one-step turns,
    six of them right, by 0.006–0.046 (docs/LAB_NOTES.md). The window excludes the half
    turn, where the learned map is left–right flipped and can agree with an axiomatic map
    that is flipped too. Downhill,
    not every yaw of the window: on 100 pairs through `fmapjax match`'s path (FAUST_r and
    SCAPE_a, test and training pairs) it made the same decisions as all seven yaws, eight
    of them turns, with 48% of their feature passes (docs/RESULTS.md).

    Returns (alignment, (n_yaws, 2) array of the yaws tried, in degrees and ascending, and
    their mean disagreement); the confidence is kept, or on a turn 1 − lowest / kept
    disagreement. intrinsic: the axiomatic maps from `mesh` to each reference, if already
    computed.
    """
    if not (0 < step <= span):
        raise InputError(f"need 0 < step <= span, got step={step}, span={span}")
    refs = [model.prepare(name, ref, a, cache_dir, zoomout_k) for name, ref, a in references]
    A_refs = [model.projection(r) for r in refs]
    start = model.prepare("shape", mesh, alignment, cache_dir, zoomout_k)
    if intrinsic is None:
        intrinsic = [match_axiomatic(r.mesh, start.mesh, cache_dir=cache_dir).best for r in refs]
    at, refs_at = on_samples(start), [on_samples(r) for r in refs]

    def disagreement(i: int) -> float:
        """The mean disagreement at the yaw i × step."""
        A = model.projection(turned(start, rotation_matrix("y", step * i)))
        # a mean over the surface, not the vertex list: each sample weighs its area
        return float(np.mean([
            map_disagreement(r_at.idx[match_projections(A_ref, r_at.spectrum, A, at.spectrum,
                                                        model.config.eval, zoomout_k,
                                                        SEARCH_ZOOMOUT_STEP)[2]],
                             x[at.idx], r.mesh.vertices, at.areas)
            for A_ref, r, r_at, x in zip(A_refs, refs, refs_at, intrinsic)]))

    curve = downhill(disagreement, int(span // step))
    table = np.array([[step * j, curve[j]] for j in sorted(curve)])
    best = refuting_yaw(curve, ratio, margin)
    if best == 0:
        return alignment, table
    R = rotation_matrix("y", step * best) @ alignment.rotation
    return (Alignment(R, float(1.0 - curve[best] / curve[0]),
                      f"{alignment.method}+agreement:{step * best:+.0f}"), table)


def refuting_yaw(curve: dict[int, float], ratio: float = AGREEMENT_RATIO,
                 margin: float = AGREEMENT_MARGIN) -> int:
    """The step of the yaw `agreement_rotation` turns to, from its curve {yaw step:
    disagreement} (0: the alignment): the lowest, where the alignment's disagreement
    exceeds `ratio` × that one and, for a turn of more than one step, that one by `margin`
    too; else 0 (kept)."""
    best = min(curve, key=curve.get)
    refuted = curve[0] > ratio * curve[best] and (abs(best) <= 1
                                                  or curve[0] - curve[best] > margin)
    return best if refuted else 0


def confident_partners(alignments: dict[str, Alignment], shape: str, k: int) -> list[str]:
    """The `k` shapes other than `shape` whose alignments are the most confident, highest
    first: the references `learned_consensus_rotation` is run against."""
    ranked = sorted(alignments, key=lambda n: -alignments[n].confidence)
    return [n for n in ranked if n != shape][:k]


def consensus(candidates: list[np.ndarray], tolerance: float = 20.0) -> tuple[np.ndarray, float]:
    """Robust average of rotation estimates: the medoid (least summed angle to the others),
    then the chordal mean of the candidates within `tolerance` degrees of it. Returns
    (rotation, share of candidates that agreed)."""
    R = np.stack(candidates)
    dist = np.array([[rotation_angle(a @ b.T) for b in R] for a in R])
    medoid = R[dist.sum(1).argmin()]
    agree = np.array([rotation_angle(r @ medoid.T) <= tolerance for r in R])
    return nearest_rotation(R[agree].sum(0)), float(agree.mean())


def consensus_rotation(mesh: Mesh, references: list[tuple[str, Mesh, Alignment]],
                       cache_dir=None, resolve_facing: bool = True, config=None) -> Alignment:
    """`reference_rotation` against several aligned references, combined by `consensus`:
    a failed map to one reference (a left–right flip, a bad pose) is outvoted. Confidence:
    the share of references that agree within 20°."""
    found = [reference_rotation(mesh, ref, a, name, cache_dir, resolve_facing, config)
             for name, ref, a in references]
    R, agreement = consensus([f.rotation for f in found])
    names = ",".join(name for name, _, _ in references)
    return Alignment(R, agreement, f"consensus:{names}")


# --------------------------------------------------------------------------------------
# The chain


def align_to(mesh: Mesh, reference: Mesh, reference_alignment: Alignment = IDENTITY,
             model: Model | None = None, name: str = "reference", flip_check: bool = False,
             cache_dir=None, intrinsic: np.ndarray | None = None,
             resolve_facing: bool = True, agreement: bool = True) -> Alignment:
    """The rotation putting `mesh` in the frame of `reference` (itself turned into the
    common frame by `reference_alignment`): `reference_rotation` (axiomatic map, robust
    fit; `resolve_facing` as there: for humans), then, given a model, `learned_rotation`
    (whole-body fit on the learned map, `flip_check` as there) and, with `agreement`,
    `agreement_rotation` against the reference (it trusts the axiomatic map: right for
    humans, not for animals, whose axiomatic maps mostly score 15–40 on SMAL_r). What
    `fmapjax match` runs for TGT (against SRC) and `fmapjax align` for each mesh.
    intrinsic: the axiomatic map from `mesh` to `reference`, if already computed (both
    steps that need it take it from here)."""
    if intrinsic is None:
        intrinsic = match_axiomatic(apply(reference, reference_alignment), mesh,
                                    cache_dir=cache_dir).best
    a = reference_rotation(mesh, reference, reference_alignment, name, cache_dir,
                           resolve_facing, intrinsic=intrinsic)
    if model is None:
        return a
    a = learned_rotation(mesh, a, reference, reference_alignment, model, name,
                         flip_check=flip_check, cache_dir=cache_dir)
    if not agreement:
        return a
    return agreement_rotation(mesh, a, [(name, reference, reference_alignment)], model,
                              cache_dir=cache_dir, intrinsic=[intrinsic])[0]
