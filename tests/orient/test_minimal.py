"""The minimal closed forms of closerange.orient.minimal: every solution checked against the truth, its own
equations and a peer (PoseLib: Stewenius' 5-point solver and Lambda Twist), near-degenerate cases."""
import numpy as np
import poselib

from closerange.orient.minimal import five_point_essential, p3p, ranked_distinct, umeyama
from closerange.rotation import from_angles
from closerange.orient.relative import homography_candidates

from .test_relative import plane_scene
from .test_relative import random_problems as relative_problems
from .test_resection import CAMERA, object_size, rotation_error
from .test_resection import random_problems as resection_problems

F = np.diag([1.0, -1.0, -1.0])  # PoseLib's camera frame (looks along +z, y down) = F x ours


def unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def essential(R, B):
    """[B]x R, unit norm: v1^T E v2 = 0 for v1 ~ X, R v2 ~ X - B (independent of the solver)."""
    E = np.cross(np.asarray(B)[..., None, :], np.swapaxes(R, -1, -2))  # rows B x (columns of R)
    E = np.swapaxes(E, -1, -2)
    return E / np.linalg.norm(E, axis=(-2, -1), keepdims=True)


def distance(E, E_true):
    """Max-abs difference up to sign of unit essential matrices, (..., k) against (..., 3, 3)."""
    E_true = E_true[..., None, :, :]
    return np.minimum(np.abs(E - E_true).max(axis=(-2, -1)), np.abs(E + E_true).max(axis=(-2, -1)))


def variety(E):
    """det E and the largest element of 2 E E^T E - trace(E E^T) E (Nister 2004, eqs. 2-3)."""
    EEt = E @ np.swapaxes(E, -1, -2)
    trace = np.trace(EEt, axis1=-2, axis2=-1)[..., None, None]
    return np.abs(np.linalg.det(E)), np.abs(2 * EEt @ E - trace * E).max(axis=(-2, -1))


# ---------------------------------------------------------------- the 5-point essential matrix


def test_five_point_every_solution_is_essential_and_the_truth_is_among_them():
    xy1, xy2, cam, R, B, _, _ = relative_problems(21, 1000, n=5)  # rotations up to 90 deg, any baseline
    v1, v2 = cam.image_vectors(xy1), cam.image_vectors(xy2)
    E, real = five_point_essential(v1, v2)
    assert E.shape == (1000, 10, 3, 3) and real.any(axis=1).all()
    assert np.isnan(E[~real]).all() and np.allclose(np.linalg.norm(E[real], axis=(-2, -1)), 1.0)
    # every real solution: on the essential variety and through every correspondence
    det, cubic = variety(E[real])
    assert det.max() < 1e-8 and cubic.max() < 1e-7
    epipolar = np.einsum("pni,pkij,pnj->pkn", unit(v1), E, unit(v2))[real]
    assert np.abs(epipolar).max() < 1e-12
    # the truth is one of them
    err = np.where(real, distance(E, essential(R, B)), np.inf).min(axis=1)
    assert err.max() < 1e-8, err.max()
    assert 1 <= real.sum(axis=1).max() <= 10 and (real.sum(axis=1) % 2 == 0).all()  # real roots come in pairs


def test_five_point_agrees_with_poselib_solution_by_solution():
    xy1, xy2, cam, _, _, _, _ = relative_problems(22, 300, n=5)
    v1, v2 = cam.image_vectors(xy1), cam.image_vectors(xy2)
    E, real = five_point_essential(v1, v2)
    x1, x2 = unit(v1) @ F, unit(v2) @ F  # bearings in PoseLib's frame (F is symmetric)
    same_count = matched = checked = 0
    for p in range(len(E)):
        peer = np.array(poselib.essential_matrix_5pt(x1[p], x2[p]))  # x2^T E x1 = 0
        peer = unit(peer.reshape(-1, 9)).reshape(-1, 3, 3)
        ours = F @ np.swapaxes(E[p][real[p]], -1, -2) @ F  # the same convention
        same_count += len(peer) == len(ours)
        # where PoseLib's own solution is accurate (on the essential variety to 1e-9), ours is the same one
        accurate = np.max(variety(peer), axis=0) < 1e-9
        d = distance(ours[None], peer).min(axis=-1) if len(ours) else np.full(len(peer), np.inf)
        matched += int((d[accurate] < 1e-6).sum())
        checked += int(accurate.sum())
    assert same_count >= 0.99 * len(E)
    assert checked > 0.9 * real.sum() and matched == checked


