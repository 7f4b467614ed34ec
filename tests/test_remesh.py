"""Re-triangulations (`fmapjax.remesh`): the same surface, another vertex list."""
import numpy as np
import pytest

from fmapjax import mesh as M, remesh
from fmapjax.data import synthetic
from fmapjax.errors import InputError


@pytest.fixture(scope="module")
def limb():
    return synthetic.limb(1200, seed=3).mesh


def closed_manifold(mesh) -> bool:
    """Every undirected edge in exactly two faces, once in each direction."""
    e = M.edges(mesh.faces)
    directed = e[:, 0] * mesh.n_vertices + e[:, 1]
    reverse = e[:, 1] * mesh.n_vertices + e[:, 0]
    return len(np.unique(directed)) == len(directed) and np.isin(reverse, directed).all()


def test_refine_splits_the_selected_side_and_closes_without_t_junctions(limb):
    assert closed_manifold(limb)
    side = limb.vertices[limb.faces].mean(1)[:, 0] > 0
    fine = remesh.refine(limb, side)
    assert closed_manifold(fine)  # a T-junction would leave a boundary edge
    np.testing.assert_array_equal(fine.vertices[:limb.n_vertices], limb.vertices)
    # midpoints lie on the flat triangles: the area does not change
    assert M.area(fine) == pytest.approx(M.area(limb), rel=1e-12)
    # each selected face became four of a quarter of its area (more with the closure)
    assert len(fine.faces) >= len(limb.faces) + 3 * side.sum()
    assert remesh.density_ratio(fine) > 2.5 > 1.2 > remesh.density_ratio(limb)
    twice = remesh.refine(fine, fine.vertices[fine.faces].mean(1)[:, 0] > 0)
    assert closed_manifold(twice) and remesh.density_ratio(twice) > 2 * remesh.density_ratio(fine)


def test_flip_edges_changes_connectivity_only(limb):
    flipped = remesh.flip_edges(limb, 0.3, np.random.default_rng(0))
    assert closed_manifold(flipped) and len(flipped.faces) == len(limb.faces)
    np.testing.assert_array_equal(flipped.vertices, limb.vertices)
    old = {tuple(sorted(f)) for f in limb.faces.tolist()}
    changed = np.mean([tuple(sorted(f)) not in old for f in flipped.faces.tolist()])
    assert 0.2 < changed < 0.7, changed  # a good share flipped, some refused
    # every new face faces outwards like the surface around it: no fold
    n_old = np.cross(*(limb.vertices[limb.faces[:, i]] - limb.vertices[limb.faces[:, 0]]
                       for i in (1, 2)))
    n_new = np.cross(*(flipped.vertices[flipped.faces[:, i]]
                       - flipped.vertices[flipped.faces[:, 0]] for i in (1, 2)))
    outward_old = (n_old * limb.vertices[limb.faces].mean(1)).sum(1) > 0
    outward_new = (n_new * flipped.vertices[flipped.faces].mean(1)).sum(1) > 0
    assert outward_new.mean() == pytest.approx(outward_old.mean(), abs=0.01)
    assert abs(M.area(flipped) / M.area(limb) - 1) < 0.05
    with pytest.raises(InputError, match="fraction"):
        remesh.flip_edges(limb, 1.5, np.random.default_rng(0))


def test_jitter_moves_vertices_by_the_stated_share_of_an_edge(limb):
    noisy = remesh.jitter(limb, 0.1, np.random.default_rng(1))
    step = np.linalg.norm(noisy.vertices - limb.vertices, axis=1)
    # 3-D Gaussian of sd 0.1 h per axis: mean length 0.1 h sqrt(8 / pi)
    expected = 0.1 * remesh.mean_edge_length(limb) * np.sqrt(8 / np.pi)
    assert step.mean() == pytest.approx(expected, rel=0.05)
    np.testing.assert_array_equal(noisy.faces, limb.faces)


def test_nearest_vertices_reads_points_back_on_a_copy(limb):
    fine = remesh.refine(limb, np.ones(len(limb.faces), bool))
    rows = remesh.nearest_vertices(limb.vertices, fine.vertices)
    np.testing.assert_array_equal(rows, np.arange(limb.n_vertices))  # originals kept their rows


def test_manifold_drops_the_faces_at_a_shared_edge(limb):
    a, b = limb.faces[0, :2]
    fin = M.validate(np.concatenate([limb.vertices, [limb.vertices[a] * 1.3]]),
                     np.concatenate([limb.faces, [[b, a, limb.n_vertices]]]))
    assert M.nonmanifold_edge_count(fin.faces) == 1
    fixed = remesh.manifold(fin)
    assert M.nonmanifold_edge_count(fixed.faces) == 0
    assert len(fixed.faces) == len(limb.faces) - 2  # the edge's three faces, less the fin's
    assert fixed.n_vertices == limb.n_vertices  # the fin's tip went with it
    assert remesh.manifold(limb) is limb


@pytest.mark.parametrize("decimation", ["libigl", "fails"])
def test_anisotropic_is_dense_on_one_side_even_where_decimation_fails(limb, decimation,
                                                                     monkeypatch):
    # libigl's decimation returns empty arrays on 4 of SCAPE_a's shapes; the coarse mesh
    # then comes from the isotropic remesher
    import igl

    if decimation == "fails":
        pytest.importorskip("gpytoolbox")
        monkeypatch.setattr(igl, "decimate", lambda V, F, n: (np.zeros((0, 3)),
                                                              np.zeros((0, 3), int), None, None))
    out = remesh.anisotropic(limb, 800, axis=0, times=2)
    # 16x denser above the median x (4**2); the surface kept, to the chords of a coarse
    # copy of a thin limb (3.3% of its area lost at 400 vertices)
    assert remesh.density_ratio(out, axis=0) > 8
    assert abs(M.area(out) / M.area(limb) - 1) < 0.05
    assert closed_manifold(out) == closed_manifold(limb)
