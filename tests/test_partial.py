"""Partial-to-full matching (`fmapjax.partial`, `prepare.prepare_partial`,
`matching.match_partial`) on generated shapes whose correspondences are exact: a limb and a
part cut away from a bent copy of it, triangulated independently."""

import dataclasses
from types import SimpleNamespace

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial import cKDTree

from fmapjax import geodesics, partial
from fmapjax.config import DataConfig
from fmapjax.data import synthetic
from fmapjax.data.prepare import prepare_partial, sample_partial_batch
from fmapjax.errors import InputError
from fmapjax.mesh import Mesh, rotation_matrix

K = 60


@pytest.fixture(scope="module")
def case():
    full = synthetic.limb(1500, 0.0, seed=0)
    part = synthetic.cut(synthetic.limb(1300, 40.0, seed=1), (0.0, 1.0, 0.0), 0.2)
    pair = prepare_partial("full", full.mesh, "part", part.mesh, DataConfig(k=110), 40,
                           rank_k=K)
    gt = synthetic.ground_truth_p2p(full, part)  # p2p_21: partial vertex -> full vertex
    rows = np.unique(gt)
    dist = geodesics.distances(pair.full.mesh, rows)
    index = np.searchsorted(rows, gt)

    def error(p2p_21):  # mean geodesic error x100 on the unit-area full shape
        return float(dist[index, np.asarray(p2p_21)].mean() * 100)

    # smooth functions of the sphere parameters: the features a perfect network would give
    rng = np.random.default_rng(0)
    centres = rng.normal(size=(64, 3))
    centres /= np.linalg.norm(centres, axis=1, keepdims=True)

    def feats(params):
        return np.exp(-((params[:, None] - centres[None]) ** 2).sum(-1) / 0.1).astype(np.float32)

    return dict(full=full, part=part, pair=pair, gt=gt, error=error,
                feats=(feats(full.params), feats(part.params)))


def test_rotation_jitter_turns_only_the_partial_shapes_within_the_bound(case):
    still = sample_partial_batch([case["pair"]], 3, 256, 0, 7, 40)
    turned = sample_partial_batch([case["pair"]], 3, 256, 0, 7, 40, rotation_jitter=30.0)
    for key in ("xyz1", "evecs_trans1", "evecs_trans2", "evals1", "rank"):
        np.testing.assert_array_equal(still[key], turned[key])  # same pairs, same points
    angles = []
    for a, b in zip(still["xyz2"], turned["xyz2"]):
        a, b = a - a.mean(0), b - b.mean(0)
        u, _, vt = np.linalg.svd(b.T @ a)
        R = u @ np.diag([1, 1, np.linalg.det(u @ vt)]) @ vt
        np.testing.assert_allclose(a @ R.T, b, atol=1e-5)  # a rigid turn of the same points
        angles.append(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))
    assert 0.5 < min(angles) and max(angles) <= 30.0 + 1e-3
    with pytest.raises(InputError, match="rotation_jitter"):
        sample_partial_batch([case["pair"]], 1, 16, 0, 0, 40, rotation_jitter=float("nan"))


def test_rank_counts_the_partial_eigenvalues_below_the_full_basis():
    assert partial.rank([0.0, 1.0, 3.0, 5.0, 7.0], [0.0, 2.0, 4.0, 6.0]) == 4
    assert partial.rank(np.arange(100.0), [0.0, 80.0], cap=40) == 40
    with pytest.raises(InputError, match="rank r = 0"):
        partial.rank([5.0, 6.0], [0.0, 1.0])
    with pytest.raises(InputError, match="rank r = 1"):  # the constant alone: nothing to match
        partial.rank([0.0, 5.0, 6.0], [0.0, 1.0])


def test_rank_of_a_cut_follows_its_area(case):
    # Weyl's law: λ_i ≈ 4π i / area, so r ≈ k · (partial area / full area).
    pair = case["pair"]
    from fmapjax.mesh import area

    share = area(pair.partial.mesh)
    assert 0.3 < share < 0.6
    assert abs(pair.rank - K * share) <= 0.15 * K * share


