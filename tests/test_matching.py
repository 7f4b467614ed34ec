"""The library matcher (`fmapjax.match`) is what `fmapjax match` runs: same maps, file rows."""
import dataclasses

import jax
import numpy as np
import pytest

import fmapjax
from fmapjax import align, cli, config as C, frames, matching, mesh as M, model as Mdl, quality
from fmapjax.data import synthetic
from fmapjax.errors import InputError
from fmapjax.mesh import read_mesh, write_mesh
from fmapjax.nets.pointnet2 import PointNet2

TINY_NET = C.PointNet2Config(npoint=(64, 32, 16, 8), nsample=(8, 8, 8, 8),
                             sa_mlp=((8, 8, 16), (16, 16, 32), (32, 32, 64), (64, 64, 64)),
                             fp_mlp=((32, 32), (32, 32), (32, 16), (16, 16, 16)), out_dim=16)


@pytest.fixture(scope="module")
def limb_files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("limbs")
    paths = []
    for i, (n, angle) in enumerate(((900, 0.0), (950, 35.0))):
        path = folder / f"limb{i}.off"
        write_mesh(path, synthetic.limb(n, angle=angle, seed=30 + i).mesh)
        paths.append(path)
    return paths


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory):
    """An untrained network saved as a model folder: the whole learned path, quickly."""
    cfg = C.ExperimentConfig(net=TINY_NET, data=C.DataConfig(k=10, n_points=300),
                             eval=C.EvalConfig(orders=2, zoomout_k=20))
    params = jax.jit(PointNet2(TINY_NET).init)(jax.random.PRNGKey(0), np.zeros((1, 300, 3), np.float32))
    folder = tmp_path_factory.mktemp("model") / "tiny"
    Mdl.save(Mdl.Model(params, cfg), folder, {"what": "untrained, for tests"})
    return folder


@pytest.mark.parametrize("method", ["axiomatic", "learned"])
def test_library_match_equals_the_cli_on_generated_shapes(limb_files, tiny_model, tmp_path,
                                                          method, capsys):
    src, tgt = limb_files
    cache = tmp_path / "cache"
    extra = ["--checkpoint", str(tiny_model), "--png"] if method == "learned" else []
    assert cli.main(["--cache-dir", str(cache), "match", str(src), str(tgt), "--out",
                     str(tmp_path / "m"), "--method", method] + extra) == 0
    printed = capsys.readouterr().out
    one_based = np.loadtxt(tmp_path / "m.txt", dtype=int)  # the file contract: 1-based rows
    np.testing.assert_array_equal(one_based, np.load(tmp_path / "m.npy") + 1)
    assert one_based.min() >= 1 and one_based.max() <= read_mesh(src).n_vertices
    model = Mdl.load(tiny_model) if method == "learned" else None
    result = fmapjax.match(read_mesh(src), tgt, method=method, model=model, cache_dir=cache)
    np.testing.assert_array_equal(result.p2p_21, np.load(tmp_path / "m.npy"))
    assert result.method == method and result.p2p_21.shape == (read_mesh(tgt).n_vertices,)
    assert result.p2p_21_refined is not None
    assert result.C12.shape == ((30, 30) if method == "axiomatic" else (10, 10))
    assert set(result.seconds) >= {"total"}
    if method == "learned":
        assert "SRC rotation (" in printed and "TGT rotation (" in printed
        assert (tmp_path / "m.png").stat().st_size > 1000
        assert result.alignment_tgt.method.startswith("learned:SRC")
        # the learned path in the given frames only: no alignment step runs
        plain = fmapjax.match(src, tgt, method="learned", model=model, align_inputs=False,
                              cache_dir=cache)
        assert plain.alignment_src is frames.IDENTITY and plain.alignment_tgt is frames.IDENTITY
    else:
        assert result.alignment_tgt is frames.IDENTITY


