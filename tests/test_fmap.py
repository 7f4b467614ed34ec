import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads
from scipy.spatial import cKDTree

from fmapjax import evaluate, fmap, geodesics, losses, mesh as M, zoomout
from fmapjax.errors import InputError
from fmapjax.spectral import eigenpairs


@pytest.fixture(scope="module")
def pair(limb_pair):
    s1, s2, gt = limb_pair
    m1, m2 = M.normalise(s1.mesh), M.normalise(s2.mesh)
    sp1, sp2 = eigenpairs(m1, 60), eigenpairs(m2, 60)
    d1 = geodesics.distances(m1, np.arange(m1.n_vertices)).astype(np.float32)
    d2 = geodesics.distances(m2, np.arange(m2.n_vertices)).astype(np.float32)
    return dict(sp1=sp1, sp2=sp2, gt=gt, d1=d1, d2=d2, n2=m2.n_vertices, m1=m1, m2=m2)


def err(pair, p2p):
    return evaluate.geodesic_errors(p2p, pair["gt"], np.arange(pair["n2"]), pair["d1"], 1.0).mean()


def basis(pair, k):
    e1 = jnp.asarray(pair["sp1"].evecs[:, :k], jnp.float32)
    e2 = jnp.asarray(pair["sp2"].evecs[:, :k], jnp.float32)
    et2 = jnp.asarray(pair["sp2"].evecs_trans[:k], jnp.float32)
    return e1, e2, et2


def test_gt_roundtrip_near_floor(pair):
    e1, e2, et2 = basis(pair, 30)
    C = fmap.from_p2p(jnp.asarray(pair["gt"]), e1, et2)
    e = err(pair, fmap.to_p2p(C, e1, e2))
    assert e < 4.0  # the 30-dimensional floor on these shapes is ~2
    assert err(pair, np.random.default_rng(0).integers(0, len(e1), pair["n2"])) > 20


def test_lstsq_exact_on_exact_descriptors(rng):
    A = jnp.asarray(rng.normal(size=(20, 64)))
    C_true = jnp.asarray(rng.normal(size=(25, 20)))
    np.testing.assert_allclose(fmap.solve(A, C_true @ A), C_true, atol=1e-3)
    batched = jax.vmap(fmap.solve)(jnp.stack([A, 2 * A]), jnp.stack([C_true @ A, C_true @ (2 * A)]))
    np.testing.assert_allclose(batched[1], C_true, atol=1e-3)


def test_regularised_matches_dense_solve(rng):
    with jax.enable_x64(True):
        A = jnp.asarray(rng.normal(size=(6, 15)))
        B = jnp.asarray(rng.normal(size=(5, 15)))
        mask = fmap.resolvent_mask(jnp.linspace(0, 3, 6), jnp.linspace(0, 2.5, 5))
        C = fmap.solve_regularised(A, B, mask, 0.7)
        # Gradient of the objective vanishes at the minimiser.
        g = jax.grad(lambda C: ((C @ A - B) ** 2).sum() + 0.7 * (mask * C ** 2).sum())(C)
        assert float(jnp.abs(g).max()) < 1e-10
        # solve_quadratic with the same terms gives the same minimiser.
        np.testing.assert_allclose(fmap.solve_quadratic(A, B, mask, 0.7), C, atol=1e-10)


def test_solve_quadratic_operator_terms(rng):
    with jax.enable_x64(True):
        A = jnp.asarray(rng.normal(size=(4, 9)))
        B = jnp.asarray(rng.normal(size=(3, 9)))
        X = jnp.asarray(rng.normal(size=(2, 4, 4)))
        Y = jnp.asarray(rng.normal(size=(2, 3, 3)))
        C = fmap.solve_quadratic(A, B, None, 0.0, X, Y, 0.3)
        obj = lambda C: ((C @ A - B) ** 2).sum() + 0.3 * ((C @ X - Y @ C) ** 2).sum()  # noqa
        assert float(jnp.abs(jax.grad(obj)(C)).max()) < 1e-10