def test_solve_recovers_a_known_map_and_masks_padding():
    rng = np.random.default_rng(1)
    B = jnp.asarray(rng.normal(size=(12, 40)))
    C_true = jnp.asarray(rng.normal(size=(5, 12)))
    A = C_true @ B
    assert np.allclose(partial.solve(A, B), C_true, atol=1e-4)
    C = partial.solve(A, B, partial.rank_mask(3, 5))
    assert np.allclose(C[:3], C_true[:3], atol=1e-4) and np.all(C[3:] == 0)
    # the ridge shrinks the map and nothing else: a small weight stays close
    assert np.allclose(partial.solve(A, B, ridge=1e-6), C_true, atol=1e-2)


def test_point_map_and_rank_aware_zoomout(case):
    pair, (f_full, f_part) = case["pair"], case["feats"]
    from fmapjax.config import EvalConfig
    from fmapjax.pipeline import match_partial

    C12, p2p, p2p_zo = match_partial(jnp.asarray(f_full), jnp.asarray(f_part), pair, K,
                                     EvalConfig(mask="none", zoomout_k=110, zoomout_step=5))
    assert C12.shape == (pair.rank, K)
    assert case["error"](p2p) < 14.0  # measured 9.95
    assert case["error"](p2p_zo) < 6.0  # measured 5.57
    assert case["error"](p2p_zo) < case["error"](p2p)


def test_the_resolvent_mask_on_both_spectra_holds_the_map_to_its_slanted_diagonal(case):
    # With the partial shape's features drowned in noise (twice their spread), the plain
    # solve's map scores 13.0; the resolvent mask on the two spectra (slanted: the partial
    # shape's eigenvalues grow faster) keeps C12 near the truth's band: 2.36 at alpha 100.
    # The same mask made square (the full shape's first eigenvalues standing in for the
    # partial shape's) holds it to the wrong band: 8.11 (measured 2026-12-18).
    from fmapjax.config import EvalConfig
    from fmapjax.pipeline import match_partial

    pair, (f_full, f_part) = case["pair"], case["feats"]
    noisy = f_part + 2.0 * f_part.std() * np.random.default_rng(0).normal(size=f_part.shape)
    args = (jnp.asarray(f_full), jnp.asarray(noisy.astype(np.float32)), pair, K)
    plain = case["error"](match_partial(*args, EvalConfig(mask="none"), 0.01, False)[1])
    masked = case["error"](match_partial(*args, EvalConfig(alpha=100.0), 0.01, False)[1])
    assert masked < 0.4 * plain, (masked, plain)
    square = dataclasses.replace(pair, partial=dataclasses.replace(
        pair.partial, evals=pair.full.evals[:len(pair.partial.evals)]))
    wrong = case["error"](match_partial(*args[:2], square, K, EvalConfig(alpha=100.0), 0.01,
                                        False)[1])
    assert wrong > 2 * masked, (wrong, masked)


def test_the_loss_can_solve_x_as_inference_does(case):
    # partial.alpha > 0: the training loss reads off(XᵀΛX) of the very map inference solves
    # (the resolvent-penalised solve on both spectra), and rows padded past the rank, as a
    # batch pads them, change nothing
    from fmapjax import fmap, losses

    pair, (f_full, f_part) = case["pair"], case["feats"]
    r, r_max = pair.rank, pair.rank + 5
    B = fmap.project(jnp.asarray(pair.full.evecs_trans), jnp.asarray(f_full), K)
    A = fmap.project(jnp.asarray(pair.partial.evecs_trans), jnp.asarray(f_part), r_max)
    evals_full = jnp.asarray(pair.full.evals[:K])
    C = fmap.solve_penalised(B, A[:r], evals_full, jnp.asarray(pair.partial.evals[:r]),
                             "resolvent", 1000.0)
    loss = losses.partial_loss(A.at[r:].set(7.0), B, evals_full, partial.rank_mask(r, r_max),
                               relative=True, evals_partial=jnp.asarray(pair.partial.evals[:r_max]),
                               alpha=1000.0)
    assert np.isclose(float(loss), float(partial.off_diagonal(C, evals_full, True)), rtol=1e-4)
    plain = losses.partial_loss(A[:r], B, evals_full, relative=True)
    assert not np.isclose(float(loss), float(plain), rtol=1e-2)  # a different X


