import numpy as np
import pytest

from fmapjax import geodesics, mesh as M, spectral
from fmapjax.data import synthetic


@pytest.fixture(scope="module")
def sphere5k():
    return synthetic.sphere(5000, seed=0)


def test_sphere_area(sphere5k):
    assert M.area(sphere5k.mesh) == pytest.approx(4 * np.pi, rel=5e-3)


def test_sphere_spectrum(sphere5k):
    spec = spectral.eigenpairs(sphere5k.mesh, 17)
    expected = np.array([l * (l + 1) for l in range(1, 5) for _ in range(2 * l + 1)])[:16]
    assert abs(spec.evals[0]) < 1e-6
    np.testing.assert_allclose(spec.evals[1:17], expected, rtol=0.02)
    gram = spec.evecs.T @ (spec.mass[:, None] * spec.evecs)
    np.testing.assert_allclose(gram, np.eye(17), atol=1e-6)
    np.testing.assert_allclose(spec.evecs_trans @ spec.evecs, np.eye(17), atol=1e-6)


def test_laplacian_properties():
    m = synthetic.limb(600, angle=20.0, seed=5).mesh
    L, mass = spectral.laplacian(m)
    assert abs(L - L.T).max() < 1e-12
    np.testing.assert_allclose(np.asarray(L.sum(1)).ravel(), 0.0, atol=1e-9)
    x = np.random.default_rng(0).normal(size=(m.n_vertices, 5))
    assert (np.einsum("ni,ni->i", x, L @ x) >= -1e-9).all()
    assert mass.sum() == pytest.approx(M.area(m), rel=1e-10)
    assert (mass > 0).all()


def test_cache_hit_miss_upgrade_corruption(tmp_path):
    m = synthetic.sphere(800, seed=2).mesh
    path_dir = tmp_path / "spectra"
    s10 = spectral.cached_eigenpairs(m, 10, tmp_path)
    files = list(path_dir.glob("*.npz"))
    assert len(files) == 1 and s10.evecs.dtype == np.float32
    mtime = files[0].stat().st_mtime_ns
    s6 = spectral.cached_eigenpairs(m, 6, tmp_path)  # hit: truncated, file untouched
    assert files[0].stat().st_mtime_ns == mtime
    np.testing.assert_array_equal(s6.evals, s10.evals[:6])
    s20 = spectral.cached_eigenpairs(m, 20, tmp_path)  # upgrade: recomputed
    assert s20.k == 20 and np.load(files[0])["evals"].shape == (20,)
    np.testing.assert_allclose(s20.evals[:10], s10.evals, rtol=1e-4, atol=1e-4)
    files[0].write_bytes(files[0].read_bytes()[:200])  # truncate
    spectral.clear_memo()  # else the copy in memory answers and the file is never read
    again = spectral.cached_eigenpairs(m, 20, tmp_path)
    np.testing.assert_allclose(again.evals, s20.evals, rtol=1e-5)
    assert np.load(files[0])["evals"].shape == (20,)
    other = spectral.cached_eigenpairs(synthetic.sphere(800, seed=3).mesh, 5, tmp_path)
    assert len(list(path_dir.glob("*.npz"))) == 2 and other.k == 5


def test_library_calls_cache_only_where_told(tmp_path, monkeypatch):
    monkeypatch.setenv("FMAPJAX_CACHE", str(tmp_path / "default"))
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    m = synthetic.sphere(300, seed=5).mesh
    spec = spectral.cached_eigenpairs(m, 5)
    assert spec.k == 5 and spec.evecs.dtype == np.float32
    assert not list(tmp_path.rglob("*.np*"))  # nothing written anywhere


def test_geodesics_on_sphere():
    s = synthetic.sphere(3000, seed=1)
    src = np.array([0, 7, 100])
    exact = geodesics.distances(s.mesh, src, "exact")
    dijk = geodesics.distances(s.mesh, src, "dijkstra")
    great = np.arccos(np.clip(s.mesh.vertices[src] @ s.mesh.vertices.T, -1, 1))
    far = great > 0.2
    assert np.max(np.abs(exact - great)[far] / great[far]) < 0.01
    assert (dijk >= exact - 1e-9).all()  # graph paths never undercut surface geodesics
    rel = (dijk - great)[far] / great[far]
    assert 0.0 < np.median(rel) < 0.12