def test_five_point_with_six_to_eight_points_keeps_the_truth():
    xy1, xy2, cam, R, B, _, _ = relative_problems(23, 500, n=8)
    for n in (6, 7, 8):
        v1, v2 = cam.image_vectors(xy1[:, :n]), cam.image_vectors(xy2[:, :n])
        E, real = five_point_essential(v1, v2)
        err = np.where(real, distance(E, essential(R, B)), np.inf).min(axis=1)
        assert err.max() < 1e-8, (n, err.max())


def test_five_coplanar_points_give_both_longuet_higgins_solutions():
    xy1, xy2, cam, R, B, _ = plane_scene(n=5)
    v1, v2 = cam.image_vectors(xy1), cam.image_vectors(xy2)
    E, real = five_point_essential(v1, v2)
    # the two solutions of a plane from the independent homography decomposition (Ma et al. 2004)
    R_h, B_h = homography_candidates(v1, v2)
    E_h = essential(R_h, B_h)
    d = distance(E[real][None], E_h).min(axis=-1)  # each homography candidate against ours
    assert (d < 1e-8).all(), d  # all four (two, each with its mirror image -B) are solutions of ours
    assert distance(E[real], essential(R, B)).min() < 1e-9
    assert distance(E_h[None, 0], E_h[2]).min() > 0.1  # and the two are different


def test_degenerate_five_point_input_gives_nan_not_an_error():
    xy1, xy2, cam, _, _, _, _ = relative_problems(24, 2, n=5)
    v1, v2 = cam.image_vectors(xy1), cam.image_vectors(xy2)
    v2[1] = v1[1]  # problem 1: every point in the same place in both images (no baseline)
    v2[1, :, 2] = v1[1, :, 2]
    E, real = five_point_essential(v1, v2)
    assert real[0].any() and np.isfinite(E[0][real[0]]).all()
    assert np.isnan(E[1][~real[1]]).all()  # whatever solutions remain are flagged, nothing raised


# ---------------------------------------------------------------- P3P


def test_p3p_every_solution_reprojects_and_the_truth_is_among_them():
    xy, XYZ, R, C = resection_problems(5, 3, 30, [("volume", 500), ("planar", 250), ("oblique", 250)])
    rays = CAMERA.image_vectors(xy)
    Rs, Cs, real = p3p(rays, XYZ)
    assert Rs.shape == (1000, 4, 3, 3) and real.any(axis=1).all()
    # every real solution: a rotation, every point on its ray at a positive distance
    Rr, Cr = Rs[real], Cs[real]
    assert np.abs(Rr @ np.swapaxes(Rr, -1, -2) - np.eye(3)).max() < 1e-12 and (np.linalg.det(Rr) > 0).all()
    u = np.einsum("kji,knj->kni", Rr, XYZ[np.nonzero(real)[0]] - Cr[:, None])  # image-frame vectors
    r = rays[np.nonzero(real)[0]]
    assert np.linalg.norm(np.cross(unit(u), unit(r)), axis=-1).max() < 1e-9 and ((u * r).sum(-1) > 0).all()
    size = object_size(XYZ)
    err = np.maximum(rotation_error(Rs, R[:, None]), np.linalg.norm(Cs - C[:, None], axis=-1) / size[:, None])
    err = np.where(real, err, np.inf).min(axis=1)
    assert np.quantile(err, 0.99) < 1e-8 and err.max() < 1e-5, (np.quantile(err, 0.99), err.max())


def test_p3p_agrees_with_poselib_lambda_twist():
    xy, XYZ, _, _ = resection_problems(6, 3, 30, [("volume", 200), ("oblique", 100)])
    rays = CAMERA.image_vectors(xy)
    Rs, Cs, real = p3p(rays, XYZ)
    size = object_size(XYZ)
    worst = []
    for p in range(len(XYZ)):
        poses = poselib.p3p(unit(rays[p]) @ F, XYZ[p])  # world -> camera in PoseLib's frame
        peer = [(pose.R.T @ F, -pose.R.T @ pose.t) for pose in poses]
        ours = list(zip(Rs[p][real[p]], Cs[p][real[p]]))
        assert len(peer) == len(ours)
        for Ra, Ca in peer:  # each of PoseLib's solutions is one of ours, and the counts agree
            worst.append(min(max(rotation_error(Ra, Rb), np.linalg.norm(Ca - Cb) / size[p]) for Rb, Cb in ours))
    assert np.quantile(worst, 0.99) < 1e-8 and max(worst) < 1e-5


