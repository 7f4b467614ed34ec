"""The matcher users call: two meshes in, a point map in their files' rows out.

`match(src, tgt)` is what `fmapjax match` runs and what a notebook or a user's script
calls: each input in one piece (`mesh.one_piece`), then either the learned pipeline (a
`Model`: each input turned into the common frame by `align`, prepared, features, penalised
fmap, ZoomOut) or the axiomatic one (intrinsic, any frame), and the map carried back to
every row of the files. `match_partial(full, part)` is what `fmapjax match --partial`
runs (`fmapjax.partial`). `align_meshes` is what `fmapjax align` runs.

Conventions: `p2p_21[i]` is the vertex of SRC (shape 1) matched to vertex i of TGT
(shape 2), 0-based. Progress lines go to `log` (e.g. `print`); nothing is written.
"""

from __future__ import annotations

import dataclasses
import os
import time

import numpy as np

from fmapjax import align, pretrained, quality
from fmapjax.config import AxiomaticConfig
from fmapjax.data.prepare import Shape
from fmapjax.errors import InputError
from fmapjax.frames import HALF_TURN, IDENTITY, Alignment
from fmapjax.mesh import (Mesh, area, one_piece, pieces_above, read_mesh, rotation_matrix,
                          vertex_weights)
from fmapjax.model import SHIPPED_PARTIAL, Model, is_saved
from fmapjax.model import load as load_model
from fmapjax.pipeline import match_axiomatic

METHODS = ("auto", "learned", "axiomatic")
# Below this confidence in TGT's frame (`align.learned_rotation`: 1 − E / E_half_turned), the
# learned map is also made with TGT half-turned about up (`_half_turn_check`).
HALF_TURN_CHECK_BELOW = 0.15
# A half-turned learned map keeps orientation (a body's front and back swap with its left
# and right) and is nearly isometric, so no one score tells it from the right map. The
# axiomatic map does not depend on the frame; where it keeps orientation and lies clearly
# nearer one of the two learned maps (`align.map_disagreement` this many times smaller),
# the nearer one is kept. Else the half-turned map is taken where it keeps more orientation
# (`quality.score`) by at least HALF_TURN_GAIN_PER_RISE times its relative rise in geodesic
# distortion, if any. For humans the feet then have a say (`align.toes_ahead` of TGT as
# framed, a share of its height): at HALF_TURN_TOES or more the frame is kept (the turn
# would point them backwards) unless the half-turned map keeps HALF_TURN_GAIN_OVER_FEET
# more orientation; at −HALF_TURN_TOES or less the half-turned map is taken where it keeps
# more orientation at all. Set on 95 low-confidence frames and checked on 72 re-recorded
# ones (docs/LAB_NOTES.md, "The half-turn check refereed only where the axiomatic map
# clearly sides" and "The feet in the half-turn check"): the referee's ratio lies between
# 2.6 (the largest wrong) and 3.2;
# the feet's yield between the largest gains recorded right half-turned (0.23, 0.325) and
# the next, rightly kept (0.171).
# The rule is read with TGT at each yaw of HALF_TURN_YAWS, and the majority decides: where
# the refit leaves TGT one agreement step (30°) off, the right map keeps little
# orientation there and a half turn beat it (FAUST_r tr_reg_087 → 098: kept 0.56 at 0°,
# 0.91 at −30°; 36.3 turned, 4.3 kept). On 160 recorded low-confidence frames (20 FAUST_r
# and 12 SCAPE_a test pairs and their remeshed copies, FAUST_r's 190 test pairs, SCAPE_a's
# 45; docs/LAB_NOTES.md, "The half-turn check read at three yaws") the vote chose wrong on
# 3, each also wrong read at 0° alone, which chose wrong on 7. Reading each side at its
# best yaw instead chose wrong on 3–4, among them SCAPE_a mesh062 → 068 (2.3 → 53.8).
HALF_TURN_REFEREE_RATIO = 3.0
HALF_TURN_GAIN_PER_RISE = 0.75
HALF_TURN_TOES = 0.02
HALF_TURN_GAIN_OVER_FEET = 0.2
HALF_TURN_YAWS = (-30.0, 0.0, 30.0)
# The default keeps its learned map unless the axiomatic map is both more orthogonal
# (`quality.fmap_orthogonality`) and more rigid (`quality.rigid_residual`), among the maps
# that keep orientation ('dominance'). Orthogonality alone (the rule until 2026-12-24)
# handed 18 of SCAPE_a's 45 training pairs to the axiomatic map, several of them wrongly;
# through the CLI's path: SCAPE_a train 11.77 → 11.61, FAUST_r train 5.01 → 5.01, then
# held out: SCAPE_a test (20) 11.00 → 10.93, FAUST_r test (40) 2.00 → 2.00. Orthogonality
# had replaced geodesic distortion, whose near ties kept axiomatic maps 14–17 worse on two
# SCAPE_a test pairs (docs/RESULTS.md, docs/LAB_NOTES.md).
CHOOSE_BY = "dominance"