def test_p2p_matches_kdtree(rng):
    with jax.enable_x64(True):
        x = rng.normal(size=(3000, 30))
        y = rng.normal(size=(2500, 30))
        ours = np.asarray(fmap.nn_query(jnp.asarray(x), jnp.asarray(y), chunk=512))
    np.testing.assert_array_equal(ours, cKDTree(x).query(y)[1])
    # float32, the default: same neighbour except near-ties
    ours32 = np.asarray(fmap.to_p2p(jnp.eye(30), jnp.asarray(x, jnp.float32), jnp.asarray(y, jnp.float32)))
    assert (ours32 == cKDTree(x).query(y)[1]).mean() > 0.999


def test_nn_query_ties_take_the_lowest_index(rng):
    x = rng.normal(size=(50, 8)).astype(np.float32)
    x = np.concatenate([x, x])  # every row twice: each query has two nearest rows
    order = rng.permutation(100)
    got = np.asarray(fmap.nn_query(jnp.asarray(x), jnp.asarray(x[order]), chunk=7))
    np.testing.assert_array_equal(got, order % 50)


def test_zoomout_reduces_error(pair):
    e1, e2, et2 = basis(pair, 60)
    C_gt = fmap.from_p2p(jnp.asarray(pair["gt"]), e1[:, :20], et2[:20])
    noise = np.random.default_rng(1).normal(scale=0.25, size=(20, 20))
    C0 = C_gt + jnp.asarray(noise, jnp.float32)
    before = err(pair, fmap.to_p2p(C0, e1, e2))
    C, p2p = zoomout.zoomout(C0, e1, e2, et2, 60, 4)
    assert C.shape == (60, 60)
    assert err(pair, p2p) < 0.75 * before


def test_zoomout_legs_are_the_chained_refinements(pair):
    # Legs ((k1, s1), (k2, s2)): the map of ZoomOut in steps of s1 to k1, refined from
    # there in steps of s2 to k2; an int step is one leg to k_final.
    assert zoomout.sizes(30, 110, ((60, 2), (110, 10))) == (*range(32, 61, 2), 70, 80, 90, 100,
                                                            110)
    assert zoomout.sizes(30, 110, 5) == zoomout.sizes(30, 110, ((110, 5),)) == tuple(
        range(35, 111, 5))
    assert zoomout.sizes(30, 47, ((40, 4),)) == (34, 38, 40, 44, 47)  # the last step goes on
    assert zoomout.sizes(20, 20, 3) == ()
    for bad in (0, 2.0, True, (), ((40, 0),), ((40,),), "2"):
        with pytest.raises(InputError, match="ZoomOut step"):
            zoomout.sizes(20, 60, bad)
    e1, e2, et2 = basis(pair, 60)
    C0 = fmap.from_p2p(jnp.asarray(pair["gt"]), e1[:, :20], et2[:20])
    C0 = C0 + jnp.asarray(np.random.default_rng(1).normal(scale=0.25, size=(20, 20)), jnp.float32)
    C, p2p = zoomout.zoomout(C0, e1, e2, et2, 60, ((40, 2), (60, 5)))
    C_ref, p2p_ref = zoomout.zoomout(zoomout.zoomout(C0, e1, e2, et2, 40, 2)[0], e1, e2, et2,
                                     60, 5)
    np.testing.assert_array_equal(np.asarray(p2p), np.asarray(p2p_ref))
    np.testing.assert_allclose(np.asarray(C), np.asarray(C_ref), atol=1e-6)
    assert not np.array_equal(np.asarray(p2p), np.asarray(zoomout.zoomout(C0, e1, e2, et2, 60,
                                                                          5)[1]))


