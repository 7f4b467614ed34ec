"""Data-parallel training: the step with the batch split over devices (the CPU split into
2 and 4 by --xla_force_host_platform_device_count, in a process of its own) equals the
one-device step, and a run resumes on another device count."""
import json
import os
import subprocess
import sys
import textwrap

import pytest

from test_runner import TINY

SCRIPT = textwrap.dedent("""
    import json, sys
    from pathlib import Path
    import jax
    jax.config.update("jax_enable_x64", True)  # see the test's docstring
    import jax.numpy as jnp, numpy as np, optax
    from fmapjax import config as C, train
    from fmapjax.data import prepare, synthetic

    root = Path(sys.argv[1])
    synthetic.write_dataset(root / "GEN", n_shapes=4, n_vertices=700, n_test=1)
    tiny = json.loads(sys.argv[2]) + ["train.batch=4"]
    out = {"devices": len(jax.devices())}
    flat = lambda tree: np.concatenate([np.ravel(x) for x in jax.tree_util.tree_leaves(tree)])
    f64 = lambda tree: jax.tree_util.tree_map(
        lambda x: x.astype(np.float64) if x.dtype == np.float32 else x, tree)
    for solver in ("resolvent",):
        cfg = C.load(None, tiny + [f'train.solver="{solver}"'])
        shapes = prepare.prepare(cfg.data, "train", root, root / "cache")
        batch = f64(prepare.sample_batch(shapes, 4, cfg.data.n_points, 0, 0))
        tx = optax.sgd(1e-2)  # the update is the gradient itself
        state0 = f64(train.init_state(cfg.net, tx, jax.random.PRNGKey(0), cfg.data.n_points))
        # Off the ReLU kinks of the initialisation (zero biases put the ball centres' own
        # rows exactly on them, where rounding picks the subgradient).
        leaves, tdef = jax.tree_util.tree_flatten(state0.params)
        keys = jax.random.split(jax.random.PRNGKey(1), len(leaves))
        state0 = train.TrainState(jax.tree_util.tree_unflatten(tdef, [
            x + 0.05 * jax.random.normal(k, x.shape, x.dtype) for x, k in zip(leaves, keys)]),
            state0.opt_state, state0.step)
        ref_state, ref = train.make_train_step(cfg.net, cfg.loss, tx, solver)(state0, batch)
        for n in (2, 4):
            step = train.make_train_step(cfg.net, cfg.loss, tx, solver, mesh=train.data_mesh(n))
            state, m = step(state0, batch)
            out[f"{solver}{n}"] = {
                "loss": float(m["loss"]), "ref_loss": float(ref["loss"]),
                "grad_gap": float(np.abs(flat(state.params) - flat(ref_state.params)).max()),
                "grad": float(np.abs(flat(ref_state.params) - flat(state0.params)).max()),
                "replicated": all(x.sharding.is_fully_replicated
                                  for x in jax.tree_util.tree_leaves(state.params))}
    # A run trained on 2 devices resumes on 1 (and the other way would alike).
    run = root / "run"
    two = C.load(None, tiny + ["train.steps=4", "train.checkpoint_every=2", "train.devices=2"])
    train.fit(two, shapes, run, progress=False, stop_after=2)
    one = C.load(None, tiny + ["train.steps=4", "train.checkpoint_every=2"])
    resumed = train.fit(one, shapes, run, progress=False)
    out["resumed_step"] = int(resumed.step)
    out["log_steps"] = [json.loads(l)["step"] for l in (run / "log.jsonl").read_text().splitlines()]
    try:
        train.fit(C.load(None, tiny + ["train.batch=3", "train.devices=2"]), shapes,
                  root / "bad", progress=False)
    except Exception as exc:
        out["bad_batch"] = str(exc)
    print(json.dumps(out))
""")


@pytest.mark.slow
def test_sharded_step_equals_one_device_step_and_resumes_elsewhere(tmp_path):
    """In float64, through the regularised layer, away from the ReLU kinks of the
    initialisation: there the split step is the one-device step to rounding. (The plain
    lstsq layer is so ill-conditioned on a tiny untrained network that rounding, which
    differs with the per-device batch, moves its gradient by percents even in float64:
    docs/LAB_NOTES.md.)"""
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=4",
           "JAX_PLATFORMS": "cpu"}
    out = subprocess.run([sys.executable, "-c", SCRIPT, str(tmp_path), json.dumps(TINY)],
                         capture_output=True, text=True, env=env, timeout=900)
    assert out.returncode == 0, out.stderr[-3000:]
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["devices"] == 4
    for key in ("resolvent2", "resolvent4"):
        assert r[key]["loss"] == pytest.approx(r[key]["ref_loss"], rel=1e-9)
        assert r[key]["grad_gap"] < 1e-8 * r[key]["grad"], key  # SGD: the update is the gradient
        assert r[key]["replicated"]
    assert r["resumed_step"] == 4 and r["log_steps"] == [1, 2, 3, 4]
    assert "train.batch=3 does not split over train.devices=2" in r["bad_batch"]


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_two_processes_train_as_one_process_on_two_devices(tmp_path):
    """`fmapjax train --coordinator --processes 2 --process-id I` (jax.distributed, two
    processes of one CPU device each, on localhost): the same losses and params as one
    process with the CPU split into 2 devices, and one run folder, written by process 0."""
    import jax
    import numpy as np

    from fmapjax import train
    from fmapjax.data import synthetic

    synthetic.write_dataset(tmp_path / "data" / "GEN", n_shapes=4, n_vertices=700, n_test=1)
    (tmp_path / "tiny.toml").write_text('name = "tiny"\n')
    sets = [a for o in TINY + ["train.steps=3", "train.checkpoint_every=3"]
            for a in ("--set", o)]
    cmd = [sys.executable, "-m", "fmapjax.cli", "--cache-dir", str(tmp_path / "cache"),
           "train", str(tmp_path / "tiny.toml"), "--data-root", str(tmp_path / "data"), *sets]
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    env.pop("XLA_FLAGS", None)
    port = _free_port()
    runs = [subprocess.Popen(cmd + ["--run-dir", str(tmp_path / "two"), "--coordinator",
                                    f"localhost:{port}", "--processes", "2",
                                    "--process-id", str(i)],
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                             env=env, cwd=tmp_path)
            for i in (0, 1)]
    runs.append(subprocess.Popen(cmd + ["--run-dir", str(tmp_path / "one"), "--devices", "2"],
                                 stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                 env={**env, "XLA_FLAGS": "--xla_force_host_platform_device_count=2"},
                                 cwd=tmp_path))
    outs = [r.communicate(timeout=900)[0] for r in runs]
    for r, out in zip(runs, outs):
        assert r.returncode == 0, out[-3000:]
    assert "(2 processes, 2 devices)" in outs[0] and "done: step 3" in outs[0]
    assert "done:" not in outs[1]  # process 1 trains but does not report
    two, one = tmp_path / "two", tmp_path / "one"
    assert sorted(p.name for p in two.iterdir()) == ["checkpoints", "config.json", "log.jsonl"]
    assert [p.name for p in (two / "checkpoints").iterdir()] == ["3"]

    def losses(run):
        return [json.loads(line)["loss"] for line in (run / "log.jsonl").read_text().splitlines()]

    assert len(losses(two)) == 3
    np.testing.assert_allclose(losses(two), losses(one), rtol=1e-6)
    flat = lambda run: np.concatenate([np.ravel(x) for x in
                                       jax.tree_util.tree_leaves(train.load_params(run)[0])])
    np.testing.assert_allclose(flat(two), flat(one), rtol=1e-5, atol=1e-7)
