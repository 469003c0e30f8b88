"""Dependent relative orientation (Lu Jue 3.1): truth from simulation, hand-derived eq. 10, OpenCV."""
import cv2
import numpy as np
import poselib
import pytest
from helpers import assert_jacobian
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from closerange import Brown, Camera
from closerange.exceptions import DegenerateGeometryError, InputError
from closerange.lsq import Options, adjust
from closerange.orient.minimal import five_point_essential
from closerange.orient.relative import (
    CoplanarityModel,
    coplanarity,
    essential_candidates,
    homography_candidates,
    relative_orientation,
)
from closerange.rotation import from_angles, to_angles
from closerange.simulate.house import house

MODEL = (np.eye(3), np.zeros(3))  # the left image defines the model frame


def rotation_error(R, R_true):
    """Angle (rad) of R_true^T R, accurate for small angles too."""
    return 2 * np.arcsin(np.minimum(np.linalg.norm(R - R_true, axis=(-2, -1)) / np.sqrt(8), 1.0))


def direction_error(B, B_true):
    """|B / |B| - B_true / |B_true||."""
    return np.linalg.norm(B / np.linalg.norm(B, axis=-1, keepdims=True)
                          - B_true / np.linalg.norm(B_true, axis=-1, keepdims=True), axis=-1)


def random_problems(seed, count, n=30, f=50.0):
    """Random pairs: left camera uniform over SO(3) anywhere in the world, relative rotation up
    to 90 degrees about any axis, baseline forward/backward along the viewing direction (problems
    0, 3, ...), sideways (1, 4, ...) or in a random direction; base 0.01-100; n object points in
    front of both images, 2-12 bases from the left one, within 60 (left) and 70 (right) degrees of
    the viewing directions. Returns xy1, xy2, camera, true R and B (model frame), base, kind."""
    rng = np.random.default_rng(seed)
    R1 = Rotation.random(count, random_state=rng).as_matrix()
    axis = rng.normal(size=(count, 3))
    angle = rng.uniform(0, np.pi / 2, count)
    R = Rotation.from_rotvec(angle[:, None] * axis / np.linalg.norm(axis, axis=1)[:, None]).as_matrix()
    kind = np.arange(count) % 3
    t = rng.uniform(0, 2 * np.pi, count)
    forward = np.zeros((count, 3))
    forward[:, 2] = np.where(rng.random(count) < 0.5, -1.0, 1.0)
    sideways = np.stack([np.cos(t), np.sin(t), np.zeros(count)], axis=-1)
    direction = np.select([kind[:, None] == 0, kind[:, None] == 1], [forward, sideways], rng.normal(size=(count, 3)))
    base = 10 ** rng.uniform(-2, 2, count)
    B = direction / np.linalg.norm(direction, axis=1)[:, None] * base[:, None]
    d = rng.normal(size=(count, 3000, 3))
    d /= np.linalg.norm(d, axis=-1)[..., None]
    X = d * rng.uniform(2, 12, (count, 3000, 1)) * base[:, None, None]
    u2 = np.einsum("bji,bnj->bni", R, X - B[:, None, :])
    r2 = np.linalg.norm(u2, axis=-1)
    ok = (-d[..., 2] > np.cos(np.radians(60))) & (-u2[..., 2] > np.cos(np.radians(70)) * r2) & (r2 > base[:, None])
    assert (ok.sum(axis=1) >= n).all()
    X = np.take_along_axis(X, np.argsort(~ok, axis=1, kind="stable")[:, :n, None], axis=1)
    C1 = rng.normal(size=(count, 3)) * 100 * base[:, None]
    world = C1[:, None, :] + np.einsum("bij,bnj->bni", R1, X)
    cam = Camera(f)
    xy1 = cam.project(R1, C1, world)
    xy2 = cam.project(R1 @ R, C1 + np.einsum("bij,bj->bi", R1, B), world)
    return xy1, xy2, cam, R, B, base, kind


def scene(seed=0, n=20, R=None, B=(2.0, 0.3, -0.5)):
    """One general pair in the model frame: points 8-14 in front of the left image."""
    rng = np.random.default_rng(seed)
    R = from_angles(20, 10, -30, degrees=True) if R is None else R
    X = rng.uniform([-4, -4, -14], [4, 4, -8], (n, 3))
    cam = Camera(50.0)
    return cam.project(*MODEL, X), cam.project(R, B, X), cam, R, np.asarray(B, dtype=float), X


def plane_scene(n=20, B=(1.0, 0.5, -4.0), relief=0.0):
    """Points on a tilted plane 10 units in front of the left image (off it by ``relief`` x a
    standard normal); the right image moves towards it."""
    rng = np.random.default_rng(5)
    normal = np.array([0.2, -0.3, 1.0]) / np.linalg.norm([0.2, -0.3, 1.0])
    a = np.cross(normal, [1.0, 0, 0])
    a /= np.linalg.norm(a)
    uv = rng.uniform(-4, 4, (n, 2))
    X = np.array([0, 0, -10.0]) + uv[:, :1] * a + uv[:, 1:] * np.cross(normal, a)
    X = X + relief * rng.normal(size=(n, 1)) * normal
    R = from_angles(10, -5, 30, degrees=True)
    cam = Camera(50.0)
    return cam.project(*MODEL, X), cam.project(R, B, X), cam, R, np.asarray(B, dtype=float), X


def in_front(R, B, X):
    """Independent check with the true object points: depth u_z < 0 in both images."""
    return bool(((X @ np.eye(3))[:, 2] < 0).all() and (((X - B) @ R)[:, 2] < 0).all())


def measured(camera, xy):
    """Measured coordinates whose distortion correction gives the projection ``xy`` (fixed point)."""
    pp = np.array([camera.x0, camera.y0])
    m = xy.copy()
    for _ in range(100):
        m = m - (camera.image_vectors(m)[..., :2] + pp - xy)
    return m


# ---------------------------------------------------------------- equations and Jacobians


