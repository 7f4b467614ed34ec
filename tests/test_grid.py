"""The loss table's other losses (Unsup-FMNet's geodesic distortion, GeomFmaps' supervised
loss), the batches that feed them, and the grid runner (skip a finished cell, resume a
killed one to the same result)."""
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fmapjax import cli, grid, losses, train
from fmapjax.config import LossWeights
from fmapjax.data import prepare, synthetic
from fmapjax.errors import InputError
from fmapjax.mesh import Mesh

from test_runner import TINY


def test_structural_terms_by_hand():
    # C12 = diag(2, 1), C21 = I, Λ1 = (0, 1), Λ2 = (0, 2):
    # E1 = 2 ‖diag(1, 0)‖² = 2; E2 = ‖diag(3, 0)‖² = 9;
    # E3 = ‖diag(0, 1 − 2)‖² + ‖diag(0, 2 − 1)‖² = 2; L = 2 + 9 + 0.001 · 2 (the paper's weights).
    total, terms = losses.fmap_loss(jnp.diag(jnp.array([2.0, 1.0])), jnp.eye(2),
                                    jnp.array([0.0, 1.0]), jnp.array([0.0, 2.0]))
    assert {k: float(v) for k, v in terms.items()} == {"bijectivity": 2.0, "orthogonality": 9.0,
                                                       "laplacian": 2.0}
    assert float(total) == pytest.approx(11.002)


def test_unsup_fmnet_by_hand():
    # Φ1 = Φ2 = I, C12 = [[1, 1], [0, 1]]: P21 = |C12| rows normalised = [[.5, .5], [0, 1]];
    # P D1 Pᵀ = [[.5, .5], [.5, 0]] against D2 = D1 = [[0, 1], [1, 0]]: squares .25, .25, .25, 0.
    eye = jnp.eye(2)
    D = jnp.array([[0.0, 1.0], [1.0, 0.0]])
    C12 = jnp.array([[1.0, 1.0], [0.0, 1.0]])
    assert float(losses.unsup_fmnet(C12, eye, eye, D, D)) == pytest.approx(0.1875, abs=1e-6)
    assert float(losses.unsup_fmnet(eye, eye, eye, D, 3 * D)) == pytest.approx(2.0, abs=1e-6)


def test_unsup_fmnet_is_zero_at_the_true_map_in_a_full_basis(rng):
    # Shape 2 is shape 1 with its vertices reordered (vertex i of 2 is perm[i] of 1) and its
    # basis turned by R: the true C12 = Rᵀ makes P21 the permutation and D2 = D1[perm][:, perm].
    n = 12
    evecs1, _ = np.linalg.qr(rng.normal(size=(n, n)))
    R, _ = np.linalg.qr(rng.normal(size=(n, n)))
    perm = rng.permutation(n)
    evecs2 = evecs1[perm] @ R
    pts = rng.normal(size=(n, 3))
    D1 = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
    D2 = D1[np.ix_(perm, perm)]
    args = [jnp.asarray(a, jnp.float32) for a in (evecs1, evecs2, D1, D2)]
    assert float(losses.unsup_fmnet(jnp.asarray(R.T, jnp.float32), *args)) < 1e-8
    assert float(losses.unsup_fmnet(jnp.eye(n), *args)) > 0.05


def test_supervised_by_hand_and_in_the_pair_loss(rng):
    C = jnp.array([[1.0, 2.0], [0.0, -1.0]])
    assert float(losses.supervised(C, jnp.eye(2))) == pytest.approx(0 + 4 + 0 + 4)
    # Features related exactly by an orthogonal C_gt: the solved maps are C_gt and C_gtᵀ,
    # so the pair loss's supervised term is ‖E‖² + ‖F‖² against targets moved by E and F.
    k, d = 6, 20
    C_gt, _ = np.linalg.qr(rng.normal(size=(k, k)))
    A = rng.normal(size=(k, d))
    E, F = 0.1 * rng.normal(size=(k, k)), 0.1 * rng.normal(size=(k, k))
    evals = jnp.arange(k, dtype=jnp.float32)
    w = LossWeights(1.0, 1.0, 1.0, supervised=1.0)
    f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    total, terms = losses.pair_loss(f32(A), f32(C_gt @ A), evals, evals, w,
                                    extras={"C12_gt": f32(C_gt + E), "C21_gt": f32(C_gt.T + F)})
    assert float(terms["supervised"]) == pytest.approx(float((E ** 2).sum() + (F ** 2).sum()),
                                                       rel=1e-3)
    assert float(total) == pytest.approx(float(terms["bijectivity"] + terms["orthogonality"]
                                               + terms["laplacian"] + terms["supervised"]),
                                         rel=1e-5)