@dataclasses.dataclass(frozen=True, eq=False)
class MatchResult:
    """A match of TGT (shape 2) to SRC (shape 1).

    p2p_21: (N2,) 0-based, one entry per row of TGT's file (or of the `Mesh` given), each a
      row of SRC's file: the answer, refined if ZoomOut ran.
    p2p_21_fitted, p2p_21_refined: (n2,) on the meshes as matched (`mesh_src`, `mesh_tgt`),
      from the fitted map and after ZoomOut (None if skipped); C12 (k, k) the fitted map.
    method: 'learned' or 'axiomatic' (for 'auto': the one kept); alignment_src / alignment_tgt: the rotations into
      the common frame (`IDENTITY` for the axiomatic method, which needs none), each with
      its confidence and how it was found.
    mesh_src, mesh_tgt: the meshes as matched (one piece, turned into the common frame,
      unit area for the learned method).
    notes: what was done to the inputs (welds, pieces left out); seconds: time per stage.
    scores: {candidate: `quality.Score`} where the 'auto' method chose between candidate
      maps (empty otherwise); `method` then names the one kept. candidates: {candidate:
      its map (n2,) on the meshes as matched, refined if ZoomOut ran}, the same keys.
    """

    p2p_21: np.ndarray
    p2p_21_fitted: np.ndarray
    p2p_21_refined: np.ndarray | None
    C12: np.ndarray
    method: str
    alignment_src: Alignment
    alignment_tgt: Alignment
    mesh_src: Mesh
    mesh_tgt: Mesh
    notes: tuple
    seconds: dict
    scores: dict = dataclasses.field(default_factory=dict)
    candidates: dict = dataclasses.field(default_factory=dict)


def _as_mesh(mesh_or_path, role: str) -> Mesh:
    if isinstance(mesh_or_path, Mesh):
        return mesh_or_path
    if isinstance(mesh_or_path, (str, os.PathLike)):
        return read_mesh(mesh_or_path)
    raise InputError(f"{role}: expected a Mesh or a mesh file path, got "
                     f"{type(mesh_or_path).__name__}")


def in_one_piece(mesh_or_path, role: str, rest: str = "") -> tuple[Mesh, str]:
    """(the input as `mesh.one_piece` leaves it, a note naming it and what was done, or
    ''); `rest` ends the note when a piece was left out."""
    mesh = _as_mesh(mesh_or_path, role)
    part, note, left_out = one_piece(mesh)
    if note:
        note = f"{role} {mesh.name}: {note}" + (f"; {rest}" if left_out and rest else "")
    return part, note


def to_file_indices(p2p_21: np.ndarray, mesh1: Mesh, mesh2: Mesh) -> np.ndarray:
    """Map a p2p_21 (n2,) between meshes as matched back to the rows of their files: one
    entry per row of mesh2's file (a row left out of mesh2, unreferenced, welded or on
    another piece, takes the match of the kept vertex nearest to it), each a row of
    mesh1's file. mesh1, mesh2 in their files' frames (`Mesh.kept`, `Mesh.file_vertices`)."""
    from scipy.spatial import cKDTree

    out = np.asarray(p2p_21, dtype=np.int64)
    if mesh1.kept is not None:
        out = mesh1.kept[out]
    if mesh2.kept is not None:
        out = out[cKDTree(mesh2.vertices).query(mesh2.file_vertices)[1]]
    return out


def resolve_model(model) -> Model:
    """A `Model`, or one loaded from a run or saved-model folder; None: the shipped one."""
    return model if isinstance(model, Model) else load_model(model)


def choose_method(method: str, model) -> str:
    """`method` as it will run: 'auto' stays 'auto' when a model is given or shipped (both
    maps, the better kept) and is 'axiomatic' otherwise."""
    if method not in METHODS:
        raise InputError(f"method={method!r}: use one of {', '.join(METHODS)}")
    if method == "auto" and model is None and not pretrained.available():
        return "axiomatic"
    return method


@dataclasses.dataclass(frozen=True, eq=False)
class _Learned:
    """The learned path's outcome: frames, prepared shapes and maps."""

    a_src: Alignment
    a_tgt: Alignment
    s1: Shape
    s2: Shape
    C12: np.ndarray
    fitted: np.ndarray
    refined: np.ndarray | None

    @property
    def best(self) -> np.ndarray:
        """The final learned map p2p_21 (n2,): ZoomOut's where it ran."""
        return self.fitted if self.refined is None else self.refined


def _with_tgt_frame(model: Model, tgt: Mesh, learned: _Learned, a_tgt: Alignment, feats1,
                    zoomout: bool, cache_dir) -> _Learned:
    """`learned` made again with TGT in the frame `a_tgt` (SRC and its features `feats1`
    kept)."""
    s2 = model.prepare("TGT", tgt, a_tgt, cache_dir)
    C12, fitted, refined = model.match(learned.s1, s2, refine=zoomout, feats=(feats1, None))
    return _Learned(learned.a_src, a_tgt, learned.s1, s2, C12, fitted, refined)


