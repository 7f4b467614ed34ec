"""The training step: siamese features → spectral projection → both-direction lstsq fmaps
→ unsupervised loss → Adam. Pure: state in, state out; the loop lives at the edge.

A batch is a dict of arrays, B pairs of N sampled points each:
  xyz1, xyz2 (B, N, 3); evecs_trans1, evecs_trans2 (B, k, N) (the sampled columns of each
  shape's evecsᵀM, rescaled by n/N so projections keep their size); evals1, evals2 (B, k).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp
import optax

from fmapjax import fmap, losses
from fmapjax.nets.pointnet2 import PointNet2, PointNet2Config


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Optimisation settings (defaults: the paper's)."""

    lr: float = 1e-4
    weights: losses.LossWeights = losses.LossWeights()
    net: PointNet2Config = PointNet2Config()


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class TrainState:
    """Params, optimiser state and step count: a pytree passed in and returned."""

    params: Any
    opt_state: Any
    step: jax.Array


def init_state(config: TrainConfig, key: jax.Array, n_points: int) -> tuple[TrainState, Callable]:
    """Initialise the network and Adam; returns (state, optimiser)."""
    model = PointNet2(config.net)
    params = jax.jit(model.init)(key, jnp.zeros((1, n_points, 3), jnp.float32))
    tx = optax.adam(config.lr)
    return TrainState(params, tx.init(params), jnp.zeros((), jnp.int32)), tx


def pair_losses(feats1, feats2, batch, weights):
    """Per-pair (L, terms) from features (B, N, d) and the batch's bases, vmapped."""
    A = jnp.einsum("bkn,bnd->bkd", batch["evecs_trans1"], feats1)
    B = jnp.einsum("bkn,bnd->bkd", batch["evecs_trans2"], feats2)
    C12 = jax.vmap(fmap.solve)(A, B)
    C21 = jax.vmap(fmap.solve)(B, A)
    return jax.vmap(lambda c12, c21, e1, e2: losses.fmap_loss(c12, c21, e1, e2, weights))(
        C12, C21, batch["evals1"], batch["evals2"])


def make_train_step(config: TrainConfig, tx) -> Callable:
    """`step(state, batch) -> (state, metrics)`, jitted (one compile per batch shape)."""
    model = PointNet2(config.net)

    def loss_fn(params, batch):
        xyz = jnp.concatenate([batch["xyz1"], batch["xyz2"]], 0)  # one siamese forward
        feats = model.apply(params, xyz)
        nb = batch["xyz1"].shape[0]
        total, terms = pair_losses(feats[:nb], feats[nb:], batch, config.weights)
        return total.mean(), {name: v.mean() for name, v in terms.items()}

    @jax.jit
    def step(state: TrainState, batch):
        (loss, terms), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params, batch)
        updates, opt_state = tx.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        return TrainState(params, opt_state, state.step + 1), {"loss": loss, **terms}

    return step


def features(config: PointNet2Config, params, xyz: jax.Array) -> jax.Array:
    """Per-point features (n, d) of one shape's points xyz (n, 3)."""
    return PointNet2(config).apply(params, xyz[None])[0]