def test_zoomout_on_samples_is_zoomout_on_all_rows_when_sampling_all(pair):
    # Steps between spread samples, the last map over every vertex: with every vertex as
    # a sample (and its own mass) it is plain ZoomOut; with 600 of ~1500, within 15% of it
    # (measured 3.04 against 2.93).
    from fmapjax.pipeline import zoomout_samples

    e1, e2, et2 = basis(pair, 60)
    C0 = fmap.from_p2p(jnp.asarray(pair["gt"]), e1[:, :20], et2[:20])
    C0 = C0 + jnp.asarray(np.random.default_rng(1).normal(scale=0.25, size=(20, 20)), jnp.float32)
    C, p2p = zoomout.zoomout(C0, e1, e2, et2, 60, 4)
    every = (np.arange(len(e1)), np.arange(len(e2)), pair["sp2"].mass)
    C_all, p2p_all = zoomout.zoomout(C0, e1, e2, et2, 60, 4, every)
    np.testing.assert_array_equal(np.asarray(p2p_all), np.asarray(p2p))
    np.testing.assert_allclose(np.asarray(C_all), np.asarray(C), atol=1e-5)
    samples = zoomout_samples(pair["m1"], pair["m2"], 600)
    idx1, idx2, mass2 = samples
    assert len(idx1) == len(idx2) == 600 and len(set(idx2)) == 600
    assert abs(mass2.sum() - M.area(pair["m2"])) < 1e-9  # the samples' cells tile shape 2
    C_s, p2p_s = zoomout.zoomout(C0, e1, e2, et2, 60, 4, samples)
    assert C_s.shape == (60, 60) and p2p_s.shape == (pair["n2"],)
    full, sampled = err(pair, p2p), err(pair, p2p_s)
    assert sampled < 1.15 * full + 0.005, (sampled, full)
    assert sampled < 0.75 * err(pair, fmap.to_p2p(C0, e1, e2))
    assert zoomout_samples(pair["m1"], pair["m2"], 0) is None
    assert zoomout_samples(pair["m1"], pair["m2"], 5000) is None  # no mesh that large


def test_losses_zero_on_isometry_positive_on_random(pair, rng):
    e1, e2, et2 = basis(pair, 30)
    e1f, e2f, et1 = basis({"sp1": pair["sp2"], "sp2": pair["sp1"]}, 30)  # reverse direction
    ev1 = jnp.asarray(pair["sp1"].evals[:30]) / pair["sp1"].evals[29]
    ev2 = jnp.asarray(pair["sp2"].evals[:30]) / pair["sp1"].evals[29]
    # exact isometry: a shape to itself
    C_id = fmap.from_p2p(jnp.arange(len(e1)), e1, jnp.asarray(pair["sp1"].evecs_trans[:30]))
    _, t = losses.fmap_loss(C_id, C_id, ev1, ev1)
    assert float(t["bijectivity"]) < 1e-6 and float(t["orthogonality"]) < 1e-6
    assert float(t["laplacian"]) < 1e-6
    R = jnp.asarray(rng.normal(size=(30, 30)) / 5)
    _, tr = losses.fmap_loss(R, R.T, ev1, ev2)
    assert all(float(v) > 1.0 for v in tr.values())
    # the near-isometric GT map scores far below a random map
    C12 = fmap.from_p2p(jnp.asarray(pair["gt"]), e1, et2)
    L, _ = losses.fmap_loss(C12, C12.T, ev1, ev2)
    Lr, _ = losses.fmap_loss(R, R.T, ev1, ev2)
    assert float(L) < 0.2 * float(Lr)


def test_grads_of_solvers_and_losses(rng):
    with jax.enable_x64(True):
        A = jnp.asarray(rng.normal(size=(5, 12)))
        B = jnp.asarray(rng.normal(size=(5, 12)))
        ev = jnp.linspace(0, 1, 5)
        mask = fmap.laplacian_mask(ev, ev)
        check_grads(lambda A, B: fmap.solve(A, B), (A, B), order=1, modes=["rev"])
        check_grads(lambda A, B: fmap.solve_regularised(A, B, mask, 0.5), (A, B), order=1,
                    modes=["rev"])

        def loss(A, B):
            C12, C21 = fmap.solve(A, B), fmap.solve(B, A)
            return losses.fmap_loss(C12, C21, ev, ev)[0]

        check_grads(loss, (A, B), order=1, modes=["rev"])
        C = jnp.asarray(rng.normal(size=(5, 5)))
        check_grads(lambda C: losses.supervised(C, jnp.eye(5)), (C,), order=1)
        evecs = jnp.asarray(rng.normal(size=(8, 5)))
        D = jnp.abs(jnp.asarray(rng.normal(size=(8, 8))))
        check_grads(lambda C: losses.unsup_fmnet(C, evecs, evecs, D + D.T, D + D.T), (C,),
                    order=1, modes=["rev"])
        Bf = jnp.asarray(rng.normal(size=(7, 12)))
        check_grads(lambda A: losses.partial_loss(A[:3], Bf, jnp.linspace(0, 2, 7)), (A,),
                    order=1, modes=["rev"])