def half_turn_wins(kept: quality.Score, half: quality.Score,
                   gaps: tuple[float, float] | None = None, toes: float | None = None) -> bool:
    """Whether the learned map with TGT half-turned about up (scored `half`) is the right
    one rather than the map as framed (`kept`); gaps: (kept's, half's)
    `align.map_disagreement` with an axiomatic map that keeps orientation, or None; toes:
    `align.toes_ahead` of TGT as framed (humans), or None. See HALF_TURN_REFEREE_RATIO."""
    if gaps is not None and max(gaps) >= HALF_TURN_REFEREE_RATIO * min(gaps):
        return gaps[1] < gaps[0]
    gain = half.orientation - kept.orientation
    if toes is not None and toes >= HALF_TURN_TOES:
        return gain >= HALF_TURN_GAIN_OVER_FEET
    if toes is not None and toes <= -HALF_TURN_TOES:
        return gain > 0
    rise = half.distortion / max(kept.distortion, 1e-12) - 1.0
    return gain > 0 and gain >= HALF_TURN_GAIN_PER_RISE * rise


def half_turn_wins_by_vote(reads) -> bool:
    """Whether most of `reads`, one (kept, half, gaps, toes) per yaw of TGT (the arguments
    of `half_turn_wins`), say the half-turned map is the right one."""
    return 2 * sum(half_turn_wins(*read) for read in reads) > len(reads)


def _half_turn_check(model: Model, tgt: Mesh, learned: _Learned, feats1, zoomout: bool,
                     cache_dir, say, intrinsic: np.ndarray | None = None) -> _Learned:
    """`learned`, or the learned map with TGT half-turned about up where that one is the
    right one: `half_turn_wins` (read against the axiomatic map `intrinsic` and, for a
    human model, TGT's feet) at each yaw of HALF_TURN_YAWS, the majority deciding. The
    side chosen is returned at yaw 0, for the agreement check to turn."""
    a = learned.a_tgt
    s1 = learned.s1
    referee = intrinsic is not None and quality.orientation_share(
        intrinsic, s1.mesh, learned.s2.mesh) >= 0.5
    weights = vertex_weights(learned.s2.mesh)  # a turn of TGT leaves them as they are
    reads, lines = [], []
    for yaw in HALF_TURN_YAWS:
        turn = rotation_matrix("y", yaw)
        frames = [learned if yaw == 0 else _with_tgt_frame(
            model, tgt, learned, Alignment(turn @ a.rotation, a.confidence,
                                           a.method + f"{yaw:+.0f}"),
            feats1, zoomout, cache_dir)]
        frames.append(_with_tgt_frame(
            model, tgt, learned, Alignment(turn @ HALF_TURN @ a.rotation, a.confidence,
                                           a.method + "+half-turn"
                                           + (f"{yaw:+.0f}" if yaw else "")),
            feats1, zoomout, cache_dir))
        kept, half = (quality.score(f.best, s1.mesh, f.s2.mesh) for f in frames)
        gaps = tuple(align.map_disagreement(f.best, intrinsic, s1.mesh.vertices, weights)
                     for f in frames) if referee else None
        toes = align.toes_ahead(frames[0].s2.mesh) if model.human_rules else None
        reads.append((kept, half, gaps, toes))
        if yaw == 0:
            zero = frames
        lines.append(f"yaw {yaw:+.0f}: orientation {half.orientation:.2f} against "
                    f"{kept.orientation:.2f}, distortion {half.distortion:.3f} against "
                    f"{kept.distortion:.3f}"
                    + (f", off the axiomatic map {gaps[1]:.3f} against {gaps[0]:.3f}"
                       if gaps else "")
                    + (f", feet ahead {toes:+.3f}" if toes is not None else "")
                    + (" (turn)" if half_turn_wins(*reads[-1]) else " (keep)"))
    better = half_turn_wins_by_vote(reads)
    say(f"  TGT frame confidence {a.confidence:.2f}: half turned about up, the learned map "
        "keeps (half-turned against as framed) " + "; ".join(lines)
        + (" -> turned" if better else " -> kept"))
    return zero[1] if better else zero[0]


def src_rotation(src: Mesh, model: Model, cache_dir=None) -> Alignment:
    """SRC's frame for `model`: aligned to the model's frame reference where it has one
    (`align.align_to` without the checks that assume a human: the toe vote, and the
    agreement check, which trusts the axiomatic map), else the human rule
    (`align.geometric_rotation`: up the longest axis)."""
    if model.human_rules:
        return align.geometric_rotation(src)
    a = align.align_to(src, model.frame_reference, IDENTITY, model, "the model's frame "
                       "reference", cache_dir=cache_dir, resolve_facing=False, agreement=False)
    return Alignment(a.rotation, a.confidence, "frame reference: " + a.method)


