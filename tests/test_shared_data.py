"""Real benchmark files (skipped where ../shared/data is absent; CI has it)."""
import numpy as np
import pytest

from fmapjax import mesh as M
from fmapjax.spectral import eigenpairs, laplacian

SETS = {"FAUST_r": ("tr_reg_*.off", 5000), "SCAPE_a": ("mesh*.off", 12500)}


@pytest.mark.parametrize("name", sorted(SETS))
def test_every_shape_loads_preprocesses_and_has_valid_ground_truth(data_root, name):
    pattern, n_ref = SETS[name]
    files = sorted((data_root / name / "off").glob(pattern))
    assert len(files) == {"FAUST_r": 100, "SCAPE_a": 20}[name]
    for f in files:
        m = M.read_mesh(f)
        vts = np.loadtxt(data_root / name / "corres" / (f.stem + ".vts"), dtype=np.int64)
        assert vts.shape == (n_ref,), f
        assert vts.min() >= 1 and vts.max() <= m.n_vertices, f  # 1-based vertex indices
        unit = M.normalise(m)
        spec = eigenpairs(unit, 10)
        # Each pair solves L φ = λ M φ with the PSD stiffness: a Laplacian of the wrong sign
        # (negative eigenvalues, clipped to 0 by eigenpairs) or a wrong mass fails here.
        stiffness, mass = laplacian(unit)
        residual = stiffness @ spec.evecs - mass[:, None] * spec.evecs * spec.evals
        assert np.abs(residual).max() < 1e-6 * max(1.0, spec.evals[-1]), f
        # one connected surface at unit area: a single zero eigenvalue, then λ1 of a human
        # body (4.3 for tr_reg_000, 5.5 for mesh052)
        assert abs(spec.evals[0]) < 1e-6 and 2.0 < spec.evals[1] < 10.0, (f, spec.evals[:2])


def test_shipped_model_matches_two_faust_test_shapes(data_root, shared_cache):
    # The default model of `fmapjax match` on two FAUST_r test shapes it never saw (both
    # stored in the common frame).
    from fmapjax import evaluate, frames, geodesics, pretrained
    from fmapjax.data import datasets

    model = pretrained.load()
    shapes, vts = [], []
    for name in ("tr_reg_080", "tr_reg_081"):
        mesh = datasets.load_shape("FAUST_r", name, data_root)
        shapes.append(model.prepare(name, mesh, frames.IDENTITY, shared_cache))
        vts.append(datasets.load_vts("FAUST_r", name, mesh.n_vertices, data_root))
    _, p2p, _ = model.match(shapes[0], shapes[1], refine=False)
    dist = geodesics.distance_matrix(shapes[0].mesh, cache_dir=shared_cache)
    error = evaluate.geodesic_errors(p2p, vts[0], vts[1], dist, 1.0).mean()
    # measured 2.86 (2026-12-12); the k = 30 ground-truth floor is ~2.7, a flipped or
    # scrambled map scores over 10
    assert error < 4.0, error


def _facing_error(data_root, name, alignment, ref_mesh, ref_vts, dataset="FAUST_r"):
    """Angle (degrees) between an aligned shape and the aligned reference, by Kabsch on
    ground-truth correspondences (the test's measurement; alignment never sees them)."""
    from fmapjax import align
    from fmapjax.data import datasets

    mesh = align.apply(datasets.load_shape(dataset, name, data_root), alignment)
    vts = datasets.load_vts(dataset, name, mesh.n_vertices, data_root)
    return align.rotation_angle(align.kabsch(mesh.vertices[vts], ref_mesh.vertices[ref_vts]))


def test_shipped_faust_alignments_face_like_tr_reg_000(data_root):
    from fmapjax import align, frames
    from fmapjax.data import datasets, prepare

    table = frames.load_alignments(prepare.alignment_file("FAUST_r"))
    ref = align.apply(datasets.load_shape("FAUST_r", "tr_reg_000", data_root), table["tr_reg_000"])
    ref_vts = datasets.load_vts("FAUST_r", "tr_reg_000", ref.n_vertices, data_root)
    errors = {n: _facing_error(data_root, n, a, ref, ref_vts) for n, a in table.items()}
    assert len(errors) == 100
    worst = max(errors, key=errors.get)
    assert errors[worst] < 30.0, (worst, errors[worst])


