"""PointNet++ (Qi et al. 2017) feature extractor on raw xyz, in Flax Linen, batch-first.

Defaults are the authors' network (Sharma & Ovsjanikov 2020): four set-abstraction (SA)
layers, four feature-propagation (FP) layers, two residual 128→128 blocks, 128 features
per point. Radii are absolute: the defaults expect shapes of height ≈ 1 (FAUST_r as
stored; the loaders scale other data to it).

Sampling and grouping are pure JAX with static shapes (`lax` loops, binary searches),
written for one cloud and `vmap`ped over the batch; the MLPs see (batch, ..., channels)
arrays.
"""

from __future__ import annotations

from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from fmapjax import programs
from fmapjax.config import PointNet2Config
from fmapjax.errors import InputError
from fmapjax.fmap import on_device


# --------------------------------------------------------------------------------------
# Sampling and grouping (one cloud; vmap for a batch)


def farthest_point_sampling(xyz: jax.Array, npoint: int, start: int | jax.Array = 0):
    """(npoint,) indices into xyz (n, 3): greedy farthest points from index `start`."""
    n = xyz.shape[0]
    rows = jnp.arange(n, dtype=jnp.int32)
    # One (n,) plane per coordinate, as in square_distances: the loop body then fuses into
    # plain vector code (8x faster than over (n, 3) rows, 8 clouds of 1024 points).
    planes = xyz.T

    def body(i, carry):
        idx, dist, last = carry
        dist = jnp.minimum(dist, sum((c - c[last]) ** 2 for c in planes))
        # argmax as max, then the lowest index at it: XLA:CPU vectorises these two plain
        # reductions but not argmax's (value, index) pair (1.8x faster FPS on 8 x 1024).
        far = jnp.where(dist == dist.max(), rows, n).min()
        return idx.at[i].set(far), dist, far

    start = jnp.asarray(start, jnp.int32)
    idx = jnp.zeros(npoint, jnp.int32).at[0].set(start)
    idx, _, _ = jax.lax.fori_loop(1, npoint, body,
                                  (idx, jnp.full(n, jnp.inf, xyz.dtype), start))
    return idx


def square_distances(a: jax.Array, b: jax.Array) -> jax.Array:
    """(m, n) |a_i − b_j|², from coordinate differences, one coordinate plane at a time.

    Differences rather than the reference code's |a|² + |b|² − 2 a·b: exact for coincident
    points (duplicates, tiny radii) in float32. Planes rather than a sum over the last
    axis (of size 3): XLA:CPU vectorises them along n (level 1's distances and radius test,
    8 × 1024²: 46 → 18 ms).
    """
    at, bt = a.T, b.T
    return sum((at[i][:, None] - bt[i][None, :]) ** 2 for i in range(a.shape[1]))