def test_implicit_solver_matches_closed_form(rng):
    with jax.enable_x64(True):
        A = jnp.asarray(rng.normal(size=(6, 20)))
        B = jnp.asarray(rng.normal(size=(6, 20)))
        ev1, ev2 = jnp.linspace(0, 1.5, 6), jnp.linspace(0, 1.4, 6)
        mask = fmap.laplacian_mask(ev1, ev2)

        @jax.jit
        def implicit(A, B):
            return fmap.solve_implicit(A, B, fmap.commutativity_energy, 0.5, ev1, ev2,
                                       tol=1e-12, maxiter=2000)

        closed = lambda A, B: fmap.solve_regularised(A, B, mask, 0.5)  # noqa: E731
        np.testing.assert_allclose(implicit(A, B), closed(A, B), rtol=1e-4, atol=1e-8)
        W = jnp.asarray(rng.normal(size=(6, 6)))
        gi = jax.grad(lambda A, B: (W * implicit(A, B)).sum(), argnums=(0, 1))(A, B)
        gc = jax.grad(lambda A, B: (W * closed(A, B)).sum(), argnums=(0, 1))(A, B)
        for a, b in zip(gi, gc):
            np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-8)
        # finite differences on the orthogonality-regularised solve
        f = jax.jit(lambda A: (W * fmap.solve_implicit(A, B, fmap.orthogonality_energy, 0.3,
                                                         tol=1e-12, maxiter=2000)).sum())
        g = jax.grad(f)(A)
        dA = jnp.asarray(rng.normal(size=A.shape))
        eps = 1e-5
        fd = (f(A + eps * dA) - f(A - eps * dA)) / (2 * eps)
        assert float(fd) == pytest.approx(float((g * dA).sum()), rel=1e-4)


def test_input_errors(rng):
    A = jnp.ones((30, 10))
    with pytest.raises(InputError, match="must share d"):
        fmap.solve(A, jnp.ones((30, 11)))
    with pytest.raises(InputError, match="NaN"):
        fmap.solve(A.at[0, 0].set(jnp.nan), jnp.ones((30, 10)))
    with pytest.raises(InputError, match="larger than the basis"):
        fmap.project(jnp.ones((20, 100)), jnp.ones((100, 4)), k=30)
    with pytest.raises(InputError, match="NaN"):
        fmap.project(jnp.ones((20, 100)), jnp.full((100, 4), jnp.nan))
    with pytest.raises(InputError, match="needs at least"):
        fmap.to_p2p(jnp.eye(30), jnp.ones((50, 20)), jnp.ones((40, 30)))
    with pytest.raises(InputError, match="larger than the bases"):
        zoomout.zoomout(jnp.eye(10), jnp.ones((50, 20)), jnp.ones((40, 20)), jnp.ones((20, 40)), 30)
    bad = jnp.eye(10).at[3, 3].set(jnp.nan)
    with pytest.raises(InputError, match="C12 contains NaN"):
        fmap.to_p2p(bad, jnp.ones((50, 20)), jnp.ones((40, 20)))
    with pytest.raises(InputError, match="C12 contains NaN"):
        zoomout.zoomout(bad, jnp.ones((50, 20)), jnp.ones((40, 20)), jnp.ones((20, 40)), 20)


