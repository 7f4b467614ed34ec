import numpy as np
import pytest

from fmapjax import mesh as M
from fmapjax.data import synthetic
from fmapjax.errors import MeshError

TRI = "OFF\n4 2 0\n0 0 0\n1 0 0\n0 1 0\n1 1 0\n3 0 1 2\n3 1 3 2\n"


def write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize("suffix", [".off", ".obj", ".ply"])
def test_roundtrip_formats(tmp_path, suffix):
    s = synthetic.sphere(300, seed=3).mesh
    p = tmp_path / f"s{suffix}"
    M.write_mesh(p, s)
    back = M.read_mesh(p)
    np.testing.assert_allclose(back.vertices, s.vertices, atol=1e-6)
    np.testing.assert_array_equal(back.faces, s.faces)


def test_missing_file(tmp_path):
    with pytest.raises(MeshError, match="nope.off: no such file"):
        M.read_mesh(tmp_path / "nope.off")


def test_empty_file(tmp_path):
    with pytest.raises(MeshError, match="empty.off: empty file"):
        M.read_mesh(write(tmp_path, "empty.off", ""))


def test_unreadable_file(tmp_path):
    with pytest.raises(MeshError, match="garbage.off: unreadable"):
        M.read_mesh(write(tmp_path, "garbage.off", "hello world\n"))


def test_unsupported_suffix(tmp_path):
    with pytest.raises(MeshError, match="unsupported format"):
        M.read_mesh(write(tmp_path, "m.stl", "solid"))


def test_point_cloud_rejected(tmp_path):
    with pytest.raises(MeshError, match="pc.off: the file has no faces; point clouds"):
        M.read_mesh(write(tmp_path, "pc.off", "OFF\n3 0 0\n0 0 0\n1 0 0\n0 1 0\n"))


def test_nonfinite(tmp_path):
    with pytest.raises(MeshError, match="nan.off: 1 vertices have non-finite"):
        M.read_mesh(write(tmp_path, "nan.off", TRI.replace("1 1 0", "nan 1 0")))


def test_index_out_of_range(tmp_path):
    with pytest.raises(MeshError, match="oor.off: 1 faces index vertices outside 0..3"):
        M.read_mesh(write(tmp_path, "oor.off", TRI.replace("3 1 3 2", "3 1 9 2")))


def test_degenerate_face(tmp_path):
    bad = TRI.replace("4 2 0", "5 3 0") .replace("1 1 0\n", "1 1 0\n2 0 0\n") + "3 0 1 4\n"
    with pytest.raises(MeshError, match="deg.off: 1 degenerate .zero-area. faces, the first is face 2"):
        M.read_mesh(write(tmp_path, "deg.off", bad))


def test_unreferenced_vertices_dropped_with_index_map(tmp_path):
    text = "OFF\n5 2 0\n9 9 9\n0 0 0\n1 0 0\n0 1 0\n1 1 0\n3 1 2 3\n3 2 4 3\n"
    m = M.read_mesh(write(tmp_path, "unref.off", text))
    assert m.n_vertices == 4
    np.testing.assert_array_equal(m.kept, [1, 2, 3, 4])
    np.testing.assert_array_equal(m.faces, [[0, 1, 2], [1, 3, 2]])


def test_largest_component_keeps_the_largest_area_and_maps_rows_to_the_file(tmp_path):
    # file rows: 0 unreferenced, 1-4 a small square (more vertices), 5-7 a large triangle
    text = ("OFF\n8 3 0\n9 9 9\n0 0 0\n0.1 0 0\n0 0.1 0\n0.1 0.1 0\n"
            "5 0 0\n7 0 0\n5 2 0\n3 1 2 3\n3 2 4 3\n3 5 6 7\n")
    m = M.read_mesh(write(tmp_path, "two.off", text))
    assert M.components(m).tolist() == [0, 0, 0, 0, 1, 1, 1]
    part, count = M.largest_component(m)
    assert count == 2 and part.name == m.name
    np.testing.assert_array_equal(part.kept, [5, 6, 7])  # rows of the file
    np.testing.assert_array_equal(part.vertices, m.vertices[4:])
    np.testing.assert_array_equal(part.faces, [[0, 1, 2]])
    whole = M.read_mesh(write(tmp_path, "one.off", TRI))
    assert M.largest_component(whole) == (whole, 1)


def test_weld_merges_a_triangle_soup_back_into_the_mesh(tmp_path):
    m = M.read_mesh(write(tmp_path, "tri.off", TRI))
    soup = M.validate(m.vertices[m.faces].reshape(-1, 3), np.arange(6).reshape(2, 3))
    assert M.components(soup).max() == 1  # two pieces as stored
    welded, merged = M.weld(soup)
    assert merged == 2 and M.components(welded).max() == 0
    np.testing.assert_array_equal(welded.kept, [0, 1, 2, 4])  # first row of each position
    np.testing.assert_array_equal(welded.vertices, soup.vertices[[0, 1, 2, 4]])
    np.testing.assert_array_equal(welded.vertices[welded.faces], soup.vertices[soup.faces])
    assert M.weld(m) == (m, 0)