def test_distance_matrix_cached(tmp_path, monkeypatch):
    m = synthetic.sphere(400, seed=4).mesh
    d = np.array(geodesics.distance_matrix(m, cache_dir=tmp_path))
    assert d.shape == (400, 400)
    np.testing.assert_allclose(d, d.T, atol=1e-5)
    np.testing.assert_allclose(d[5], geodesics.distances(m, [5])[0], rtol=1e-6)
    np.testing.assert_array_equal(geodesics.distance_matrix(m), d)  # no cache: same matrix
    (cached,) = (tmp_path / "geodesics").glob("*.npy")
    real = geodesics.distances

    def refuse(*a, **k):
        raise AssertionError("recomputed a cached matrix")

    monkeypatch.setattr(geodesics, "distances", refuse)
    np.testing.assert_array_equal(geodesics.distance_matrix(m, cache_dir=tmp_path), d)  # a hit
    cached.write_bytes(cached.read_bytes()[:1000])  # truncated by a killed run: recomputed
    monkeypatch.setattr(geodesics, "distances", real)
    np.testing.assert_array_equal(geodesics.distance_matrix(m, cache_dir=tmp_path), d)
    assert [p.name for p in (tmp_path / "geodesics").iterdir()] == [cached.name]


def test_tiny_meshes_dense_solve_and_too_few_vertices_for_k():
    from fmapjax.errors import InputError

    tiny = synthetic.sphere(40).mesh.replace(name="tiny.off")
    with pytest.raises(InputError, match=r"tiny.off: 40 vertices, too few for 128 eigenpairs"):
        spectral.eigenpairs(tiny, 128)
    lanczos, dense = spectral.eigenpairs(tiny, 37), spectral.eigenpairs(tiny, 39)  # k ≥ n − 1
    np.testing.assert_allclose(dense.evals[:37], lanczos.evals, rtol=1e-9, atol=1e-9)
    gram = dense.evecs.T @ (dense.mass[:, None] * dense.evecs)  # M-orthonormal
    np.testing.assert_allclose(gram, np.eye(39), atol=1e-9)


def test_a_turned_or_shifted_copy_is_decomposed_once(monkeypatch):
    # The matcher tries many frames of one shape: its spectrum must not be solved again.
    m = synthetic.limb(700, seed=4).mesh
    moved = M.rotate(m, M.rotation_matrix("y", 73.0)).replace(
        vertices=M.rotate(m, M.rotation_matrix("y", 73.0)).vertices + [0.3, -2.0, 5.0])
    assert spectral.mesh_key(moved) == spectral.mesh_key(m)
    assert spectral.mesh_key(M.scale_to_area(m, 2.0)) != spectral.mesh_key(m)
    bent = synthetic.limb(700, angle=30.0, seed=4).mesh  # same faces, other lengths
    assert spectral.mesh_key(bent) != spectral.mesh_key(m)
    spectral.clear_memo()
    first = spectral.cached_eigenpairs(m, 12)
    calls = []
    monkeypatch.setattr(spectral, "eigenpairs", lambda *a: calls.append(a))
    again = spectral.cached_eigenpairs(moved, 8)
    assert not calls and again.evecs.base is not None  # a view of the memo, not a solve
    np.testing.assert_array_equal(again.evecs, first.evecs[:, :8])
    with pytest.raises(ValueError):  # read-only: a caller cannot alter the memo
        again.evecs[0, 0] = 1.0


def test_a_shape_prepared_in_any_frame_reuses_the_spectrum_of_the_mesh_as_given(
        data_root, monkeypatch):
    # FAUST_r tr_reg_090 turned into its automatic frame: the turn's rounding moves 2 of
    # its 15,000 edge lengths across a step of `mesh_key`, so keying the turned mesh
    # decomposed it a second time in every `fmapjax match` (found 2026-12-17).
    from fmapjax import align
    from fmapjax.config import DataConfig
    from fmapjax.data import datasets, prepare

    mesh = datasets.load_shape("FAUST_r", "tr_reg_090", data_root)
    a = align.geometric_rotation(mesh)
    assert spectral.mesh_key(M.normalise(align.apply(mesh, a))) != spectral.mesh_key(
        M.normalise(mesh))
    spectral.clear_memo()
    first = spectral.cached_eigenpairs(M.normalise(mesh), 12)
    calls = []
    monkeypatch.setattr(spectral, "eigenpairs", lambda *a: calls.append(a))
    shape = prepare.prepare_shape("x", mesh, a, DataConfig(k=12))
    assert not calls
    np.testing.assert_array_equal(shape.evecs, first.evecs)