def test_loss_is_lower_at_the_true_alignment_than_at_turned_ones(case):
    pair, full, part = case["pair"], case["full"], case["part"]
    r = pair.rank
    evals = jnp.asarray(pair.full.evals[:K])

    def C_of(p2p_21):
        return jnp.asarray(pair.partial.evecs_trans[:r] @ pair.full.evecs[p2p_21, :K])

    def losses_of(C):  # the paper's off(XᵀΛX); relative to ‖XᵀΛX‖², plus orthogonality
        return (float(partial.off_diagonal(C, evals)),
                float(partial.off_diagonal(C, evals, True) + partial.orthogonality_energy(C)))

    right = losses_of(C_of(case["gt"]))
    for axis in "xyz":
        for degrees in (30, 90, 180):
            turned = part.params @ rotation_matrix(axis, degrees).T
            wrong = losses_of(C_of(cKDTree(full.params).query(turned)[1]))
            assert right[0] < wrong[0] and right[1] < wrong[1], (axis, degrees)
    # A map with no structure (a scramble) has a small C12: the paper's raw sum prefers it,
    # the orthogonality term does not.
    scramble = losses_of(C_of(np.random.default_rng(0).permutation(case["gt"])))
    assert scramble[0] < right[0] and right[1] < scramble[1]


def _frame_case(turn):
    """A full shape and a cut of an unbent copy (triangulated apart), PARTIAL's input turned
    by `turn`, and features that read the frame, as a network on raw xyz does: smooth
    functions of position in the full shape's frame. Returns (turned pair, features_of,
    the full shape's features, error of a map p2p_21 x100)."""
    full = synthetic.limb(1500, 0.0, seed=0)
    part = synthetic.cut(synthetic.limb(1300, 0.0, seed=1), (0.0, 1.0, 0.0), 0.2)
    config = DataConfig(k=110)
    pair = prepare_partial("full", full.mesh, "part", part.mesh, config, 40, rank_k=K)
    gt = synthetic.ground_truth_p2p(full, part)
    dist = geodesics.distances(pair.full.mesh, np.unique(gt))
    index = np.searchsorted(np.unique(gt), gt)

    def error(p2p_21):
        return float(dist[index, np.asarray(p2p_21)].mean() * 100)

    # PARTIAL is centred on its own centroid: its offset in FULL's frame, from the truth
    offset = (pair.full.mesh.vertices[gt] - pair.partial.mesh.vertices).mean(0)
    centres = pair.full.mesh.vertices[np.random.default_rng(0).choice(len(gt), 64)]

    def feats(points):
        return np.exp(-((points[:, None] - centres[None]) ** 2).sum(-1) / 0.02).astype(np.float32)

    def features_of(xyz):
        return feats(xyz / np.sqrt(config.net_area) + offset)

    turned = dataclasses.replace(pair, partial=dataclasses.replace(
        pair.partial, xyz=(pair.partial.xyz @ turn.T).astype(np.float32)))
    return turned, features_of, feats(pair.full.mesh.vertices), error