def test_penalised_solve_is_scale_free_and_reduces_to_its_parts(rng):
    with jax.enable_x64(True):  # the facts, not float32 rounding
        A = jnp.asarray(rng.normal(size=(12, 40)))
        B = jnp.asarray(rng.normal(size=(10, 40)))
        ev1, ev2 = jnp.sort(jnp.asarray(rng.random(12))), jnp.sort(jnp.asarray(rng.random(10)))
        C = fmap.solve_penalised(A, B, ev1, ev2, "resolvent", 1.0)
        # alpha is relative to ‖A‖²: scaling the features leaves the map unchanged
        np.testing.assert_allclose(fmap.solve_penalised(7 * A, 7 * B, ev1, ev2), C, rtol=1e-9)
        np.testing.assert_allclose(
            C, fmap.solve_regularised(A, B, fmap.resolvent_mask(ev1, ev2), float((A ** 2).sum()) / 12),
            rtol=1e-9)
        np.testing.assert_allclose(fmap.solve_penalised(A, B, ev1, ev2, "none"), fmap.solve(A, B),
                                   rtol=1e-9)
        # the penalty pulls C towards zero where the mask is large, so it moves C off lstsq
        assert float(jnp.abs(C - fmap.solve(A, B)).max()) > 1e-3
        with pytest.raises(InputError, match="mask='cotan'"):
            fmap.solve_penalised(A, B, ev1, ev2, "cotan")


def test_bijective_steps_make_the_two_maps_agree_and_keep_accuracy(pair):
    """From ZoomOut's maps each way, started from noisy maps, the bijective steps make
    p2p_12 ∘ p2p_21 closer to the identity on shape 2 without losing accuracy."""
    k = 40
    e1, e2, et2 = basis(pair, k)
    et1 = jnp.asarray(pair["sp1"].evecs_trans[:k], jnp.float32)
    rng = np.random.default_rng(3)
    C_gt = fmap.from_p2p(jnp.asarray(pair["gt"]), e1[:, :15], et2[:15])
    p2p_21 = zoomout.zoomout(C_gt + jnp.asarray(rng.normal(scale=0.3, size=(15, 15)), jnp.float32),
                             e1, e2, et2, k, 5)[1]
    C_21 = C_gt.T + jnp.asarray(rng.normal(scale=0.3, size=(15, 15)), jnp.float32)
    p2p_12 = zoomout.zoomout(C_21, e2, e1, et1, k, 5)[1]
    d2 = pair["d2"]

    def round_trip(p21, p12):  # how far shape 2's vertices land from themselves
        return d2[np.arange(pair["n2"]), np.asarray(p12)[np.asarray(p21)]].mean()

    b21, b12 = zoomout.bijective(p2p_21, p2p_12, e1, e2, et1, et2, 5)
    assert b21.shape == p2p_21.shape and b12.shape == p2p_12.shape
    assert round_trip(b21, b12) < 0.5 * round_trip(p2p_21, p2p_12)  # 0.17 measured; 0.84 at weight 0
    assert err(pair, b21) < err(pair, p2p_21)  # 2.42 against 2.57
    with pytest.raises(InputError, match="one size"):
        zoomout.bijective(p2p_21, p2p_12, e1, e2[:, :10], et1, et2, 5)
    # between samples: with every vertex a sample (its own mass) it is one more step over
    # every vertex (the same maps measured); with 600 of ~1500 a round trip as short and a
    # map as good, within 15% (measured 0.0060 against 0.0058, 2.48 against 2.42)
    from fmapjax.pipeline import bijective_samples, zoomout_samples

    every = (np.arange(len(e1)), np.arange(len(e2)), pair["sp1"].mass, pair["sp2"].mass)
    s21, s12 = zoomout.bijective(p2p_21, p2p_12, e1, e2, et1, et2, 4, samples=every)
    assert (np.asarray(s21) == np.asarray(b21)).mean() > 0.99
    assert (np.asarray(s12) == np.asarray(b12)).mean() > 0.99
    samples = bijective_samples(zoomout_samples(pair["m1"], pair["m2"], 600),
                                zoomout_samples(pair["m2"], pair["m1"], 600))
    assert [len(a) for a in samples] == [600] * 4
    s21, s12 = zoomout.bijective(p2p_21, p2p_12, e1, e2, et1, et2, 5, samples=samples)
    assert s21.shape == p2p_21.shape and s12.shape == p2p_12.shape
    assert round_trip(s21, s12) < 1.15 * round_trip(b21, b12) + 0.01, (
        round_trip(s21, s12), round_trip(b21, b12))
    assert err(pair, s21) < 1.15 * err(pair, b21), (err(pair, s21), err(pair, b21))