def test_coplanarity_is_the_determinant_and_eq10_corrected():
    xy1, xy2, cam, R, _, _ = scene(1, n=6)
    v1, v2 = cam.image_vectors(xy1), cam.image_vectors(xy2)
    B = np.array([0.7, -0.4, 0.2])
    F, d_B, d_R, _, _ = coplanarity(B, R, v1, v2)
    X2 = v2 @ R.T
    assert np.allclose(F, np.linalg.det(np.stack([np.broadcast_to(B, v1.shape), v1, X2], axis=1)), rtol=1e-12)
    (X1, Y1, Z1), (X2_, Y2, Z2) = v1.T, X2.T
    Bx, By, Bz = B
    x2, y2, f = v2[:, 0], v2[:, 1], 50.0
    eq10 = np.stack([  # Lu Jue eq. 10 with a15 corrected (By Z1 - Bz Y1, not Bx Z1 - Bz X1)
        Y1 * Z2 - Y2 * Z1, X2_ * Z1 - X1 * Z2, X1 * Y2 - X2_ * Y1,
        x2 * (By * Z1 - Bz * Y1), y2 * (By * Z1 - Bz * Y1), -f * (By * Z1 - Bz * Y1),
        x2 * (Bz * X1 - Bx * Z1), y2 * (Bz * X1 - Bx * Z1), -f * (Bz * X1 - Bx * Z1),
        x2 * (Bx * Y1 - By * X1), y2 * (Bx * Y1 - By * X1), -f * (Bx * Y1 - By * X1),
    ], axis=-1)
    A = np.concatenate([d_B, d_R], axis=-1)
    assert np.allclose(A, eq10, rtol=1e-12, atol=1e-12 * np.abs(eq10).max())
    printed_a15 = y2 * (Bx * Z1 - Bz * X1)
    assert np.abs(A[:, 4] - printed_a15).max() > 1.0  # the paper's a15 is a typo


def test_observation_equations_and_conditions_jacobian():
    xy1, xy2, cam, _, _, _ = scene(2, n=9)
    model = CoplanarityModel(cam.image_vectors(xy1), cam.image_vectors(xy2), None, None, np.ones(9), 2.0)
    x = np.random.default_rng(3).normal(size=12)  # anywhere, also off SO(3)
    assert_jacobian(lambda x: -model.linearize(x)[0], lambda x: model.linearize(x)[1], x)
    assert_jacobian(lambda x: model.conditions(x)[0], lambda x: model.conditions(x)[1], x)
    R = from_angles(2.0, -1.0, 3.0)
    W, _ = model.conditions(np.concatenate([[1.2, 1.6, 0.0], R.ravel()]))
    assert np.abs(W).max() < 1e-15


def test_weights_use_the_gradient_by_the_four_measured_coordinates_with_distortion():
    cam1 = Camera(50.0, 0.2, -0.1, Brown(k1=5e-5, k2=-1e-8, p1=1e-5, p2=-2e-5, b1=1e-4, b2=-5e-5))
    cam2 = Camera(35.0, -0.3, 0.1, Brown(k1=-2e-5, p2=3e-5))
    xy1, xy2, _, R, B, _ = scene(4, n=8)
    x = np.concatenate([B, R.ravel()]) + np.random.default_rng(4).normal(scale=0.05, size=12)

    def model(z, sigma=1.0):  # z = (x1, y1, x2, y2) of every point
        z = z.reshape(-1, 4)
        return CoplanarityModel(cam1.image_vectors(z[:, :2]), cam2.image_vectors(z[:, 2:]),
                                cam1.correction_jacobian(z[:, :2]), cam2.correction_jacobian(z[:, 2:]), sigma, 1.0)

    def gradient(z):  # block diagonal: F_i depends on the four coordinates of point i only
        g = model(z).observation_gradient(x)
        return np.einsum("ij,ik->ijk", np.eye(len(g)), g).reshape(len(g), -1)

    z = np.concatenate([xy1, xy2], axis=1).ravel()
    assert_jacobian(lambda z: -model(z).linearize(x)[0], gradient, z)
    sigma = np.linspace(0.01, 0.03, 8)
    p = model(z, sigma).linearize(x)[2]
    assert np.allclose(p, 1 / (sigma**2 * (gradient(z) ** 2).sum(axis=1)), rtol=1e-14)


def test_orthogonality_conditions_keep_their_rank_where_eq11_loses_it():
    """Eq. 11 mixes row norms with column products; at 45 degrees about an axis it has rank 5."""
    R = from_angles(0, 0, 45, degrees=True)
    model = CoplanarityModel(np.ones((1, 3)), np.ones((1, 3)), None, None, 1.0, 1.0)
    C = model.conditions(np.concatenate([[1.0, 0, 0], R.ravel()]))[1]
    assert np.linalg.matrix_rank(C) == 7
    paper = np.zeros((6, 3, 3))
    for i in range(3):
        paper[i, i, :] = 2 * R[i, :]  # a1^2 + a2^2 + a3^2 = 1, ...
    for k, (i, j) in enumerate(((0, 1), (0, 2), (1, 2))):
        paper[3 + k, :, i], paper[3 + k, :, j] = R[:, j], R[:, i]  # a1 a2 + b1 b2 + c1 c2 = 0, ...
    assert np.linalg.matrix_rank(paper.reshape(6, 9)) == 5
    # the normal case (B along x) with that relative rotation and with forward motion
    for B in ([3.0, 0, 0], [0, 0, -3.0]):
        xy1, xy2, cam, _, _, _ = scene(5, R=R, B=B)
        ro = relative_orientation(xy1, xy2, cam, base=3.0)
        assert rotation_error(ro.R, R) < 1e-12 and np.abs(ro.baseline - B).max() < 1e-12


# ---------------------------------------------------------------- noise-free truth