def test_the_frame_search_turns_a_partial_input_back_into_its_full_shape_s_frame():
    # PARTIAL is handed over turned by 30° about z; the search must find the inverse turn
    # among its candidates by the refined map's distortion alone, and its map must beat the
    # input's.
    from fmapjax.config import EvalConfig
    from fmapjax.frames import rotation_angle
    from fmapjax.pipeline import frame_candidates, match_partial, search_partial_frame

    turn = rotation_matrix("z", 30.0)
    turned, features_of, feats_full, error = _frame_case(turn)
    options = EvalConfig(mask="none", zoomout_k=110, frame_angles=(30.0,))
    C12, p2p, p2p_zo, frame = search_partial_frame(features_of, feats_full, turned, K, options,
                                                   0.01)
    assert rotation_angle(frame.rotation @ turn) < 1e-3
    assert frame.tried == 7  # as given, and ±30° about x, y and z
    assert frame.distortion < frame.distortion_as_given
    as_given = match_partial(feats_full, features_of(turned.partial.xyz), turned, K, options,
                             0.01)[2]
    # measured 2026-12-20: 3.82 in the found frame, 12.26 as given (distortion 0.17, 0.29)
    assert error(p2p_zo) < 6.0 and error(as_given) > 2 * error(p2p_zo)
    assert len(frame_candidates((90.0, 180.0))) == 10  # ±180° is one turn: 1 + 6 + 3
    with pytest.raises(InputError, match="frame_angles"):
        search_partial_frame(features_of, feats_full, turned, K,
                             dataclasses.replace(options, frame_angles=(float("nan"),)))


def test_the_search_in_any_frame_finds_a_quarter_turn():
    # PARTIAL turned by 90° about z: beyond the ±30° turns about the input; among the 24
    # axis turns, whose search then tries ±30° about the one it keeps (and keeps it unless
    # one of those is less distorted), is the inverse.
    from fmapjax.config import EvalConfig
    from fmapjax.frames import rotation_angle
    from fmapjax.pipeline import axis_turns, search_partial_frame

    turns = axis_turns()
    assert len(turns) == 24 and np.array_equal(turns[0], np.eye(3))
    assert all(np.allclose(R @ R.T, np.eye(3)) and np.isclose(np.linalg.det(R), 1) for R in turns)
    assert len({R.tobytes() for R in turns}) == 24
    turn = rotation_matrix("z", 90.0)
    turned, features_of, feats_full, error = _frame_case(turn)
    options = EvalConfig(mask="none", zoomout_k=110, frame_angles=(30.0,), frame_any=True)
    p2p_zo, frame = search_partial_frame(features_of, feats_full, turned, K, options, 0.01)[2:]
    assert frame.tried == 24 + 6
    assert rotation_angle(frame.rotation @ turn) < 1e-3
    near = search_partial_frame(features_of, feats_full, turned, K,
                                dataclasses.replace(options, frame_any=False), 0.01)[2]
    # measured 2026-12-21: 3.82 found (distortion 0.17); the search about the input kept
    # its 30° turn, 20.81 (0.29)
    assert error(p2p_zo) < 6.0 and error(near) > 2 * error(p2p_zo), (error(p2p_zo), error(near))


class _Member:
    """A stand-in partial model for `matching.pooled_partial`: a name and a frame search
    with given features (`Model.match_partial`'s contract)."""

    def __init__(self, name, features_of, feats_full, options):
        self.config = SimpleNamespace(name=name)
        self.features_of, self.feats_full, self.options = features_of, feats_full, options

    def match_partial(self, pair, refine=True, feats_full=None):
        from fmapjax.pipeline import search_partial_frame

        return search_partial_frame(self.features_of, self.feats_full, pair, K, self.options,
                                    0.01, refine)