def test_the_command_keeps_its_traced_programs_and_gives_the_same_maps(limb_files, tiny_model,
                                                                       tmp_path):
    # `fmapjax` as users run it (a process each): the first run writes its traced programs
    # (fmapjax.programs), a second one reads them back and writes none, and the maps equal
    # those of a run that keeps none
    import os
    import subprocess
    import sys

    src, tgt = limb_files
    cache = tmp_path / "cache"

    def run(out, keep="1"):
        done = subprocess.run([sys.executable, "-m", "fmapjax.cli", "--cache-dir", str(cache),
                               "match", str(src), str(tgt), "--checkpoint", str(tiny_model),
                               "--out", str(tmp_path / out)], capture_output=True, text=True,
                              env={**os.environ, "FMAPJAX_KEEP_PROGRAMS": keep})
        assert done.returncode == 0, done.stderr[-2000:]
        return np.load(tmp_path / f"{out}.npy")

    first = run("a")
    kept = sorted(p.name for p in (cache / "programs").iterdir())
    assert {n.split("-")[0] for n in kept} >= {"features", "_zoomout", "_solve_penalised"}
    np.testing.assert_array_equal(run("b"), first)
    assert sorted(p.name for p in (cache / "programs").iterdir()) == kept
    np.testing.assert_array_equal(run("c", keep="0"), first)


def test_the_spectra_decomposed_ahead_are_those_the_match_reads(limb_files, tiny_model,
                                                              tmp_path, monkeypatch):
    # `fmapjax match` has a second process decompose its meshes into the cache
    # (cli._decompose); the match must then read every spectrum it needs, computing none:
    # here a file with a stray piece too, which the match drops before decomposing
    from fmapjax import spectral

    limb = read_mesh(limb_files[1])
    stray = np.array([[5.0, 5.0, 5.0], [5.1, 5.0, 5.0], [5.0, 5.1, 5.0]])
    debris = M.Mesh(np.vstack([limb.vertices, stray]),
                    np.vstack([limb.faces, limb.n_vertices + np.array([[0, 1, 2]])]))
    tgt = tmp_path / "with_debris.off"
    write_mesh(tgt, debris)
    cache = tmp_path / "cache"
    spectral.clear_memo()  # as in the forked process: nothing decomposed yet
    for path in (limb_files[0], tgt):
        cli._decompose(str(path), C.AxiomaticConfig().k_spectrum, cache)
    assert len(list((cache / "spectra").iterdir())) == 2
    spectral.clear_memo()

    def again(mesh, k):
        raise AssertionError(f"{mesh.n_vertices}-vertex mesh decomposed again at k={k}")

    monkeypatch.setattr(spectral, "eigenpairs", again)
    result = fmapjax.match(limb_files[0], tgt, model=tiny_model, cache_dir=cache)
    assert result.notes and len(result.p2p_21) == debris.n_vertices
    assert len(list((cache / "spectra").iterdir())) == 2