def test_faust_people_stand_with_their_feet_ahead_in_their_frames(data_root):
    # the prior behind the half-turn check's feet (matching.HALF_TURN_TOES): every FAUST_r
    # shape, in the shipped file's frame, has its toes ahead of its ankles (0.014-0.122 of
    # its height, 2026-12-25), and half-turned, behind them
    from fmapjax import align, frames
    from fmapjax.data import datasets, prepare

    table = frames.load_alignments(prepare.alignment_file("FAUST_r"))
    ahead = {n: align.toes_ahead(align.apply(datasets.load_shape("FAUST_r", n, data_root), a))
             for n, a in table.items()}
    assert len(ahead) == 100
    least = min(ahead, key=ahead.get)
    assert ahead[least] > 0.01, (least, ahead[least])
    turned = align.apply(datasets.load_shape("FAUST_r", least, data_root),
                         frames.Alignment(frames.HALF_TURN @ table[least].rotation, 1.0, ""))
    assert align.toes_ahead(turned) == pytest.approx(-ahead[least], abs=1e-6)


def test_shipped_smal_alignments_frame_every_test_animal(data_root):
    # SMAL_r's file (axiomatic maps to 00028740_ferrari and 4 other animals, their
    # consensus, a whole-body fit on the first animal model's learned map): an entry for
    # every shape; measured 2026-12-18 with the ground truth: median 2.8°, one shape over
    # 30° (hippo_walking, a training shape, half-turned); the first-pass file left two test
    # shapes over 30° (fox_alph 37°, hippos 52°)
    from fmapjax import align, frames
    from fmapjax.data import datasets, prepare

    table = frames.load_alignments(prepare.alignment_file("SMAL_r"))
    assert sorted(table) == datasets.shape_names("SMAL_r", root=data_root)
    ref_name = "00028740_ferrari"
    ref = align.apply(datasets.load_shape("SMAL_r", ref_name, data_root), table[ref_name])
    ref_vts = datasets.load_vts("SMAL_r", ref_name, ref.n_vertices, data_root)
    errors = {n: _facing_error(data_root, n, table[n], ref, ref_vts, "SMAL_r")
              for n in datasets.shape_names("SMAL_r", "test", data_root)}
    assert len(errors) == 17
    worst = max(errors, key=errors.get)
    assert errors[worst] < 30.0, (worst, errors[worst])


def test_learned_rotation_fixes_a_twisted_pose(data_root, shared_cache):
    # tr_reg_098 (pose 8, a test shape) is twisted: the axiomatic fit, good on the torso,
    # leaves it ~38° off the whole-body frame; the learned map's whole-body fit does not.
    from fmapjax import align, pretrained
    from fmapjax.data import datasets

    ref = datasets.load_shape("FAUST_r", "tr_reg_000", data_root)
    ref_vts = datasets.load_vts("FAUST_r", "tr_reg_000", ref.n_vertices, data_root)
    mesh = datasets.load_shape("FAUST_r", "tr_reg_098", data_root)
    start = align.reference_rotation(mesh, ref, cache_dir=shared_cache)
    assert _facing_error(data_root, "tr_reg_098", start, ref, ref_vts) > 30.0
    model = pretrained.load()
    refined = align.learned_rotation(mesh, start, ref, align.IDENTITY, model, cache_dir=shared_cache)
    assert refined.method.startswith("learned:")
    assert _facing_error(data_root, "tr_reg_098", refined, ref, ref_vts) < 10.0  # measured 2.8
    # a further yaw of 40° is undone, and the half-turn check keeps the right facing
    yaw = align.Alignment(M.rotation_matrix("y", 40.0) @ refined.rotation, 0.0, "test")
    again = align.learned_rotation(mesh, yaw, ref, align.IDENTITY, model, flip_check=True,
                                   cache_dir=shared_cache)
    assert align.rotation_angle(again.rotation @ refined.rotation.T) < 5.0