def test_noise_free_house_pairs_single_and_batch():
    h = house()
    xy = h.image_points(noise_mm=0.0)
    R_true = np.swapaxes(h.R[:-1], -1, -2) @ h.R[1:]  # pairs 1-2, 2-3, 3-4
    B_true = np.einsum("kji,kj->ki", h.R[:-1], h.centers[1:] - h.centers[:-1])
    base = np.linalg.norm(B_true, axis=-1)
    one = relative_orientation(xy[0], xy[1], h.camera, base=base[0])
    assert one.converged and one.R.shape == (3, 3) and one.baseline.shape == (3,) and np.ndim(one.sigma0) == 0
    assert rotation_error(one.R, R_true[0]) < 1e-12 and np.abs(one.baseline - B_true[0]).max() < 1e-12 * base[0]
    assert one.residuals.shape == (25,) and np.abs(one.residuals).max() < 1e-12
    assert int(one.adjustment.redundancy) == 25 - 5 and one.cov.shape == one.cofactor.shape == (12, 12)
    assert one.alternatives == [] and not one.coplanar
    many = relative_orientation(xy[:-1], xy[1:], h.camera, base=base)
    assert many.R.shape == (3, 3, 3) and many.residuals.shape == (3, 25) and many.converged.all()
    assert rotation_error(many.R, R_true).max() < 1e-12
    assert (np.abs(many.baseline - B_true).max(axis=-1) < 1e-12 * base).all()
    assert np.abs(many.R[0] - one.R).max() < 1e-14 and many.alternatives == [[], [], []]


def test_noise_free_two_cameras_with_distortion():
    cam1 = Camera(50.0, 0.2, -0.1, Brown(k1=5e-5, k2=-1e-8, p1=1e-5, p2=-2e-5, b1=1e-4, b2=-5e-5))
    cam2 = Camera(35.0, -0.3, 0.1, Brown(k1=-2e-5, p2=3e-5))
    _, _, _, R, B, X = scene(6, n=15)
    xy1 = measured(cam1, cam1.project(*MODEL, X))
    xy2 = measured(cam2, cam2.project(R, B, X))
    ro = relative_orientation(xy1, xy2, cam1, cam2, base=np.linalg.norm(B))
    assert rotation_error(ro.R, R) < 1e-12 and np.abs(ro.baseline - B).max() < 1e-12


def test_thousand_random_problems_one_batched_call():
    xy1, xy2, cam, R, B, base, kind = random_problems(1000, 1000)
    ro = relative_orientation(xy1, xy2, cam, base=base)  # no start from the user
    err_R = rotation_error(ro.R, R)
    err_B = direction_error(ro.baseline, B)
    assert ro.converged.all() and not ro.coplanar.any()
    assert (err_R < 1e-8).all() and (err_B < 1e-8).all(), (err_R.max(), err_B.max())
    assert np.allclose(np.linalg.norm(ro.baseline, axis=-1), base, rtol=1e-12)
    for k in range(3):  # forward, sideways and random baselines all present
        assert (kind == k).sum() > 300 and err_R[kind == k].max() < 1e-8
    assert all(a == [] for a in ro.alternatives) and len(ro.alternatives) == 1000


def test_closed_form_starts_alone():
    xy1, xy2, cam, R, B, _, _ = random_problems(7, 200)
    Rs, Bs = essential_candidates(cam.image_vectors(xy1), cam.image_vectors(xy2))
    assert Rs.shape == (200, 4, 3, 3) and Bs.shape == (200, 4, 3)
    err = rotation_error(Rs, R[:, None]) + direction_error(Bs, B[:, None])
    assert (err.min(axis=1) < 1e-8).all()  # the truth is one of the four candidates
    xy1, xy2, cam, R, B, _ = plane_scene(n=4)  # four points: the homography's minimum
    Rs, Bs = homography_candidates(cam.image_vectors(xy1), cam.image_vectors(xy2))
    assert Rs.shape == (4, 3, 3) and (rotation_error(Rs, R) + direction_error(Bs, B)).min() < 1e-10


# ---------------------------------------------------------------- coplanar points


def test_planar_scene_returns_both_longuet_higgins_solutions():
    xy1, xy2, cam, R, B, X = plane_scene()
    base = np.linalg.norm(B)
    ro = relative_orientation(xy1, xy2, cam, base=base)
    assert ro.coplanar and ro.converged and len(ro.alternatives) == 1 and len(ro.alternatives_sigma0) == 1
    solutions = [(ro.R, ro.baseline)] + ro.alternatives
    errors = [rotation_error(Rk, R) + np.abs(Bk - B).max() / base for Rk, Bk in solutions]
    assert min(errors) < 1e-12 and max(errors) > 0.1  # the truth is one of two different solutions
    for Rk, Bk in solutions:  # both fit exactly and put every point in front of both images
        F = coplanarity(Bk, Rk, cam.image_vectors(xy1), cam.image_vectors(xy2))[0]
        assert np.abs(F).max() < 1e-10 and abs(np.linalg.norm(Bk) - base) < 1e-12
        v1, X2 = cam.image_vectors(xy1), cam.image_vectors(xy2) @ Rk.T
        scales = [np.linalg.lstsq(np.stack([v1[i], -X2[i]], 1), Bk, rcond=None)[0] for i in range(len(v1))]
        assert (np.array(scales) > 0).all()  # lambda1 v1 = Bk + lambda2 Rk v2, both rays forward
    text = ro.summary()
    for words in ("coplanar", "second solution", "Longuet-Higgins", ".alternatives[0]", "in front of both images"):
        assert words in text
    assert in_front(R, B, X)
    # in a batch with a general problem: one list per problem
    g1, g2, _, _, _, _ = scene(8)
    both = relative_orientation(np.stack([g1, xy1]), np.stack([g2, xy2]), cam)
    assert both.coplanar.tolist() == [False, True] and [len(a) for a in both.alternatives] == [0, 1]
    assert "coplanar points in 1 of 2 problems; 1 problems have other solutions" in both.summary()


