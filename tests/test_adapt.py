"""Test-time adaptation: a copy of the network fine-tuned on the pair being matched."""
import jax
import numpy as np
import pytest

from fmapjax import cli, config as C, frames, matching, model as M, train
from fmapjax.data import prepare, synthetic
from fmapjax.errors import InputError

from test_runner import TINY


@pytest.fixture(scope="module")
def tiny():
    cfg = C.load(None, TINY + ["data.k=10", "eval.zoomout_k=20"])
    state = train.init_state(cfg.net, train.optimizer(cfg.train), jax.random.PRNGKey(3),
                             cfg.data.n_points)
    model = M.Model(state.params, cfg, "tiny")
    a, b = synthetic.limb(900, angle=0, seed=1), synthetic.limb(950, angle=45, seed=2)
    s1 = model.prepare("a", a.mesh, frames.IDENTITY)
    s2 = model.prepare("b", b.mesh, frames.IDENTITY)
    return model, s1, s2


def leaves(tree):
    return [np.array(x) for x in jax.tree_util.tree_leaves(tree)]


def mean_loss(model, s1, s2, seeds=tuple(range(100, 108))):
    """The training loss of `model` on fresh batches of the pair (other seeds than the
    adaptation's). Eight: an untrained network's loss is heavy-tailed across batches, so
    three let one batch decide (with jax 0.10 / flax 0.12 the mean of three rose 1.8×
    after the 12 steps below while the mean of eight fell to 0.10×, 2026-12-20)."""
    cfg = model.config
    k, ev = cfg.data.k, cfg.data.evals
    pair = [prepare.truncated(s1, k, ev), prepare.truncated(s2, k, ev)]
    step = train.make_train_step(cfg.net, cfg.loss, train.optimizer(cfg.train))
    state = train.TrainState(model.params, train.optimizer(cfg.train).init(model.params),
                             jax.numpy.zeros((), jax.numpy.int32))
    out = []
    for seed in seeds:
        batch = prepare.sample_batch(pair, cfg.train.batch, cfg.data.n_points, seed, 0)
        out.append(float(step(state, batch)[1]["loss"]))  # the loss before the update
    return float(np.mean(out))


def test_zero_steps_is_todays_map(tiny):
    model, s1, s2 = tiny
    assert model.adapted(s1, s2, 0) is model
    _, p2p, p2p_zo = model.match(s1, s2)
    _, q2q, q2q_zo = model.adapted(s1, s2, 0).match(s1, s2)
    np.testing.assert_array_equal(p2p, q2q)
    np.testing.assert_array_equal(p2p_zo, q2q_zo)


def test_adaptation_lowers_the_pairs_loss_in_a_copy(tiny):
    model, s1, s2 = tiny
    before = leaves(model.params)
    adapted = model.adapted(s1, s2, 12, lr=1e-3)
    for x, y in zip(before, leaves(model.params)):  # the model itself is untouched
        np.testing.assert_array_equal(x, y)
    assert any(not np.array_equal(x, y) for x, y in zip(before, leaves(adapted.params)))
    assert mean_loss(adapted, s1, s2) < 0.9 * mean_loss(model, s1, s2)
    assert "adapted for 12 steps" in adapted.label


def test_the_shipped_parameters_stay_as_shipped(tiny):
    _, s1, s2 = tiny
    shipped = M.load()
    files = {p: p.read_bytes() for p in M.SHIPPED.iterdir() if p.is_file()}
    before = leaves(shipped.params)
    s1 = shipped.prepare("a", s1.mesh, frames.IDENTITY)
    s2 = shipped.prepare("b", s2.mesh, frames.IDENTITY)
    shipped.adapted(s1, s2, 1)
    for x, y in zip(before, leaves(shipped.params)):
        np.testing.assert_array_equal(x, y)
    assert {p: p.read_bytes() for p in files} == files


def test_bad_adapt_arguments_are_named(tiny, tmp_path, capsys):
    model, s1, s2 = tiny
    with pytest.raises(InputError, match="adapt=-1"):
        matching.match(s1.mesh, s2.mesh, "learned", model, adapt=-1)
    with pytest.raises(InputError, match="axiomatic method has no network"):
        matching.match(s1.mesh, s2.mesh, "axiomatic", adapt=3)
    with pytest.raises(InputError, match="adapt=-2"):
        train.adapt(model.params, model.config, s1, s2, -2)
    from fmapjax.mesh import write_mesh

    write_mesh(tmp_path / "a.off", s1.mesh)
    write_mesh(tmp_path / "b.off", s2.mesh)
    args = [str(tmp_path / "a.off"), str(tmp_path / "b.off"), "--out", str(tmp_path / "m")]
    for extra, message in ((["--adapt", "-3"], "--adapt -3: give a number of steps"),
                           (["--partial", "--adapt", "2"], "--partial takes no --adapt"),
                           (["--method", "axiomatic", "--adapt", "2"], "no network to adapt")):
        assert cli.main(["match", *args, *extra]) == 2
        assert message in capsys.readouterr().err
    assert not (tmp_path / "m.txt").exists()