def test_shrec16_partial_names_split_and_ground_truth(data_root):
    from fmapjax.data import datasets
    from fmapjax.errors import DataError

    for kind, total in (("cuts", 120), ("holes", 79)):
        names = datasets.shrec16_names(kind, root=data_root)
        train = datasets.shrec16_names(kind, "train", root=data_root)
        test = datasets.shrec16_names(kind, "test", root=data_root)
        assert len(names) == total and sorted(train + test) == names and not set(train) & set(test)
        assert test == datasets.shrec16_names(kind, "test", root=data_root)  # seeded
        assert test != datasets.shrec16_names(kind, "test", seed=1, root=data_root)
        per_class = [sum(datasets.shrec16_class(n) == c for n in test)
                     for c in datasets.SHREC16_CLASSES]
        assert min(per_class) >= 3  # a third of every class (10 to 15 shapes each)
    # These two partial shapes keep their null shape's pose, so each vertex lies on the
    # ground-truth point; an off-by-one triangle index would put it ~1% of the size away.
    for name in ("cuts_wolf_shape_3", "cuts_centaur_shape_3"):
        null = datasets.load_shrec16("null_" + datasets.shrec16_class(name), root=data_root)
        part = datasets.load_shrec16(name, root=data_root)
        faces, weights = datasets.load_baryc(name, part.n_vertices, null, root=data_root)
        points = (null.vertices[null.faces[faces]] * weights[:, :, None]).sum(1)
        size = np.ptp(null.vertices, axis=0).max()
        assert np.linalg.norm(part.vertices - points, axis=1).max() < 1e-3 * size
        nearest = null.vertices[datasets.baryc_to_vertices(null, faces, weights)]
        assert np.median(np.linalg.norm(part.vertices - nearest, axis=1)) < 5e-3 * size
    with pytest.raises(DataError, match="cuts_wolf_shape_3.baryc_gt: .* expected"):
        datasets.load_baryc("cuts_wolf_shape_3", 7, null, root=data_root)
    with pytest.raises(DataError, match="not a SHREC'16 partial shape name"):
        datasets.load_shrec16("cuts_zebra_shape_1", root=data_root)


def test_align_cli_learned_refines_a_twisted_pose(data_root, tmp_path, shared_cache, capsys):
    from fmapjax import cli, frames
    from fmapjax.data import datasets

    off = data_root / "FAUST_r" / "off"
    out = tmp_path / "al.json"
    assert cli.main(["--cache-dir", str(shared_cache), "align", str(off / "tr_reg_098.off"),
                     "--reference", str(off / "tr_reg_000.off"), "--learned", "--out",
                     str(out)]) == 0
    a = frames.load_alignments(out)["tr_reg_098"]
    assert a.method == "learned:tr_reg_000.off" and "learned:" in capsys.readouterr().out
    ref = datasets.load_shape("FAUST_r", "tr_reg_000", data_root)
    ref_vts = datasets.load_vts("FAUST_r", "tr_reg_000", ref.n_vertices, data_root)
    assert _facing_error(data_root, "tr_reg_098", a, ref, ref_vts) < 10.0


def test_learned_consensus_unflips_a_bent_over_scape_pose(data_root, shared_cache):
    # SCAPE_a mesh055 bends far forward: the axiomatic chain left it turned 176°, and the
    # learned pass against one reference kept it there. Scoring each partner's estimate and
    # its half turn by the energy against all five partners does not.
    from fmapjax import align, frames, pretrained
    from fmapjax.data import datasets, prepare

    table = frames.load_alignments(prepare.alignment_file("SCAPE_a"))
    mesh = datasets.load_shape("SCAPE_a", "mesh055", data_root)
    refs = [(n, datasets.load_shape("SCAPE_a", n, data_root), table[n])
            for n in ("mesh061", "mesh064", "mesh063", "mesh053", "mesh071")]
    a = align.learned_consensus_rotation(mesh, refs, pretrained.load(), cache_dir=shared_cache)
    assert a.method.startswith("learned-consensus:")
    ref = align.apply(datasets.load_shape("SCAPE_a", "mesh052", data_root), table["mesh052"])
    ref_vts = datasets.load_vts("SCAPE_a", "mesh052", ref.n_vertices, data_root)
    vts = datasets.load_vts("SCAPE_a", "mesh055", mesh.n_vertices, data_root)
    R = align.kabsch(align.apply(mesh, a).vertices[vts], ref.vertices[ref_vts])
    assert align.rotation_angle(R) < 30.0