def _match_learned(src: Mesh, tgt: Mesh, model: Model, align_inputs: bool, rotation_src,
                   rotation_tgt, zoomout: bool, cache_dir, intrinsic, seconds: dict,
                   say, adapt: int = 0) -> _Learned:
    """Frames (automatic unless given or `align_inputs` is False), prepared shapes and the
    learned maps (by a copy of the model adapted to the pair for `adapt` steps, once the
    frames are found); stage times into `seconds`."""
    cfg = model.config
    say(f"model: {model.label} (trained on {cfg.data.dataset}; inputs centred, unit area "
        f"for the spectrum, area {cfg.data.net_area} for the network, as in training)")
    t1 = time.perf_counter()
    human = model.human_rules
    if align_inputs:
        a_src = rotation_src or src_rotation(src, model, cache_dir)
        # the agreement check comes last (below): the half-turn check reads the learned
        # refit's confidence, which a turn by the agreement check would replace
        a_tgt = rotation_tgt or align.align_to(tgt, src, a_src, model, "SRC",
                                               cache_dir=cache_dir, intrinsic=intrinsic,
                                               resolve_facing=human, agreement=False)
    else:
        a_src, a_tgt = rotation_src or IDENTITY, rotation_tgt or IDENTITY
    for role, a in (("SRC", a_src), ("TGT", a_tgt)):
        say(f"  {role} rotation ({a.method}, confidence {a.confidence:.2f}): "
            f"{np.round(a.rotation, 3).tolist()}")
    seconds["align"] = time.perf_counter() - t1
    t1 = time.perf_counter()
    s1 = model.prepare("SRC", src, a_src, cache_dir)
    s2 = model.prepare("TGT", tgt, a_tgt, cache_dir)
    seconds["spectrum"] = time.perf_counter() - t1
    if adapt:
        t1 = time.perf_counter()
        model = model.adapted(s1, s2, adapt)
        seconds["adapt"] = time.perf_counter() - t1
        say(f"  adapted a copy of the network to this pair: {adapt} steps of its training "
            "loss")
    t1 = time.perf_counter()
    feats = (model.features(s1), model.features(s2))
    seconds["features"] = time.perf_counter() - t1
    t1 = time.perf_counter()
    C12, fitted, refined = model.match(s1, s2, refine=zoomout, feats=feats)
    seconds["fmap"] = time.perf_counter() - t1
    learned = _Learned(a_src, a_tgt, s1, s2, C12, fitted, refined)
    if not align_inputs or rotation_tgt is not None:
        return learned
    if a_tgt.confidence < HALF_TURN_CHECK_BELOW:
        t1 = time.perf_counter()
        learned = _half_turn_check(model, tgt, learned, feats[0], zoomout, cache_dir, say,
                                   intrinsic)
        seconds["half-turn check"] = time.perf_counter() - t1
    if human:
        t1 = time.perf_counter()
        learned = _agreement_check(model, src, tgt, learned, feats[0], zoomout, cache_dir, say,
                                   intrinsic)
        seconds["agreement check"] = time.perf_counter() - t1
    return learned


def _agreement_check(model: Model, src: Mesh, tgt: Mesh, learned: _Learned, feats1,
                     zoomout: bool, cache_dir, say, intrinsic: np.ndarray | None) -> _Learned:
    """`learned`, or the learned map with TGT turned about up where the learned maps
    clearly disagree with the axiomatic map `intrinsic` in TGT's frame
    (`align.agreement_rotation`, against SRC). It runs after the half-turn check: on
    FAUST_r `tr_reg_087 → 095` with 30% of TGT's edges flipped, the refit lands half-turned
    (confidence 0.00, error 53.2), and the check, run first, turned it +90° (30.7) and hid
    that confidence; half-turned first, the map scores 4.9 and the check keeps it
    (docs/RESULTS.md)."""
    a, _ = align.agreement_rotation(tgt, learned.a_tgt, [("SRC", src, learned.a_src)], model,
                                    cache_dir=cache_dir,
                                    intrinsic=None if intrinsic is None else [intrinsic])
    if a is learned.a_tgt:
        return learned
    say(f"  TGT turned about up by the agreement check ({a.method}, confidence "
        f"{a.confidence:.2f}): {np.round(a.rotation, 3).tolist()}")
    return _with_tgt_frame(model, tgt, learned, a, feats1, zoomout, cache_dir)


def _candidate_score(p2p_21: np.ndarray, learned: _Learned) -> quality.Score:
    """What the chooser reads of one candidate map between the learned path's prepared
    shapes: orientation, and what `CHOOSE_BY` reads (the geodesic distortion, ~0.15 s a
    map on FAUST_r, only where that is it)."""
    s1, s2 = learned.s1, learned.s2
    if CHOOSE_BY == "distortion":
        return quality.score(p2p_21, s1.mesh, s2.mesh)
    return quality.Score(quality.orientation_share(p2p_21, s1.mesh, s2.mesh),
                         orthogonality=quality.fmap_orthogonality(p2p_21, s1.evecs,
                                                                  s2.evecs_trans),
                         rigidity=quality.rigid_residual(p2p_21, s1.mesh, s2.mesh)
                         if CHOOSE_BY == "dominance" else None)