def test_a_bad_mesh_in_a_pairs_file_keeps_the_maps_before_it(limb_files, tiny_model, tmp_path):
    # `fmapjax` as users run it: its second process fails on the broken file and says
    # nothing; the match itself names the file, and the first pair's map is kept
    import subprocess
    import sys

    broken = tmp_path / "broken.off"
    broken.write_text("OFF\n3 1 0\n0 0 0\n1 0 0\n")
    listing = tmp_path / "pairs.txt"
    listing.write_text(f"{limb_files[0]} {limb_files[1]}\n{limb_files[0]} {broken}\n")
    done = subprocess.run([sys.executable, "-m", "fmapjax.cli", "--cache-dir",
                           str(tmp_path / "cache"), "match", "--pairs", str(listing),
                           "--checkpoint", str(tiny_model), "--out", str(tmp_path / "out")],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 2, done.stderr[-2000:]
    assert "broken.off" in done.stderr and "Traceback" not in done.stderr, done.stderr[-2000:]
    first = tmp_path / "out" / f"{limb_files[0].stem}__{limb_files[1].stem}.npy"
    assert np.load(first).shape == (read_mesh(limb_files[1]).n_vertices,)
    assert not list((tmp_path / "out").glob("*broken*"))


def test_library_match_errors_name_the_argument(limb_files):
    with pytest.raises(InputError, match="method='lerned'"):
        fmapjax.match(*limb_files, method="lerned")
    with pytest.raises(InputError, match="TGT: expected a Mesh or a mesh file path, got int"):
        fmapjax.match(limb_files[0], 3, method="axiomatic")


def test_library_match_equals_the_cli_on_two_faust_shapes(data_root, tmp_path, shared_cache):
    # The shipped model, automatic alignment, ZoomOut: the default `fmapjax match`.
    from fmapjax import evaluate, geodesics, mesh as M
    from fmapjax.data import datasets

    off = data_root / "FAUST_r" / "off"
    src, tgt = off / "tr_reg_080.off", off / "tr_reg_081.off"
    cache = shared_cache
    assert cli.main(["--cache-dir", str(cache), "match", str(src), str(tgt), "--out",
                     str(tmp_path / "m")]) == 0
    result = fmapjax.match(src, tgt, cache_dir=cache)
    np.testing.assert_array_equal(result.p2p_21, np.load(tmp_path / "m.npy"))
    # both candidates made and scored; here they agree (distortion 0.029 each, 2026-12-17)
    assert set(result.scores) == set(result.candidates) == {"learned", "axiomatic"}
    assert result.method in result.scores
    m1 = M.normalise(datasets.load_shape("FAUST_r", "tr_reg_080", data_root))
    vts = [datasets.load_vts("FAUST_r", n, m1.n_vertices, data_root)
           for n in ("tr_reg_080", "tr_reg_081")]
    error = evaluate.geodesic_errors(result.p2p_21, vts[0], vts[1],
                                     geodesics.source_rows(m1, vts[0]), 1.0).mean()
    assert error < 3.0, error  # measured 1.23 (2026-12-16, RESULTS); a flipped map scores > 20


def test_several_targets_in_one_run_give_the_maps_of_one_run_each(limb_files, tiny_model,
                                                                    tmp_path, capsys):
    src, tgt = limb_files
    common = ["--cache-dir", str(tmp_path / "cache"), "match", "--checkpoint", str(tiny_model),
              "--no-align"]  # the default method otherwise: both maps, the better kept
    assert cli.main(common + [str(src), str(tgt), str(src), "--out", str(tmp_path / "many")]) == 0
    for target in (tgt, src):
        assert cli.main(common + [str(src), str(target), "--out", str(tmp_path / "one")]) == 0
        np.testing.assert_array_equal(np.load(tmp_path / f"many_{target.stem}.npy"),
                                      np.load(tmp_path / "one.npy"))
    assert cli.main(common + [str(src), str(tgt), str(tgt), "--out", str(tmp_path / "x")]) == 2
    assert "several targets share a file name" in capsys.readouterr().err


def test_a_pairs_file_gives_the_maps_of_one_run_each(limb_files, tiny_model, tmp_path, capsys):
    src, tgt = limb_files
    common = ["--cache-dir", str(tmp_path / "cache"), "match", "--checkpoint", str(tiny_model),
              "--no-align"]
    listing = src.parent / "pairs.txt"  # paths relative to the file's folder
    listing.write_text(f"# src tgt\n{src.name} {tgt.name}\n\n{tgt.name} {src.name}  # back\n")
    assert cli.main(common + ["--pairs", str(listing), "--out", str(tmp_path / "all")]) == 0
    for a, b in ((src, tgt), (tgt, src)):
        assert cli.main(common + [str(a), str(b), "--out", str(tmp_path / "one")]) == 0
        np.testing.assert_array_equal(np.load(tmp_path / "all" / f"{a.stem}__{b.stem}.npy"),
                                      np.load(tmp_path / "one.npy"))
    capsys.readouterr()
    listing.write_text(f"{src.name} {tgt.name}\n{src.name}\n")
    assert cli.main(common + ["--pairs", str(listing), "--out", str(tmp_path / "bad")]) == 2
    assert "pairs.txt:2: expected 'SRC TGT'" in capsys.readouterr().err
    assert cli.main(common + ["--pairs", str(listing), str(src), "--out", str(tmp_path)]) == 2
    assert "give no SRC or TGT" in capsys.readouterr().err


def test_a_remeshed_copy_maps_onto_its_original(data_root, shared_cache):
    # A user's scan of the same body triangulated otherwise: FAUST_r tr_reg_080 against its
    # copy decimated to 4000 faces and refined twice on one side (16x denser there), in
    # the same frame. Ground truth: each copy vertex's nearest original vertex.
    from fmapjax import geodesics, mesh as M, remesh
    from fmapjax.data import datasets

    src = datasets.load_shape("FAUST_r", "tr_reg_080", data_root)
    copy = remesh.anisotropic(src, 4000, axis=0, times=2)
    assert remesh.density_ratio(copy) > 8
    result = fmapjax.match(src, copy, cache_dir=shared_cache)
    rows = np.random.default_rng(0).choice(copy.n_vertices, 400, replace=False)
    truth = remesh.nearest_vertices(copy.vertices[rows], src.vertices)
    dist = geodesics.source_rows(M.normalise(src), truth)  # rows `truth`, on unit-area SRC
    error = 100 * dist[truth, result.p2p_21[rows]].mean()
    assert error < ERROR_ON_A_REMESHED_COPY, (error, result.method)


# measured 0.76 (axiomatic kept; learned 0.81), 2026-12-17; a map flipped left-right
# scores > 20
ERROR_ON_A_REMESHED_COPY = 2.0


def _match_pair(data_root, cache, make_copy=lambda tgt, rng: tgt,
                names=("tr_reg_087", "tr_reg_095"), dataset="FAUST_r"):
    """`fmapjax.match` of `dataset`'s names[0] (SRC) and `make_copy(names[1], rng)` (TGT):
    (the result, its log lines, p2p_21 -> mean geodesic error). The ground truth is read in
    the copy's rows where it keeps TGT's, else at its vertex nearest each point (as
    benchmarks/remeshing.py reads it)."""
    from fmapjax import evaluate, geodesics, mesh as M, remesh
    from fmapjax.data import datasets

    src = datasets.load_shape(dataset, names[0], data_root)
    tgt = datasets.load_shape(dataset, names[1], data_root)
    copy = make_copy(tgt, np.random.default_rng(0))
    lines = []
    result = fmapjax.match(src, copy, cache_dir=cache, log=lines.append)
    vts1 = datasets.load_vts(dataset, names[0], src.n_vertices, data_root, src.kept)
    vts2 = datasets.load_vts(dataset, names[1], tgt.n_vertices, data_root, tgt.kept)
    if copy.n_vertices != tgt.n_vertices:
        vts2 = remesh.nearest_vertices(tgt.vertices[vts2], copy.vertices)
    dist = geodesics.source_rows(M.normalise(src), vts1)
    return result, lines, lambda p2p: evaluate.geodesic_errors(p2p, vts1, vts2, dist, 1.0).mean()


def test_the_half_turn_check_is_refereed_by_the_axiomatic_map(data_root, shared_cache):
    # FAUST_r tr_reg_087 -> tr_reg_095 with TGT's vertices jittered by 10% of an edge:
    # the TGT frame's confidence is low (0.12), and the learned map with TGT half-turned
    # keeps more orientation (0.94 against 0.84) and distorts less (0.094 against 0.114)
    # than the right one, yet scores 53.0 against 8.3. Read against the axiomatic map
    # (which keeps orientation here), it lies 0.268 off, the right one 0.085 (2026-12-17).
    from fmapjax import remesh

    result, lines, error = _match_pair(
        data_root, shared_cache, lambda tgt, rng: remesh.jitter(tgt, 0.1, rng))
    check = [line for line in lines if "half turned about up" in line]
    assert len(check) == 1 and check[0].endswith("-> kept"), lines
    assert error(result.candidates["learned"]) < 12.0  # 8.3 measured; the half-turned map scores > 50


def test_the_half_turn_check_reads_the_axiomatic_map_only_where_it_clearly_sides_with_one():
    # (kept, half-turned, their disagreements with the axiomatic map), measured on
    # low-confidence frames (the first on 2026-12-17, the others 2026-12-25; docs/LAB_NOTES.md)
    S = quality.Score
    # FAUST_r tr_reg_087 -> 095 jittered (the test above): both scores favour the wrong,
    # half-turned map; the axiomatic map lies 3.2x nearer the right one
    assert not matching.half_turn_wins(S(0.84, 0.114), S(0.94, 0.094), (0.085, 0.268))
    # SCAPE_a mesh062 -> 064's anisotropic copy: a wrong axiomatic map (error 39) lies 2.6x
    # nearer the wrong map; the right, half-turned one keeps 0.33 more orientation
    assert matching.half_turn_wins(S(0.651, 0.089), S(0.976, 0.103), (0.088, 0.232))
    # FAUST_r tr_reg_087 -> 093's anisotropic copy: no clear side (1.3x), the half-turned
    # map (the right one) better on both scores
    assert matching.half_turn_wins(S(0.831, 0.094), S(0.929, 0.090), (0.144, 0.186))
    # FAUST_r tr_reg_087 -> 095's 2k copy: no side; a small orientation gain (0.03) for
    # more distortion is no reason to turn
    assert not matching.half_turn_wins(S(0.866, 0.082), S(0.896, 0.088), (0.185, 0.184))
    assert not matching.half_turn_wins(S(0.866, 0.082), S(0.896, 0.088))


def test_a_human_s_feet_settle_the_half_turn_where_the_axiomatic_map_does_not():
    # (kept, half-turned, gaps, feet ahead in the kept frame), measured 2026-12-25
    # (docs/LAB_NOTES.md, "The feet in the half-turn check")
    S = quality.Score
    # FAUST_r tr_reg_087 -> 095's 8k copy: the right map (9.2) loses on both scores to the
    # half-turned one (52.4) and the axiomatic map sides with it by 1.6x only; the feet
    # point forward as framed, so it is kept
    kept, half, gaps = S(0.81, 0.112), S(0.888, 0.090), (0.152, 0.237)
    assert matching.half_turn_wins(kept, half, gaps)
    assert not matching.half_turn_wins(kept, half, gaps, toes=0.039)
    # SCAPE_a mesh065 -> 071: as framed (53.6) the feet point backwards; the half-turned map
    # (11.2) keeps more orientation for 66% more distortion: turned
    kept, half, gaps = S(0.64, 0.145), S(0.748, 0.241), (0.184, 0.169)
    assert not matching.half_turn_wins(kept, half, gaps)
    assert matching.half_turn_wins(kept, half, gaps, toes=-0.057)
    # SCAPE_a mesh062 -> 064's anisotropic copy: wrongly framed, the feet read +0.087
    # (mesh064: -0.025 in its file frame), and the half-turned map (2.3 against 54.1) keeps
    # 0.325 more orientation: so much that the feet yield
    assert matching.half_turn_wins(S(0.651, 0.089), S(0.976, 0.103), (0.088, 0.232),
                                   toes=0.087)
    # where the axiomatic map clearly sides with one map it decides, whatever the feet say:
    # SCAPE_a mesh062 -> 064's 2k copy, right as framed (2.7 against 54.2), its toes behind
    assert not matching.half_turn_wins(S(0.98, 0.096), S(0.82, 0.089), (0.062, 0.250),
                                       toes=-0.049)
    # feet too near level to read leave the rule on the two scores
    assert matching.half_turn_wins(S(0.89, 0.064), S(0.98, 0.069), (0.096, 0.203),
                                   toes=0.002)


def test_the_half_turn_check_is_decided_by_a_vote_over_three_yaws():
    # (kept, half-turned, gaps, feet) with TGT at yaws -30, 0, +30 (matching.HALF_TURN_YAWS),
    # measured 2026-12-25 (docs/LAB_NOTES.md, "The half-turn check read at three yaws")
    S = quality.Score
    # FAUST_r tr_reg_087 -> 098: the refit leaves TGT 30 degrees off, where the right map
    # keeps little orientation (0.56, error 27.3) and the half-turned one (36.3) wins; at
    # -30 and +30 the kept map wins, and the agreement check then turns it to 4.3
    reads = [(S(0.914, 0.122), S(0.886, 0.124), (0.148, 0.229), -0.015),
             (S(0.559, 0.177), S(0.905, 0.100), (0.162, 0.226), 0.005),
             (S(0.876, 0.085), S(0.847, 0.088), (0.119, 0.231), 0.024)]
    assert [matching.half_turn_wins(*r) for r in reads] == [False, True, False]
    assert not matching.half_turn_wins_by_vote(reads)
    # SCAPE_a mesh062 -> 068, right as framed (2.3 against 53.8): one yaw's half-turned map
    # keeps more orientation (0.976) than any kept one, and the feet read backwards; the
    # other two yaws keep it. Read at each side's best yaw, the check turned it
    reads = [(S(0.969, 0.086), S(0.816, 0.091), (0.139, 0.165), -0.240),
             (S(0.967, 0.088), S(0.812, 0.090), (0.140, 0.165), -0.154),
             (S(0.905, 0.090), S(0.976, 0.094), (0.149, 0.173), -0.026)]
    assert not matching.half_turn_wins_by_vote(reads)
    # SCAPE_a mesh062 -> 064's anisotropic copy, right half-turned (2.3 against 54.1):
    # every yaw turns it, whichever way the feet read
    reads = [(S(0.682, 0.091), S(0.954, 0.102), (0.092, 0.232), 0.225),
             (S(0.651, 0.089), S(0.976, 0.103), (0.088, 0.232), 0.087),
             (S(0.788, 0.093), S(0.974, 0.095), (0.090, 0.236), -0.075)]
    assert matching.half_turn_wins_by_vote(reads)


def test_a_frame_one_step_off_is_not_half_turned(data_root, shared_cache):
    # FAUST_r tr_reg_087 -> tr_reg_098 as stored (frame confidence 0.05): read at yaw 0 alone
    # the check half-turned the map (36.3); by the vote over three yaws it keeps the frame
    # and the agreement check turns it +30 degrees: 4.3 (2026-12-25)
    result, lines, error = _match_pair(data_root, shared_cache,
                                       names=("tr_reg_087", "tr_reg_098"))
    check = [line for line in lines if "half turned about up" in line]
    assert len(check) == 1 and check[0].endswith("-> kept"), lines
    assert error(result.p2p_21) < 8.0, result.method


def test_a_coarse_copy_is_not_half_turned_by_a_wrong_axiomatic_map(data_root, shared_cache):
    # FAUST_r tr_reg_087 -> tr_reg_095 with TGT remeshed to ~2000 vertices (the remeshing
    # benchmark's copy): the frame's confidence is low (0.12) and the axiomatic map wrong
    # (30.8) and as far from both learned maps (0.184 against 0.185); refereed by it
    # alone, the check half-turned the map (53.2). Kept, it scores 5.4 (2026-12-25).
    from fmapjax import remesh

    result, lines, error = _match_pair(
        data_root, shared_cache, lambda tgt, rng: remesh.isotropic(remesh.manifold(tgt), 2000))
    assert "half-turn" not in result.alignment_tgt.method, lines
    assert error(result.p2p_21) < 10.0, result.method


def test_the_default_keeps_the_learned_map_unless_the_axiomatic_is_also_more_rigid(
        data_root, shared_cache):
    # FAUST_r tr_reg_088 -> tr_reg_094: the axiomatic map sends parts of the body to the
    # wrong parts (36.8) while moving little area, so it is nearer orthogonal than the
    # learned map (0.063 against 0.117; orthogonality alone kept it); it is less rigid
    # (0.210 against 0.167), so the default keeps the learned map, 8.66 (2026-12-24).
    result, _, error = _match_pair(data_root, shared_cache, names=("tr_reg_088", "tr_reg_094"))
    learned, axiomatic = result.scores["learned"], result.scores["axiomatic"]
    assert axiomatic.orthogonality < learned.orthogonality
    assert learned.rigidity < axiomatic.rigidity
    assert result.method == "learned"
    assert error(result.p2p_21) < 12.0 < 30.0 < error(result.candidates["axiomatic"])


def test_the_agreement_check_runs_after_the_half_turn_check(data_root, shared_cache):
    # FAUST_r tr_reg_087 -> tr_reg_095 with 30% of TGT's edges flipped: the axiomatic map is
    # wrong (26.95), the first fit lands ~145° off and the learned refit half-turned
    # (confidence 0.00, learned map 53.2). Run first, the agreement check turned that frame
    # +90° (learned 30.7, and its confidence hid the 0.00 from the half-turn check, so the
    # default kept the axiomatic 26.95); after the half-turn check, the map scores 4.88
    # and the check keeps it (2026-12-18).
    from fmapjax import remesh

    result, lines, error = _match_pair(
        data_root, shared_cache, lambda tgt, rng: remesh.flip_edges(tgt, 0.3, rng))
    assert any("half turned about up" in line and line.endswith("-> turned") for line in lines)
    assert error(result.p2p_21) < 10.0, result.method  # 4.88 measured; the old order 26.95


def test_the_agreement_check_does_not_turn_on_a_fall_within_the_maps_errors(
        data_root, shared_cache):
    # SCAPE_a mesh064 -> mesh069 with 30% of TGT's edges flipped (the remeshing benchmark's
    # copy): the check's disagreement falls from 0.062 to 0.038 at +60°, 1.64x but by less
    # than its margin; turned there, the learned map scored 15.10 and the default kept the
    # axiomatic 12.60. Kept, the learned map scores 3.34, as on the original mesh (3.41)
    # (2026-12-25).
    from fmapjax import remesh

    result, lines, error = _match_pair(
        data_root, shared_cache, lambda tgt, rng: remesh.flip_edges(tgt, 0.3, rng),
        names=("mesh064", "mesh069"), dataset="SCAPE_a")
    assert "agreement" not in result.alignment_tgt.method, lines
    assert error(result.p2p_21) < 6.0, result.method


def test_src_goes_into_the_frame_of_the_models_frame_reference(tiny_model):
    # a model trained on a class the human rule does not fit keeps one training shape in its
    # training frame (here a limb turned 70° about up); SRC, in any frame, is aligned to it
    model = Mdl.load(tiny_model)
    ref = M.normalise(M.rotate(synthetic.limb(900, angle=0.0, seed=30).mesh,
                               M.rotation_matrix("y", 70)))
    model = dataclasses.replace(model, frame_reference=ref)
    src = synthetic.limb(950, angle=35.0, seed=31).mesh  # another pose, another mesh
    axiomatic = align.reference_rotation(src, ref, resolve_facing=False).rotation
    aligned = []
    for seed in range(2):
        Q = M.random_rotation(np.random.default_rng(seed))
        a = matching.src_rotation(M.rotate(src, Q), model)
        assert a.method.startswith("frame reference: ")
        aligned.append(a.rotation @ Q)  # the frame it gives the unturned SRC
    assert frames.rotation_angle(aligned[0] @ aligned[1].T) < 1.0  # the same frame whatever SRC's input frame
    # the untrained network's refit moves the axiomatic fit by ~11° on these limbs, no more
    assert frames.rotation_angle(aligned[0] @ axiomatic.T) < 15.0


def test_shipped_models_load_by_name(tmp_path, monkeypatch):
    # `--checkpoint smal_cpu` wherever the user is: a folder of fmapjax/pretrained/ by name;
    # the animal model carries its frame reference (a SMAL_r training animal), the human
    # ones do not; a folder of that name in the working directory comes first
    monkeypatch.chdir(tmp_path)
    animals = Mdl.load("smal_cpu")
    assert animals.config.data.dataset == "SMAL_r" and animals.frame_reference.n_vertices > 5000
    assert Mdl.load("faust_cpu_vertices").frame_reference is None
    (tmp_path / "smal_cpu").mkdir()
    with pytest.raises(InputError, match="smal_cpu: not a training run"):
        Mdl.load("smal_cpu")


def test_a_projection_is_kept_for_the_same_shape_prepared_again_and_not_for_other_params(
        limb_files, tiny_model):
    model = Mdl.load(tiny_model)
    mesh = read_mesh(limb_files[0])
    a = frames.Alignment(M.rotation_matrix("y", 25.0), 1.0, "test")
    Mdl._PROJECTIONS.clear()
    A = model.projection(model.prepare("SRC", mesh, a))
    # prepared again (as the agreement check does after the frame refit): the kept array
    assert model.projection(model.prepare("SRC", mesh, a, k=15)) is A
    # turned by 1°, or another network on the same shape: computed, and different
    turned = frames.Alignment(M.rotation_matrix("y", 26.0), 1.0, "test")
    assert not np.allclose(model.projection(model.prepare("SRC", mesh, turned)), A)
    other = dataclasses.replace(model, params=jax.tree_util.tree_map(lambda x: 1.1 * x,
                                                                     model.params))
    B = other.projection(model.prepare("SRC", mesh, a))
    assert B is not A and not np.allclose(B, A)
    np.testing.assert_array_equal(
        A, Mdl.Model(model.params, model.config).projection(model.prepare("SRC", mesh, a)))