def test_aligned_scape_and_faust_agree_on_up_and_forward(data_root, shared_cache):
    # From the meshes alone (no ground truth: there is none between the two datasets): the
    # first three SCAPE_a test shapes, as their file aligns them, mapped to FAUST_r's
    # tr_reg_000 as its file aligns it with the shipped model, and refitted rigidly on that
    # map. The refit must leave up and forward where the files put them. All 20 shapes:
    # median 6.5°, one (kneeling mesh070) at 38.6° (docs/RESULTS.md). A file entry turned
    # 60° more fails it (forward 60.3°); one turned by a half turn would not (the learned
    # map to a half-turned human is itself left-right flipped, and the refit agrees with it).
    from fmapjax import align, frames, pretrained
    from fmapjax.data import datasets, prepare

    faust = frames.load_alignments(prepare.alignment_file("FAUST_r"))
    scape = frames.load_alignments(prepare.alignment_file("SCAPE_a"))
    ref = datasets.load_shape("FAUST_r", "tr_reg_000", data_root)
    model = pretrained.load()
    for name in datasets.shape_names("SCAPE_a", "test", data_root)[:3]:
        a = align.learned_rotation(datasets.load_shape("SCAPE_a", name, data_root), scape[name],
                                   ref, faust["tr_reg_000"], model, cache_dir=shared_cache)
        R = a.rotation @ scape[name].rotation.T  # what the map to FAUST_r would still turn
        up, forward = (float(np.degrees(np.arccos(np.clip(R[i, i], -1, 1)))) for i in (1, 2))
        assert up < 25.0 and forward < 30.0, (name, up, forward)  # measured: up ≤ 15.5°, whole turn ≤ 17.1°


def test_agreement_check_turns_a_twisted_scape_pose_and_keeps_a_right_one(data_root, shared_cache):
    # SCAPE_a mesh059 stands twisted: the learned consensus fitted it in the frame of its
    # torso, 74.6° from the whole-body ground truth, where the learned map to mesh052 sends
    # each leg to the other. Its learned maps disagree with the intrinsic ones there about
    # twice as much as 90° further round (docs/RESULTS.md), so the check turns it. mesh054's
    # lowest disagreement lies 30° from its right entry (5.7°; 34.9° there) within the flat
    # basin of a right frame, so the check must keep it: an argmin would not.
    from fmapjax import align, frames, pretrained
    from fmapjax.data import datasets, prepare

    table = frames.load_alignments(prepare.alignment_file("SCAPE_a"))
    ref = align.apply(datasets.load_shape("SCAPE_a", "mesh052", data_root), table["mesh052"])
    ref_vts = datasets.load_vts("SCAPE_a", "mesh052", ref.n_vertices, data_root)
    model = pretrained.load()
    partners = ("mesh052", "mesh053", "mesh061", "mesh064", "mesh067")
    refs = [(n, datasets.load_shape("SCAPE_a", n, data_root), table[n]) for n in partners]
    before = {  # the learned-consensus entries of the file before the check (2026-12-15)
        "mesh059": [[0.10004528, -0.77202036, -0.62767468], [0.98779669, 0.15274736, -0.03042926],
                    [0.11936766, -0.61697067, 0.77788081]],
        "mesh054": [[-0.07622839, -0.2452596, -0.96645588], [0.99626906, 0.02059874, -0.08380727],
                    [0.04046231, -0.96923858, 0.24277434]]}
    for name, rotation in before.items():
        mesh = datasets.load_shape("SCAPE_a", name, data_root)
        entry = align.Alignment(np.array(rotation), 0.03, "learned-consensus")
        a, table_ = align.agreement_rotation(mesh, entry, refs, model, cache_dir=shared_cache)
        vts = datasets.load_vts("SCAPE_a", name, mesh.n_vertices, data_root)
        error = align.rotation_angle(align.kabsch(align.apply(mesh, a).vertices[vts],
                                                  ref.vertices[ref_vts]))
        assert error < 30.0, (name, error, table_)
        assert (a is entry) == (name == "mesh054"), (name, a.method)