def _score_line(sc: quality.Score) -> str:
    return ", ".join([f"orientation kept {sc.orientation:.2f}"]
                     + [f"{name} {getattr(sc, name):.3f}" for name in ("distortion",
                                                                      "orthogonality",
                                                                      "rigidity")
                        if getattr(sc, name) is not None])


def match(src, tgt, method: str = "auto", model=None, align_inputs: bool = True,
          rotation_src: Alignment | None = None, rotation_tgt: Alignment | None = None,
          zoomout: bool = True, cache_dir=None, log=None, adapt: int = 0) -> MatchResult:
    """Match TGT to SRC; see the module docstring and `MatchResult`.

    src, tgt: `Mesh`es in their files' rows (as `read_mesh` gives) or mesh file paths.
    method: 'auto' (with a model: both the learned and the axiomatic map, the better kept
    by `quality.choose` on `CHOOSE_BY`, which needs no ground truth; without one:
    axiomatic), 'learned' or 'axiomatic'. model: a `Model`, a run or saved-model folder,
    or None (the shipped model). align_inputs: False trusts the given frames (learned
    method); rotation_src / rotation_tgt set a frame by hand. zoomout: refine (default). cache_dir: where spectra
    are cached (None: nowhere). log: called with progress lines. adapt: fine-tune a copy of
    the network on this pair for that many steps of its training loss before the learned
    map (test-time adaptation; 0, the default: none; the model itself is never changed).
    """
    say = log or (lambda line: None)
    method = choose_method(method, model)
    if not isinstance(adapt, int) or adapt < 0:
        raise InputError(f"adapt={adapt!r}: use a whole number of steps >= 0")
    if adapt and method == "axiomatic":
        raise InputError("adapt: the axiomatic method has no network to adapt")
    t0 = time.perf_counter()
    src, note_src = in_one_piece(src, "SRC", "the map lands on it only")
    tgt, note_tgt = in_one_piece(tgt, "TGT", "the other pieces' vertices take the match of "
                                             "their nearest vertex on it")
    notes = tuple(n for n in (note_src, note_tgt) if n)
    for n in notes:
        say("  " + n)
    seconds, scores, candidates = {}, {}, {}
    axiomatic = None
    if method in ("auto", "axiomatic") or (align_inputs and rotation_tgt is None):
        t1 = time.perf_counter()
        axiomatic = match_axiomatic(src, tgt, AxiomaticConfig(), refine=zoomout,
                                    cache_dir=cache_dir)
        seconds["axiomatic"] = time.perf_counter() - t1
    if method == "axiomatic":
        fitted, refined, C12 = axiomatic.p2p_21, axiomatic.p2p_21_zo, axiomatic.C12
        a_src = a_tgt = IDENTITY
        shown_src, shown_tgt = src, tgt
    else:
        learned = _match_learned(src, tgt, resolve_model(model), align_inputs, rotation_src,
                                 rotation_tgt, zoomout, cache_dir,
                                 axiomatic.best if axiomatic else None, seconds, say, adapt)
        a_src, a_tgt = learned.a_src, learned.a_tgt
        C12, fitted, refined = learned.C12, learned.fitted, learned.refined
        shown_src, shown_tgt = learned.s1.mesh, learned.s2.mesh
        if method == "auto":
            t1 = time.perf_counter()
            candidates = {"learned": learned.best,
                          "axiomatic": axiomatic.best}
            scores = {n: _candidate_score(p2p, learned) for n, p2p in candidates.items()}
            method = quality.choose(scores, by=CHOOSE_BY)
            seconds["choose"] = time.perf_counter() - t1
            say("  " + "; ".join(f"{n}: {_score_line(sc)}" for n, sc in scores.items())
                + f" -> {method}")
            if method == "axiomatic":
                fitted, refined, C12 = axiomatic.p2p_21, axiomatic.p2p_21_zo, axiomatic.C12
    best = fitted if refined is None else refined
    seconds["total"] = time.perf_counter() - t0
    return MatchResult(to_file_indices(best, src, tgt), fitted, refined, np.asarray(C12),
                       method, a_src, a_tgt, shown_src, shown_tgt, notes, seconds, scores,
                       candidates)


def align_meshes(meshes, reference, model=None, learned: bool = False,
                 flip_check: bool = False, cache_dir=None, log=None) -> dict[str, Alignment]:
    """{name: Alignment} putting each of `meshes` (paths or `Mesh`es) in the frame of
    `reference` (taken as the common frame), by `align.align_to`: the axiomatic fit, and
    with `learned` the learned refinement and agreement check of `model` (None: the
    shipped one). Names are the files' stems (a `Mesh`'s name's stem)."""
    from pathlib import Path

    say = log or (lambda line: None)
    fitted = "the rotation is fitted on it"
    reference, note = in_one_piece(reference, "reference", fitted)
    if note:
        say(note)
    ref_name = Path(reference.name).name or "reference"
    model = resolve_model(model) if learned else None
    out = {}
    for item in meshes:
        mesh, note = in_one_piece(item, "mesh", fitted)
        if note:
            say(note)
        a = align.align_to(mesh, reference, IDENTITY, model, ref_name, flip_check, cache_dir,
                           resolve_facing=model is None or model.human_rules)
        out[Path(mesh.name).stem] = a
        say(f"{mesh.name}: {a.method}, confidence {a.confidence:.2f}, "
            f"rotation {a.rotation.round(3).tolist()}")
    return out