def test_nearly_coplanar_points_with_noise():
    """A relief of 0.1 % of the distance: unique without noise, two solutions within 5 um noise."""
    xy1, xy2, cam, R, B, _ = plane_scene(relief=0.01)
    exact = relative_orientation(xy1, xy2, cam, base=np.linalg.norm(B))
    assert not exact.coplanar and exact.alternatives == [] and rotation_error(exact.R, R) < 1e-12
    noise = np.stack([np.random.default_rng((55, k)).normal(scale=0.005, size=(2, 20, 2)) for k in range(100)])
    ro = relative_orientation(xy1 + noise[:, 0], xy2 + noise[:, 1], cam, base=np.linalg.norm(B))
    assert ro.coplanar.all() and all(len(a) == 1 for a in ro.alternatives)
    errors = np.stack([rotation_error(ro.R, R), [rotation_error(a[0][0], R) for a in ro.alternatives]])
    assert (errors.min(axis=0) < 5e-3).all() and (errors.max(axis=0) > 0.1).all()


def test_planar_scene_whose_second_solution_is_behind_the_images():
    xy1, xy2, cam, R, B, _ = plane_scene(B=(4.0, 1.0, -1.0))
    ro = relative_orientation(xy1, xy2, cam, base=np.linalg.norm(B))
    assert ro.coplanar and ro.alternatives == []
    assert rotation_error(ro.R, R) < 1e-12 and np.abs(ro.baseline - B).max() < 1e-12
    assert "so this solution is unique" in ro.summary()


# ---------------------------------------------------------------- noise


