"""Config, datasets, batching, training loop, checkpoints and resume, evaluation, on small
generated datasets."""
import json
import signal
import subprocess
import sys
import time

import jax
import numpy as np
import pytest

from fmapjax import align, cli, config as C, frames, model as Mdl, train
from fmapjax.data import datasets, prepare, synthetic
from fmapjax.errors import DataError, InputError
from fmapjax.mesh import normalise, rotation_matrix

TINY = ['data.dataset="GEN"', 'data.alignment="none"', "data.n_points=300", "data.k=10",
        "train.batch=2", "train.log_every=1", "eval.zoomout_k=20", "eval.zoomout_step=5",
        "net.npoint=[64,32,16,8]", "net.nsample=[8,8,8,8]",
        "net.sa_mlp=[[8,8,16],[16,16,32],[32,32,64],[64,64,64]]",
        "net.fp_mlp=[[32,32],[32,32],[32,16],[16,16,16]]", "net.out_dim=16"]


@pytest.fixture(scope="module")
def gen_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    synthetic.write_dataset(root / "GEN", n_shapes=5, n_vertices=900, n_test=2)
    return root


def test_config_defaults_overrides_and_errors(tmp_path):
    cfg = C.load(None)
    assert (cfg.train.lr, cfg.train.batch, cfg.data.n_points, cfg.data.k, cfg.train.steps) == \
        (1e-4, 8, 3000, 30, 10000)
    assert cfg.loss.laplacian == 0.001
    cfg = C.load(None, ["train.steps=7", "loss.laplacian=1", "net.norm=none"])
    assert cfg.train.steps == 7 and cfg.loss.laplacian == 1.0 and cfg.net.norm == "none"
    assert C.from_dict(C.to_dict(cfg)) == cfg
    bad = tmp_path / "bad.toml"
    bad.write_text("[train]\nstepz = 3\n")
    with pytest.raises(InputError, match=r"bad.toml.train: unknown field\(s\) stepz"):
        C.load(bad)
    with pytest.raises(InputError, match="expected int"):
        C.load(None, ['train.steps="many"'])
    # an int | tuple field: either, hashable (a static argument), through a saved config too
    cfg = C.load(None, ["eval.zoomout_step=[[40, 1], [110, 10]]"])
    assert cfg.eval.zoomout_step == ((40, 1), (110, 10))
    assert C.from_dict(C.to_dict(cfg)) == cfg and hash(cfg.eval.zoomout_step)
    assert C.load(None, ["eval.zoomout_step=2"]).eval.zoomout_step == 2
    with pytest.raises(InputError, match=r"eval.zoomout_step: expected int \| tuple"):
        C.load(None, ['eval.zoomout_step="fine"'])


def test_shipped_configs_load():
    from pathlib import Path

    for p in sorted((Path(__file__).parents[1] / "experiments").glob("*.toml")):
        assert C.load(p).name == p.stem


def test_generic_dataset_splits_and_ground_truth(gen_root):
    assert datasets.shape_names("GEN", "train", gen_root) == [f"limb_{i:03d}" for i in range(3)]
    assert datasets.shape_names("GEN", "test", gen_root) == ["limb_003", "limb_004"]
    m = datasets.load_shape("GEN", "limb_000", gen_root)
    vts = datasets.load_vts("GEN", "limb_000", m.n_vertices, gen_root)
    assert vts.shape == (500,) and vts.min() >= 0 and vts.max() < m.n_vertices
    with pytest.raises(DataError, match="limb_009.vts: missing or malformed"):
        datasets.load_vts("GEN", "limb_009", 10, gen_root)
    with pytest.raises(DataError, match="not a folder"):
        datasets.shape_names("GEN", "train", gen_root / "nowhere")