# --------------------------------------------------------------------------------------
# Partial shapes

MIN_PIECE_SHARE = 0.005  # of the full shape's area: a partial input's smaller pieces are debris
PARTIAL_METHODS = ("partial", "auto")
# From this share of FULL's area on, PARTIAL is nearly a whole shape and 'auto' also runs the
# full-shape matcher (`match`), keeping the map `quality.choose` prefers. On SHREC'16's 16
# baseline test pairs the full matcher won only at shares 0.68-0.88 (holes) and lost at
# every share up to 0.49. Since the partial map's slanted solve (2026-12-18) 'auto' is no
# longer the default: over 32 test pairs it took the full map 6 times, 4 right and 2 wrong
# (`holes_david_shape_5`: 9.87 -> 63.10, a half-turned full map that keeps orientation),
# per-pair mean 19.97 -> 21.54 (docs/RESULTS.md, "Partial shapes").
WHOLE_SHARE = 0.5


@dataclasses.dataclass(frozen=True, eq=False)
class PartialMatchResult:
    """A match of a partial shape PARTIAL (shape 2) into a full shape FULL (shape 1).

    p2p_21: (N2,) 0-based, one entry per row of PARTIAL's file, each a row of FULL's file:
      the answer, refined if ZoomOut ran. p2p_21_fitted / p2p_21_refined: (n2,) on the
      meshes as matched (`mesh_src`, `mesh_tgt`), before and after ZoomOut (None if
      skipped), of the chosen candidate.
    method: 'partial' (the partial model's map) or 'full: ...' (the full-shape matcher's,
      `MatchResult.method`); scores: `quality.score` of each candidate tried, by name.
    C12: (r, k) of the partial model's map; pair: the `PartialPair` as matched (rank, both
    shapes at the full shape's scale); full: the full-shape matcher's `MatchResult`, or
    None where it did not run; notes: what was done to the inputs; seconds: time per stage;
    frame: the `pipeline.PartialFrame` of the partial model's map where the model searches
    one (`eval.frame_angles`), else None. member: the name of the partial model whose map
    was kept (`member_names`); member_scores: {name: `quality.Score`} of each partial
    model's map where several were pooled (`pooled_partial`), else empty.
    """

    p2p_21: np.ndarray
    p2p_21_fitted: np.ndarray
    p2p_21_refined: np.ndarray | None
    C12: np.ndarray
    pair: object
    notes: tuple
    seconds: dict
    method: str = "partial"
    scores: dict = dataclasses.field(default_factory=dict)
    full: MatchResult | None = None
    frame: object = None
    member: str = ""
    member_scores: dict = dataclasses.field(default_factory=dict)

    @property
    def mesh_src(self) -> Mesh:
        """FULL as matched (unit area), as `MatchResult.mesh_src`."""
        return self.pair.full.mesh if self.method == "partial" else self.full.mesh_src

    @property
    def mesh_tgt(self) -> Mesh:
        """PARTIAL as matched (at FULL's scale), as `MatchResult.mesh_tgt`."""
        return self.pair.partial.mesh if self.method == "partial" else self.full.mesh_tgt


# The default partial matcher: the shipped partial model and its fine-tune through the
# solve, each searching PARTIAL's frame; the least distorted of their maps is kept
# (`pooled_partial`). On SHREC'16's val split the pair beat the shipped model alone on
# both kinds (cuts 12.06 -> 11.03, holes 8.45 -> 7.62) and the fine-tune alone on holes
# (10.50), where each alone wins one kind; test, once: cuts 13.50, holes 8.19
# (docs/RESULTS.md, "Two partial models pooled").
SHIPPED_PARTIALS = (SHIPPED_PARTIAL, SHIPPED_PARTIAL.parent / "shrec16_partial_ft")


def resolve_partial_model(model) -> Model:
    """A partial model (config.task 'partial'): a `Model`, a run or saved-model folder, or
    None (the shipped one, `fmapjax/pretrained/shrec16_partial`)."""
    if model is None:
        if not is_saved(SHIPPED_PARTIAL):
            raise InputError(f"{SHIPPED_PARTIAL}: no partial model is installed; pass one "
                             "(--checkpoint RUN_OR_MODEL_FOLDER)")
        model = SHIPPED_PARTIAL
    model = resolve_model(model)
    if model.config.task != "partial":
        raise InputError(f"{model.label}: a full-shape model (task {model.config.task!r}); "
                         "partial matching needs one trained with task = 'partial'")
    return model


