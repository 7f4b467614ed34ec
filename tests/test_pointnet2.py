import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from fmapjax import fmap, evaluate, geodesics, losses, mesh as M, train
from fmapjax.config import DataConfig, EvalConfig
from fmapjax.data.prepare import prepare_shape, sample_batch, sample_points, subsample
from fmapjax.frames import IDENTITY
from fmapjax.errors import InputError
from fmapjax.nets import pointnet2 as P
from fmapjax.spectral import eigenpairs

SMALL = P.PointNet2Config(npoint=(128, 64, 16, 8), nsample=(16, 16, 16, 8),
                          sa_mlp=((16, 16, 32), (32, 32, 64), (64, 64, 128), (128, 128, 128)),
                          fp_mlp=((128, 128), (128, 128), (128, 64), (64, 64, 64)), out_dim=64)


def fps_reference(xyz, npoint, start=0):
    """Plain NumPy FPS in the input's precision (float32, as the network runs)."""
    idx = [start]
    dist = np.full(len(xyz), np.inf, xyz.dtype)
    for _ in range(npoint - 1):
        dist = np.minimum(dist, ((xyz - xyz[idx[-1]]) ** 2).sum(1))
        idx.append(int(np.argmax(dist)))
    return np.array(idx)


def ball_reference(xyz, centres, radius, nsample):
    out = []
    for c in centres:
        hits = [j for j in range(len(xyz)) if ((xyz[j] - c) ** 2).sum() <= radius ** 2]
        hits = hits[:nsample]
        out.append(hits + [hits[0]] * (nsample - len(hits)))
    return np.array(out)


@pytest.mark.parametrize("dupes", [False, True])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fps_and_ball_query_match_numpy(seed, dupes):
    xyz = np.random.default_rng(seed).random((300, 3)).astype(np.float32)
    if dupes:
        xyz[100:150] = xyz[:50]  # duplicate points
    idx = np.asarray(P.farthest_point_sampling(jnp.asarray(xyz), 40, 3))
    np.testing.assert_array_equal(idx, fps_reference(xyz, 40, 3))
    centres = xyz[idx]
    for radius in (0.2, 1e-4):  # 1e-4 captures only the centre itself (and its duplicates)
        ours = np.asarray(P.ball_query(jnp.asarray(xyz), jnp.asarray(centres), radius, 16))
        np.testing.assert_array_equal(ours, ball_reference(xyz, centres, radius, 16))
    # batched under vmap
    both = np.stack([xyz, xyz[::-1].copy()])
    bidx = np.asarray(jax.vmap(P.farthest_point_sampling, in_axes=(0, None, None))(jnp.asarray(both), 20, 0))
    np.testing.assert_array_equal(bidx[1], fps_reference(both[1], 20))


@pytest.mark.parametrize("s", [50, 300])  # one top_k, and the column-block path
def test_three_nn_matches_numpy(s):
    rng = np.random.default_rng(s)
    sparse = rng.random((s, 3)).astype(np.float32)
    sparse[40:45] = sparse[3]  # duplicates: equal distances go to the lowest index
    dense = np.concatenate([rng.random((200, 3)), sparse[:20]]).astype(np.float32)
    idx, w = P.three_nn_weights(jnp.asarray(dense), jnp.asarray(sparse))
    d = ((dense[:, None, :] - sparse[None, :, :]) ** 2).sum(-1)
    ref = np.argsort(d, axis=1, kind="stable")[:, :3]
    np.testing.assert_array_equal(np.asarray(idx), ref)
    wr = 1 / np.maximum(np.take_along_axis(d, ref, 1), 1e-10)
    np.testing.assert_allclose(np.asarray(w), wr / wr.sum(1, keepdims=True), rtol=1e-4)


@pytest.fixture(scope="module")
def small_net():
    model = P.PointNet2(SMALL)
    xyz = jnp.asarray(np.random.default_rng(0).normal(size=(2, 256, 3)) * 0.3, jnp.float32)
    return model, model.init(jax.random.PRNGKey(0), xyz), xyz


def test_translation_invariant_and_shapes(small_net):
    model, params, xyz = small_net
    f = model.apply(params, xyz)
    assert f.shape == (2, 256, 64)
    g = model.apply(params, xyz + jnp.asarray([0.7, -1.3, 2.0]))
    np.testing.assert_allclose(f, g, atol=2e-4 * float(jnp.abs(f).max()))
    # a frame tens of units from the origin (a scanner's): the products taken before
    # grouping must not lose the relative positions to the offset
    far = model.apply(params, xyz + jnp.asarray([40.0, -25.0, 15.0]))
    np.testing.assert_allclose(f, far, atol=2e-4 * float(jnp.abs(f).max()))