def test_a_users_dataset_mesh_in_pieces_keeps_its_ground_truth(tmp_path):
    # File rows: 0 unreferenced, 1-4 a square (the body), 5-7 a small far triangle (debris);
    # the .vts lines index file rows.
    (tmp_path / "U" / "off").mkdir(parents=True)
    (tmp_path / "U" / "corres").mkdir()
    (tmp_path / "U" / "off" / "a.off").write_text(
        "OFF\n8 3 0\n9 9 9\n0 0 0\n1 0 0\n0 1 0\n1 1 0\n5 5 5\n5.1 5 5\n5 5.1 5\n"
        "3 1 2 3\n3 2 4 3\n3 5 6 7\n")
    (tmp_path / "U" / "corres" / "a.vts").write_text("5\n2\n4\n")
    with pytest.warns(UserWarning, match="a.off: 2 connected components; kept the largest"):
        m = datasets.load_shape("U", "a", tmp_path)
    vts = datasets.load_vts("U", "a", m.n_vertices, tmp_path, m.kept)
    np.testing.assert_array_equal(m.vertices[vts], [[1, 1, 0], [0, 0, 0], [0, 1, 0]])
    for line in ("1", "7"):  # unreferenced; on the debris
        (tmp_path / "U" / "corres" / "a.vts").write_text(f"5\n{line}\n")
        with pytest.raises(DataError, match="a.vts: 1 points lie on vertices left out"):
            datasets.load_vts("U", "a", m.n_vertices, tmp_path, m.kept)


def test_alignment_from_a_users_file(tmp_path):
    path = tmp_path / "mine.json"
    R = rotation_matrix("y", 30.0)
    frames.save_alignments(path, {"a": frames.Alignment(R, 0.5, "by hand")})
    cfg = C.DataConfig(dataset="GEN", alignment=str(path))
    assert np.allclose(prepare.alignments_for(cfg, ["a"])["a"].rotation, R)
    with pytest.raises(DataError, match="mine.json: no alignment for shape 'b'"):
        prepare.alignments_for(cfg, ["a", "b"])
    with pytest.raises(DataError, match="use 'file', a .json file"):
        prepare.alignments_for(C.DataConfig(alignment="fil"), ["a"])


def test_batches_are_a_function_of_seed_and_step(gen_root, tmp_path):
    cfg = C.load(None, TINY)
    shapes = prepare.prepare(cfg.data, "train", gen_root, tmp_path)
    a = prepare.sample_batch(shapes, 2, 300, seed=0, step=5)
    b = prepare.sample_batch(shapes, 2, 300, seed=0, step=5)
    c = prepare.sample_batch(shapes, 2, 300, seed=0, step=6)
    assert a["xyz1"].shape == (2, 300, 3) and a["evecs_trans1"].shape == (2, 10, 300)
    assert all(np.array_equal(a[k], b[k]) for k in a)
    assert not np.array_equal(a["xyz1"], c["xyz1"])
    # yaw jitter turns each sampled shape about +y alone, by its own angle within the bound;
    # pairs, points and bases stay those of the unjittered batch
    j = prepare.sample_batch(shapes, 2, 300, seed=0, step=5, yaw_jitter=20.0)
    assert all(np.array_equal(a[k], j[k]) for k in a if not k.startswith("xyz"))
    yaws = []
    for key in ("xyz1", "xyz2"):
        for x, y in zip(a[key], j[key]):
            np.testing.assert_allclose(y[:, 1], x[:, 1], atol=1e-6)
            R = align.kabsch(x, y)
            yaws.append(np.degrees(np.arctan2(R[0, 2], R[0, 0])))
            np.testing.assert_allclose(y, x @ rotation_matrix("y", yaws[-1]).T, atol=1e-5)
    assert all(0.01 < abs(y) <= 20.0 for y in yaws) and len(set(np.round(yaws, 3))) == 4, yaws
    for bad in (-5.0, float("nan")):
        with pytest.raises(InputError, match="data.yaw_jitter"):
            prepare.sample_batch(shapes, 2, 300, seed=0, step=5, yaw_jitter=bad)
    # scaled columns of evecs_trans project the constant like the full basis does
    s = shapes[0]
    full = s.evecs_trans @ np.ones(s.xyz.shape[0])
    np.testing.assert_allclose(full[0], np.sqrt(1.0), rtol=1e-3)  # unit area: φ0 = 1
    # random-rotation ablation and missing alignment files are one option away
    rnd = C.load(None, TINY + ['data.alignment="random"'])
    rotated = prepare.prepare(rnd.data, "train", gen_root, tmp_path)
    assert not np.allclose(rotated[0].xyz, shapes[0].xyz, atol=1e-3)
    with pytest.raises(DataError, match="GEN.json: no such alignment file"):
        prepare.prepare(C.load(None, TINY + ['data.alignment="file"']).data, "train", gen_root)


