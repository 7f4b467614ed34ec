import builtins
import inspect

import numpy as np
import pytest

from fmapjax import align, frames, mesh as M
from fmapjax.data import synthetic
from fmapjax.errors import DataError, InputError


def angle(R):
    return np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))


@pytest.fixture(scope="module")
def reference():
    return synthetic.limb(1400, angle=0.0, seed=11).mesh


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_reference_alignment_undoes_random_rotations(reference, seed, tmp_path_factory):
    cache = tmp_path_factory.mktemp("cache")
    shape = synthetic.limb(1500, angle=30.0, seed=20 + seed).mesh  # other pose, other mesh
    base = align.reference_rotation(shape, reference, resolve_facing=False, cache_dir=cache)
    Q = M.random_rotation(np.random.default_rng(seed))
    turned = align.reference_rotation(M.rotate(shape, Q), reference, resolve_facing=False,
                                      cache_dir=cache)
    # the recovered rotation undoes Q: aligned(turned) == aligned(shape)
    assert angle(turned.rotation @ Q @ base.rotation.T) < 5.0
    # aligning the aligned shape again gives (nearly) the identity
    again = align.reference_rotation(align.apply(shape, base), reference,
                                     resolve_facing=False, cache_dir=cache)
    assert angle(again.rotation) < 3.0
    # the confidence (share of the surface fitted within 10% of its size) is the frame's,
    # not the input rotation's; the same pose on another mesh fits most of the surface
    assert abs(turned.confidence - base.confidence) < 0.05
    same_pose = synthetic.limb(1500, angle=0.0, seed=20 + seed).mesh
    assert align.reference_rotation(M.rotate(same_pose, Q), reference, resolve_facing=False,
                                    cache_dir=cache).confidence > 0.5


def test_sphere_gets_low_confidence():
    a = align.geometric_rotation(synthetic.sphere(1500, seed=0).mesh)
    assert a.confidence < 0.1
    assert np.allclose(a.rotation @ a.rotation.T, np.eye(3), atol=1e-9)


def test_kabsch_recovers_a_rotation(rng):
    x = rng.normal(size=(200, 3))
    R = M.random_rotation(rng)
    assert angle(align.kabsch(x, x @ R.T) @ R.T) < 1e-4


def test_alignment_file_roundtrip_and_errors(tmp_path, rng):
    table = {"a": align.Alignment(M.random_rotation(rng), 0.7, "reference:x"),
             "b": align.IDENTITY}
    path = tmp_path / "al.json"
    frames.save_alignments(path, table, meta={"how": "test"})
    back = frames.load_alignments(path)
    assert set(back) == {"a", "b"} and back["a"].method == "reference:x"
    np.testing.assert_allclose(back["a"].rotation, table["a"].rotation, atol=1e-7)
    path.write_text('{"shapes": {"c": {"rotation": [[1, 0], [0, 1]], "confidence": 1, '
                    '"method": "manual"}}}')
    with pytest.raises(DataError, match=r"al.json: shape 'c'.*not a 3×3 rotation"):
        frames.load_alignments(path)
    path.write_text('{"shapes": {"d": {"confidence": 1}}}')
    with pytest.raises(DataError, match=r"al.json: shape 'd': malformed"):
        frames.load_alignments(path)
    with pytest.raises(DataError, match="no such alignment file"):
        frames.load_alignments(tmp_path / "missing.json")


def test_alignment_never_reads_ground_truth(tmp_path, monkeypatch, reference):
    names = synthetic.write_dataset(tmp_path / "GEN", n_shapes=2, n_vertices=1000)
    opened = []
    real_open = builtins.open

    def spy(path, *a, **k):
        opened.append(str(path))
        return real_open(path, *a, **k)

    monkeypatch.setattr(builtins, "open", spy)
    for n in names:
        m = M.read_mesh(tmp_path / "GEN" / "off" / f"{n}.off")
        align.reference_rotation(m, reference, resolve_facing=False, cache_dir=tmp_path / "c")
        align.geometric_rotation(m)
    assert not [p for p in opened if p.endswith((".vts", ".baryc_gt"))]
    from fmapjax import matching

    for module in (align, frames, matching):
        source = inspect.getsource(module)
        assert ".vts" not in source and "baryc_gt" not in source and "load_vts" not in source


def test_turned_shape_equals_preparing_the_turned_mesh(reference, tmp_path, rng):
    from fmapjax.config import DataConfig
    from fmapjax.data import prepare

    cfg = DataConfig(dataset="gen", k=12)
    first = align.Alignment(M.random_rotation(rng), 1.0, "test")
    R = M.random_rotation(rng)
    shape = prepare.turned(prepare.prepare_shape("s", reference, first, cfg, tmp_path), R)
    direct = prepare.prepare_shape("s", reference,
                                   align.Alignment(R @ first.rotation, 1.0, "test"), cfg,
                                   tmp_path)
    np.testing.assert_allclose(shape.mesh.vertices, direct.mesh.vertices, atol=1e-9)
    np.testing.assert_allclose(shape.xyz, direct.xyz, atol=1e-5)
    np.testing.assert_allclose(shape.evals, direct.evals, rtol=1e-4, atol=1e-4)