# `fmapjax eval fmapjax/pretrained/shrec16_partial` on these test pairs (2026-12-18, with the
# slanted resolvent solve): 3.66 and 0.85 after ZoomOut; with the frame search (2026-12-20,
# both kept a 30° turn): 3.10 and 0.82, which the pool of the two shipped partial models
# keeps (2026-12-21: the fine-tune's maps, 4.89 and 0.84, distort more: 0.057 against
# 0.036, 0.042 against 0.041; benchmarks/partial_pool.py). The best-scoring wolf cut and hole
# (the smallest null shape, so quick), chosen so that a broken path shows; the test split's
# means (22.4 cuts, 13.8 holes; 18.9 and 9.3 with the frame search; 13.5 and 8.2 with the
# pool) are in docs/RESULTS.md. (With the solve of 2026-12-17, `cuts_wolf_shape_11` was the best cut,
# 5.80; it scores 12.60 now.)
PARTIAL_BOUNDS = {"cuts_wolf_shape_6": 8.0, "holes_wolf_shape_3": 3.0}


@pytest.mark.parametrize("name", sorted(PARTIAL_BOUNDS))
def test_partial_cli_with_the_shipped_model_on_shrec16_test_pairs(data_root, tmp_path, name):
    # Test pairs of the seeded split (never trained on, nor used to pick the step), through
    # `fmapjax match NULL PARTIAL --partial` as a user runs it (the two shipped models
    # pooled).
    from fmapjax import cli, evaluate, geodesics
    from fmapjax.data import datasets
    from fmapjax.mesh import area, write_mesh

    assert name in datasets.shrec16_names(name.split("_")[0], "test", root=data_root)
    null = datasets.load_shrec16("null_wolf", root=data_root)  # 4344 vertices: quick
    part = datasets.load_shrec16(name, root=data_root)
    write_mesh(tmp_path / "null.off", null)
    write_mesh(tmp_path / "part.off", part)
    out = tmp_path / "m"
    assert cli.main(["--cache-dir", str(tmp_path / "cache"), "match", str(tmp_path / "null.off"),
                     str(tmp_path / "part.off"), "--partial", "--out", str(out)]) == 0
    p2p = np.loadtxt(f"{out}.txt", dtype=np.int64) - 1
    assert p2p.shape == (part.n_vertices,)
    gt = datasets.load_baryc(name, part.n_vertices, null, root=data_root)
    errors = evaluate.partial_errors(p2p, *gt, null.faces, geodesics.distance_matrix(null),
                                     np.sqrt(area(null)))
    assert errors.mean() < PARTIAL_BOUNDS[name]


def test_shipped_animal_model_matches_turned_smal_animals(data_root, shared_cache):
    # `fmapjax match --checkpoint fmapjax/pretrained/smal_cpu` on two SMAL_r test animals
    # (a dog and a fox), each turned at random: SRC goes into the model's frame through its
    # frame reference, TGT into SRC's. Measured 2026-12-18 (the model before its
    # fine-tune): 1.86 after ZoomOut on the files as stored, 1.85 turned so; with the
    # agreement check on, a TGT half-turned in another pair scored 92
    from fmapjax import evaluate, geodesics, matching, mesh as M, model as Mdl
    from fmapjax.data import datasets

    model = Mdl.load("smal_cpu")
    names = ("Brown-And-White-Akita-Dog_alph", "fox")
    meshes = [datasets.load_shape("SMAL_r", n, data_root) for n in names]
    rng = np.random.default_rng(3)
    turned = [M.rotate(m, M.random_rotation(rng)) for m in meshes]
    result = matching.match(turned[0], turned[1], model=model, cache_dir=shared_cache)
    vts = [datasets.load_vts("SMAL_r", n, m.n_vertices, data_root) for n, m in zip(names, meshes)]
    dist = geodesics.distance_matrix(M.normalise(meshes[0]), cache_dir=shared_cache)
    error = evaluate.geodesic_errors(result.p2p_21, vts[0], vts[1], dist, 1.0).mean()
    assert error < 4.0, (error, result.method, result.alignment_tgt.method)