def _leaves_equal(p, q):
    return all(bool((a == b).all()) for a, b in zip(jax.tree_util.tree_leaves(p),
                                                     jax.tree_util.tree_leaves(q)))


def test_killed_run_resumes_to_the_same_parameters(gen_root, tmp_path):
    overrides = TINY + ["train.steps=8", "train.checkpoint_every=2", 'name="resume"']
    cfg = C.load(None, overrides)
    shapes = prepare.prepare(cfg.data, "train", gen_root, tmp_path / "cache")
    reference = train.fit(cfg, shapes, tmp_path / "straight", progress=False)

    run = tmp_path / "killed"
    args = [sys.executable, "-m", "fmapjax.cli", "--cache-dir", str(tmp_path / "cache"),
            "train", "none.toml", "--run-dir", str(run), "--data-root", str(gen_root)]
    args += [a for o in overrides + ["train.steps=1000"] for a in ("--set", o)]
    cfg_file = tmp_path / "none.toml"
    cfg_file.write_text("")
    args[args.index("none.toml")] = str(cfg_file)
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 240
    while time.time() < deadline and not (run / "checkpoints" / "4").exists():
        time.sleep(0.5)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert (run / "checkpoints").exists(), "the run never checkpointed"
    resumed = train.fit(cfg, shapes, run, progress=False)  # same config, 8 steps
    assert int(resumed.step) == 8
    assert _leaves_equal(resumed.params, reference.params)
    steps = [json.loads(line)["step"] for line in (run / "log.jsonl").read_text().splitlines()]
    assert steps == sorted(steps) and steps[-1] == 8 and len(steps) == len(set(steps))


def test_a_run_can_start_from_another_runs_network(gen_root, tmp_path):
    cfg = C.load(None, TINY + ["train.steps=3", 'name="first"'])
    shapes = prepare.prepare(cfg.data, "train", gen_root, tmp_path / "cache")
    first = train.fit(cfg, shapes, tmp_path / "first", progress=False)
    init = f'train.init="{tmp_path / "first"}"'
    tuned = C.load(None, TINY + ["train.steps=3", "train.checkpoint_every=1", init])
    start = train.fit(tuned, shapes, tmp_path / "tuned", progress=False, stop_after=0)
    assert _leaves_equal(start.params, first.params) and int(start.step) == 0
    scratch = train.fit(C.load(None, TINY + ["train.steps=3"]), shapes, tmp_path / "scratch",
                        progress=False, stop_after=0)
    assert not _leaves_equal(scratch.params, first.params)
    # a resumed run takes its own checkpoint, not the init
    train.fit(tuned, shapes, tmp_path / "tuned", progress=False, stop_after=2)
    again = train.fit(tuned, shapes, tmp_path / "tuned", progress=False, stop_after=0)
    assert int(again.step) == 2 and not _leaves_equal(again.params, first.params)
    other = C.load(None, TINY + ["net.nsample=[4,4,4,4]", init])
    with pytest.raises(InputError, match="first: its network differs"):
        train.fit(other, shapes, tmp_path / "other", progress=False, stop_after=0)