def test_nonmanifold_edge_warns(tmp_path):
    text = ("OFF\n5 3 0\n0 0 0\n1 0 0\n0 1 0\n0 -1 0\n0 0 1\n"
            "3 0 1 2\n3 1 0 3\n3 0 1 4\n")
    with pytest.warns(UserWarning, match="1 non-manifold edges"):
        M.read_mesh(write(tmp_path, "nm.off", text))


def test_normalisation_and_rotation():
    s = synthetic.limb(800, angle=30.0, seed=4).mesh
    n = M.normalise(s)
    assert M.area(n) == pytest.approx(1.0, rel=1e-12)
    np.testing.assert_allclose(M.centroid(n), 0.0, atol=1e-12)
    R = M.rotation_matrix("y", 90.0)
    np.testing.assert_allclose(R @ [1.0, 0, 0], [0, 0, -1.0], atol=1e-12)
    r = M.rotate(n, R)
    assert M.area(r) == pytest.approx(1.0, rel=1e-12)
    Q = M.random_rotation(np.random.default_rng(1))
    np.testing.assert_allclose(Q @ Q.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(Q) == pytest.approx(1.0)


def test_atomic_writes_leave_an_ordinary_file_and_nothing_behind_on_failure(tmp_path):
    import os

    from fmapjax.files import atomic_write, atomic_write_text

    path = tmp_path / "sub" / "out.txt"
    atomic_write_text(path, "one")
    atomic_write_text(path, "two")
    assert path.read_text() == "two"
    mask = os.umask(0)
    os.umask(mask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~mask  # as open() would make it

    def fail(f):
        f.write(b"half")
        raise RuntimeError("killed")

    with pytest.raises(RuntimeError):
        atomic_write(path, fail)
    assert path.read_text() == "two" and sorted(p.name for p in path.parent.iterdir()) == ["out.txt"]


def test_surface_samples_lie_on_the_triangles_in_proportion_to_their_areas():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [10, 0, 0], [13, 0, 0], [10, 3, 0.0]])
    f = np.array([[0, 1, 2], [3, 4, 5]])  # areas 0.5 and 4.5
    x = M.sample_surface(v, f, 20000, np.random.default_rng(0))
    small = x[:, 0] < 5
    assert abs(small.mean() - 0.1) < 0.01
    assert np.allclose(x[:, 2], 0) and (x[small].sum(1) <= 1 + 1e-12).all()  # inside
    big = x[~small] - [10, 0, 0]
    assert (big >= -1e-12).all() and (big[:, :2].sum(1) <= 3 + 1e-12).all()
    np.testing.assert_allclose(x[small][:, :2].mean(0), [1 / 3, 1 / 3], atol=0.02)  # uniform


def test_spread_samples_are_kept_for_turned_copies_and_not_for_a_folded_one(monkeypatch):
    s = M.normalise(synthetic.limb(1500, angle=20.0, seed=3).mesh)
    M._SPREAD.clear()
    idx, owner = M.spread_samples(s, 300)
    sampled = []
    fps = M.farthest_vertices
    monkeypatch.setattr(M, "farthest_vertices", lambda *a: sampled.append(a) or fps(*a))
    # a turned, mirrored, scaled copy reads the kept samples: what it would compute itself
    Q = M.random_rotation(np.random.default_rng(5)) @ np.diag([1.0, -1.0, 1.0])
    copy = s.replace(vertices=3.7 * s.vertices @ Q.T)
    idx2, owner2 = M.spread_samples(copy, 300)
    # fewer samples are the first of more: greedy, so nothing is computed again
    small, _ = M.spread_samples(copy, 120)
    assert sampled == [] and len(M._SPREAD) == 1
    np.testing.assert_array_equal(idx2, fps(copy, 300))
    np.testing.assert_array_equal(owner2, owner)
    np.testing.assert_array_equal(small, idx[:120])
    assert not idx.flags.writeable
    # a plane folded along one of its grid lines keeps every edge length: a new key
    g = np.stack(np.meshgrid(np.arange(20.0), np.arange(20.0), indexing="ij"), -1).reshape(-1, 2)
    quads = np.array([[i * 20 + j, i * 20 + j + 1, (i + 1) * 20 + j + 1, (i + 1) * 20 + j]
                      for i in range(19) for j in range(19)])
    faces = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    flat = M.Mesh(np.column_stack([g, np.zeros(len(g))]), faces, "plane")
    x, y = flat.vertices[:, 0], flat.vertices[:, 1]
    folded = flat.replace(vertices=np.column_stack([np.minimum(x, 10.0), y,
                                                    np.maximum(x - 10.0, 0.0)]))
    M.spread_samples(flat, 50)
    np.testing.assert_array_equal(M.spread_samples(folded, 50)[0], fps(folded, 50))
    assert len(sampled) == 2 and len(M._SPREAD) == 3
    assert not np.array_equal(fps(flat, 50), fps(folded, 50))