def _shape(name, evecs, xyz):
    n = len(xyz)
    return prepare.Shape(name, Mesh(xyz.astype(np.float64), np.array([[0, 1, 2]])), xyz,
                         evecs, evecs.T / n, np.arange(evecs.shape[1], dtype=np.float32))


def test_ground_truth_fmap_direction(rng):
    # Vertex i of shape 2 is vertex perm[i] of shape 1 and Φ2 = Φ1[perm] R: a function
    # f1 = Φ1 a is Φ2 Rᵀ a on shape 2, so C12 = Rᵀ (C12 @ A1 ≈ A2, the package's convention).
    n, k = 200, 8
    evecs1 = rng.normal(size=(n, k))
    R, _ = np.linalg.qr(rng.normal(size=(k, k)))
    perm = rng.permutation(n)
    xyz = rng.normal(size=(n, 3)).astype(np.float32)
    s1 = _shape("a", evecs1, xyz)
    s2 = _shape("b", evecs1[perm] @ R, xyz[perm])
    s1 = prepare.dataclasses.replace(s1, corres=perm)
    s2 = prepare.dataclasses.replace(s2, corres=np.arange(n))
    np.testing.assert_allclose(prepare.gt_fmap(s1, s2), R.T, atol=1e-5)
    np.testing.assert_allclose(prepare.gt_fmap(s2, s1), R, atol=1e-5)


@pytest.fixture(scope="module")
def gen_shapes(tmp_path_factory):
    root = tmp_path_factory.mktemp("gen")
    synthetic.write_dataset(root / "GEN", n_shapes=4, n_vertices=700, n_test=2)
    from fmapjax import config as C

    cfg = C.load(None, TINY)
    cache = root / "cache"
    shapes = prepare.prepare(cfg.data, "train", root, cache)
    return root, cache, prepare.with_extras(shapes, ("geodesics", "fmap_gt"), "GEN", root, cache)


def test_batches_carry_the_sampled_points_geodesics_and_leave_the_draws_alone(gen_shapes):
    from fmapjax import geodesics

    _, cache, shapes = gen_shapes
    plain = prepare.sample_batch(shapes, 3, 100, seed=4, step=7)
    full = prepare.sample_batch(shapes, 3, 100, seed=4, step=7, extras=("geodesics", "fmap_gt"))
    for key, value in plain.items():
        np.testing.assert_array_equal(full[key], value)
    assert full["C12_gt"].shape == (3, 10, 10) and full["dist1"].shape == (3, 100, 100)
    for b in range(3):  # find the drawn vertices from their positions
        s = next(s for s in shapes if (s.xyz == full["xyz1"][b][0]).all(1).any())
        idx = np.array([np.flatnonzero((s.xyz == p).all(1))[0] for p in full["xyz1"][b]])
        d = geodesics.distances(s.mesh, idx)[:, idx]
        np.testing.assert_allclose(full["dist1"][b], d, rtol=1e-5)
        np.testing.assert_allclose(full["evecs1"][b], s.evecs[idx], rtol=1e-6)
    with pytest.raises(InputError, match="needs data.points = 'vertices'"):
        prepare.sample_batch(shapes, 1, 10, 0, 0, points="surface", extras=("geodesics",))


def test_training_with_both_losses_lowers_them(gen_shapes):
    _, _, shapes = gen_shapes
    from fmapjax import config as C

    # lr 3e-4: at 1e-3 the tiny net's supervised loss spikes on this batch with jax 0.10 /
    # flax 0.12 (692 -> 5672 after 15 steps; 692 -> 248 at 3e-4, 2026-12-20)
    cfg = C.load(None, TINY + ["loss.unsup_fmnet=100", "loss.supervised=1", "train.lr=3e-4"])
    tx = train.optimizer(cfg.train)
    state = train.init_state(cfg.net, tx, jax.random.PRNGKey(0), 300)
    step = train.make_train_step(cfg.net, cfg.loss, tx)
    batch = prepare.sample_batch(shapes, 2, 300, 0, 0, extras=cfg.loss.extras())
    first = None
    for _ in range(15):
        state, m = step(state, batch)
        first = first or {k: float(v) for k, v in m.items()}
    assert float(m["supervised"]) < 0.8 * first["supervised"]
    assert float(m["unsup_fmnet"]) < first["unsup_fmnet"]
    with pytest.raises(InputError, match="prepare them with `prepare.with_extras`"):
        plain = [prepare.dataclasses.replace(s, dist=None, corres=None) for s in shapes]
        train.fit(cfg, plain, gen_shapes[0] / "never", progress=False)