def test_train_and_eval_end_to_end(gen_root, tmp_path, capsys):
    cfg_file = tmp_path / "tiny.toml"
    cfg_file.write_text('name = "tiny"\n')
    run = tmp_path / "run"
    common = ["--cache-dir", str(tmp_path / "cache")]
    sets = [a for o in TINY + ["train.steps=4", "train.checkpoint_every=2",
                               'data.frame_reference="limb_001"'] for a in ("--set", o)]
    assert cli.main(common + ["train", str(cfg_file), "--run-dir", str(run),
                              "--data-root", str(gen_root)] + sets) == 0
    params, cfg = train.load_params(run)
    assert cfg.train.steps == 4 and cfg.data.dataset == "GEN"
    # the run keeps its frame: the training shape as the network saw it (here unturned)
    kept = Mdl.load(run).frame_reference
    expect = normalise(datasets.load_shape("GEN", "limb_001", gen_root))
    np.testing.assert_allclose(kept.vertices, expect.vertices, atol=1e-5)
    np.testing.assert_array_equal(kept.faces, expect.faces)
    assert cli.main(common + ["eval", str(run), "--data-root", str(gen_root)]) == 0
    out = json.loads((run / "eval_GEN" / "errors.json").read_text())
    assert len(out["pairs"]) == 1  # two test shapes: one pair i<j
    assert 0 < out["pairs"][0]["error"] < 200 and np.isfinite(out["mean_zoomout"])
    assert (run / "eval_GEN" / "curves.png").stat().st_size > 1000
    assert "fmapjax + ZoomOut" in (run / "eval_GEN" / "table.md").read_text()
    assert cli.main(common + ["eval", str(tmp_path / "nope")]) == 2
    assert "not a training run" in capsys.readouterr().err
    # a saved model folder loads like a run (one step) but keeps its results out of itself
    saved = tmp_path / "saved"
    Mdl.save(Mdl.Model(params, cfg), saved, {})
    loaded = Mdl.load(saved)
    assert loaded.config == cfg and loaded.label == str(saved) and loaded.frame_reference is None
    Mdl.save(Mdl.load(run), saved, {})
    np.testing.assert_allclose(Mdl.load(saved).frame_reference.vertices, kept.vertices, atol=1e-6)
    assert np.allclose(jax.tree_util.tree_leaves(loaded.params)[0],
                       jax.tree_util.tree_leaves(params)[0], atol=1e-2)
    assert not list(saved.glob("*.tmp*"))  # written atomically: no temporary left
    assert cli.main(common + ["eval", str(saved)]) == 2
    assert "give --out" in capsys.readouterr().err
    bad = [a for o in TINY + ['data.frame_reference="limb_004"'] for a in ("--set", o)]
    assert cli.main(common + ["train", str(cfg_file), "--run-dir", str(tmp_path / "bad"),
                              "--data-root", str(gen_root)] + bad) == 2
    assert "data.frame_reference='limb_004': not a shape of GEN's train split" in \
        capsys.readouterr().err


def test_match_cli_contract_and_errors(gen_root, tmp_path, capsys):
    # The learned method's contract, with a trained run's checkpoint and --png, is checked
    # beside the library in tests/test_matching.py.
    src = gen_root / "GEN" / "off" / "limb_000.off"
    tgt = gen_root / "GEN" / "off" / "limb_001.off"
    from fmapjax.mesh import read_mesh

    common = ["--cache-dir", str(tmp_path / "cache")]
    n_src, n_tgt = read_mesh(src).n_vertices, read_mesh(tgt).n_vertices
    prefix = tmp_path / "axiomatic" / "out"
    assert cli.main(common + ["match", str(src), str(tgt), "--out", str(prefix),
                              "--method", "axiomatic"]) == 0
    one_based = np.loadtxt(f"{prefix}.txt", dtype=int)
    zero_based = np.load(f"{prefix}.npy")
    assert one_based.shape == (n_tgt,) and np.array_equal(one_based, zero_based + 1)
    assert one_based.min() >= 1 and one_based.max() <= n_src
    assert cli.main(common + ["match", str(tmp_path / "missing.off"), str(tgt), "--out",
                              str(tmp_path / "x")]) == 2
    assert "missing.off: no such file" in capsys.readouterr().err


def test_match_cli_uses_the_largest_piece_of_a_mesh_with_debris(gen_root, tmp_path, capsys):
    from scipy.spatial import cKDTree

    from fmapjax.mesh import read_mesh, validate, write_mesh

    src = gen_root / "GEN" / "off" / "limb_000.off"
    tgt = read_mesh(gen_root / "GEN" / "off" / "limb_001.off")
    debris = synthetic.sphere(60, seed=3).mesh  # a scan's floating piece, off to one side
    v = np.concatenate([tgt.vertices, 0.05 * debris.vertices + [1.5, 0.0, 0.0]])
    f = np.concatenate([tgt.faces, debris.faces + tgt.n_vertices])
    dirty = tmp_path / "dirty.off"
    write_mesh(dirty, validate(v, f))
    common = ["--cache-dir", str(tmp_path / "cache"), "match", str(src)]
    assert cli.main(common + [str(gen_root / "GEN" / "off" / "limb_001.off"), "--out",
                              str(tmp_path / "clean"), "--method", "axiomatic"]) == 0
    assert cli.main(common + [str(dirty), "--out", str(tmp_path / "dirty"),
                              "--method", "axiomatic"]) == 0
    assert "2 connected components; kept the largest" in capsys.readouterr().out
    clean, out = np.load(tmp_path / "clean.npy"), np.load(tmp_path / "dirty.npy")
    assert out.shape == (len(v),)
    np.testing.assert_array_equal(out[: tgt.n_vertices], clean)  # the body: as if clean
    nearest = cKDTree(tgt.vertices).query(v[tgt.n_vertices:])[1]
    np.testing.assert_array_equal(out[tgt.n_vertices:], clean[nearest])