@pytest.mark.parametrize("norm", ["none", "batch"])
def test_other_norms_run_the_same_network(norm, small_net):
    # "batch" runs flax's modules, "none" the fused layers without norm parameters; both
    # keep the affine network's other parameters, and translation invariance.
    import dataclasses

    _, affine, xyz = small_net
    model = P.PointNet2(dataclasses.replace(SMALL, norm=norm))
    variables = model.init(jax.random.PRNGKey(0), xyz)
    kernels = lambda v: sorted("/".join(str(k.key) for k in path) for path, _ in
                               jax.tree_util.tree_leaves_with_path(v["params"])
                               if path[-1].key == "kernel")
    assert kernels(variables) == kernels(affine)
    f = model.apply(variables, xyz)
    assert f.shape == (2, 256, 64)
    g = model.apply(variables, xyz + jnp.asarray([0.7, -1.3, 2.0]))
    np.testing.assert_allclose(f, g, atol=2e-4 * float(jnp.abs(f).max()))


def test_every_parameter_gets_a_finite_gradient(small_net):
    model, params, xyz = small_net
    grads = jax.grad(lambda p: (model.apply(p, xyz) ** 2).mean())(params)
    leaves = jax.tree_util.tree_leaves(grads)
    assert all(bool(jnp.isfinite(g).all()) for g in leaves)
    assert all(float(jnp.abs(g).max()) > 0 for g in leaves)


@pytest.mark.parametrize("widths", [(7, 6), (6,), (7, 6, 4)])
@pytest.mark.parametrize("pre", [False, True])
@pytest.mark.parametrize("pool", [False, True])
def test_fused_mlp_gradients_equal_autodiff_of_the_plain_layers(pool, pre, widths):
    # The hand-written backward of affine_relu_mlp(_max) against JAX's own gradient of the
    # same ops, with negative scales, and groups padded with copies of their first row (as
    # the ball query pads), where the maximum ties. `pre`: the first product done before
    # the call (a kernel of None), as set-abstraction layers 2-4 run.
    rng = np.random.default_rng(3)
    x = rng.normal(size=(40, 8, 5)).astype(np.float32)
    x[:10, 5:] = x[:10, :1]
    layers, c = [], 5
    for w in widths:
        layers.append(tuple(jnp.asarray(a, jnp.float32) for a in
                            (rng.normal(size=(c, w)), rng.normal(size=w), rng.normal(size=w))))
        c = w
    if pre:
        x = x @ np.asarray(layers[0][0])
        layers[0] = (None, *layers[0][1:])

    def plain(x, layers):
        for kernel, scale, bias in layers:
            x = jnp.maximum((x if kernel is None else x @ kernel) * scale + bias, 0.0)
        return x.max(1) if pool else x

    c_in = x.shape[-1]
    fused = P.affine_relu_mlp_max if pool else (
        lambda x, ls: P.affine_relu_mlp(x.reshape(-1, c_in), ls).reshape(40, 8, -1))
    x, layers = jnp.asarray(x), tuple(layers) if len(widths) == 1 else layers  # either sequence
    out, vjp = jax.vjp(fused, x, layers)
    ref, ref_vjp = jax.vjp(plain, x, layers)
    np.testing.assert_allclose(out, ref, rtol=1e-6, atol=1e-6)
    g = jnp.asarray(rng.normal(size=out.shape), jnp.float32)

    def fold(grads):  # a padding copy is the same point: its rows' gradients add up
        gx, gl = grads
        gx = gx.at[:10, 0].add(gx[:10, 5:].sum(1)).at[:10, 5:].set(0.0)
        return jax.tree_util.tree_leaves((gx, gl))

    for a, b in zip(fold(vjp(g)), fold(ref_vjp(g)), strict=True):
        assert float(jnp.abs(b).max()) > 0
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5 * float(jnp.abs(b).max()))


def test_fused_residual_block_gradients_equal_autodiff():
    rng = np.random.default_rng(4)
    x = jnp.asarray(rng.normal(size=(50, 6)), jnp.float32)
    block = tuple(jnp.asarray(rng.normal(size=shape), jnp.float32)
                  for shape in [(6, 6), (6,), (6,), (6,)] * 2)

    def plain(x, block):
        k1, b1, s1, t1, k2, b2, s2, t2 = block
        h = jnp.maximum((x @ k1 + b1) * s1 + t1, 0.0)
        return jnp.maximum((h @ k2 + b2) * s2 + t2 + x, 0.0)

    out, vjp = jax.vjp(P.residual_block, x, block)
    ref, ref_vjp = jax.vjp(plain, x, block)
    np.testing.assert_allclose(out, ref, rtol=1e-6, atol=1e-6)
    g = jnp.asarray(rng.normal(size=out.shape), jnp.float32)
    for a, b in zip(jax.tree_util.tree_leaves(vjp(g)), jax.tree_util.tree_leaves(ref_vjp(g))):
        assert float(jnp.abs(b).max()) > 0
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5 * float(jnp.abs(b).max()))


