"""The training step: siamese features → spectral projection → both-direction fmaps (the
paper's lstsq, or the regularised layer) → unsupervised loss → Adam. Pure: state in, state
out; the loop lives at the edge.

A batch is a dict of arrays, B pairs of N sampled points each:
  xyz1, xyz2 (B, N, 3); evecs_trans1, evecs_trans2 (B, k, N) (the sampled columns of each
  shape's evecsᵀM, rescaled by n/N so projections keep their size); evals1, evals2 (B, k).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from fmapjax import losses, partial
from fmapjax.config import OptimConfig, PointNet2Config
from fmapjax.errors import InputError
from fmapjax.nets.pointnet2 import PointNet2


TASKS = ("full", "partial")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class TrainState:
    """Params, optimiser state and step count: a pytree passed in and returned."""

    params: Any
    opt_state: Any
    step: jax.Array


def optimizer(config: OptimConfig) -> optax.GradientTransformation:
    """The optimiser a config trains with: Adam at `config.lr` (the paper's)."""
    return optax.adam(config.lr)


def init_state(net: PointNet2Config, tx, key: jax.Array, n_points: int) -> TrainState:
    """Initialise the network's params and the optimiser `tx` (e.g. `optax.adam(1e-4)`)."""
    params = jax.jit(PointNet2(net).init)(key, jnp.zeros((1, n_points, 3), jnp.float32))
    return TrainState(params, tx.init(params), jnp.zeros((), jnp.int32))


EXTRA_KEYS = ("evecs1", "evecs2", "dist1", "dist2", "C12_gt", "C21_gt")


def pair_losses(feats1, feats2, batch, weights, solver: str = "none", alpha: float = 1.0):
    """Per-pair (L (B,), terms) from features (B, N, d) and the batch's bases:
    `losses.pair_loss` (both directions by `fmap.solve_penalised(solver, alpha)`; the
    batch's geodesic and ground-truth arrays where `weights` use them), vmapped."""
    A = jnp.einsum("bkn,bnd->bkd", batch["evecs_trans1"], feats1)
    B = jnp.einsum("bkn,bnd->bkd", batch["evecs_trans2"], feats2)
    extras = {key: batch[key] for key in EXTRA_KEYS if key in batch}
    return jax.vmap(lambda a, b, e1, e2, x: losses.pair_loss(a, b, e1, e2, weights, solver,
                                                             alpha, x))(
        A, B, batch["evals1"], batch["evals2"], extras)


def partial_pair_losses(feats1, feats2, batch, ridge: float = 0.0, relative: bool = False,
                        orthogonality: float = 0.0, alpha: float = 0.0):
    """Per-pair (L (B,), terms) of partial pairs (`prepare.sample_partial_batch`: shape 1
    full, shape 2 partial, ranks padded to evecs_trans2's rows): `losses.partial_loss`
    (with `ridge`, `relative`, `orthogonality`, `alpha`), vmapped."""
    B = jnp.einsum("bkn,bnd->bkd", batch["evecs_trans1"], feats1)
    A = jnp.einsum("bkn,bnd->bkd", batch["evecs_trans2"], feats2)
    masks = jax.vmap(lambda r: partial.rank_mask(r, A.shape[1]))(batch["rank"])
    loss = jax.vmap(lambda a, b, e1, e2, m: losses.partial_loss(
        a, b, e1, m, ridge, relative, orthogonality, e2, alpha))(
        A, B, batch["evals1"], batch["evals2"], masks)
    return loss, {"partial": loss}


def make_train_step(net: PointNet2Config, weights: losses.LossWeights, tx,
                    solver: str = "none", alpha: float = 1.0, task: str = "full",
                    partial_config=None, mesh: Mesh | None = None) -> Callable:
    """`step(state, batch) -> (state, metrics)`, jitted (one compile per batch shape);
    `solver`, `alpha`: the fmap layer (`pair_losses`); task 'partial': the batch holds
    partial pairs and the loss is `partial_pair_losses` with `partial_config`'s (a
    `PartialConfig`) ridge and norm (weights, solver unused). `mesh` (`data_mesh`): the
    same step data-parallel, each batch's pairs split over the mesh's devices (the batch
    size a multiple of their number), the state replicated; None: one device."""
    if task not in TASKS:
        raise InputError(f"task={task!r}: use one of {', '.join(TASKS)}")
    model = PointNet2(net)

    def loss_fn(params, batch):
        xyz = jnp.concatenate([batch["xyz1"], batch["xyz2"]], 0)  # one siamese forward
        feats = model.apply(params, xyz)
        nb = batch["xyz1"].shape[0]
        if task == "partial":
            p = partial_config
            total, terms = partial_pair_losses(feats[:nb], feats[nb:], batch, p.ridge,
                                               p.relative, p.orthogonality, p.alpha)
        else:
            total, terms = pair_losses(feats[:nb], feats[nb:], batch, weights, solver, alpha)
        return total.mean(), {name: v.mean() for name, v in terms.items()}

    def step(state: TrainState, batch, reduce=lambda tree: tree):
        (loss, terms), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params, batch)
        grads, metrics = reduce((grads, {"loss": loss, **terms}))
        updates, opt_state = tx.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        return TrainState(params, opt_state, state.step + 1), metrics

    if mesh is None:
        return jax.jit(step)
    # Data parallel: each device runs the one-device step on its share of the pairs (the
    # batch's first axis split over the mesh), and the gradients and metrics are averaged
    # across devices before the update, so every device holds the same state (the mean of
    # equal shares' means is the batch mean).
    def local(state, batch):
        return step(state, batch, lambda tree: jax.lax.pmean(tree, DATA_AXIS))

    return jax.jit(jax.shard_map(local, mesh=mesh, in_specs=(P(), P(DATA_AXIS)),
                                 out_specs=(P(), P()), check_vma=False))