def test_match_cli_welds_a_triangle_soup(gen_root, tmp_path, capsys):
    from scipy.spatial import cKDTree

    from fmapjax.mesh import read_mesh, validate, weld, write_mesh

    src = gen_root / "GEN" / "off" / "limb_000.off"
    tgt = read_mesh(gen_root / "GEN" / "off" / "limb_001.off")
    soup = validate(tgt.vertices[tgt.faces].reshape(-1, 3),
                    np.arange(3 * tgt.n_faces).reshape(-1, 3))  # as STL converters write
    welded = weld(soup)[0]
    write_mesh(tmp_path / "soup.ply", soup)
    write_mesh(tmp_path / "welded.ply", welded)  # PLY keeps the coordinates exactly, as in soup
    common = ["--cache-dir", str(tmp_path / "cache"), "match", str(src)]
    for name in ("soup.ply", "welded.ply"):
        assert cli.main(common + [str(tmp_path / name), "--out", str(tmp_path / name),
                                  "--method", "axiomatic"]) == 0
    assert f"merged {len(soup.vertices) - tgt.n_vertices} vertices" in capsys.readouterr().out
    out, clean = np.load(tmp_path / "soup.ply.npy"), np.load(tmp_path / "welded.ply.npy")
    assert out.shape == (len(soup.vertices),)
    np.testing.assert_array_equal(out, clean[cKDTree(welded.vertices).query(soup.vertices)[1]])


@pytest.mark.parametrize("theirs", [False, True])
def test_cli_keeps_compiled_programs_in_the_cache_folder(tmp_path, theirs):
    # A fresh process: JAX sets its persistent cache up once per process. A user's own
    # JAX_COMPILATION_CACHE_DIR (with JAX's own thresholds) is left alone.
    import os

    code = ("import sys, jax, jax.numpy as jnp; from fmapjax import cli; "
            "cli._keep_compiled_programs(sys.argv[1]); jax.jit(lambda x: jnp.sin(x) + 1)(1.0)")
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    if theirs:
        env["JAX_COMPILATION_CACHE_DIR"] = str(tmp_path / "theirs")
    subprocess.run([sys.executable, "-c", code, str(tmp_path / "ours")], env=env, check=True)
    kept = list((tmp_path / "ours" / "xla").glob("jit__lambda*"))
    assert len(kept) == (0 if theirs else 1)


def test_match_cli_checks_the_output_folder_before_any_work(gen_root, tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    src = str(gen_root / "GEN" / "off" / "limb_000.off")
    cache = tmp_path / "cache"
    assert cli.main(["--cache-dir", str(cache), "match", src, src, "--out",
                     str(blocker / "x"), "--method", "axiomatic"]) == 2
    assert f"--out {blocker / 'x'}: cannot create the folder {blocker}" in capsys.readouterr().err
    assert not list(cache.rglob("*.npz"))  # refused up front: no spectrum was computed
    cfg_file = tmp_path / "tiny.toml"
    cfg_file.write_text('name = "tiny"\n')
    assert cli.main(["--cache-dir", str(cache), "train", str(cfg_file), "--run-dir",
                     str(blocker / "run"), "--data-root", str(gen_root)]
                    + [a for o in TINY for a in ("--set", o)]) == 2
    assert f"--run-dir: cannot create the folder {blocker / 'run'}" in capsys.readouterr().err
    assert not list(cache.rglob("*.npz"))
