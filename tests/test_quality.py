"""Intrinsic scores of point maps and the chooser between candidate maps."""
import numpy as np
from scipy.spatial import cKDTree

from fmapjax import mesh as M, quality
from fmapjax.data import synthetic


def test_a_left_right_flip_is_an_isometry_that_reverses_orientation_and_is_not_chosen():
    # A sphere and its mirror map x -> -x: both the identity and the mirror are isometries,
    # so distortion cannot tell them apart; orientation does, and the chooser keeps the
    # identity even when the flipped candidate is named first (ties go to the first).
    s = M.normalise(synthetic.sphere(1500, seed=4).mesh)
    same = np.arange(s.n_vertices)
    mirror = cKDTree(s.vertices).query(s.vertices * [-1.0, 1.0, 1.0])[1]
    assert quality.orientation_share(same, s, s) == 1.0
    assert quality.orientation_share(mirror, s, s) < 0.05
    d_same, d_mirror = (quality.geodesic_distortion(p, s, s) for p in (same, mirror))
    assert d_same == 0.0 and d_mirror < 0.05
    scores = {n: quality.score(p, s, s) for n, p in (("flipped", mirror), ("right", same))}
    chosen = quality.choose(scores)
    assert chosen == "right" and not scores["flipped"].keeps_orientation


def test_distortion_sees_a_map_that_is_right_on_one_part_only(limb_pair):
    s1, s2, gt = limb_pair
    m1, m2 = M.normalise(s1.mesh), M.normalise(s2.mesh)
    good = quality.geodesic_distortion(gt, m1, m2)
    half = gt.copy()
    lower = m2.vertices[:, 1] < np.median(m2.vertices[:, 1])
    half[lower] = gt[lower][::-1]  # the lower half of the limb scrambled among itself
    bad = quality.geodesic_distortion(half, m1, m2)
    # measured 0.073 (two triangulations' Dijkstra metrics differ) and 0.261
    assert good < 0.1 and bad > 3 * good, (good, bad)
    assert quality.orientation_share(gt, m1, m2) > 0.95  # the true map keeps orientation
    chosen = quality.choose({n: quality.score(p, m1, m2) for n, p in (("half", half), ("true", gt))})
    assert chosen == "true"


def test_distortion_of_a_shape_in_pieces_counts_pairs_within_a_piece_only():
    # A partial scan split by holes: two spheres far apart, matched into one whole sphere.
    # Pairs across the pieces have no path on the scan and must not count (they would make
    # the mean infinite); within each piece the identity is an isometry.
    s = M.normalise(synthetic.sphere(800, seed=1).mesh)
    far = s.vertices + [10.0, 0.0, 0.0]
    two = M.Mesh(vertices=np.vstack([s.vertices, far]),
                 faces=np.vstack([s.faces, s.faces + s.n_vertices]), name="two pieces")
    each_to_itself = np.concatenate([np.arange(s.n_vertices)] * 2)
    d = quality.geodesic_distortion(each_to_itself, s, two)
    assert np.isfinite(d) and d < 1e-12
    shifted = np.concatenate([np.arange(s.n_vertices),
                              np.random.default_rng(0).permutation(s.n_vertices)])
    assert quality.geodesic_distortion(shifted, s, two) > 0.05


def test_orthogonality_is_zero_for_the_true_map_and_grows_when_a_map_piles_up_area(limb_pair):
    # The limb's true map between two triangulations moves no area: its functional map in
    # the first 20 eigenfunctions is near orthogonal. Sending the lower half of TGT onto the
    # upper half of SRC (each lower vertex to the true image of an upper one) piles the
    # area of the whole limb onto half of it, and the residual grows by far; the chooser
    # by orthogonality keeps the true map, named second.
    from fmapjax.spectral import eigenpairs

    s1, s2, gt = limb_pair
    m1, m2 = M.normalise(s1.mesh), M.normalise(s2.mesh)
    e1, e2 = eigenpairs(m1, 20), eigenpairs(m2, 20)
    assert quality.fmap_orthogonality(np.arange(m1.n_vertices), e1.evecs, e1.evecs_trans) < 1e-9
    good = quality.fmap_orthogonality(gt, e1.evecs, e2.evecs_trans)
    y = m2.vertices[:, 1]
    lower, upper = np.flatnonzero(y < np.median(y)), np.flatnonzero(y >= np.median(y))
    piled = gt.copy()
    piled[lower] = gt[upper[cKDTree(y[upper, None]).query(2 * np.median(y) - y[lower, None])[1]]]
    bad = quality.fmap_orthogonality(piled, e1.evecs, e2.evecs_trans)
    assert good < 0.1 and bad > 5 * good, (good, bad)  # measured 0.074 and 0.504
    scores = {n: quality.Score(1.0, 0.1, quality.fmap_orthogonality(p, e1.evecs, e2.evecs_trans))
              for n, p in (("piled", piled), ("true", gt))}
    assert quality.choose(scores, by="orthogonality") == "true"


def test_rigid_residual_is_zero_for_a_rigid_motion_in_any_frame_and_grows_with_a_wrong_map(
        limb_pair):
    # A limb turned and moved, matched to itself by the identity: rigid, residual 0 either
    # way. Its true map to the bent limb (another triangulation) bends it: more. The same
    # vertices sent to a scrambled set of images: far more.
    s1, s2, gt = limb_pair
    m1, m2 = M.normalise(s1.mesh), M.normalise(s2.mesh)
    R = M.rotation_matrix("y", 70.0) @ M.rotation_matrix("x", 20.0)
    moved = M.Mesh(vertices=m1.vertices @ R.T + [3.0, -1.0, 2.0], faces=m1.faces, name="moved")
    same = np.arange(m1.n_vertices)
    assert quality.rigid_residual(same, m1, moved) < 1e-6
    assert quality.rigid_residual(same, moved, m1) < 1e-6
    bent = quality.rigid_residual(gt, m1, m2)
    scrambled = quality.rigid_residual(np.random.default_rng(0).permutation(gt), m1, m2)
    assert 1e-3 < bent and scrambled > 3 * bent, (bent, scrambled)  # measured 0.069, 0.385


def test_dominance_keeps_the_first_candidate_unless_another_is_better_on_both():
    S = quality.Score
    first_better_rigid = {"learned": S(0.9, orthogonality=0.05, rigidity=0.15),
                          "axiomatic": S(0.9, orthogonality=0.02, rigidity=0.20)}
    assert quality.choose(first_better_rigid, by="dominance") == "learned"
    assert quality.choose(first_better_rigid, by="orthogonality") == "axiomatic"
    both = {"learned": S(0.9, orthogonality=0.05, rigidity=0.15),
            "axiomatic": S(0.9, orthogonality=0.02, rigidity=0.14)}
    assert quality.choose(both, by="dominance") == "axiomatic"
    flipped_first = {"learned": S(0.1, orthogonality=0.01, rigidity=0.10),
                     "axiomatic": S(0.9, orthogonality=0.30, rigidity=0.30)}
    assert quality.choose(flipped_first, by="dominance") == "axiomatic"