def test_the_pool_keeps_the_model_whose_map_is_right_over_a_mirrored_one():
    # Two partial "models" on one pair: one reads the frame right, the other mirrored in x
    # (a left-right flip, which no distance sees). The pool must keep the right one's map,
    # by orientation and distortion alone, and give back that model's own result.
    from fmapjax import matching
    from fmapjax.config import EvalConfig

    turned, features_of, feats_full, error = _frame_case(np.eye(3))
    options = EvalConfig(mask="none", zoomout_k=110, frame_angles=(30.0,))
    mirror = np.diag([-1.0, 1.0, 1.0])

    def mirrored_of(xyz):
        return features_of(xyz @ mirror)

    right = _Member("right", features_of, feats_full, options)
    wrong = _Member("wrong", mirrored_of, feats_full, options)
    kept, maps, scores = matching.pooled_partial([wrong, right], turned)
    assert kept == 1 and list(scores) == ["wrong", "right"]
    alone = right.match_partial(turned)
    assert np.array_equal(maps[1][2], alone[2]) and maps[1][3].kept == alone[3].kept
    assert scores["right"] == alone[3].candidates[alone[3].kept][2]
    # measured 2026-12-21: right 3.82 (orientation kept 0.82, distortion 0.166), mirrored
    # 24.48 (0.22, 0.192)
    assert not scores["wrong"].keeps_orientation and scores["right"].keeps_orientation
    assert error(maps[1][2]) < 6.0 and error(maps[0][2]) > 3 * error(maps[1][2]), (
        error(maps[1][2]), error(maps[0][2]))
    assert matching.pooled_partial([right], turned)[::2] == (0, {})  # one model: no scoring
    assert matching.member_names([right, right, wrong]) == ["right#0", "right#1", "wrong"]


def test_bad_partial_inputs_are_named(case):
    full, part = case["full"].mesh, case["part"].mesh
    config = DataConfig(k=30)
    with pytest.raises(InputError, match="big: a partial shape with .* the full shape's area"):
        prepare_partial("small", part, "big", full, config, 40)
    shrunk = part.replace(vertices=part.vertices * 1e-3)  # another unit: every eigenvalue huge
    with pytest.raises(InputError, match="tiny: partial rank r = 1"):
        prepare_partial("full", full, "tiny", shrunk, config, 40)


@pytest.fixture(scope="module")
def tiny_partial_model(tmp_path_factory):
    """An untrained partial network saved as a model folder: the whole path, quickly."""
    import jax

    from fmapjax import config as C, model as M
    from fmapjax.nets.pointnet2 import PointNet2

    net = C.PointNet2Config(npoint=(64, 32, 16, 8), nsample=(8, 8, 8, 8),
                            sa_mlp=((8, 8, 16), (16, 16, 32), (32, 32, 64), (64, 64, 64)),
                            fp_mlp=((32, 32), (32, 32), (32, 16), (16, 16, 16)), out_dim=16)
    cfg = C.ExperimentConfig(task="partial", net=net, data=C.DataConfig(k=20, n_points=300),
                             eval=C.EvalConfig(orders=1, zoomout_k=30))
    params = jax.jit(PointNet2(net).init)(jax.random.PRNGKey(0), np.zeros((1, 300, 3), np.float32))
    folder = tmp_path_factory.mktemp("model") / "tiny_partial"
    M.save(M.Model(params, cfg), folder, {"what": "untrained, for tests"})
    return folder


def test_match_partial_keeps_pieces_and_rejects_debris(case, tiny_partial_model):
    from fmapjax import matching
    from fmapjax.mesh import pieces_above

    full, part = case["full"].mesh, case["part"].mesh
    # the partial shape plus a far-away speck: the speck is left out, its vertex rows still
    # get a match (that of their nearest kept vertex)
    speck = np.array([[5.0, 5.0, 5.0], [5.001, 5.0, 5.0], [5.0, 5.001, 5.0]])
    with_speck = Mesh(vertices=np.vstack([part.vertices, speck]),
                      faces=np.vstack([part.faces, np.array([[0, 1, 2]]) + part.n_vertices]),
                      name="part+speck")
    kept, n_kept, n_dropped = pieces_above(with_speck, 1e-3)
    assert (n_kept, n_dropped, kept.n_vertices) == (1, 1, part.n_vertices)
    result = matching.match_partial(full, with_speck, tiny_partial_model)
    assert result.p2p_21.shape == (with_speck.n_vertices,)
    assert result.p2p_21.min() >= 0 and result.p2p_21.max() < full.n_vertices
    assert any("left out 1 piece" in n for n in result.notes)
    only_specks = Mesh(vertices=speck, faces=np.array([[0, 1, 2]]), name="specks")
    with pytest.raises(InputError, match="specks: every piece is smaller"):
        matching.match_partial(full, only_specks, tiny_partial_model)