DATA_AXIS = "data"


def data_mesh(devices: int) -> Mesh:
    """A 1-D mesh (axis 'data') over the first `devices` of `jax.devices()` (every
    process's devices under `jax.distributed`), along which batches of pairs are split."""
    available = jax.devices()
    if not 1 <= devices <= len(available):
        raise InputError(f"train.devices={devices}: {len(available)} device(s) available "
                         f"({available[0].platform}); on a CPU, XLA_FLAGS="
                         "--xla_force_host_platform_device_count=N splits it into N")
    return Mesh(np.array(available[:devices]), (DATA_AXIS,))


def replicated_sharding(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, P())


def replicate(tree, mesh: Mesh):
    """`tree` (params, optimiser state) as global arrays held whole by every device of
    `mesh`, across processes too: each process passes the same values."""
    sharding = replicated_sharding(mesh)
    return jax.tree_util.tree_map(lambda a: jax.make_array_from_callback(
        np.shape(a), sharding, lambda idx, a=np.asarray(a): a[idx]), tree)


def shard_batch(batch: dict, mesh: Mesh) -> dict:
    """`batch` (arrays with the pairs first) as global arrays split along the pairs over
    `mesh`. Every process passes the whole batch (batches depend only on (seed, step), so
    each process draws the same one) and keeps its own devices' share."""
    sharding = NamedSharding(mesh, P(DATA_AXIS))
    return {key: jax.make_array_from_callback(np.shape(v), sharding,
                                              lambda idx, v=np.asarray(v): v[idx])
            for key, v in batch.items()}


def join_processes(coordinator: str | None = None, processes: int | None = None,
                   process_id: int | None = None) -> None:
    """Join a multi-process (multi-host) run by `jax.distributed.initialize`: the
    coordinator's HOST:PORT (process 0's machine), the number of processes and this one's
    index, 0-based. Left None, they are read from JAX_COORDINATOR_ADDRESS,
    FMAPJAX_PROCESSES and FMAPJAX_PROCESS_ID, else left to JAX's cluster detection
    (SLURM, Open MPI, Kubernetes). Call before anything else uses JAX. On CPUs the
    collectives go through gloo."""
    import os

    def number(value, name):
        if value is None or value == "":
            return None
        try:
            return int(value)
        except ValueError:
            raise InputError(f"{name}={value!r}: give a whole number") from None

    processes = number(processes if processes is not None
                       else os.environ.get("FMAPJAX_PROCESSES"), "processes")
    process_id = number(process_id if process_id is not None
                        else os.environ.get("FMAPJAX_PROCESS_ID"), "process id")
    if processes is not None and processes < 1:
        raise InputError(f"processes={processes}: give at least 1")
    if process_id is not None and processes is not None and not 0 <= process_id < processes:
        raise InputError(f"process id {process_id}: use 0..{processes - 1}")
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator, processes, process_id)


def mesh_for(devices: int, batch: int) -> Mesh | None:
    """The data mesh a run of `train.devices` = `devices` and `train.batch` = `batch`
    trains on: None for one device in one process; under several processes, every
    process's devices (`devices` 1 or their total count)."""
    if jax.process_count() > 1:
        total = jax.device_count()
        if devices not in (1, total):
            raise InputError(f"train.devices={devices}: a run of {jax.process_count()} "
                             f"processes trains on all their {total} devices")
        devices = total
    if devices == 1:
        return None
    if batch % devices:
        raise InputError(f"train.batch={batch} does not split over "
                         f"train.devices={devices}: use a multiple")
    return data_mesh(devices)