def test_default_config_is_the_papers():
    c = P.PointNet2Config()
    assert c.npoint == (1024, 256, 64, 16) and c.radius == (0.1, 0.2, 0.4, 0.8)
    assert c.sa_mlp[-1] == (256, 256, 512) and c.fp_mlp[-1] == (128, 128, 128)
    assert c.out_dim == 128 and c.norm == "affine"


def limb_shapes(s1, s2, k):
    """The pair prepared as training prepares shapes, at its own scale (the SMALL radii's),
    evals divided by their max."""
    return [prepare_shape(name, s.mesh, IDENTITY,
                          DataConfig(k=k, evals="max", net_area=M.area(s.mesh)))
            for name, s in (("straight", s1), ("bent", s2))]


def map_error(p2p_21, m1, m2, gt):
    """Mean geodesic error of p2p_21 against the generated pair's ground truth gt (n2,)."""
    return evaluate.geodesic_errors(p2p_21, gt, np.arange(m2.n_vertices),
                                    geodesics.source_rows(m1, gt), 1.0).mean()


@pytest.fixture(scope="module")
def limb_batch(limb_pair):
    s1, s2, _ = limb_pair
    batch = sample_batch(limb_shapes(s1, s2, 20), 1, 512, seed=0, step=0)
    return {key: jnp.asarray(v) for key, v in batch.items()}


def _train(batch, steps, lr, laplacian):
    tx = optax.adam(lr)
    state = train.init_state(SMALL, tx, jax.random.PRNGKey(0), 512)
    step = train.make_train_step(SMALL, losses.LossWeights(laplacian=laplacian), tx)
    start = state
    history = []
    for _ in range(steps):
        state, metrics = step(state, batch)
        history.append(float(metrics["loss"]))
    return start, state, history


def test_repeated_steps_lower_the_loss(limb_batch):
    # Eigenvalues divided by their max, so E3 gets weight 1 (0.001 suits raw eigenvalues).
    _, _, history = _train(limb_batch, 60, 1e-4, 1.0)
    _, _, again = _train(limb_batch, 60, 1e-4, 1.0)
    assert history == again  # deterministic with a fixed seed and batch
    assert history[5] < history[0] and history[-1] < 0.1 * history[0]


def test_steps_through_the_regularised_layer_lower_the_loss(limb_batch):
    tx = optax.adam(1e-4)
    state = train.init_state(SMALL, tx, jax.random.PRNGKey(0), 512)
    step = train.make_train_step(SMALL, losses.LossWeights(laplacian=1.0), tx, "resolvent", 1.0)
    history = []
    for _ in range(30):
        state, metrics = step(state, limb_batch)
        history.append(float(metrics["loss"]))
    assert np.isfinite(history).all() and history[-1] < 0.5 * history[0], history[::10]


def test_a_supervised_loss_through_the_fmap_layer_fits_a_pairs_map(limb_pair):
    # The network and the lstsq fmap layer can express a pair's ground-truth map: GeomFmaps'
    # supervised loss ‖C12 − C12_gt‖² on one sample of the generated pair takes the map read
    # on the full meshes from 40.3 (untrained) to 5.5 in 200 Adam steps at 1e-3 (the k = 20
    # ground-truth map itself scores 2.3; measured 2026-12-17). The unsupervised loss has
    # minima far from the true map on a single pair (docs/LAB_NOTES.md, "The overfit test"),
    # so it is the supervised fit that is a fact here.
    s1, s2, gt = limb_pair
    k = 20
    shapes = limb_shapes(s1, s2, k)
    rng = np.random.default_rng(0)
    (x1, et1), (x2, et2) = (subsample(s, sample_points(rng, s, 512)) for s in shapes)
    xyz = jnp.asarray(np.stack([x1, x2]))
    et1, et2 = jnp.asarray(et1), jnp.asarray(et2)
    C_gt = jnp.asarray(shapes[1].evecs_trans[:k] @ shapes[0].evecs[gt, :k])
    model = P.PointNet2(SMALL)

    def C12(params):
        f = model.apply(params, xyz)
        return fmap.solve(et1 @ f[0], et2 @ f[1])

    def error(params):
        p2p = fmap.to_p2p(C12(params), jnp.asarray(shapes[0].evecs), jnp.asarray(shapes[1].evecs))
        return map_error(p2p, shapes[0].mesh, shapes[1].mesh, gt)

    tx = optax.adam(1e-3)
    loss = lambda p: losses.supervised(C12(p), C_gt)  # noqa: E731

    @jax.jit
    def step(params, opt):
        value, grads = jax.value_and_grad(loss)(params)
        updates, opt = tx.update(grads, opt, params)
        return optax.apply_updates(params, updates), opt, value

    params = model.init(jax.random.PRNGKey(0), xyz)
    untrained, start_loss = error(params), float(loss(params))
    opt = tx.init(params)
    for _ in range(200):
        params, opt, _ = step(params, opt)
    assert float(loss(params)) < 0.05 * start_loss
    assert error(params) < 0.25 * untrained, (untrained, error(params))