def _write_grid(folder):
    base = folder / "base.toml"
    base.write_text("name = 'tiny'\n")
    sets = ", ".join(json.dumps(s) for s in TINY + ["train.steps=4", "train.checkpoint_every=1",
                                                    "eval.orders=1", 'eval.mask="none"'])
    (folder / "g.toml").write_text(f"""
name = "tiny_grid"
base = "base.toml"
set = [{sets}]
note = "a test"
[tables]
t = "Tiny"
[[eval]]
name = "G"
dataset = "GEN"
[[eval]]
name = "G_res"
label = "G, resolvent"
dataset = "GEN"
set = ['eval.mask="resolvent"', "eval.alpha=3"]
[[cell]]
name = "sup"
set = ["loss.supervised=1"]
rows = {{ t = "supervised + ours" }}
[[cell]]
name = "e1"
set = ["loss.orthogonality=0", "loss.laplacian=0"]
rows = {{ t = "E1" }}
""")
    return grid.load(folder / "g.toml")


def test_grid_resumes_a_killed_cell_to_the_same_result_and_skips_finished_ones(gen_shapes,
                                                                              tmp_path):
    root, cache, _ = gen_shapes
    g = _write_grid(tmp_path)
    log = []
    straight = grid.run(g, tmp_path / "a", ["sup"], root, cache)
    killed = grid.run(g, tmp_path / "b", ["sup"], root, cache, stop_after=2, log=log.append)
    assert "sup: stopped at step 2; run again to resume" in log
    assert killed["tables"]["t"]["rows"][0]["G"] is None
    resumed = grid.run(g, tmp_path / "b", None, root, cache)
    a = train.load_params(tmp_path / "a" / "sup")[0]
    b = train.load_params(tmp_path / "b" / "sup")[0]
    assert jax.tree_util.tree_all(jax.tree.map(lambda x, y: bool(jnp.array_equal(x, y)), a, b))
    row_a, row_b = straight["tables"]["t"]["rows"][0], resumed["tables"]["t"]["rows"][0]
    assert row_a["G"] == row_b["G"] and row_a["G_zoomout"] == row_b["G_zoomout"]
    assert resumed["tables"]["t"]["rows"][1]["G"] is not None  # e1 ran too
    # The second test set reads the same network's maps with another layer.
    assert row_b["G_res"] is not None and row_b["G_res"] != row_b["G"]
    cfg = json.loads((tmp_path / "b" / "sup" / "config.json").read_text())
    assert cfg["eval"]["mask"] == "none"  # the run's own config is left as trained
    scores = tmp_path / "b" / "sup" / "eval_G" / "errors.json"
    before = scores.stat().st_mtime_ns
    log.clear()
    grid.run(g, tmp_path / "b", None, root, cache, log=log.append)
    assert log == ["sup: done (step 4), skipped", "e1: done (step 4), skipped"]
    assert scores.stat().st_mtime_ns == before
    curve = resumed["curves"]["G"]["sup"]
    assert curve["fraction_zoomout"][-1] <= 1.0 and np.all(np.diff(curve["fraction"]) >= 0)
    assert set(resumed["curves"]["G"]) == {"sup", "e1"}
    # The CLI writes the same tables from the scores alone.
    assert cli.main(["grid", str(tmp_path / "g.toml"), "--runs", str(tmp_path / "b"),
                     "--tables"]) == 0
    md = (tmp_path / "b" / "tables.md").read_text()
    assert "| supervised + ours |" in md
    assert f"{row_b['G']:.2f} / {row_b['G_zoomout']:.2f}" in md and "| G, resolvent |" in md


def test_grid_files_are_checked_before_anything_trains(tmp_path):
    g = _write_grid(tmp_path)
    text = (tmp_path / "g.toml").read_text()
    for bad, message in ((text.replace('t = "supervised', 'u = "supervised'),
                          "cell 'sup' fills table 'u'"),
                         (text.replace("loss.supervised=1", "loss.supervized=1"),
                          "cell 'sup': .*unknown field"),
                         (text.replace('name = "e1"', 'name = "sup"'), "two cells share a name"),
                         (text.replace("note =", "notes ="), "unknown field"),
                         (text.replace('"eval.alpha=3"', '"train.lr=1"'),
                          "eval 'G_res' may change eval.\\* settings only")):
        (tmp_path / "bad.toml").write_text(bad)
        with pytest.raises(InputError, match=message):
            grid.load(tmp_path / "bad.toml")
    with pytest.raises(InputError, match="no cell 'nope'"):
        g.cell("nope")


def test_the_shipped_grid_loads_every_cell():
    from pathlib import Path

    g = grid.load(Path(__file__).parents[1] / "experiments" / "grids" / "ablation.toml")
    configs = {c.name: g.config(c) for c in g.cells}
    assert {c.train.steps for c in configs.values()} == {1200}
    assert configs["not_aligned"].data.alignment == "random"
    assert configs["unsup_fmnet"].loss.extras() == ("geodesics",)
    assert configs["e3"].loss == LossWeights(0.0, 0.0, 1.0)