@functools.lru_cache(maxsize=8)
def _adapt_step(net: PointNet2Config, weights: losses.LossWeights, lr: float, solver: str,
                alpha: float):
    """(optimiser, jitted step) for `adapt`, built once per setting so that adapting pair
    after pair compiles once per batch shape."""
    tx = optax.adam(lr)
    return tx, make_train_step(net, weights, tx, solver, alpha)


def adapt(params, config, shape1, shape2, steps: int, seed: int = 0,
          lr: float | None = None):
    """Test-time adaptation: `params` fine-tuned for `steps` steps of the training loss
    (`config`'s loss, layer, batch and points; Adam at `lr`, default `config.train.lr`,
    from a fresh optimiser state) on the one pair (shape1, shape2), each step's batch
    both directions of that pair with its own random points (`prepare.sample_batch` with
    `seed`). Shapes as training prepares them (`prepare.truncated` to `config.data.k`).
    Returns a new pytree; `params` is left as it is. steps = 0 returns `params` itself."""
    from fmapjax.data.prepare import sample_batch

    if steps < 0:
        raise InputError(f"adapt={steps}: use a number of steps >= 0")
    if steps == 0:
        return params
    opt, data = config.train, config.data
    tx, step = _adapt_step(config.net, config.loss, float(lr or opt.lr), opt.solver,
                           float(opt.alpha))
    state = TrainState(params, tx.init(params), jnp.zeros((), jnp.int32))
    for t in range(steps):
        batch = sample_batch([shape1, shape2], opt.batch, data.n_points, seed, t,
                             points=data.points)
        state, _ = step(state, batch)
    return state.params


# --------------------------------------------------------------------------------------
# The loop (the edge: files, checkpoints, progress)


def fit(config, shapes, run_dir, progress: bool = True, stop_after: int | None = None,
        tx: optax.GradientTransformation | None = None):
    """Train `config` (an `ExperimentConfig`) on prepared `shapes` (`PartialPair`s for
    task 'partial'), in `run_dir`.

    Writes run_dir/config.json, run_dir/log.jsonl (one line per `log_every` steps: step,
    loss, each term, seconds) and orbax checkpoints every `checkpoint_every` steps and at the
    end (`keep_checkpoints` kept). If run_dir holds a checkpoint, training resumes from the latest: batches
    depend only on (seed, step), so the result equals an uninterrupted run's. `stop_after`
    ends this call after that many steps (as an interruption would). `tx`: the optimiser
    (default `optimizer(config.train)`; a resumed run must be given the same). Returns the
    state.
    """
    import json
    import time
    from pathlib import Path

    import orbax.checkpoint as ocp

    from fmapjax.config import to_dict
    from fmapjax.data.prepare import sample_batch, sample_partial_batch

    run_dir = Path(run_dir).resolve()
    opt, data = config.train, config.data
    if data.stream and config.task == "partial":
        raise InputError("data.stream: partial pairs are held in memory; set it false")
    mesh = mesh_for(opt.devices, opt.batch)
    primary = jax.process_index() == 0  # writes the config, the log and the progress
    if primary:
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / "config.json").write_text(json.dumps(to_dict(config), indent=1))
    tx = optimizer(opt) if tx is None else tx
    state = init_state(config.net, tx, jax.random.PRNGKey(opt.seed), data.n_points)
    manager = ocp.CheckpointManager(run_dir / "checkpoints",
                                    options=ocp.CheckpointManagerOptions(
                                        max_to_keep=opt.keep_checkpoints or None))
    start = manager.latest_step() or 0
    if start:  # the checkpoint holds one copy, whatever the device count it was saved on
        state = manager.restore(start, args=ocp.args.StandardRestore(state))
    elif opt.init:
        state = TrainState(*_initial_params(opt.init, config, state.params, tx))
    if mesh is not None:
        state = replicate(state, mesh)
    log_path = run_dir / "log.jsonl"
    if primary and log_path.exists():  # drop lines past the checkpoint we resume from
        kept = [line for line in log_path.read_text().splitlines()
                if line and json.loads(line)["step"] <= start]
        log_path.write_text("".join(line + "\n" for line in kept))
    extras = config.loss.extras() if config.task == "full" else ()
    missing = [x for x, field in (("geodesics", "dist"), ("fmap_gt", "corres"))
               if x in extras and getattr(shapes[0], field) is None]
    if missing:
        raise InputError(f"the loss weights need {' and '.join(missing)} on the training "
                         "shapes: prepare them with `prepare.with_extras`")
    step_fn = make_train_step(config.net, config.loss, tx, config.train.solver,
                              config.train.alpha, config.task, config.partial, mesh)
    end = opt.steps if stop_after is None else min(opt.steps, start + stop_after)
    bar = None
    if progress and primary:
        from tqdm import tqdm

        bar = tqdm(total=opt.steps, initial=start, desc=config.name, unit="step")
    t0 = time.perf_counter()
    with open(log_path, "a") if primary else contextlib.nullcontext() as log:
        for t in range(start, end):
            if config.task == "partial":
                batch = sample_partial_batch(shapes, opt.batch, data.n_points, opt.seed, t,
                                             config.partial.rank_cap, data.points,
                                             config.partial.rotation_jitter)
            else:
                batch = sample_batch(shapes, opt.batch, data.n_points, opt.seed, t,
                                     data.yaw_jitter, data.points, extras)
            if mesh is not None:
                batch = shard_batch(batch, mesh)
            state, metrics = step_fn(state, batch)
            done = t + 1
            if done % opt.log_every == 0 or done == end:
                m = {k: float(v) for k, v in metrics.items()}
                if not np.isfinite(m["loss"]):
                    raise FloatingPointError(f"loss became {m['loss']} at step {done}; "
                                             f"last checkpoint: step {manager.latest_step()}")
                if log is not None:
                    log.write(json.dumps({"step": done, **m,
                                          "seconds": round(time.perf_counter() - t0, 3)}) + "\n")
                    log.flush()
                if bar is not None:
                    bar.set_postfix(loss=f"{m['loss']:.4g}")
            if done % opt.checkpoint_every == 0 or done == opt.steps:
                # every process takes part; orbax writes each replicated array once, from
                # process 0
                manager.save(done, args=ocp.args.StandardSave(state))
            if bar is not None:
                bar.update(1)
    manager.wait_until_finished()
    manager.close()
    if bar is not None:
        bar.close()
    return state