def test_confident_partners_rank_by_confidence_and_skip_the_shape():
    table = {n: align.Alignment(np.eye(3), c, "x") for n, c in
             (("a", 0.1), ("b", 0.9), ("c", 0.5), ("d", 0.7))}
    assert align.confident_partners(table, "b", 2) == ["d", "c"]
    assert align.confident_partners(table, "z", 3) == ["b", "d", "c"]


def test_map_disagreement_and_the_agreement_window(reference):
    v = reference.vertices
    same = np.arange(len(v))
    assert align.map_disagreement(same, same, v) == 0.0
    one = np.zeros(len(v), dtype=int)  # every vertex sent to vertex 0
    assert np.isclose(align.map_disagreement(same, one, v), np.linalg.norm(v - v[0], axis=1).mean())
    for step, span in ((0.0, 90.0), (120.0, 90.0), (-30.0, 90.0)):
        with pytest.raises(InputError, match="step"):
            align.agreement_rotation(reference, align.IDENTITY, [], None, span=span, step=step)


def test_the_agreement_check_goes_downhill_and_stops_at_the_window(reference):
    # the agreement check's yaws (steps of 30°, window ±3 steps): a curve lowest at -2
    # steps is followed there and one step past; one rising on both sides costs 3 values
    tried = []

    def value(curve):
        return lambda i: tried.append(i) or curve[i]

    valley = {-3: 0.6, -2: 0.29, -1: 0.38, 0: 1.0, 1: 1.6, 2: 2.0, 3: 3.1}  # FAUST_r 088 → 095
    assert align.downhill(value(valley), 3) == {i: valley[i] for i in (-3, -2, -1, 0, 1)}
    tried.clear()
    bowl = {i: 1.0 + i * i for i in range(-3, 4)}
    assert sorted(align.downhill(value(bowl), 3)) == [-1, 0, 1] and len(tried) == 3
    slope = {i: -float(i) for i in range(-3, 4)}
    assert max(align.downhill(value(slope), 3)) == 3  # never past the window
    # a lower value behind a rise is not found (on 100 pairs through the CLI's path the
    # full window's decisions were the same: docs/RESULTS.md)
    two = {-3: 0.5, -2: 1.2, -1: 1.1, 0: 1.0, 1: 0.9, 2: 1.3, 3: 1.4}
    assert -3 not in align.downhill(value(two), 3)


def test_the_agreement_check_turns_past_one_step_only_on_a_fall_beyond_the_margin():
    # curves measured through `fmapjax match` (2026-12-25, docs/LAB_NOTES.md), steps of 30°
    faust_088_095 = {-3: 0.0487, -2: 0.0234, -1: 0.0308, 0: 0.0811, 1: 0.1308}  # right: -60°
    assert align.refuting_yaw(faust_088_095) == -2
    # SCAPE_a mesh064 -> mesh069 with 30% of TGT's edges flipped: 1.64x lower at +60°, but
    # by 0.024 of √area, under the maps' own errors; the turn sent the map 3.4 -> 15.1
    flipped = {-1: 0.0811, 0: 0.062, 1: 0.0524, 2: 0.0377, 3: 0.1704}
    assert align.refuting_yaw(flipped) == 0
    assert align.refuting_yaw(flipped, margin=0.0) == 2  # the ratio alone turned it
    # one step stays in the basin of a right frame and needs the ratio only: FAUST_r
    # tr_reg_064 -> tr_reg_068 fell by 0.018 at +30° (learned map 2.18 -> 1.52)
    assert align.refuting_yaw({-1: 0.1353, 0: 0.0371, 1: 0.0193, 2: 0.0207}) == 1
    # and the ratio still rules: a fall by more than the margin but under 1.25x is kept
    assert align.refuting_yaw({-1: 0.5, 0: 0.55, 1: 0.6, 2: 0.52}) == 0


def test_the_rigid_fit_does_not_follow_the_triangulation(reference):
    # One bent limb triangulated twice: near-uniformly, and 8x denser on its +x side (as an
    # anisotropic remeshing). With the true map to the straight reference, the robust fit
    # of each copy must land on the same rotation: it weighs each vertex by its area.
    # (Measured 0.73 degrees apart; counting vertices, the dense side pulls the fit and
    # the copies part by 5.6 degrees, 2026-12-17.)
    ref = synthetic.limb(1400, angle=0.0, seed=11)
    fits = []
    for density, seed in ((1.0, 5), (8.0, 6)):
        shape = synthetic.limb(3000, angle=80.0, seed=seed, density=density)
        p2p = synthetic.ground_truth_p2p(ref, shape)
        fits.append(align.reference_rotation(shape.mesh, ref.mesh, resolve_facing=False,
                                             intrinsic=p2p))
    assert angle(fits[0].rotation @ fits[1].rotation.T) < 1.5