def _varying_gap(a, b):
    """‖a − b‖ relative to the spatially varying part of b (constant offsets removed)."""
    a, b = a - a.mean(0), b - b.mean(0)
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def test_inference_features_follow_the_input_order_and_do_not_depend_on_it(limb_pair):
    # The ball query keeps the first points of each ball in index order, so the plain
    # network's features depend on the vertex order; averaging over random orders (what
    # `learned_features` does) must give nearly the same rows however the input is ordered.
    xyz = limb_pair[0].mesh.vertices.astype(np.float32)
    params = P.PointNet2(SMALL).init(jax.random.PRNGKey(0), jnp.asarray(xyz[None]))
    q = np.random.default_rng(5).permutation(len(xyz))
    plain = np.asarray(P.features(SMALL, params, jnp.asarray(xyz)))
    plain_q = np.asarray(P.features(SMALL, params, jnp.asarray(xyz[q])))
    mean = np.asarray(P.learned_features(SMALL, params, xyz, orders=8, seed=2))
    mean_q = np.asarray(P.learned_features(SMALL, params, xyz[q], orders=8, seed=1))
    assert _varying_gap(plain_q, plain[q]) > 0.6  # order matters to the network itself
    assert _varying_gap(mean_q, mean[q]) < 0.45  # rows follow the input; order averaged out
    with pytest.raises(InputError, match="orders"):
        P.learned_features(SMALL, params, xyz, orders=0)


def test_surface_features_see_the_surface_rather_than_the_vertex_list():
    # One limb triangulated twice: near-uniformly, and 8x denser on one side than the other
    # (as an anisotropic remeshing). The untrained network's features at corresponding
    # points differ less when it sees points drawn by area than when it sees the vertices
    # (measured 0.39 against 0.57, 1000 points, 4 draws; 2026-12-17).
    from fmapjax.data import synthetic

    a, b = synthetic.limb(1500, seed=1), synthetic.limb(1500, seed=2, density=8.0)
    gt = synthetic.ground_truth_p2p(a, b)
    params = jax.jit(P.PointNet2(SMALL).init)(jax.random.PRNGKey(0), jnp.zeros((1, 512, 3)))
    by_vertex = [np.asarray(P.learned_features(SMALL, params, s.mesh.vertices, 4))
                 for s in (a, b)]
    by_area = [np.asarray(P.surface_features(SMALL, params, s.mesh.vertices, s.mesh.faces,
                                             1000, 4)) for s in (a, b)]
    assert by_area[1].shape == (b.mesh.n_vertices, SMALL.out_dim)
    vertex_gap = _varying_gap(by_vertex[1], by_vertex[0][gt])
    area_gap = _varying_gap(by_area[1], by_area[0][gt])
    assert area_gap < 0.8 * vertex_gap, (area_gap, vertex_gap)
    assert area_gap < 0.45, area_gap  # the bound a re-triangulation may move them by


def test_regularised_inference_solve_beats_lstsq(limb_pair):
    # Untrained features are nearly constant (a small varying part), so plain lstsq maps are
    # poor; the resolvent penalty of `match_features`'s default keeps C near-diagonal.
    from fmapjax import pipeline

    s1, s2, gt = limb_pair
    m1, m2 = M.normalise(s1.mesh), M.normalise(s2.mesh)
    sp1, sp2 = eigenpairs(m1, 20), eigenpairs(m2, 20)
    params = P.PointNet2(SMALL).init(jax.random.PRNGKey(0), jnp.zeros((1, 512, 3)))
    f1 = P.learned_features(SMALL, params, s1.mesh.vertices, orders=2)
    f2 = P.learned_features(SMALL, params, s2.mesh.vertices, orders=2)
    err = {}
    for mask in ("none", "resolvent"):
        _, p2p, _ = pipeline.match_features(f1, sp1, f2, sp2, 20, EvalConfig(mask=mask),
                                            refine=False)
        err[mask] = map_error(p2p, m1, m2, gt)
    A = fmap.project(jnp.asarray(sp1.evecs_trans, jnp.float32), f1, 20)
    B = fmap.project(jnp.asarray(sp2.evecs_trans, jnp.float32), f2, 20)
    np.testing.assert_allclose(pipeline.match_features(f1, sp1, f2, sp2, 20,
                                                       EvalConfig(mask="none"), False)[0],
                               fmap.solve(A, B), rtol=1e-4, atol=1e-4)
    assert err["resolvent"] < 0.4 * err["none"], err