def test_match_cli_partial_file_contract(case, tiny_partial_model, tmp_path, capsys):
    from fmapjax import cli
    from fmapjax.mesh import write_mesh

    full_path, part_path = tmp_path / "full.off", tmp_path / "part.off"
    write_mesh(full_path, case["full"].mesh)
    write_mesh(part_path, case["part"].mesh)
    out = tmp_path / "m"
    assert cli.main(["--cache-dir", str(tmp_path / "c"), "match", str(full_path),
                     str(part_path), "--partial", "--checkpoint", str(tiny_partial_model),
                     "--out", str(out)]) == 0
    rows = np.loadtxt(f"{out}.txt", dtype=np.int64)
    assert rows.shape == (case["part"].mesh.n_vertices,)  # one line per PARTIAL vertex
    assert rows.min() >= 1 and rows.max() <= case["full"].mesh.n_vertices  # 1-based rows of FULL
    assert np.array_equal(np.load(f"{out}.npy"), rows - 1)
    assert "partial, rank" in capsys.readouterr().out
    # swapped inputs, and flags the partial model does not take, are named
    assert cli.main(["match", str(part_path), str(full_path), "--partial", "--checkpoint",
                     str(tiny_partial_model), "--out", str(out)]) == 2
    assert "a partial shape with" in capsys.readouterr().err
    assert cli.main(["match", str(full_path), str(part_path), "--partial", "--no-align",
                     "--checkpoint", str(tiny_partial_model), "--out", str(out)]) == 2
    assert "--partial takes no --no-align" in capsys.readouterr().err
    assert cli.main(["match", str(full_path), str(part_path), "--frame-angles", "30", "--out",
                     str(out)]) == 2
    assert "--frame-angles: the partial model's frame search" in capsys.readouterr().err
    assert cli.main(["match", str(full_path), str(part_path), "--partial", "--frame-angles",
                     "-30", "--checkpoint", str(tiny_partial_model), "--out", str(out)]) == 2
    assert "--frame-angles [-30.0]: angles in (0, 180]" in capsys.readouterr().err
    assert cli.main(["match", str(full_path), str(part_path), "--any-frame", "--out",
                     str(out)]) == 2
    assert "--any-frame: the partial model's frame search" in capsys.readouterr().err
    # the search in any frame: the 24 axis turns, then ±30° about x, y and z about the kept
    assert cli.main(["match", str(full_path), str(part_path), "--partial", "--any-frame",
                     "--frame-angles", "30", "--checkpoint", str(tiny_partial_model), "--out",
                     str(out)]) == 0
    assert "(of 30 frames" in capsys.readouterr().out
    # a piece with a zero-area face: the file is named, nothing is written
    bad = tmp_path / "degenerate.off"
    bad.write_text("OFF\n3 1 0\n0 0 0\n1 0 0\n2 0 0\n3 0 1 2\n")
    assert cli.main(["match", str(full_path), str(bad), "--partial", "--checkpoint",
                     str(tiny_partial_model), "--out", str(tmp_path / "never")]) == 2
    assert "degenerate.off" in capsys.readouterr().err
    assert not list(tmp_path.glob("never*"))