def test_weighted_quantile_and_disagreement(reference):
    x = np.array([3.0, 1.0, 2.0, 10.0])
    assert align.weighted_quantile(x, np.ones(4), 0.5) == 2.0
    assert align.weighted_quantile(x, np.array([1.0, 1.0, 1.0, 9.0]), 0.5) == 10.0
    v = reference.vertices
    same, one = np.arange(len(v)), np.zeros(len(v), dtype=int)
    w = np.zeros(len(v))
    w[[3, 7]] = 1.0  # a mean over those two vertices alone
    assert np.isclose(align.map_disagreement(same, one, v, w),
                      np.linalg.norm(v[[3, 7]] - v[0], axis=1).mean())


def test_samples_integrate_over_the_surface_and_keep_the_vertex_count(tmp_path):
    # A limb 8x denser on one side, read at 300 spread vertices: the samples' masses are
    # areas (they sum to the unit area and integrate the low eigenfunctions as the full
    # mass does), their counts the vertices they stand for; both the same for a turned copy.
    from fmapjax.config import DataConfig
    from fmapjax.data import prepare

    limb = synthetic.limb(3000, angle=30.0, seed=6, density=8.0).mesh
    shape = prepare.prepare_shape("s", limb, align.IDENTITY, DataConfig(dataset="g", k=10),
                                  tmp_path)
    at = align.on_samples(shape, 300)
    assert len(np.unique(at.idx)) == 300
    assert np.isclose(at.areas.sum(), 1.0) and at.counts.sum() == limb.n_vertices
    gram = at.spectrum.evecs_trans[:6] @ at.spectrum.evecs[:, :6]
    assert np.abs(gram - np.eye(6)).max() < 0.1, gram.round(3)
    # each sample stands for the vertices nearest it: their number and their area
    v = shape.mesh.vertices
    owner = ((v[:, None] - v[at.idx][None]) ** 2).sum(-1).argmin(1)
    np.testing.assert_array_equal(at.counts, np.bincount(owner, minlength=300))
    np.testing.assert_allclose(at.areas, np.bincount(owner, M.vertex_weights(shape.mesh),
                                                     minlength=300))
    R = M.random_rotation(np.random.default_rng(1))
    turned = align.on_samples(prepare.turned(shape, R), 300)
    np.testing.assert_array_equal(turned.idx, at.idx)


def _with_feet(push: float):
    """A generated limb in its own frame with its lowest 4% of height pushed along z."""
    m = synthetic.limb(1400, angle=30.0, seed=3).mesh
    x = m.vertices.copy()
    t = (x[:, 1] - x[:, 1].min()) / np.ptp(x[:, 1])
    x[t < 0.04, 2] += push
    shape = m.replace(vertices=x)
    w = M.vertex_weights(shape)
    toe = align.toe_offset(x - (w[:, None] * x).sum(0), w, np.array([0.0, 1, 0]),
                           np.array([0.0, 0, 1]))
    return shape, toe


def test_toes_ahead_reads_the_feet_in_the_frame_and_turns_sign_with_a_half_turn():
    for push in (0.05, -0.05):
        shape, toe = _with_feet(push)
        ahead = align.toes_ahead(shape)
        assert np.sign(ahead) == np.sign(toe) == np.sign(push)
        assert ahead == pytest.approx(toe / np.ptp(shape.vertices[:, 1]))
        turned = shape.replace(vertices=shape.vertices @ frames.HALF_TURN.T)
        assert align.toes_ahead(turned) == pytest.approx(-ahead, abs=1e-9)


def test_the_toe_flip_needs_a_map_that_reverses_orientation():
    # feet that vote "facing backwards", matched to themselves by the identity map: the fit
    # is the identity and the feet must not turn it (on FAUST_r / SCAPE_a test pairs they
    # turned 12 right fits around)
    back, toe = _with_feet(-0.05)
    assert toe < -0.01
    same = np.arange(back.n_vertices)
    kept = align.reference_rotation(back, back, intrinsic=same)
    assert angle(kept.rotation) < 1.0 and "toe-flip" not in kept.method
    # feet forward; the mirror image (x -> -x, faces reversed so that both stay outward)
    # matched by the same indices is a left-right flipped map, which reverses orientation
    # and fits as a half turn about up (feet backwards): that one is turned back
    ahead, toe = _with_feet(0.05)
    assert toe > 0.01
    mirror = ahead.replace(vertices=ahead.vertices * np.array([-1.0, 1, 1]),
                           faces=ahead.faces[:, ::-1])
    flipped = align.reference_rotation(mirror, ahead, intrinsic=same)
    assert "toe-flip" in flipped.method
    assert angle(flipped.rotation) < 30.0
    unchecked = align.reference_rotation(mirror, ahead, intrinsic=same, resolve_facing=False)
    assert angle(unchecked.rotation @ frames.HALF_TURN.T) < 30.0