def test_bucketed_maps_equal_the_unpadded_ones_and_share_one_program(rng, tmp_path):
    # Rows padded to `bucket` sizes: the same maps as the plain algorithm on the unpadded
    # arrays, a padded row never matched, and meshes of 1000 and 1003 vertices (one
    # bucket) share one kept ZoomOut program.
    from fmapjax import programs

    assert [fmap.bucket(n) for n in (5, 1000, 1003, 1024, 5000, 5002)] == [
        5, 1024, 1024, 1024, 5120, 5120]
    programs.keep_in(tmp_path)
    try:
        for n1, n2 in ((1000, 1003), (1003, 1000)):
            e1, e2 = rng.normal(size=(n1, 12)), rng.normal(size=(n2, 12))
            C = np.eye(8) + 0.1 * rng.normal(size=(8, 8))
            p2p = np.asarray(fmap.to_p2p(*(jnp.asarray(a, jnp.float32) for a in (C, e1, e2))))
            direct = cKDTree(e1[:, :8] @ C.T).query(e2[:, :8])[1]
            assert p2p.shape == (n2,) and p2p.max() < n1
            assert (p2p == direct).mean() > 0.999  # float32 near-ties
            et2 = (e2 / n2).T
            Cz, pz = zoomout.zoomout(*(jnp.asarray(a, jnp.float32) for a in (C, e1, e2, et2)),
                                     12, 2)
            ref = C
            for k in (10, 12):  # the plain algorithm, unpadded, in float64
                ref = et2[:k] @ e1[cKDTree(e1[:, :k - 2] @ ref.T).query(e2[:, :k - 2])[1], :k]
            q = cKDTree(e1 @ ref.T).query(e2)[1]
            assert pz.shape == (n2,) and (np.asarray(pz) == q).mean() > 0.99
            np.testing.assert_allclose(np.asarray(Cz), ref, atol=1e-3)
            F = rng.normal(size=(n2, 4))  # the projection is bucketed too, and exact
            np.testing.assert_allclose(fmap.project(jnp.asarray(et2, jnp.float32),
                                                    jnp.asarray(F, jnp.float32), 8),
                                       et2[:8] @ F, rtol=1e-4, atol=1e-6)
    finally:
        programs.keep_in(None)
    assert len(list(tmp_path.glob("_zoomout-*.bin"))) == 1
    assert len(list(tmp_path.glob("_project-*.bin"))) == 1


def test_bijective_steps_are_wired_into_the_learned_matcher(pair, rng):
    # eval.bijective_steps: match_features refines its ZoomOut map with the reverse map
    # solved from the same features, as zoomout.bijective does it by hand; 0 leaves it.
    from fmapjax import pipeline
    from fmapjax.config import EvalConfig

    sp1, sp2 = pair["sp1"], pair["sp2"]
    mix = rng.normal(size=(20, 16))
    f1 = jnp.asarray(sp1.evecs[:, :20] @ mix, jnp.float32)
    f2 = jnp.asarray(sp2.evecs[:, :20] @ mix, jnp.float32)
    plain = EvalConfig(zoomout_k=40)
    _, _, p2p_zo = pipeline.match_features(f1, sp1, f2, sp2, 20, plain)
    _, _, bij = pipeline.match_features(f1, sp1, f2, sp2, 20, EvalConfig(zoomout_k=40,
                                                                         bijective_steps=3))
    A = fmap.project(jnp.asarray(sp1.evecs_trans), f1, 20)
    B = fmap.project(jnp.asarray(sp2.evecs_trans), f2, 20)
    p2p_12_zo = pipeline.match_projections(B, sp2, A, sp1, plain, 40)[2]
    e1, e2, et2 = basis(pair, 40)
    et1 = jnp.asarray(sp1.evecs_trans[:40], jnp.float32)
    by_hand = zoomout.bijective(p2p_zo, p2p_12_zo, e1, e2, et1, et2, 3)[0]
    np.testing.assert_array_equal(bij, np.asarray(by_hand))
    assert (bij != p2p_zo).mean() > 0.01  # the steps ran and moved the map