def resolve_partial_models(models) -> tuple[Model, ...]:
    """The partial models `match_partial` pools: None, the shipped ones (`SHIPPED_PARTIALS`);
    a list or tuple, each (`resolve_partial_model`); anything else, that one alone. They
    must read the inputs alike (the same data settings, rank cap and k), since they
    share one prepared pair."""
    if models is None:
        for folder in SHIPPED_PARTIALS:
            if not is_saved(folder):
                raise InputError(f"{folder}: a shipped partial model is not installed; pass "
                                 "one (--checkpoint RUN_OR_MODEL_FOLDER)")
        models = SHIPPED_PARTIALS
    if not isinstance(models, (list, tuple)):
        models = (models,)
    if not models:
        raise InputError("no partial model given")
    out = tuple(resolve_partial_model(m) for m in models)
    reads = [(m.config.inference_data(), m.config.partial.rank_cap, m.config.data.k) for m in out]
    for m, r in zip(out[1:], reads[1:]):
        if r != reads[0]:
            raise InputError(f"{m.label}: reads partial inputs unlike {out[0].label} (data "
                             "settings, rank cap or k differ), so they cannot share a pair")
    return out


def with_frame_search(models, angles=None, any_frame: bool = False,
                      name: str = "frame_angles") -> tuple[Model, ...]:
    """`models` (partial, as `resolve_partial_models` gives them) with their frame search
    set as `fmapjax match --frame-angles/--any-frame` sets it: angles in degrees, each in
    (0, 180], or [0] alone for no search (None: each model's own `eval.frame_angles`);
    any_frame: the 24 axis turns first (`eval.frame_any`). name: the angles' name in an
    error."""
    from fmapjax.pipeline import frame_candidates

    models = tuple(models)
    if angles is not None:
        angles = tuple(float(a) for a in angles)
        if angles == (0.0,):
            angles = ()
        else:
            try:
                frame_candidates(angles)
            except InputError:
                raise InputError(f"{name} {list(angles)}: angles in (0, 180] degrees, or 0 "
                                 "alone for none") from None
        models = tuple(m.with_eval(frame_angles=angles) for m in models)
    if any_frame:
        models = tuple(m.with_eval(frame_any=True) for m in models)
    return models


def member_names(models) -> list[str]:
    """One name per model for messages and reports: its config's name, numbered where two
    share one."""
    names = [m.config.name or "model" for m in models]
    return [f"{n}#{i}" if names.count(n) > 1 else n for i, n in enumerate(names)]


def pooled_partial(models, pair, refine: bool = True, feats_full=None):
    """Each partial model's map of a prepared `PartialPair` (`Model.match_partial`, its own
    frame search), and the one kept: (kept index, [(C12 (r, k), p2p_21, p2p_21 after
    ZoomOut or None, `PartialFrame` or None)] one per model, {name: `quality.Score`} of
    each model's map, refined where ZoomOut ran (`member_names`; empty for one model)).
    feats_full: one full-shape feature array per model, or None.

    Kept: `quality.choose`, the lowest geodesic distortion among the maps that keep
    orientation (a tie keeps the first), which needs no ground truth. Why pool: models
    tuned apart fail on different inputs; on SHREC'16 the fine-tune through the solve is
    better on cuts and worse on holes than the model it started from, and each wrong map
    mostly distorts more than the other model's right one (docs/RESULTS.md)."""
    feats_full = feats_full or [None] * len(models)
    maps = [m.match_partial(pair, refine, f) for m, f in zip(models, feats_full)]
    if len(models) == 1:
        return 0, maps, {}
    scores = {}
    for name, (_, fitted, refined, frame) in zip(member_names(models), maps):
        # a search scored its kept map already; PARTIAL's geodesics only where none ran
        scores[name] = (frame.candidates[frame.kept][2] if frame is not None
                        else quality.score(fitted if refined is None else refined,
                                           pair.full.mesh, pair.partial.mesh))
    return list(scores).index(quality.choose(scores)), maps, scores