def test_p3p_near_the_danger_cylinder():
    """The camera on or near the cylinder through the three points, perpendicular to their plane:
    two solutions merge. The truth stays among the solutions, to the conditioning of the problem."""
    X = np.array([[0.0, 0, 0], [4, 0, 0], [1, 3, 0]])
    a, b, c = X
    d = 2 * (a[0] * (b[1] - c[1]) + b[0] * (c[1] - a[1]) + c[0] * (a[1] - b[1]))
    centre = np.array([((a @ a) * (b[1] - c[1]) + (b @ b) * (c[1] - a[1]) + (c @ c) * (a[1] - b[1])) / d,
                       ((a @ a) * (c[0] - b[0]) + (b @ b) * (a[0] - c[0]) + (c @ c) * (b[0] - a[0])) / d, 0.0])
    radius = np.linalg.norm(a - centre)
    for offset, tol in ((1e-1, 1e-10), (1e-3, 1e-8), (1e-5, 1e-6)):
        C = centre + [radius * (1 + offset) * np.cos(4.0), radius * (1 + offset) * np.sin(4.0), 6.0]
        z = unit(C - X.mean(axis=0))  # looks at the points: its -z towards them
        x = unit(np.cross([0.0, 0, 1], z))
        R = np.stack([x, np.cross(z, x), z], axis=-1)
        Rs, Cs, real = p3p((X - C) @ R, X)
        err = np.maximum(rotation_error(Rs, R), np.linalg.norm(Cs - C, axis=-1) / radius)
        assert np.where(real, err, np.inf).min() < tol, (offset, err)


# ---------------------------------------------------------------- several solutions per problem


def test_ranked_distinct_orders_and_drops_duplicates_per_problem():
    x = np.array([[0.0], [1.0], [1.0 + 1e-12], [5.0], [2.0], [3.0]])
    problem = np.array([0, 0, 0, 0, 2, 2])
    usable = np.array([True, True, True, False, True, True])
    score = np.array([3.0, 1.0, 0.5, 0.0, 2.0, 1.0])
    ranked = ranked_distinct(x, problem, 3, usable, score, 1e-9)
    assert ranked.tolist() == [[2, 0, -1, -1], [-1] * 4, [5, 4, -1, -1]]  # 1 is 2 again; 3 unusable; 1 has none
    # a tuple of keys: the first decides, the second breaks ties
    ranked = ranked_distinct(x, problem, 3, usable, (np.array([1, 0, 1, 0, 0, 0]), score), 1e-9)
    assert ranked[0].tolist() == [1, 0, -1, -1]  # 2 is 1 again, found after it


# ---------------------------------------------------------------- Umeyama


def test_umeyama_recovers_similarity_rotation_and_reflection_weighted_and_batched():
    rng = np.random.default_rng(7)
    source = rng.normal(size=(5, 9, 3))
    R = from_angles(*rng.uniform(-np.pi, np.pi, (3, 5)))  # (5, 3, 3), any rotation
    s, t = rng.uniform(0.1, 10.0, 5), rng.normal(scale=100.0, size=(5, 3))
    target = t[:, None] + s[:, None, None] * np.einsum("pij,pnj->pni", R, source)
    w = rng.uniform(0.0, 2.0, (5, 9))
    scale, R_fit, t_fit = umeyama(source, target, w)
    np.testing.assert_allclose(scale, s, rtol=1e-13)
    np.testing.assert_allclose(R_fit, R, atol=1e-13)
    np.testing.assert_allclose(t_fit, t, rtol=1e-12, atol=1e-11)
    # Kabsch: s held at 1, rotation and translation of a rigid copy
    rigid = t[:, None] + np.einsum("pij,pnj->pni", R, source)
    one, R_rigid, t_rigid = umeyama(source, rigid, scale=False)
    assert (one == 1).all() and np.abs(R_rigid - R).max() < 1e-13 and np.abs(t_rigid - t).max() < 1e-11
    # a mirror image: the best orthogonal matrix with det -1 is the reflection itself, with the true scale
    F = np.diag([1.0, -1.0, 1.0])
    mirrored = t[:, None] + s[:, None, None] * np.einsum("pij,pnj->pni", R @ F, source)
    scale, M, t_fit = umeyama(source, mirrored, w, reflection=True)
    np.testing.assert_allclose(np.linalg.det(M), -1.0, rtol=1e-14)
    np.testing.assert_allclose(M, R @ F, atol=1e-13)
    np.testing.assert_allclose(scale, s, rtol=1e-13)
    # weights: a point of weight 0 does not count, however wrong
    wrong = target.copy()
    wrong[:, 0] += 50.0
    w[:, 0] = 0.0
    np.testing.assert_allclose(umeyama(source, wrong, w)[1], R, atol=1e-13)
    # one problem, no batch; NaN points give NaN, not an error
    assert umeyama(source[0], target[0])[1].shape == (3, 3)
    bad = source.copy()
    bad[2, 3] = np.nan
    R_bad = umeyama(bad, target)[1]
    assert np.isnan(R_bad[2]).all() and np.isfinite(R_bad[[0, 1, 3, 4]]).all()
