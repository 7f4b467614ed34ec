import numpy as np

from fmapjax import mesh as M
from fmapjax.data import synthetic


def test_ground_truth_coincides_in_rest_pose():
    a = synthetic.limb(1500, angle=0.0, seed=1)
    b = synthetic.limb(1700, angle=0.0, seed=2)
    assert a.mesh.n_faces != b.mesh.n_faces or not np.array_equal(a.mesh.faces, b.mesh.faces)
    p2p_ba = synthetic.ground_truth_p2p(a, b)
    gap = np.linalg.norm(a.mesh.vertices[p2p_ba] - b.mesh.vertices, axis=1)
    edge = np.sqrt(M.area(a.mesh) / a.mesh.n_vertices)
    assert np.median(gap) < edge and np.quantile(gap, 0.99) < 3 * edge


def test_bending_is_near_isometric():
    rest = synthetic.limb(1500, angle=0.0, seed=1).mesh
    bent = synthetic.limb(1500, angle=60.0, seed=1).mesh
    np.testing.assert_array_equal(rest.faces, bent.faces)
    assert abs(M.area(bent) / M.area(rest) - 1) < 0.03
    assert np.abs(bent.vertices - rest.vertices).max() > 0.2


def test_partial_map_into_full():
    full = synthetic.limb(1500, angle=30.0, seed=3)
    part = synthetic.cut(full)
    assert 0.4 * full.mesh.n_vertices < part.mesh.n_vertices < full.mesh.n_vertices
    np.testing.assert_array_equal(part.mesh.vertices, full.mesh.vertices[part.mesh.kept])