def free_parameters(ro, R_true, B_true):
    """Baseline components orthogonal to B and the three small rotation angles (object frame),
    and their Jacobian by the twelve unknowns (5, 12)."""
    b = B_true / np.linalg.norm(B_true)
    e1 = np.cross(b, [0, 0, 1.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(b, e1)
    dR = (ro.R - R_true) @ R_true.T
    angles = 0.5 * np.stack([dR[..., 2, 1] - dR[..., 1, 2], dR[..., 0, 2] - dR[..., 2, 0],
                             dR[..., 1, 0] - dR[..., 0, 1]], axis=-1)
    dB = ro.baseline - B_true
    J = np.zeros((5, 12))
    J[0, :3], J[1, :3] = e1, e2
    for row, (i, j) in enumerate(((2, 1), (0, 2), (1, 0))):
        T = np.zeros((3, 3))
        T[i], T[j] = 0.5 * R_true[j], -0.5 * R_true[i]
        J[2 + row, 3:] = T.ravel()
    return np.column_stack([dB @ e1, dB @ e2, angles]), J


def test_monte_carlo_precision_matches_covariance():
    """Forward-sideways motion: |dF/d(x1, y1, x2, y2)| varies tenfold over the points, so the
    weights of the coplanarity equations matter (equal weights fail both checks)."""
    cam = Camera(50.0)
    R, B = from_angles(15, -10, 25, degrees=True), np.array([0.4, 0.2, -2.0])
    rng = np.random.default_rng(21)
    d = rng.normal(size=(4000, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    X = d * rng.uniform(3, 15, (4000, 1))
    u2 = (X - B) @ R
    X = X[(-d[:, 2] > np.cos(np.radians(45))) & (-u2[:, 2] > np.cos(np.radians(45)) * np.linalg.norm(u2, axis=1))][:30]
    exact = np.stack([cam.project(*MODEL, X), cam.project(R, B, X)])
    model = CoplanarityModel(*cam.image_vectors(exact), None, None, 1.0, 1.0)
    gradient = model.observation_gradient(np.r_[B, R.ravel()])
    assert np.ptp(np.log10(np.linalg.norm(gradient, axis=-1))) > 1.0
    noise = np.stack([np.random.default_rng((2024, k)).normal(size=exact.shape) for k in range(400)])
    sigma = np.where(np.arange(30) % 2 == 0, 0.005, 0.01)  # per point, mm
    observed = exact + sigma[:, None] * noise
    ro = relative_orientation(observed[:, 0], observed[:, 1], cam, base=np.linalg.norm(B), sigma=sigma)
    assert ro.converged.all() and ro.R.shape == (400, 3, 3) and int(ro.adjustment.redundancy[0]) == 25
    errors, J = free_parameters(ro, R, B)
    predicted = np.sqrt(np.einsum("ij,kjl,il->ki", J, ro.cofactor, J).mean(axis=0))  # a priori: Q
    ratio = np.sqrt((errors**2).mean(axis=0)) / predicted
    assert np.all((ratio > 0.85) & (ratio < 1.15)), ratio
    assert abs(ro.sigma0.mean() - 1) < 0.05
    assert np.allclose(ro.cov, ro.sigma0[:, None, None] ** 2 * ro.cofactor)
    # sigma = None: sigma0 estimates the image-coordinate noise in mm, residuals in mm
    observed = exact + 0.005 * noise
    ro = relative_orientation(observed[:, 0], observed[:, 1], cam, base=np.linalg.norm(B))
    assert abs(ro.sigma0.mean() / 0.005 - 1) < 0.05, ro.sigma0.mean()
    rms = np.sqrt((ro.residuals**2).sum(axis=-1) / 25)
    assert np.allclose(rms, ro.sigma0, rtol=1e-12)


def test_agrees_with_opencv():
    """cv2.findEssentialMat + cv2.recoverPose on the same noise-free problems.

    OpenCV cameras look along +z with y down: its camera frame is ours turned by S = diag(1, -1, -1)
    and its pixel coordinates (with K = [[f, 0, 0], [0, f, 0], [0, 0, 1]]) are (x, -y). recoverPose
    gives Y2_cv = R_cv Y1_cv + t_cv; ours is Y2 = R^T (Y1 - B), hence R = S R_cv^T S and
    B = -S R_cv^T t_cv (unit length)."""
    xy1, xy2, cam, R, B, _, kind = random_problems(11, 3, n=40)
    S = np.diag([1.0, -1.0, -1.0])
    K = np.array([[cam.f, 0, 0], [0, cam.f, 0], [0, 0, 1.0]])
    ro = relative_orientation(xy1, xy2, cam)
    for k in range(3):  # forward, sideways, random
        p1, p2 = xy1[k] * [1, -1], xy2[k] * [1, -1]
        E, _ = cv2.findEssentialMat(p1, p2, K, method=cv2.RANSAC, prob=0.999999, threshold=1e-4)
        _, R_cv, t_cv, _ = cv2.recoverPose(E[:3], p1, p2, K)
        R_ocv, B_ocv = S @ R_cv.T @ S, -S @ R_cv.T @ t_cv.ravel()
        # OpenCV's five-point solution is not refined: on exact data it is within ~1e-8 of the truth
        assert rotation_error(ro.R[k], R_ocv) < 1e-7 and direction_error(ro.baseline[k], B_ocv) < 1e-7
        assert rotation_error(ro.R[k], R[k]) < 1e-12 and direction_error(ro.baseline[k], B[k]) < 1e-12


# ---------------------------------------------------------------- bad input and degenerate geometry


def test_bad_input():
    xy1, xy2, cam, _, _, _ = scene(9, n=10)
    kept = (xy1.copy(), xy2.copy())
    with pytest.raises(InputError, match=r"xy1 must have shape \(\.\.\., n, 2\), got \(10, 3\)"):
        relative_orientation(np.c_[xy1, xy1[:, :1]], xy2, cam)
    with pytest.raises(InputError, match="xy1 must be an array of numbers"):
        relative_orientation([["a", "b"]] * 10, xy2, cam)
    with pytest.raises(InputError, match="xy1 and xy2 must have the same shape"):
        relative_orientation(xy1, xy2[:9], cam)
    bad = xy2.copy()
    bad[3, 1] = np.nan
    with pytest.raises(InputError, match="xy2 contains NaN or infinite values at point 3$"):
        relative_orientation(xy1, bad, cam)
    with pytest.raises(InputError, match="at point 3 in problem 1"):
        relative_orientation(np.stack([xy1, xy1]), np.stack([xy2, bad]), cam)
    with pytest.raises(InputError, match="needs at least 5 points in xy1 and xy2, got 4"):
        relative_orientation(xy1[:4], xy2[:4], cam)
    with pytest.raises(InputError, match="points 2 and 9 are the same point pair"):
        relative_orientation(np.r_[xy1[:9], xy1[2:3]], np.r_[xy2[:9], xy2[2:3]], cam, base=1.0)
    with pytest.raises(InputError, match=r"same point pair .* in problem \(0, 1\)"):
        dup = (np.r_[xy1[:8], xy1[:1]], np.r_[xy2[:8], xy2[:1]])
        relative_orientation(np.stack([[xy1[:9], dup[0]]]), np.stack([[xy2[:9], dup[1]]]), cam)
    for base in (0.0, -1.0, np.nan, "one", [1.0, 2.0]):
        with pytest.raises(InputError, match="base must be a positive finite number"):
            relative_orientation(xy1, xy2, cam, base=base)
    with pytest.raises(InputError, match="sigma must be positive and finite, point 4"):
        relative_orientation(xy1, xy2, cam, sigma=np.where(np.arange(10) == 4, -0.1, 0.01))
    with pytest.raises(InputError, match=r"sigma must be None, a number or one per point \(\.\.\., 10\)"):
        relative_orientation(xy1, xy2, cam, sigma=[0.01, 0.02])
    with pytest.raises(InputError, match="camera1 must be a closerange.Camera, got float"):
        relative_orientation(xy1, xy2, 50.0)
    with pytest.raises(InputError, match="camera2 must be a closerange.Camera, got dict"):
        relative_orientation(xy1, xy2, cam, {"f": 50.0})
    with pytest.raises(InputError, match="options must be a closerange.lsq.Options"):
        relative_orientation(xy1, xy2, cam, options={"max_iterations": 3})
    for before, after in zip(kept, (xy1, xy2)):
        assert np.array_equal(before, after)


def test_degenerate_geometry():
    xy1, xy2, cam, R, B, X = scene(10)
    line = np.outer(np.linspace(-1, 1, 10), [3.0, 2.0])
    with pytest.raises(DegenerateGeometryError, match="points of xy1 are collinear"):
        relative_orientation(line, xy2[:10], cam)
    with pytest.raises(DegenerateGeometryError, match="points of xy2 are collinear in problem 1"):
        relative_orientation(np.stack([xy1[:10]] * 2), np.stack([xy2[:10], line]), cam)
    rotated = cam.project(R, np.zeros(3), X)  # the same perspective centre: zero baseline
    with pytest.raises(DegenerateGeometryError, match="explained by a rotation alone: the two perspective centres"):
        relative_orientation(xy1, rotated, cam)
    rng = np.random.default_rng(10)
    with pytest.raises(DegenerateGeometryError, match="explained by a rotation alone"):
        relative_orientation(xy1 + rng.normal(scale=0.002, size=xy1.shape),
                             rotated + rng.normal(scale=0.002, size=xy1.shape), cam)
    # a short but real baseline (parallax ~0.1 mm, noise 0.002 mm) is solved, within its precision
    small = cam.project(R, 0.03 * B / np.linalg.norm(B), X) + rng.normal(scale=0.002, size=xy1.shape)
    ro = relative_orientation(xy1 + rng.normal(scale=0.002, size=xy1.shape), small, cam, base=0.03)
    assert ro.converged and direction_error(ro.baseline, B) < 3 * np.sqrt(np.trace(ro.cov[:3, :3])) / 0.03
    # half of the points seen as if the right image were at -B: the same coplanarity for every
    # point, but no solution has them all in front of both images
    assert in_front(R, -B, X)
    mixed = np.r_[xy2[:12], cam.project(R, -B, X)[12:]]
    with pytest.raises(DegenerateGeometryError, match=r"no solution puts every point in front of both images: "
                       r"point\(s\) 12, 13, 14, 15, 16, 17, 18, 19 are behind"):
        relative_orientation(xy1, mixed, cam)


def test_summary_batches_and_non_convergence():
    xy1, xy2, cam, R, B, _ = scene(12)
    rng = np.random.default_rng(12)
    noisy = xy1 + rng.normal(scale=0.005, size=xy1.shape), xy2 + rng.normal(scale=0.005, size=xy2.shape)
    ro = relative_orientation(*noisy, cam, base=np.linalg.norm(B))
    text = ro.summary()
    for words in ("dependent relative orientation", "observations", "redundancy", "v^T P v", "sigma0",
                  "iterations", "termination: converged", "phi omega kappa", "baseline Bx By Bz", "Sampson"):
        assert words in text
    assert "second solution" not in text
    grid = relative_orientation(np.broadcast_to(noisy[0], (2, 3, 20, 2)), np.broadcast_to(noisy[1], (2, 3, 20, 2)), cam,
                                base=np.linalg.norm(B))
    assert grid.R.shape == (2, 3, 3, 3) and grid.cov.shape == (2, 3, 12, 12) and grid.sigma0.shape == (2, 3)
    assert grid.alternatives == [[[], [], []], [[], [], []]] and np.abs(grid.R - ro.R).max() < 1e-14
    assert "problems" in grid.summary()
    # the same estimate with any scalar sigma; sigma0 then is the ratio to it
    scaled = relative_orientation(*noisy, cam, base=np.linalg.norm(B), sigma=0.005)
    assert np.abs(scaled.R - ro.R).max() < 1e-13 and abs(scaled.sigma0 * 0.005 - ro.sigma0) < 1e-12
    assert np.allclose(scaled.residuals, ro.residuals, rtol=1e-10)
    one_step = relative_orientation(*noisy, cam, options=Options(max_iterations=1))
    assert not one_step.converged and "not converged after 1 iterations" in one_step.termination


@pytest.mark.parametrize("B", [(2.0, 0.0, 0.0), (0.0, 0.0, -2.0), (0.0, 2.0, 0.0)])
def test_baseline_along_an_axis_is_solved_directly(B):
    """With B along a coordinate axis three columns of A vanish up to rounding; the engine's
    floored equilibration must still solve it (the normal case B = (Bx, 0, 0), forward motion)."""
    rng = np.random.default_rng(12)
    cam = Camera(50.0)
    X = rng.uniform(-3, 3, (15, 3)) + [0, 0, -12]
    R = from_angles(0.3, -0.2, 0.4)
    B = np.array(B)
    xy1 = cam.project(np.eye(3), np.zeros(3), X)
    xy2 = cam.project(R, B, X)
    model = CoplanarityModel(cam.image_vectors(xy1), cam.image_vectors(xy2), None, None, np.ones(15), 2.0)
    res = adjust(model, np.concatenate([B, R.ravel()]))
    np.testing.assert_allclose(res.x, np.concatenate([B, R.ravel()]), atol=1e-12)
    ro = relative_orientation(xy1, xy2, cam, base=2.0)
    np.testing.assert_allclose(ro.R, R, atol=1e-12)
    np.testing.assert_allclose(ro.baseline, B, atol=1e-12)


# ---------------------------------------------------------------- 5, 6 and 7 points (the 5-point start)


def depths(R, B, v1, v2):
    """Independent two-ray triangulation: (lambda1, lambda2) with lambda1 v1 ~ B + lambda2 R v2 (..., n, 2)."""
    X2 = np.einsum("...ij,...nj->...ni", R, v2)
    A = np.stack([v1, -X2], axis=-1)  # (..., n, 3, 2)
    return np.einsum("...ij,...j->...i", np.linalg.pinv(A), np.broadcast_to(B[..., None, :], v1.shape))


def solutions(ro, p=None):
    """The result and its alternatives as a list of (R, B) (of problem p of a batch)."""
    if p is None:
        return [(ro.R, ro.baseline)] + ro.alternatives
    return [(ro.R[p], ro.baseline[p])] + ro.alternatives[p]


def test_five_six_seven_points_any_rotation_and_baseline():
    xy1, xy2, cam, R, B, base, kind = random_problems(31, 1000, n=7)
    v1, v2 = cam.image_vectors(xy1), cam.image_vectors(xy2)
    for n in (5, 6, 7):
        ro = relative_orientation(xy1[:, :n], xy2[:, :n], cam, base=base)
        assert int(ro.adjustment.redundancy[0]) == n - 5 and not ro.coplanar.any()
        found = np.zeros(1000, dtype=bool)
        for p in range(1000):
            for Rk, Bk in solutions(ro, p):  # every solution: a rotation, |B| = base, exact, in front
                assert np.abs(Rk @ Rk.T - np.eye(3)).max() < 1e-12 and abs(np.linalg.norm(Bk) / base[p] - 1) < 1e-12
                F = coplanarity(Bk / base[p], Rk, v1[p, :n], v2[p, :n])[0]
                assert np.abs(F).max() < 1e-9 * cam.f**2
                assert (depths(Rk, Bk, v1[p, :n], v2[p, :n]) > 0).all()
                found[p] |= max(rotation_error(Rk, R[p]), direction_error(Bk, B[p])) < 1e-8
        if n == 5:  # no redundancy: the truth is one of the solutions, in every problem
            assert found.all() and sum(map(len, ro.alternatives)) > 500
            assert np.isnan(ro.sigma0).all()
        else:  # the result itself is the truth
            err = np.maximum(rotation_error(ro.R, R), direction_error(ro.baseline, B))
            assert (err < 1e-8).all() and ro.converged.all(), err.max()
            assert all(a == [] for a in ro.alternatives)


def test_five_points_summary_names_every_solution():
    xy1, xy2, cam, R, B, X = scene(3, n=5)
    ro = relative_orientation(xy1, xy2, cam, base=np.linalg.norm(B))
    assert any(rotation_error(Rk, R) < 1e-10 and np.abs(Bk - B).max() < 1e-10 for Rk, Bk in solutions(ro))
    assert len(ro.alternatives) == len(ro.alternatives_sigma0) >= 1
    text = ro.summary()
    assert "Five points, no redundancy" in text and f"{len(ro.alternatives)} other solution(s)" in text
    assert text.count("baseline Bx By Bz       ") == len(ro.alternatives)


def test_five_coplanar_points_return_both_solutions_of_the_plane():
    xy1, xy2, cam, R, B, X = plane_scene(n=5)
    base = np.linalg.norm(B)
    ro = relative_orientation(xy1, xy2, cam, base=base)
    # the independent closed form of a plane: the two homography solutions with the points in front
    R_h, B_h = homography_candidates(cam.image_vectors(xy1), cam.image_vectors(xy2))
    v1, v2 = cam.image_vectors(xy1), cam.image_vectors(xy2)
    plane = [(Rk, Bk * base) for Rk, Bk in zip(R_h, B_h) if (depths(Rk, Bk, v1, v2) > 0).all()]
    assert len(plane) == 2
    for Rk, Bk in plane:
        assert any(rotation_error(Rs, Rk) < 1e-9 and np.abs(Bs - Bk).max() < 1e-9 * base for Rs, Bs in solutions(ro))


def critical_pair(seed):
    """A general pair (truth) of 5 points and a second exact solution with them in front of both images,
    plus two more points on the critical surface of the two: image 2 at the intersection of their two
    epipolar lines, so that both solutions fit all 7 points exactly."""
    for s in range(seed, seed + 50):
        xy1, xy2, cam, R, B, X = scene(s, n=5)
        v1, v2 = cam.image_vectors(xy1), cam.image_vectors(xy2)
        E, real = five_point_essential(v1, v2)
        E1 = np.cross(B, R.T).T  # [B]x R
        for E2 in E[real]:
            if min(np.abs(E2 / np.linalg.norm(E2) - s_ * E1 / np.linalg.norm(E1)).max() for s_ in (1, -1)) < 1e-6:
                continue
            # the orientation of E2 with the points in front (independent triangulation)
            U, _, Vt = np.linalg.svd(E2)
            W = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
            for Rc in (U @ W @ Vt, U @ W.T @ Vt):
                Rc = Rc * np.sign(np.linalg.det(Rc))
                for Bc in (U[:, 2], -U[:, 2]):
                    if not (depths(Rc, Bc, v1, v2) > 0).all():
                        continue
                    rng = np.random.default_rng(s)
                    extra1 = np.c_[rng.uniform(-8, 8, (40, 2)), np.full(40, -cam.f)]
                    extra2 = np.cross(extra1 @ E1, extra1 @ E2)  # on both epipolar lines in image 2
                    extra2 = -cam.f * extra2 / extra2[:, 2:]
                    ok = (depths(R, B, extra1, extra2) > 0).all(-1) & (depths(Rc, Bc, extra1, extra2) > 0).all(-1)
                    ok &= (np.abs(extra2[:, :2]) < 25).all(-1)
                    if ok.sum() >= 2:
                        e1, e2 = extra1[ok][:2], extra2[ok][:2]
                        return (np.r_[xy1, e1[:, :2]], np.r_[xy2, e2[:, :2]], cam, R, B,
                                (Rc, Bc * np.linalg.norm(B)))
    raise AssertionError("no critical configuration found")


def test_points_on_a_critical_surface_give_both_solutions_and_near_it_the_truth():
    xy1, xy2, cam, R, B, (R2, B2) = critical_pair(40)
    base = np.linalg.norm(B)
    for n in (6, 7):  # on the surface: both fit exactly, both are returned and named
        ro = relative_orientation(xy1[:n], xy2[:n], cam, base=base)
        found = [[rotation_error(Rk, Rt) < 1e-8 and np.abs(Bk - Bt).max() < 1e-8 * base for Rk, Bk in solutions(ro)]
                 for Rt, Bt in ((R, B), (R2, B2))]
        assert any(found[0]) and any(found[1]), found
        assert "fit the points about as well" in ro.summary()
    # the sixth point moved off the surface along its ray in image 2: the truth alone fits
    lam = depths(R, B, cam.image_vectors(xy1[5:6]), cam.image_vectors(xy2[5:6]))[0]
    point = lam[0] * cam.image_vectors(xy1[5:6])[0] * (1 + 1e-3)  # 0.1 % further along ray 1
    near1, near2 = xy1[:6].copy(), xy2[:6].copy()
    near1[5], near2[5] = cam.project(*MODEL, point[None])[0], cam.project(R, B, point[None])[0]
    ro = relative_orientation(near1, near2, cam, base=base)
    assert rotation_error(ro.R, R) < 1e-10 and np.abs(ro.baseline - B).max() < 1e-10 * base and ro.alternatives == []


# The six points of the dependent relative orientation example of Wolf and Dewitt, Elements of Photogrammetry
# (3rd ed., 2000), as distributed with B. A. Dewitt's public-domain relative orientation program relor.c
# (1998/2000; sample data file in its closing comment, e.g. github.com/pArnaud/3DCONF-relor-resect,
# original/relor.c): f = 152.113 mm, photo coordinates x1, y1, x2, y2 (mm) of points a-f, von Gruber's layout.
# The book's printed results were not available to us (searched for in 2025, not found).
WOLF_F = 152.113
WOLF_POINTS = np.array([
    [-4.878, 1.974, -97.920, -2.923], [89.307, 2.709, -1.507, -1.856], [0.261, 84.144, -90.917, 78.970],
    [90.334, 83.843, -1.571, 79.470], [-4.668, -86.821, -100.060, -95.748], [88.599, -85.274, -0.965, -94.319]])


def test_textbook_six_points_agree_with_poselib():
    """The peer is PoseLib, whose refinement minimises the same Sampson error, started from its own
    5-point RANSAC."""
    points = WOLF_POINTS
    cam = Camera(WOLF_F)
    ro = relative_orientation(points[:, :2], points[:, 2:], cam)
    assert ro.converged and int(ro.adjustment.redundancy) == 1 and ro.alternatives == []
    peer_cam = {"model": "PINHOLE", "width": 300, "height": 300, "params": [WOLF_F, WOLF_F, 0.0, 0.0]}
    pose, _ = poselib.estimate_relative_pose(points[:, :2] * [1, -1], points[:, 2:] * [1, -1], peer_cam, peer_cam,
                                             {"max_epipolar_error": 1.0, "min_iterations": 100},
                                             {"loss_type": "TRIVIAL", "max_iterations": 200, "gradient_tol": 1e-14,
                                              "step_tol": 1e-14})
    Fc = np.diag([1.0, -1.0, -1.0])
    R_peer, B_peer = Fc @ pose.R.T @ Fc, -Fc @ pose.R.T @ pose.t
    assert np.abs(ro.R - R_peer).max() < 1e-7 and np.abs(ro.baseline - B_peer / np.linalg.norm(B_peer)).max() < 1e-7
    # near-vertical photographs: small angles and a baseline along x, as in the book
    omega, phi, kappa = to_angles(ro.R, "omega-phi-kappa", degrees=True)
    assert max(abs(omega), abs(phi), abs(kappa)) < 3 and ro.baseline[0] > 0.99
    assert 0.001 < float(ro.sigma0) < 0.02  # mm: a few micrometres of measuring error


def test_textbook_six_points_in_the_books_parameters_agree_with_its_collinearity_solution():
    """The book's own estimator, as relor.c computes it: the left photo at (0, 0, f) with omega = phi = kappa
    = 0, the right photo's XL2 fixed to the mean x-parallax of the points, and omega2 phi2 kappa2 YL2 ZL2 with
    the six model points adjusted to minimise the collinearity residuals of all 24 photo coordinates (here by
    scipy's least_squares on Camera.project). Conversion to closerange: relor's M (object -> photo) is R^T,
    and its M(omega, phi, kappa) is closerange's "omega-phi-kappa" of R (both Romega Rphi Rkappa, primary
    axis X); the right perspective centre is (0, 0, f) + B XL2 / Bx. Both are maximum-likelihood to first
    order; they agree far below relor's printed 4 decimals (deg, mm)."""
    points, cam = WOLF_POINTS, Camera(WOLF_F)
    left = np.array([0.0, 0.0, WOLF_F])
    XL2 = np.mean(points[:, 0] - points[:, 2])

    def residuals(p):
        X = p[5:].reshape(-1, 3)
        right = cam.project(from_angles(*p[:3], convention="omega-phi-kappa"), [XL2, p[3], p[4]], X)
        return np.r_[(cam.project(np.eye(3), left, X) - points[:, :2]).ravel(), (right - points[:, 2:]).ravel()]

    start = np.r_[0.0, 0.0, 0.0, 0.0, WOLF_F, np.c_[points[:, :2], np.zeros(6)].ravel()]  # relor's start
    book = least_squares(residuals, start, xtol=1e-15, ftol=1e-15, gtol=1e-15).x
    ro = relative_orientation(points[:, :2], points[:, 2:], cam)
    angles = to_angles(ro.R, "omega-phi-kappa", degrees=True)
    centre = left + ro.baseline * XL2 / ro.baseline[0]
    assert np.abs(angles - np.degrees(book[:3])).max() < 1e-6
    assert np.abs(centre[1:] - book[3:5]).max() < 1e-6


def test_von_gruber_six_points_monte_carlo():
    """Six points in von Gruber's layout (the principal points and their neighbours across the model):
    redundancy 1, so sigma0^2 follows chi^2(1); its mean and the spread of the five free parameters
    must agree with the adjustment's a priori covariance."""
    cam = Camera(150.0)
    X = np.array([[0.0, 0, -1.5], [0.6, 0, -1.5], [0, 0.6, -1.5], [0.6, 0.6, -1.55], [0, -0.6, -1.45],
                  [0.6, -0.6, -1.5]])
    R, B = from_angles(2, -1.5, 3, degrees=True), np.array([0.6, 0.02, -0.01])
    exact = np.stack([cam.project(*MODEL, X), cam.project(R, B, X)])
    noise = np.stack([np.random.default_rng((77, k)).normal(size=exact.shape) for k in range(2000)])
    observed = exact + 0.005 * noise
    ro = relative_orientation(observed[:, 0], observed[:, 1], cam, base=np.linalg.norm(B), sigma=0.005)
    assert ro.converged.all() and int(ro.adjustment.redundancy[0]) == 1
    assert abs((ro.sigma0**2).mean() - 1) < 0.1, (ro.sigma0**2).mean()  # chi^2(1): std of the mean 0.032
    errors, J = free_parameters(ro, R, B)
    predicted = np.sqrt(np.einsum("ij,kjl,il->ki", J, ro.cofactor, J).mean(axis=0))
    ratio = np.sqrt((errors**2).mean(axis=0)) / predicted
    assert np.all((ratio > 0.9) & (ratio < 1.1)), ratio


@pytest.mark.parametrize("n", [30, 6])
def test_a_batch_of_cameras_gives_the_per_problem_results(n):
    count = 6
    rng = np.random.default_rng(21)
    xy1, xy2, _, _, _, base, _ = random_problems(22, count, n=n)
    f1, f2 = rng.uniform(20.0, 60.0, (2, count))
    k1 = rng.uniform(-5e-5, 5e-5, count) * (n > 6)  # a distortion the six-point problems cannot absorb
    left = Camera(f1, rng.uniform(-0.2, 0.2, count), 0.1, Brown(k1=k1))
    right = Camera(f2, 0.05, rng.uniform(-0.2, 0.2, count))
    # the pairs were made with f = 50: other cameras read the same points as other (still exact) images
    xy1, xy2 = xy1 * f1[:, None, None] / 50.0, xy2 * f2[:, None, None] / 50.0
    xy1 = xy1 + rng.normal(scale=1e-4, size=xy1.shape)
    together = relative_orientation(xy1, xy2, left, right, base=base)
    for i in range(count):
        alone = relative_orientation(xy1[i], xy2[i], Camera(f1[i], left.x0[i], 0.1, Brown(k1=k1[i])),
                                     Camera(f2[i], 0.05, right.y0[i]), base=base[i])
        for name in ("R", "baseline", "residuals", "sigma0", "cofactor"):
            b = getattr(alone, name)
            assert np.abs(getattr(together, name)[i] - b).max() <= 1e-12 * max(np.abs(b).max(), 1e-300), name
        assert len(together.alternatives[i]) == len(alone.alternatives)
    with pytest.raises(InputError, match="camera1"):
        relative_orientation(xy1[:2], xy2[:2], left, right, base=base[:2])