def match_partial(full, part, model=None, zoomout: bool = True, cache_dir=None,
                  log=None, method: str = "partial", full_model=None) -> PartialMatchResult:
    """Match the partial shape `part` into the full shape `full` (`Mesh`es or mesh file
    paths, in the same units and in the frame the model was trained in: for the shipped
    model, SHREC'16's files' frames, docs/RESULTS.md). FULL is kept in one piece
    (`mesh.one_piece`); PARTIAL keeps every piece of at least `MIN_PIECE_SHARE` of FULL's
    area. `InputError` names the input when nothing is left of PARTIAL, when it has more
    area than FULL, or when its rank is 0.

    model: a partial `Model` or folder, a list of them (each matched, the least distorted
    map kept: `pooled_partial`), or None (the shipped ones, `SHIPPED_PARTIALS`). method:
    'partial' (default), the partial models' map alone; 'auto', the same, and where
    PARTIAL has at least `WHOLE_SHARE` of FULL's area also the full-shape matcher's
    (`match`, with `full_model`: None, the shipped one), the map kept by `quality.choose`
    (orientation, then geodesic distortion), which needs no ground truth."""
    from fmapjax.data.prepare import prepare_partial

    if method not in PARTIAL_METHODS:
        raise InputError(f"method={method!r}: use one of {', '.join(PARTIAL_METHODS)}")
    say = log or (lambda line: None)
    models = resolve_partial_models(model)
    t0 = time.perf_counter()
    full, note_full = in_one_piece(full, "FULL", "the map lands on it only")
    raw = _as_mesh(part, "PARTIAL")
    partial_mesh, kept, dropped = pieces_above(raw, MIN_PIECE_SHARE * area(full))
    notes = [note_full] if note_full else []
    if kept == 0:
        raise InputError(f"PARTIAL {raw.name}: every piece is smaller than "
                         f"{MIN_PIECE_SHARE:.1%} of FULL's area (are both in the same units?)")
    if dropped:
        notes.append(f"PARTIAL {raw.name}: left out {dropped} piece(s) under "
                     f"{MIN_PIECE_SHARE:.1%} of FULL's area, kept {kept}; their vertices take "
                     "the match of their nearest kept vertex")
    for n in notes:
        say("  " + n)
    cfg = models[0].config
    pair = prepare_partial(full.name, full, raw.name, partial_mesh, cfg.inference_data(),
                           cfg.partial.rank_cap, cache_dir=cache_dir, rank_k=cfg.data.k)
    seconds = {"prepare": time.perf_counter() - t0}
    t1 = time.perf_counter()
    kept, maps, member_scores = pooled_partial(models, pair, zoomout)
    seconds["match"] = time.perf_counter() - t1
    say(f"  rank r = {pair.rank} of k = {cfg.data.k} (PARTIAL has "
        f"{area(pair.partial.mesh):.0%} of FULL's area)")
    names = member_names(models)
    for name, (_, _, _, frame) in zip(names, maps):
        if frame is not None:
            say(f"  {name}: PARTIAL's network input turned by {frame.degrees:.0f}° (of "
                f"{frame.tried} frames, the least distorted map: {frame.distortion:.3f}, as "
                f"given {frame.distortion_as_given:.3f})")
    if member_scores:
        say("  " + "; ".join(f"{n}: orientation {v.orientation:.2f}, distortion "
                             f"{v.distortion:.3f}" for n, v in member_scores.items())
            + f": {names[kept]} kept")
    C12, fitted, refined, frame = maps[kept]
    best = fitted if refined is None else refined
    result = PartialMatchResult(to_file_indices(best, full, partial_mesh), fitted, refined,
                                C12, pair, tuple(notes), seconds, frame=frame,
                                member=names[kept], member_scores=member_scores)
    share = area(pair.partial.mesh)  # FULL has unit area
    if method == "auto" and share >= WHOLE_SHARE:
        result = _whole_check(result, full, raw, partial_mesh, zoomout, cache_dir, say,
                              full_model, share)
    seconds["total"] = time.perf_counter() - t0
    return result


def _whole_check(result: PartialMatchResult, full: Mesh, raw: Mesh, partial_mesh: Mesh,
                 zoomout: bool, cache_dir, say, full_model, share: float) -> PartialMatchResult:
    """`result` or the full-shape matcher's map of PARTIAL (`raw`, as given) into FULL,
    whichever `quality.choose` keeps, each scored on FULL and PARTIAL's kept pieces;
    share: PARTIAL's area over FULL's."""
    t = time.perf_counter()
    say(f"  PARTIAL has {share:.0%} of FULL's area: also the full-shape matcher")
    whole = match(full, raw, "auto", full_model, zoomout=zoomout, cache_dir=cache_dir)
    result.seconds["full matcher"] = time.perf_counter() - t
    rows = partial_mesh.kept if partial_mesh.kept is not None else slice(None)
    to_full = np.arange(full.n_vertices)  # FULL's file rows -> its rows as matched
    if full.kept is not None:
        to_full = np.full(len(full.file_vertices), -1)
        to_full[full.kept] = np.arange(full.n_vertices)
    scores = {name: quality.score(to_full[p2p[rows]], full, partial_mesh)
              for name, p2p in (("partial", result.p2p_21), ("full", whole.p2p_21))}
    chosen = quality.choose(scores)
    say("  " + "; ".join(f"{n}: orientation {v.orientation:.2f}, distortion "
                         f"{v.distortion:.3f}" for n, v in scores.items()) + f": {chosen} kept")
    if chosen == "partial":
        return dataclasses.replace(result, scores=scores, full=whole)
    return dataclasses.replace(result, p2p_21=whole.p2p_21, p2p_21_fitted=whole.p2p_21_fitted,
                               p2p_21_refined=whole.p2p_21_refined, method=f"full: {whole.method}",
                               scores=scores, full=whole)