def ball_query(xyz: jax.Array, centres: jax.Array, radius: float, nsample: int):
    """(s, nsample) indices: for each centre (s, 3) the first `nsample` points of xyz (n, 3)
    in index order within `radius`, padded with the first hit. A centre drawn from xyz
    always finds itself (distances are exact at zero)."""
    n = xyz.shape[0]
    inside = square_distances(centres, xyz) <= radius ** 2
    # Each row's hits packed 32 to a word: the j-th hit lies in the first word where the
    # running count of hits reaches j (a binary search over n/32 words), at the bit found
    # by halving the word with popcounts. 5-10x faster on CPU than a running count over
    # all n points (a cumulative sum), itself faster than scattering hits or a top_k.
    words = -(-n // 32)
    inside = jnp.pad(inside, ((0, 0), (0, 32 * words - n))).reshape(-1, words, 32)
    bit = jnp.left_shift(jnp.uint32(1), jnp.arange(32, dtype=jnp.uint32))
    packed = jnp.where(inside, bit, jnp.uint32(0)).sum(-1, dtype=jnp.uint32)  # (s, words)
    count = jax.lax.population_count(packed).astype(jnp.int32)
    total = jnp.cumsum(count, axis=1)
    want = jnp.arange(1, nsample + 1, dtype=jnp.int32)
    word = jax.vmap(lambda t: jnp.searchsorted(t, want, side="left"))(total).astype(jnp.int32)
    found = word < words
    word = jnp.minimum(word, words - 1)
    rank = want - jnp.take_along_axis(total - count, word, axis=1)  # 1-based, in the word
    w = jnp.take_along_axis(packed, word, axis=1)
    pos = jnp.zeros_like(rank)
    for shift in (16, 8, 4, 2, 1):
        low = jnp.uint32((1 << shift) - 1)
        below = jax.lax.population_count(w & low).astype(jnp.int32)
        up = rank > below
        rank = jnp.where(up, rank - below, rank)
        w = jnp.where(up, w >> jnp.uint32(shift), w & low)
        pos = jnp.where(up, pos + shift, pos)
    first = jnp.where(found, 32 * word + pos, n)
    return jnp.where(first == n, first[:, :1], first)


def three_nn_weights(dense: jax.Array, sparse: jax.Array, block: int = 32):
    """Indices (m, 3) of the 3 nearest sparse (s, 3) points to each dense (m, 3) point
    (ties to the lowest index) and weights ∝ 1 / squared distance (clamped at 1e-10),
    summing to 1."""
    d = square_distances(dense, sparse)
    m, s = d.shape
    if s <= 3 * block:
        neg, idx = jax.lax.top_k(-d, 3)
    else:
        # The 3 nearest lie in the 3 column blocks of least minimum (ties to the lower
        # block, which holds the lower indices), so a top_k over those 3 blocks, kept in
        # index order, equals one over the whole row (1.4x faster at s = 1024).
        nb = -(-s // block)
        d = jnp.pad(d, ((0, 0), (0, nb * block - s)), constant_values=jnp.inf)
        d = d.reshape(m, nb, block)
        blocks = jnp.sort(jax.lax.top_k(-d.min(2), 3)[1], axis=1)
        near = jnp.take_along_axis(d, blocks[:, :, None], axis=1).reshape(m, 3 * block)
        neg, j = jax.lax.top_k(-near, 3)
        idx = jnp.take_along_axis(blocks, j // block, axis=1) * block + j % block
    w = 1.0 / jnp.maximum(-neg, 1e-10)
    return idx, w / w.sum(1, keepdims=True)


# --------------------------------------------------------------------------------------
# Layers


class Norm(nn.Module):
    """Batch norm with statistics over batch and points (running averages in the
    "batch_stats" collection): the "batch" option. The "affine" and "none" norms are
    parameters of the fused layers instead (`_norm_params`)."""

    @nn.compact
    def __call__(self, x, train: bool = False):
        return nn.BatchNorm(use_running_average=not train, momentum=0.9)(x)


def gather_points(values: jax.Array, idx: jax.Array) -> jax.Array:
    """values (B, n, c) at idx (B, ...) → (B, ..., c)."""
    return jax.vmap(lambda a, i: a[i])(values, idx)


def _affine_relu_forward(x, layers):
    h, saved = x, []
    for kernel, scale, bias in layers:
        u = h if kernel is None else h @ kernel  # None: x holds the first pre-activations
        saved.append((h, u))
        h = jnp.maximum(u * scale + bias, 0.0)
    return h, saved


def _backward(layers, saved, g):
    grads = []
    for (kernel, scale, bias), (h, u) in zip(reversed(layers), reversed(saved)):
        g = jnp.where(u * scale + bias > 0, g, 0.0)
        gk = None if kernel is None else jax.lax.dot_general(h, g * scale,
                                                             (((0,), (0,)), ((), ())))
        grads.append((gk, (g * u).sum(0), g.sum(0)))
        g = g * scale if kernel is None else (g * scale) @ kernel.T
    return g, grads[::-1]


@jax.custom_vjp
def affine_relu_mlp(x: jax.Array, layers) -> jax.Array:
    """(rows, c_in) → (rows, c_out): per layer h ← relu((h @ kernel) · scale + bias).

    `layers` is a sequence of (kernel (c, w), scale (w,), bias (w,)); a kernel of None
    means the first layer's product is already done (x holds it). The same function as
    composing the ops, with a hand-written backward pass on the flat (rows, channels)
    arrays: XLA's own gradient fused the ReLU masks into transposes feeding the
    weight-gradient dots (benchmarks/RESULTS.md, v6).
    """
    return _affine_relu_forward(x, layers)[0]


def _mlp_fwd(x, layers):
    h, saved = _affine_relu_forward(x, layers)
    return h, (layers, saved)


def _mlp_bwd(res, g):
    layers, saved = res
    gx, grads = _backward(layers, saved, g)
    return gx, type(layers)(grads)


affine_relu_mlp.defvjp(_mlp_fwd, _mlp_bwd)


# Rows per chunk of a set-abstraction MLP; 256 to 32768 were timed (benchmarks/RESULTS.md, v7).
CHUNK_ROWS = 8192


def _group_max(x, layers):
    """Forward of one chunk of groups (g, nsample, c_in) → the maximum (g, w), the lowest
    row attaining it (g, w) and the last layer's pre-activation u there (g, w)."""
    groups, nsample, c_in = x.shape
    h, saved = _affine_relu_forward(x.reshape(groups * nsample, c_in), layers)
    h = h.reshape(groups, nsample, -1)
    top = h.max(1)
    rows = jnp.arange(nsample, dtype=jnp.int32)[:, None]
    # argmax as max, then the lowest row at it (see farthest_point_sampling).
    arg = jnp.where(h == top[:, None, :], rows, nsample).min(1)
    u = saved[-1][1].reshape(groups, nsample, -1)
    return top, arg, jnp.take_along_axis(u, arg[:, None, :], axis=1)[:, 0]


def _chunked(x, nsample):
    """(groups, ...) → (chunks, chunk, ...), chunks of `CHUNK_ROWS // nsample` groups,
    zero groups padding the last."""
    chunk = min(x.shape[0], max(1, CHUNK_ROWS // nsample))
    pad = -x.shape[0] % chunk
    x = jnp.pad(x, ((0, pad),) + ((0, 0),) * (x.ndim - 1))
    return x.reshape(-1, chunk, *x.shape[1:])


@jax.custom_vjp
def affine_relu_mlp_max(x: jax.Array, layers) -> jax.Array:
    """(groups, nsample, c_in) → (groups, c_out): `affine_relu_mlp` on every row, then the
    maximum over each group's nsample rows.

    Runs over chunks of `CHUNK_ROWS` rows and keeps no activations, only each maximum's
    row and the last layer's pre-activation there (output-sized): the backward pass
    recomputes each chunk's forward but for the last layer, which was faster than storing
    and re-reading them (and uses a fraction of the memory; benchmarks/RESULTS.md, v7 and
    v11). The gradient of the maximum goes to
    the lowest row attaining it (JAX's own `max` splits it among ties; ties here are
    padding copies of one point, or ReLU zeros whose gradient vanishes, so both give the
    same parameter and input gradients).
    """
    groups, nsample, _ = x.shape
    top = jax.lax.map(lambda xc: _group_max(xc, layers)[0], _chunked(x, nsample))
    return top.reshape(-1, top.shape[-1])[:groups]


def _mlp_max_fwd(x, layers):
    groups = x.shape[0]
    top, arg, u_top = (a.reshape(-1, a.shape[-1])[:groups] for a in
                       jax.lax.map(lambda xc: _group_max(xc, layers), _chunked(x, x.shape[1])))
    return top, (x, layers, arg, u_top)


def _mlp_max_bwd(res, g):
    x, layers, arg, u_top = res
    groups, nsample, c_in = x.shape
    rows = jnp.arange(nsample, dtype=jnp.int32)[:, None]
    kernel, scale, bias = layers[-1]

    def chunk(acc, xs):
        xc, gc, ac, uc = xs
        # The last layer is not recomputed: the maximum's gradient reaches only the argmax
        # rows, where the forward kept u (and the ReLU mask follows from it).
        h, saved = _affine_relu_forward(xc.reshape(-1, c_in), layers[:-1])
        gc = jnp.where(uc * scale + bias > 0, gc, 0.0)
        gh = jnp.where(rows == ac[:, None, :], (gc * scale)[:, None, :], 0.0)
        gh = gh.reshape(-1, gc.shape[-1])
        gk = None if kernel is None else jax.lax.dot_general(h, gh, (((0,), (0,)), ((), ())))
        last = (gk, (gc * uc).sum(0), gc.sum(0))
        gx, grads = _backward(layers[:-1], saved, gh if kernel is None else gh @ kernel.T)
        return jax.tree_util.tree_map(jnp.add, acc, grads + [last]), gx.reshape(xc.shape)

    zero = jax.tree_util.tree_map(jnp.zeros_like, list(layers))
    grads, gx = jax.lax.scan(chunk, zero, tuple(_chunked(a, nsample) for a in (x, g, arg, u_top)))
    return gx.reshape(-1, nsample, c_in)[:groups], type(layers)(grads)


affine_relu_mlp_max.defvjp(_mlp_max_fwd, _mlp_max_bwd)


def _residual_forward(x, block):
    k1, b1, s1, t1, k2, b2, s2, t2 = block
    u1 = x @ k1 + b1
    h = jnp.maximum(u1 * s1 + t1, 0.0)
    u2 = h @ k2 + b2
    return jnp.maximum(u2 * s2 + t2 + x, 0.0), (u1, h, u2)


@jax.custom_vjp
def residual_block(x: jax.Array, block) -> jax.Array:
    """(rows, c) → (rows, c): relu(x + a2(dense2(relu(a1(dense1(x)))))), where each
    dense has a bias and each a is an affine norm: `block` = (kernel1, bias1, scale1,
    shift1, kernel2, bias2, scale2, shift2). A hand-written backward pass on the flat
    arrays, as in `affine_relu_mlp` (benchmarks/RESULTS.md, v9)."""
    return _residual_forward(x, block)[0]


def _residual_fwd(x, block):
    y, (u1, h, u2) = _residual_forward(x, block)
    return y, (x, block, u1, h, u2)


def _residual_bwd(res, g):
    x, (k1, b1, s1, t1, k2, b2, s2, t2), u1, h, u2 = res
    dims = (((0,), (0,)), ((), ()))
    g = jnp.where(u2 * s2 + t2 + x > 0, g, 0.0)
    gs2, gt2, gu2 = (g * u2).sum(0), g.sum(0), g * s2
    gk2, gb2 = jax.lax.dot_general(h, gu2, dims), gu2.sum(0)
    gh = jnp.where(u1 * s1 + t1 > 0, gu2 @ k2.T, 0.0)
    gs1, gt1, gu1 = (gh * u1).sum(0), gh.sum(0), gh * s1
    gk1, gb1 = jax.lax.dot_general(x, gu1, dims), gu1.sum(0)
    return gu1 @ k1.T + g, (gk1, gb1, gs1, gt1, gk2, gb2, gs2, gt2)


residual_block.defvjp(_residual_fwd, _residual_bwd)


class _Params(nn.Module):
    """Declares parameters under the names nn.Dense and Norm give them, so that both
    paths of SharedMLP share one parameter tree (and the shipped checkpoints)."""

    specs: tuple  # ((name, shape, initializer), ...)

    @nn.compact
    def __call__(self):
        return tuple(self.param(name, init, shape) for name, shape, init in self.specs)


def _norm_params(norm: str, width: int, name: str, dtype) -> tuple:
    """(scale, shift) of an "affine" norm named `name` (declared in the calling module),
    or the identity's for "none".

    "affine" is the default because the authors' code ran batch norm in inference mode
    throughout training (frozen unit statistics), so each norm was in effect exactly this
    learned per-channel map; it is also what makes the PyTorch peer comparable.
    """
    if norm == "affine":
        return _Params((("scale", (width,), nn.initializers.ones),
                        ("bias", (width,), nn.initializers.zeros)), name=name)()
    return jnp.ones(width, dtype), jnp.zeros(width, dtype)


class SharedMLP(nn.Module):
    """Dense (no bias, He-normal) → Norm → ReLU per layer, on the last axis of x (..., c).

    With `group` (B, s, ns) and `centres` (B, s, 3), a set-abstraction layer instead: x is
    (B, n, 3 + c), absolute xyz then point features; each group's rows are [x_j − centre,
    f_j], and the output (B, s, w) is the maximum over each group's rows. With the
    "affine" and "none" norms the layers run as `affine_relu_mlp(_max)`.
    """

    widths: Sequence[int]
    norm: str = "affine"

    @nn.compact
    def __call__(self, x, train: bool = False, group=None, centres=None):
        if self.norm == "batch":
            if group is not None:
                x = jnp.concatenate([gather_points(x[..., :3], group) - centres[:, :, None, :],
                                     gather_points(x[..., 3:], group)], -1)
            for w in self.widths:
                x = nn.Dense(w, use_bias=False, kernel_init=nn.initializers.he_normal())(x)
                x = nn.relu(Norm()(x, train))
            return x if group is None else x.max(axis=-2)
        if self.norm not in ("affine", "none"):
            raise ValueError(f"norm={self.norm!r}: use 'affine', 'batch' or 'none'")
        layers, c = [], x.shape[-1]
        for i, w in enumerate(self.widths):
            kernel, = _Params((("kernel", (c, w), nn.initializers.he_normal()),),
                              name=f"Dense_{i}")()
            layers.append((kernel, *_norm_params(self.norm, w, f"Norm_{i}", x.dtype)))
            c = w
        if group is None:
            return affine_relu_mlp(x.reshape(-1, x.shape[-1]), layers).reshape(*x.shape[:-1], c)
        if x.shape[-1] == 3:  # xyz only: gather the 3 relative coordinates
            rows = gather_points(x, group) - centres[:, :, None, :]
        else:
            # The first product before grouping, W [x_j − c, f_j] = W [x_j, f_j] − W [c, 0]:
            # once per point rather than once per group row (ns·s/n times fewer).
            kernel = layers[0][0]
            rows = gather_points(x @ kernel, group) - (centres @ kernel[:3])[:, :, None, :]
            layers[0] = (None, *layers[0][1:])
        out = affine_relu_mlp_max(rows.reshape(-1, *rows.shape[-2:]), layers)
        return out.reshape(*group.shape[:2], c)


class PointNet2(nn.Module):
    """xyz (B, n, 3) → per-point features (B, n, out_dim). Needs n ≥ npoint[0]."""

    config: PointNet2Config = PointNet2Config()

    @nn.compact
    def __call__(self, xyz: jax.Array, train: bool = False, rng: jax.Array | None = None):
        cfg = self.config
        # Centred, so that the first products before grouping (W x_j − W c, SharedMLP) lose
        # no precision to a large offset; the network only sees relative positions anyway.
        xyz = xyz - xyz.mean(axis=1, keepdims=True)
        levels = [(xyz, None)]
        for li in range(len(cfg.npoint)):
            pts, feats = levels[-1]
            start = jnp.zeros(pts.shape[0], jnp.int32)
            if cfg.random_start and rng is not None:
                start = jax.random.randint(jax.random.fold_in(rng, li), (pts.shape[0],), 0,
                                           pts.shape[1])
            fps = jax.vmap(farthest_point_sampling, in_axes=(0, None, 0))(
                pts, cfg.npoint[li], start)
            centres = jnp.take_along_axis(pts, fps[..., None], axis=1)  # (B, s, 3)
            group = jax.vmap(ball_query, in_axes=(0, 0, None, None))(
                pts, centres, cfg.radius[li], cfg.nsample[li])  # (B, s, ns)
            x = pts if feats is None else jnp.concatenate([pts, feats], -1)
            new = SharedMLP(cfg.sa_mlp[li], cfg.norm)(x, train, group, centres)
            levels.append((centres, new))

        feats = levels[-1][1]
        for li, widths in enumerate(cfg.fp_mlp):
            dense_xyz, skip = levels[-2 - li]
            sparse_xyz = levels[-1 - li][0]
            idx, w = jax.vmap(three_nn_weights)(dense_xyz, sparse_xyz)
            interp = (gather_points(feats, idx) * w[..., None]).sum(2)
            if skip is not None:
                interp = jnp.concatenate([interp, skip], -1)
            feats = SharedMLP(widths, cfg.norm)(interp, train)

        if cfg.norm == "batch":
            for _ in range(2):  # residual head
                h = nn.Dense(cfg.out_dim)(feats)
                h = nn.relu(Norm()(h, train))
                h = Norm()(nn.Dense(cfg.out_dim)(h), train)
                feats = nn.relu(h + feats)
            return feats
        # The same head as `residual_block`s, parameters named as the modules above name them.
        lead, c = feats.shape[:-1], feats.shape[-1]
        feats = feats.reshape(-1, c)
        for i in range(2):
            block = []
            for j in (2 * i, 2 * i + 1):
                w = cfg.out_dim
                block += _Params((("kernel", (c, w), nn.initializers.lecun_normal()),
                                  ("bias", (w,), nn.initializers.zeros)), name=f"Dense_{j}")()
                block += _norm_params(cfg.norm, w, f"Norm_{j}", feats.dtype)
                c = w
            feats = residual_block(feats, tuple(block))
        return feats.reshape(*lead, c)


# --------------------------------------------------------------------------------------
# Inference


@programs.kept(static_argnums=0)  # tracing it costs a new process ~2 s per input size
def features(config: PointNet2Config, params, xyz: jax.Array) -> jax.Array:
    """Per-point features (..., n, d) of point clouds xyz (..., n, 3): one shape's points
    (n, 3), or a batch of clouds of one size (b, n, 3), each in the given order (the ball
    query depends on it: see `learned_features`). A batch is one network call: four
    clouds of 2048 points ran in 0.15–0.22 s against 0.29–0.30 s one by one on the
    2-core CPU (docs/LAB_NOTES.md), the same features to 4e-7."""
    batch = xyz.reshape(-1, *xyz.shape[-2:])
    return PointNet2(config).apply(params, batch).reshape(*xyz.shape[:-1], -1)


def learned_features(config: PointNet2Config, params, xyz: np.ndarray, orders: int = 4,
                     seed: int = 0) -> jax.Array:
    """(n, d) features of a shape's network input xyz (n, 3), row i for point i: the mean
    over `orders` seeded random point orders.

    Why random orders: the ball query keeps the first `nsample` points of each ball in index
    order. Training sees randomly sampled, hence randomly ordered, points, while a mesh's
    own vertex order is spatially coherent, so fed as stored the network sees lopsided
    neighbourhoods. On FAUST_r (docs/LAB_NOTES.md) the CPU model scored 23.8 fed as stored,
    18.4 with one random order and 16.9 with the mean of four (lstsq maps).
    """
    if orders < 1:
        raise InputError(f"orders must be >= 1, got {orders}")
    xyz = np.asarray(xyz, np.float32)
    perms = np.stack([np.random.default_rng([seed, r]).permutation(len(xyz))
                      for r in range(orders)])
    inverse = np.argsort(perms, axis=1)  # point i sits at inverse[r, i] of order r's input
    f = features(config, params, on_device(xyz[perms]))  # (orders, n, d), one call
    return jnp.take_along_axis(f, on_device(inverse)[:, :, None], axis=1).mean(0)


def surface_features(config: PointNet2Config, params, xyz: np.ndarray, faces: np.ndarray,
                     n_points: int = 3000, samples: int = 4, seed: int = 0) -> jax.Array:
    """(n, d) features for the vertices xyz (n, 3) of a mesh with `faces` (m, 3), from the
    network on `n_points` points drawn uniformly by area on the surface
    (`mesh.sample_surface`), carried to each vertex by inverse-distance weights of its 3
    nearest points; the mean over `samples` seeded draws.

    Why: the network then sees the surface, not the vertex list: the same input
    distribution for the same shape however it is triangulated (an anisotropic remeshing
    has dense and sparse regions that `learned_features`, one point per vertex, passes on).
    """
    from scipy.spatial import cKDTree

    from fmapjax.mesh import sample_surface

    xyz = np.asarray(xyz, np.float64)
    clouds = np.stack([sample_surface(xyz, faces, n_points, np.random.default_rng([seed, r]))
                       for r in range(samples)])
    f = np.asarray(features(config, params, on_device(np.asarray(clouds, np.float32))))  # one call
    total = 0.0
    for points, f_r in zip(clouds, f):
        dist, idx = cKDTree(points).query(xyz, k=3)
        w = 1.0 / np.maximum(dist, 1e-10)
        w = (w / w.sum(1, keepdims=True)).astype(np.float32)
        # in NumPy: as JAX ops each mesh size would compile its own small programs
        total = total + np.einsum("nkd,nk->nd", f_r[idx], w)
    return on_device(total / samples)