def test_auto_keeps_the_better_of_the_partial_and_the_full_matcher_s_maps(case, tiny_partial_model,
                                                                         monkeypatch, capsys):
    """On a nearly whole partial shape 'auto' also asks the full-shape matcher (here stood in
    for by the true map, then by one collapsed onto a vertex) and keeps what
    `quality.choose` prefers."""
    import types

    from fmapjax import cli, matching

    full = case["full"]
    whole = synthetic.cut(synthetic.limb(1300, 40.0, seed=1), (0.0, 1.0, 0.0), 0.8)
    whole_mesh = Mesh(vertices=whole.mesh.vertices, faces=whole.mesh.faces, name="whole")
    truth = synthetic.ground_truth_p2p(full, whole)  # (n2,) rows of FULL
    collapsed = np.full(len(truth), truth[0])
    asked = []

    def stand_in(p2p_21):
        def fake_match(src, tgt, method, model, **kw):
            asked.append(tgt.n_vertices)
            return types.SimpleNamespace(p2p_21=p2p_21, p2p_21_fitted=p2p_21,
                                         p2p_21_refined=None, method="learned",
                                         mesh_src=src, mesh_tgt=tgt)
        return fake_match

    monkeypatch.setattr(matching, "match", stand_in(truth))
    alone = matching.match_partial(full.mesh, whole_mesh, tiny_partial_model, method="partial")
    assert alone.full is None and alone.method == "partial" and not asked
    default = matching.match_partial(full.mesh, whole_mesh, tiny_partial_model)
    assert default.full is None and not asked  # 'partial' is the default
    auto = matching.match_partial(full.mesh, whole_mesh, tiny_partial_model, method="auto")
    assert asked == [whole_mesh.n_vertices] and set(auto.scores) == {"partial", "full"}
    assert auto.scores["full"].distortion < 0.5 * auto.scores["partial"].distortion
    assert auto.method == "full: learned" and np.array_equal(auto.p2p_21, truth)

    monkeypatch.setattr(matching, "match", stand_in(collapsed))
    auto = matching.match_partial(full.mesh, whole_mesh, tiny_partial_model, method="auto")
    assert auto.scores["full"].distortion > auto.scores["partial"].distortion
    assert auto.method == "partial" and np.array_equal(auto.p2p_21, alone.p2p_21)

    # below WHOLE_SHARE of FULL's area the full matcher is not asked
    asked.clear()
    assert matching.match_partial(full.mesh, case["part"].mesh, tiny_partial_model,
                                  method="auto").full is None
    assert not asked
    with pytest.raises(InputError, match="method="):
        matching.match_partial(full.mesh, whole_mesh, tiny_partial_model, method="learned")
    assert cli.main(["match", "a.off", "b.off", "--method", "partial", "--out", "m"]) == 2
    assert "with --partial" in capsys.readouterr().err


def test_partial_models_pooled_from_the_command_line(case, tiny_partial_model, tmp_path,
                                                     capsys):
    # Two copies of one model: every map ties, so the pool keeps the first, and its answer
    # is the model's own; several models are refused where they cannot be pooled.
    from fmapjax import cli, matching, model as M
    from fmapjax.mesh import write_mesh

    full_path, part_path = tmp_path / "full.off", tmp_path / "part.off"
    write_mesh(full_path, case["full"].mesh)
    write_mesh(part_path, case["part"].mesh)
    common = ["--cache-dir", str(tmp_path / "c"), "match", str(full_path), str(part_path),
              "--partial", "--frame-angles", "0"]
    tiny = str(tiny_partial_model)
    assert cli.main(common + ["--checkpoint", tiny, "--out", str(tmp_path / "one")]) == 0
    capsys.readouterr()
    assert cli.main(common + ["--checkpoint", tiny, "--checkpoint", tiny, "--out",
                              str(tmp_path / "two")]) == 0
    name = M.load(tiny).config.name
    assert f"{name}#0 kept" in capsys.readouterr().out
    assert np.array_equal(np.load(tmp_path / "two.npy"), np.load(tmp_path / "one.npy"))
    assert cli.main(["match", str(full_path), str(part_path), "--checkpoint", tiny,
                     "--checkpoint", tiny, "--out", str(tmp_path / "x")]) == 2
    assert "one model, except with --partial" in capsys.readouterr().err
    assert cli.main(["eval", tiny, str(M.SHIPPED), "--out", str(tmp_path / "e")]) == 2
    assert "several models only for partial ones" in capsys.readouterr().err
    model = M.load(tiny)
    other = dataclasses.replace(model, config=dataclasses.replace(
        model.config, data=dataclasses.replace(model.config.data, k=30)), label="k30")
    with pytest.raises(InputError, match="k30: reads partial inputs unlike"):
        matching.resolve_partial_models([model, other])