def _initial_params(folder: str, config, fresh, tx):
    """(params of the model in `folder`, a fresh optimiser state, step 0) for `train.init`;
    `InputError` names the folder when its network differs from `config.net` (`fresh`:
    the randomly initialised params, whose tree the loaded ones must have)."""
    from pathlib import Path

    saved = (Path(folder) / "params.msgpack").is_file()
    params, trained = load_saved(folder) if saved else load_params(folder)
    if trained.net != config.net or (jax.tree_util.tree_structure(params)
                                     != jax.tree_util.tree_structure(fresh)):
        raise InputError(f"train.init {folder}: its network differs from this config's "
                         "[net] section; fine-tuning needs the same network")
    params = jax.tree_util.tree_map(lambda a, b: jnp.asarray(a, b.dtype), params, fresh)
    return params, tx.init(params), jnp.zeros((), jnp.int32)


def load_saved(folder):
    """(params as float32, config) of a saved model folder (params.msgpack, config.json, as
    `fmapjax.model.save` writes them)."""
    import json
    from pathlib import Path

    from flax import serialization

    from fmapjax.config import from_dict

    folder = Path(folder)
    raw = serialization.msgpack_restore((folder / "params.msgpack").read_bytes())
    # converted by NumPy, then moved in one transfer: jnp.asarray(a, float32) would compile
    # a conversion program per leaf shape in every new process
    params = jax.device_put(jax.tree_util.tree_map(lambda a: np.asarray(a, np.float32), raw))
    return params, from_dict(json.loads((folder / "config.json").read_text()), str(folder))


def load_params(run_dir, step: int | None = None, tx: optax.GradientTransformation | None = None):
    """(params, config) of a training run's checkpoint (latest unless `step`); `tx` as in
    `fit`. Saved model folders and the shipped model load with `fmapjax.model.load`."""
    import json
    from pathlib import Path

    import orbax.checkpoint as ocp

    from fmapjax.config import from_dict
    from fmapjax.errors import InputError

    run_dir = Path(run_dir).resolve()
    cfg_path = run_dir / "config.json"
    if not cfg_path.is_file():
        raise InputError(f"{run_dir}: not a training run (no config.json)")
    config = from_dict(json.loads(cfg_path.read_text()), str(cfg_path))
    manager = ocp.CheckpointManager(run_dir / "checkpoints")
    step = manager.latest_step() if step is None else step
    if step is None:
        raise InputError(f"{run_dir}: no checkpoint saved yet")
    tx = optimizer(config.train) if tx is None else tx
    abstract = init_state(config.net, tx, jax.random.PRNGKey(0), config.data.n_points)
    state = manager.restore(step, args=ocp.args.StandardRestore(abstract))
    manager.close()
    return state.params, config
