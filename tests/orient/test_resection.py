"""Space resection (Lu Jue section 2): model, closed-form starts, chain, statistics, bad input."""

import cv2
import numpy as np
import pytest
from helpers import assert_jacobian
from scipy.spatial.transform import Rotation

import closerange
from closerange import lsq, rotation
from closerange.exceptions import DatumDefectError, DegenerateGeometryError, InputError
from closerange.orient.resection import (
    START_SLOTS,
    ResectionModel,
    resection,
    resection_start,
)
from closerange.simulate.house import house

CAMERA = closerange.Camera(20.0, x0=0.1, y0=-0.2)


# --------------------------------------------------------------------------
# synthetic problems with known truth
# --------------------------------------------------------------------------
def rotation_error(R, R_true):
    """Angle (rad) of R^T R_true, accurate for small angles."""
    return 2 * np.arcsin(np.linalg.norm(R - R_true, axis=(-2, -1)) / (2 * np.sqrt(2)))


def object_size(XYZ):
    return np.linalg.norm(XYZ - XYZ.mean(axis=-2, keepdims=True), axis=-1).max(axis=-1)


def camera_frame_points(rng, count, n, half_fov, kind):
    """Points (count, n, 3) in the image frame (camera looks along -z), inside the field.

    kind: "volume" (depths 0.5-1.5 x d0), "planar" (plane tilted < 30 deg from
    fronto-parallel), "oblique" (tilt 30-75 deg), "nearly planar" (tilt < 70 deg,
    thickness 1e-3 .. 1e-2 of the extent along the normal)."""
    t = np.tan(half_fov)
    d0 = rng.uniform(5.0, 50.0, (count, 1))
    if kind == "volume":
        rays = np.concatenate([rng.uniform(-t, t, (count, n, 2)), -np.ones((count, n, 1))], axis=-1)
        return rays * (d0 * rng.uniform(0.5, 1.5, (count, n)))[..., None]
    low, high = {"planar": (0, 30), "oblique": (30, 75), "nearly planar": (0, 70)}[kind]
    tilt = np.radians(rng.uniform(low, high, count))
    azimuth = rng.uniform(0, 2 * np.pi, count)
    normal = np.stack([np.sin(tilt) * np.cos(azimuth), np.sin(tilt) * np.sin(azimuth), np.cos(tilt)], axis=-1)
    rays = np.concatenate([rng.uniform(-t, t, (count, 400, 2)), -np.ones((count, 400, 1))], axis=-1)
    depth = -d0 * normal[:, 2:] / np.einsum("ci,cmi->cm", normal, rays)  # ray meets the plane through (0, 0, -d0)
    usable = (depth > 0.3 * d0) & (depth < 3 * d0)
    first = np.argsort(~usable, axis=1, kind="stable")[:, :n]
    assert np.take_along_axis(usable, first, axis=1).all()
    u = np.take_along_axis(rays * depth[..., None], first[..., None], axis=1)
    if kind == "nearly planar":
        thickness = 10 ** rng.uniform(-3, -2, (count, 1)) * object_size(u)[:, None]
        u = u + normal[:, None] * (thickness * rng.uniform(-0.5, 0.5, (count, n)))[..., None]
    return u


def random_problems(seed, n, half_fov_deg, kinds, camera=CAMERA):
    """Noise-free problems: rotations uniform over SO(3), centres in a 200 m cube.

    kinds: sequence of (kind, count). Returns xy, XYZ, R, centers."""
    count = sum(c for _, c in kinds)
    rng = np.random.default_rng(seed)
    R = Rotation.random(count, random_state=seed).as_matrix()
    centers = rng.uniform(-100, 100, (count, 3))
    u = np.concatenate([camera_frame_points(rng, c, n, np.radians(half_fov_deg), k) for k, c in kinds])
    XYZ = centers[:, None] + np.einsum("cij,cnj->cni", R, u)
    return camera.project(R, centers, XYZ), XYZ, R, centers


def assert_truth(eo, R, centers, XYZ, tol):
    rot = rotation_error(eo.R, R)
    cen = np.linalg.norm(eo.center - centers, axis=-1) / object_size(XYZ)
    assert rot.max() < tol and cen.max() < tol, f"worst rotation {rot.max():.3g} rad, centre {cen.max():.3g}"
    return rot, cen


# --------------------------------------------------------------------------
# the model: Jacobians against central differences, the conditions
# --------------------------------------------------------------------------
def test_observation_equations_jacobian():
    rng = np.random.default_rng(1)
    xy, XYZ, R, centers = random_problems(1, 8, 40, [("volume", 1)])
    camera = closerange.Camera(20.0, 0.1, -0.2, closerange.Brown(k1=1e-4, p1=1e-5))
    model = ResectionModel(camera, xy[0], XYZ[0])
    # anywhere, not only at a rotation: the nine elements are free unknowns
    x = np.concatenate([centers[0], (R[0] + 0.05 * rng.normal(size=(3, 3))).ravel()])

    def computed(x):
        return model.observed.ravel() - model.linearize(x)[0]

    assert_jacobian(computed, lambda x: model.linearize(x)[1], x)


def _printed_conditions(e):
    """Eq. 3/6 as printed: row norms with column products."""
    a1, a2, a3, b1, b2, b3, c1, c2, c3 = e
    W = np.array([a1**2 + a2**2 + a3**2 - 1, b1**2 + b2**2 + b3**2 - 1, c1**2 + c2**2 + c3**2 - 1,
                  a1 * a2 + b1 * b2 + c1 * c2, a1 * a3 + b1 * b3 + c1 * c3, a2 * a3 + b2 * b3 + c2 * c3])
    C = np.array([
        [2 * a1, 2 * a2, 2 * a3, 0, 0, 0, 0, 0, 0], [0, 0, 0, 2 * b1, 2 * b2, 2 * b3, 0, 0, 0],
        [0, 0, 0, 0, 0, 0, 2 * c1, 2 * c2, 2 * c3], [a2, a1, 0, b2, b1, 0, c2, c1, 0],
        [a3, 0, a1, b3, 0, b1, c3, 0, c1], [0, a3, a2, 0, b3, b2, 0, c3, c2],
    ])
    return W, np.concatenate([np.zeros((6, 3)), C], axis=1)


def test_conditions_keep_full_rank_where_the_printed_eq_3_does_not():
    """At kappa = 45 deg the printed eq. 3/6 lose rank and the engine meets singular normal equations;
    with R^T R = I the same adjustment converges to the truth."""
    R = rotation.from_angles(0.0, 0.0, 45.0, degrees=True)
    XYZ = np.random.default_rng(4).uniform(-5, 5, (10, 3)) + [0, 0, -30]
    xy = CAMERA.project(R, np.zeros(3), XYZ)
    x0 = np.concatenate([[0.1, -0.2, 0.3], rotation.from_angles(0.02, -0.03, np.radians(44)).ravel()])
    assert_jacobian(lambda x: _printed_conditions(x[3:])[0], lambda x: _printed_conditions(x[3:])[1], x0)
    assert np.linalg.svd(_printed_conditions(R.ravel())[1], compute_uv=False)[-1] < 1e-12
    assert np.linalg.svd(rotation.orthogonality(R)[1], compute_uv=False)[-1] > 0.5

    class Printed(ResectionModel):
        def conditions(self, x):
            return _printed_conditions(x[3:])

    with pytest.raises(DatumDefectError, match="singular"):
        lsq.adjust(Printed(CAMERA, xy, XYZ), x0)
    result = lsq.adjust(ResectionModel(CAMERA, xy, XYZ), x0)
    assert result.converged and rotation_error(result.x[3:].reshape(3, 3), R) < 1e-13
    eo = resection(xy, XYZ, CAMERA)
    assert rotation_error(eo.R, R) < 1e-13 and np.abs(eo.center).max() < 1e-12


# --------------------------------------------------------------------------
# noise-free truth
# --------------------------------------------------------------------------
def test_noise_free_house_image_1():
    h = house()
    xy = h.camera.project(h.R[0], h.centers[0], h.points)
    eo = resection(xy, h.points, h.camera)
    assert eo.R.shape == (3, 3) and eo.center.shape == (3,) and eo.residuals.shape == (25, 2)
    assert eo.cov.shape == eo.cofactor.shape == (12, 12) and np.ndim(eo.sigma0) == 0
    assert rotation_error(eo.R, h.R[0]) < 1e-13
    assert np.linalg.norm(eo.center - h.centers[0]) < 1e-12 * 10
    assert np.abs(eo.angles(degrees=True) - [-30, 0, 0]).max() < 1e-11
    assert np.abs(eo.residuals).max() < 1e-12 and eo.converged and str(eo.start) == "dlt"
    assert eo.adjustment.redundancy == 50 - 12 + 6


@pytest.mark.parametrize("kernel", ["numpy", "auto"])
def test_1000_random_problems_any_rotation_in_one_batch(kernel):
    """Uniform SO(3), 25 points; half over a wide field (50 deg half angle), half over a normal one
    (20 deg); volumes, planes, oblique planes and nearly planar sets; one call, then spot checks; on the array
    path and the default (the kernel where numba is installed)."""
    options = lsq.Options(kernel=kernel)
    kinds = [("volume", 200), ("planar", 100), ("oblique", 100), ("nearly planar", 100)]
    problems = [random_problems(seed, 25, fov, kinds) for seed, fov in ((10, 50), (11, 20))]
    xy, XYZ, R, centers = (np.concatenate(a) for a in zip(*problems))
    eo = resection(xy, XYZ, CAMERA, options=options)
    assert eo.R.shape == (1000, 3, 3) and eo.residuals.shape == (1000, 25, 2) and eo.converged.all()
    assert_truth(eo, R, centers, XYZ, 1e-8)
    starts = dict(zip(*np.unique(eo.start, return_counts=True)))
    assert starts.get("dlt", 0) >= 400 and starts.get("homography", 0) >= 300  # both starts are exercised
    for i in range(0, 1000, 97):
        one = resection(xy[i], XYZ[i], CAMERA, options=options)
        assert_truth(one, R[i], centers[i], XYZ[i], 1e-8)
        assert rotation_error(one.R, eo.R[i]) < 1e-12
        assert np.linalg.norm(one.center - eo.center[i]) < 1e-12 * object_size(XYZ[i])


@pytest.mark.parametrize("n", [4, 5])
def test_four_and_five_points_any_rotation(n):
    kinds = [("volume", 150), ("planar", 50), ("oblique", 50), ("nearly planar", 50)]
    xy, XYZ, R, centers = random_problems(20 + n, n, 35, kinds)
    eo = resection(xy, XYZ, CAMERA)
    assert eo.converged.all()
    assert_truth(eo, R, centers, XYZ, 1e-8)
    assert (eo.start[:150] == "p3p").all()


def test_three_points_every_p3p_solution_in_front_the_truth_among_them():
    """No redundancy: up to four exact solutions, each refined, the others in .alternatives; with a
    fourth point the result itself is the truth."""
    kinds = [("volume", 500), ("planar", 250), ("oblique", 250)]
    xy, XYZ, R, centers = random_problems(40, 4, 40, kinds)
    eo = resection(xy[:, :3], XYZ[:, :3], CAMERA)
    assert eo.R.shape == (1000, 3, 3) and len(eo.alternatives) == 1000 and (eo.start == "p3p").all()
    assert int(eo.adjustment.redundancy[0]) == 0 and np.isnan(eo.sigma0).all()
    size = object_size(XYZ[:, :3])
    found = np.zeros(1000, dtype=bool)
    for p in range(1000):
        for Rk, Ck in [(eo.R[p], eo.center[p])] + eo.alternatives[p]:  # every solution exact and in front
            assert np.abs(Rk @ Rk.T - np.eye(3)).max() < 1e-12 and np.linalg.det(Rk) > 0
            u = (XYZ[p, :3] - Ck) @ Rk  # image-frame vectors
            assert (u[:, 2] < 0).all()
            assert np.abs(CAMERA.project(Rk, Ck, XYZ[p, :3]) - xy[p, :3]).max() < 1e-9 * CAMERA.f
            found[p] |= max(rotation_error(Rk, R[p]), np.linalg.norm(Ck - centers[p]) / size[p]) < 1e-8
        assert len(eo.alternatives[p]) <= 3
    assert found.all() and sum(map(len, eo.alternatives)) > 500
    four = resection(xy, XYZ, CAMERA)
    assert_truth(four, R, centers, XYZ, 1e-8)
    assert all(a == [] for a in four.alternatives)


def test_three_points_summary_and_a_single_problem():
    xy, XYZ, R, centers = random_problems(41, 3, 30, [("volume", 20)])
    many = [k for k in range(20) if len(resection(xy[k], XYZ[k], CAMERA).alternatives) >= 1]
    eo = resection(xy[many[0]], XYZ[many[0]], CAMERA)
    solutions = [(eo.R, eo.center)] + eo.alternatives
    assert any(rotation_error(Rk, R[many[0]]) < 1e-8 for Rk, _ in solutions)
    text = eo.summary()
    assert f"three points: no redundancy, and {len(eo.alternatives)} other solution(s)" in text
    assert text.count("    centre ") == len(eo.alternatives)
    batch = resection(xy, XYZ, CAMERA).summary()
    assert f"three points: {len(many)} of 20 problems have other solutions in .alternatives" in batch


def test_closed_form_starts_alone_are_exact_for_noise_free_data():
    """DLT (volume), homography (plane) and one of the P3P candidates reproduce the truth unrefined."""
    for kind, n, slot in (("volume", 12, 0), ("planar", 12, 1), ("oblique", 12, 1)):
        xy, XYZ, R, centers = random_problems(30, n, 40, [(kind, 50)])
        start = resection_start(xy, XYZ, CAMERA)
        assert start.R.shape == (50, 6, 3, 3) and start.method[slot] == START_SLOTS[slot]
        assert start.valid[:, slot].all() and start.in_front[:, slot].all()
        assert rotation_error(start.R[:, slot], R).max() < 1e-9
        assert (np.linalg.norm(start.center[:, slot] - centers, axis=-1) / object_size(XYZ)).max() < 1e-9
    xy, XYZ, R, centers = random_problems(31, 4, 40, [("volume", 200)])
    start = resection_start(xy, XYZ, CAMERA)
    err = np.where(start.valid[:, 2:], rotation_error(start.R[:, 2:], R[:, None]), np.inf)
    assert not start.valid[:, 0].any() and (err.min(axis=1) < 1e-8).all()  # no DLT for four points
    # one problem: no batch dimension
    one = resection_start(xy[0], XYZ[0], CAMERA)
    assert one.R.shape == (6, 3, 3) and one.valid.shape == (6,)


def test_plane_plus_one_point_falls_back_to_p3p():
    """24 coplanar points and one off the plane: the DLT has a two-dimensional null space."""
    rng = np.random.default_rng(5)
    XYZ = np.concatenate([np.c_[rng.uniform(0, 10, (24, 2)), np.zeros(24)], [[5.0, 5.0, 4.0]]])
    R = rotation.from_angles(150, -40, 70, degrees=True)
    center = np.array([5.0, 5.0, 0.0]) - 30 * R @ [0, 0, -1.0]
    xy = CAMERA.project(R, center, XYZ)
    start = resection_start(xy, XYZ, CAMERA)
    assert not start.valid[0] and not start.valid[1] and start.valid[2:].any()
    eo = resection(xy, XYZ, CAMERA)
    assert str(eo.start) == "p3p" and rotation_error(eo.R, R) < 1e-12
    assert np.linalg.norm(eo.center - center) < 1e-11


@pytest.mark.parametrize("kernel", ["numpy", "auto"])
@pytest.mark.parametrize("n, half_fov", [(25, 6), (8, 15), (5, 30)])
def test_noisy_problems_reach_the_minimum_next_to_the_truth(n, half_fov, kernel):
    """With noise the kept solution is as good (v^T P v) as the refinement started at the truth,
    in narrow fields too, where planar targets have a second local minimum."""
    kinds = [("volume", 100), ("oblique", 100), ("planar", 50), ("nearly planar", 50)]
    xy, XYZ, R, centers = random_problems(40 + n, n, half_fov, kinds)
    xy = xy + np.random.default_rng(40 + n).normal(0, 0.002, xy.shape)
    eo = resection(xy, XYZ, CAMERA, options=lsq.Options(kernel=kernel))
    truth_started = lsq.adjust(ResectionModel(CAMERA, xy, XYZ), np.concatenate([centers, R.reshape(-1, 9)], -1))
    assert (eo.adjustment.vtpv <= truth_started.vtpv * (1 + 1e-9)).all()


def test_a_candidate_with_singular_normal_equations_does_not_fail_the_batch():
    """The engine flags the failing candidate (here a start with R = 0, whose orthogonality
    conditions have no rank) and refines the others."""
    xy, XYZ, R, centers = random_problems(45, 10, 40, [("volume", 5)])
    x0 = np.concatenate([centers, R.reshape(-1, 9)], axis=-1)
    x0[3, 3:] = 0.0
    with np.errstate(all="ignore"):  # the candidate with R = 0 divides by zero depths
        refined = lsq.adjust(ResectionModel(CAMERA, xy, XYZ), x0, raise_singular=False)
    failed = refined.singular
    assert failed.tolist() == [False, False, False, True, False]
    assert np.abs(refined.x[~failed] - x0[~failed]).max() < 1e-9
    # a problem where no start can be refined is named
    xy[1] = xy[1, 0]  # all image points at one place
    with pytest.raises(DatumDefectError, match="resection in problem 1: every closed-form start failed to refine"):
        resection(xy, XYZ, CAMERA)


def test_distortion_is_corrected_before_the_adjustment():
    """Measured points chosen first, object points placed on their corrected rays."""
    camera = closerange.Camera(20.0, 0.1, -0.2, closerange.Brown(k1=-2e-4, k2=1e-7, p1=1e-5, p2=-2e-5, b1=1e-4))
    rng = np.random.default_rng(6)
    xy = rng.uniform(-15, 15, (20, 2))
    R = rotation.from_angles(40, 100, -60, degrees=True)
    center = np.array([3.0, -2.0, 7.0])
    rays = camera.image_vectors(xy)
    XYZ = center + rng.uniform(10, 30, (20, 1)) * (rays / np.linalg.norm(rays, axis=-1, keepdims=True)) @ R.T
    eo = resection(xy, XYZ, camera)
    assert rotation_error(eo.R, R) < 1e-12 and np.linalg.norm(eo.center - center) < 1e-11
    assert np.abs(eo.residuals).max() < 1e-11


def test_weights_per_point_and_coordinate():
    """A gross error on a point with a huge sigma leaves the others' exact solution intact;
    scalar, per point and per coordinate sigma of equal value give the same result."""
    xy, XYZ, R, centers = random_problems(50, 12, 40, [("volume", 1)])
    xy, XYZ, R, center = xy[0], XYZ[0], R[0], centers[0]
    bad = xy.copy()
    bad[3] += [5.0, -4.0]
    sigma = np.full(12, 0.001)
    sigma[3] = 1e4
    eo = resection(bad, XYZ, CAMERA, sigma=sigma)
    assert rotation_error(eo.R, R) < 1e-9 and np.linalg.norm(eo.center - center) < 1e-9 * object_size(XYZ)
    noisy = xy + np.random.default_rng(50).normal(0, 0.01, xy.shape)
    ref = resection(noisy, XYZ, CAMERA, sigma=0.01)
    for s in (np.full(12, 0.01), np.full((12, 2), 0.01)):
        other = resection(noisy, XYZ, CAMERA, sigma=s)
        assert np.allclose(other.cofactor, ref.cofactor, rtol=1e-9, atol=0) and np.allclose(other.center, ref.center)


def test_batch_shapes_and_broadcasting():
    xy, XYZ, R, centers = random_problems(60, 9, 40, [("volume", 6)])
    eo = resection(xy.reshape(2, 3, 9, 2), XYZ.reshape(2, 3, 9, 3), CAMERA, sigma=0.01)
    assert eo.R.shape == (2, 3, 3, 3) and eo.center.shape == (2, 3, 3) and eo.sigma0.shape == (2, 3)
    assert eo.cov.shape == (2, 3, 12, 12) and eo.residuals.shape == (2, 3, 9, 2) and eo.start.shape == (2, 3)
    assert eo.eo_cov().shape == (2, 3, 6, 6) and eo.angles().shape == (2, 3, 3)
    assert np.allclose(eo.center.reshape(6, 3), centers, rtol=0, atol=1e-10)
    # shared object points, many measurement sets
    same = np.broadcast_to(xy[0], (4, 9, 2))
    eo = resection(same, XYZ[0], CAMERA)
    assert eo.center.shape == (4, 3) and np.allclose(eo.center, centers[0], rtol=0, atol=1e-10)


def test_eo_cov_and_summary():
    h = house()
    xy = h.image_points(noise_mm=0.01, seed=3)[0]
    eo = resection(xy, h.points, h.camera)
    assert np.allclose(eo.eo_cov(), eo.sigma0**2 * eo.eo_cov(a_priori=True), rtol=1e-12, atol=0)
    assert np.allclose(eo.cov, eo.sigma0**2 * eo.cofactor, rtol=1e-12, atol=0)
    std = np.sqrt(np.diagonal(eo.eo_cov()))
    assert np.allclose(std[:3], np.sqrt(np.diagonal(eo.cov)[:3]), rtol=1e-12)
    text = eo.summary()
    assert "Space resection" in text and "v^T P v" in text and "termination: converged" in text
    assert "start: normalised linear DLT" in text and "phi [deg]" in text and f"{std[0]:.3g}" in text
    other = eo.summary("omega-phi-kappa")
    assert "(omega-phi-kappa)" in other and f"{eo.angles('omega-phi-kappa', degrees=True)[1]:.6f}" in other
    # labelled in the convention's order; omega = atan2(-b3, c3), phi = asin(a3) of Romega Rphi' Rkappa
    rows = [line.split("[deg]") for line in other.splitlines() if "[deg]" in line]
    R = h.R[0]
    truth = np.degrees([np.arctan2(-R[1, 2], R[2, 2]), np.arcsin(R[0, 2])])
    assert [name.strip() for name, _ in rows] == ["omega", "phi", "kappa"]
    np.testing.assert_allclose([float(v.split("+-")[0]) for _, v in rows[:2]], truth, atol=0.01)
    batch = resection(h.image_points(noise_mm=0.01, seed=3, trials=3)[:, 0], h.points, h.camera).summary()
    assert "problems" in batch and "starts: dlt 3" in batch


# --------------------------------------------------------------------------
# noise: predicted against empirical precision
# --------------------------------------------------------------------------
def test_monte_carlo_precision_and_sigma0_house_image_1():
    """400 replayable seeds in one call, 0.01 mm noise: empirical std / predicted within 0.85-1.15,
    mean error within 4 standard errors of 0, sigma0 averages to the noise within 5 %."""
    h = house()
    trials, noise = 400, 0.01
    xy = h.image_points(noise_mm=noise, seed=2024, trials=trials)[:, 0]
    eo = resection(xy, h.points, h.camera, sigma=noise)
    d_angles = np.angle(np.exp(1j * (eo.angles() - rotation.to_angles(h.R[0]))))
    errors = np.concatenate([eo.center - h.centers[0], d_angles], axis=-1)
    predicted = np.sqrt(np.diagonal(eo.eo_cov(a_priori=True), axis1=-2, axis2=-1).mean(axis=0))
    ratio = errors.std(axis=0, ddof=1) / predicted
    assert ((ratio > 0.85) & (ratio < 1.15)).all(), ratio
    assert (np.abs(errors.mean(axis=0)) < 4 * predicted / np.sqrt(trials)).all()
    assert abs(eo.sigma0.mean() - 1.0) < 0.05  # with sigma given, sigma0 is dimensionless
    unit = resection(xy, h.points, h.camera)
    assert abs(unit.sigma0.mean() / noise - 1.0) < 0.05
    assert np.allclose(unit.center, eo.center, rtol=0, atol=1e-9)


def test_same_estimate_as_opencv_solvepnp():
    """OpenCV's camera looks along +z with y down: X_cv = F u, F = diag(1, -1, -1), u = R^T (X - C), so
    R_cv = F R^T, t = -F R^T C, and its image point is (x, -y) with K = [[f, 0, x0], [0, f, -y0], [0, 0, 1]]."""
    h = house()
    camera = closerange.Camera(50.0, x0=0.3, y0=-0.2)
    xy = camera.project(h.R[0], h.centers[0], h.points)
    xy = xy + np.random.default_rng(7).normal(0, 0.01, xy.shape)
    eo = resection(xy, h.points, camera)
    K = np.array([[camera.f, 0, camera.x0], [0, camera.f, -camera.y0], [0, 0, 1.0]])
    ok, rvec, tvec = cv2.solvePnP(h.points, xy * [1, -1], K, None, flags=cv2.SOLVEPNP_ITERATIVE)
    assert ok
    R_cv = cv2.Rodrigues(rvec)[0]
    R = R_cv.T @ np.diag([1.0, -1, -1])
    center = -R_cv.T @ tvec[:, 0]
    assert rotation_error(R, eo.R) < 1e-6 and np.linalg.norm(center - eo.center) / 10 < 1e-6
    # a real comparison: the two agree far better than either matches the truth
    assert rotation_error(eo.R, h.R[0]) > 1e-5 and np.linalg.norm(eo.center - h.centers[0]) > 1e-4


# --------------------------------------------------------------------------
# bad input: one clear message each
# --------------------------------------------------------------------------
def _valid():
    xy, XYZ, _, _ = random_problems(70, 8, 40, [("volume", 2)])
    return xy, XYZ


def test_points_behind_the_camera_are_named():
    """Three points mirrored through the centre project to the same image points."""
    xy, XYZ, R, centers = random_problems(71, 12, 40, [("volume", 1)])
    xy, XYZ, center = xy[0], XYZ[0].copy(), centers[0]
    XYZ[[3, 7, 11]] = 2 * center - XYZ[[3, 7, 11]]
    with pytest.raises(DegenerateGeometryError, match=r"object points of rows \[3, 7, 11\] lie behind the camera"):
        resection(xy, XYZ, CAMERA)


@pytest.mark.parametrize("change, error, message", [
    (lambda xy, XYZ: (xy[0, :, :1], XYZ[0]), InputError, r"xy must have shape \(\.\.\., n, 2\), got \(8, 1\)"),
    (lambda xy, XYZ: (xy[0], XYZ[0, :, :2]), InputError, r"XYZ must have shape \(\.\.\., n, 3\)"),
    (lambda xy, XYZ: (xy[0], XYZ[0, :7]), InputError, "same number of points, got 8 and 7"),
    (lambda xy, XYZ: (xy[0, :2], XYZ[0, :2]), InputError, "at least 3 points, got 2"),
    (lambda xy, XYZ: (np.where(np.arange(8)[:, None] == 5, np.nan, xy[0]), XYZ[0]), InputError,
     "xy contains NaN or infinite values at point 5"),
    (lambda xy, XYZ: (xy, np.where((np.arange(2)[:, None, None] == 1) & (np.arange(8)[:, None] == 2), np.inf, XYZ)),
     InputError, "XYZ contains NaN or infinite values at point 2 in problem 1"),
    (lambda xy, XYZ: (xy[0], np.where(np.arange(8)[:, None] == 6, XYZ[0, 2], XYZ[0])), InputError,
     "object points 2 and 6 are identical"),
    (lambda xy, XYZ: (xy[0], np.linspace(0, 1, 8)[:, None] * [1.0, 2.0, 3.0]), DegenerateGeometryError,
     "all object points are collinear"),
    (lambda xy, XYZ: (np.stack([xy] * 3), np.stack([XYZ] * 4)), InputError, "do not broadcast"),
])
def test_bad_input(change, error, message):
    xy, XYZ = change(*_valid())
    with pytest.raises(error, match=message):
        resection(xy, XYZ, CAMERA)


def test_bad_sigma_camera_options():
    xy, XYZ = _valid()
    with pytest.raises(InputError, match=r"sigma must be positive and finite; point 4"):
        resection(xy[0], XYZ[0], CAMERA, sigma=np.where(np.arange(8) == 4, 0.0, 0.01))
    with pytest.raises(InputError, match="sigma must be a positive finite number"):
        resection(xy[0], XYZ[0], CAMERA, sigma=-1.0)
    with pytest.raises(InputError, match=r"sigma must be a scalar or have shape \(\.\.\., n\)"):
        resection(xy[0], XYZ[0], CAMERA, sigma=np.ones(5))
    with pytest.raises(InputError, match="camera must be a closerange.Camera"):
        resection(xy[0], XYZ[0], 50.0)
    with pytest.raises(InputError, match="options must be a closerange.lsq.Options"):
        resection(xy[0], XYZ[0], CAMERA, options={"max_iterations": 3})


def test_inputs_are_not_modified():
    xy, XYZ = _valid()
    sigma = np.full((2, 8, 2), 0.01)
    copies = xy.copy(), XYZ.copy(), sigma.copy()
    resection(xy, XYZ, CAMERA, sigma=sigma)
    resection_start(xy, XYZ, CAMERA)
    assert all(np.array_equal(a, b) for a, b in zip((xy, XYZ, sigma), copies))


# --------------------------------------------------------------------------
# the compiled kernel and batches of cameras
# --------------------------------------------------------------------------
def _noisy_mix(seed, n=12):
    xy, XYZ, R, centers = random_problems(seed, n, 30.0, (("volume", 12), ("oblique", 6), ("nearly planar", 6)))
    return xy + np.random.default_rng(seed + 1).normal(scale=2e-3, size=xy.shape), XYZ, R, centers


@pytest.mark.parametrize("weighted", [False, True])
def test_compiled_kernel_gives_the_numbers_of_the_array_path(weighted):
    """To 1e-10 (the pose relative, residuals relative to f, sigma0 and cofactors relative): the default takes
    the kernel where numba is installed, the array path where it is not."""
    xy, XYZ, R, centers = _noisy_mix(5)
    sigma = np.random.default_rng(6).uniform(1e-3, 3e-3, xy.shape) if weighted else None
    compiled = resection(xy, XYZ, CAMERA, sigma, lsq.Options(kernel="numba"))
    array = resection(xy, XYZ, CAMERA, sigma, lsq.Options(kernel="numpy"))
    np.testing.assert_array_equal(compiled.start, array.start)
    np.testing.assert_array_equal(compiled.iterations, array.iterations)

    def assert_same(a, b):
        assert np.abs(a.R - b.R).max() <= 1e-10 and np.abs(a.center - b.center).max() <= 1e-10 * object_size(XYZ).max()
        assert np.abs(a.residuals - b.residuals).max() <= 1e-10 * CAMERA.f
        for name in ("sigma0", "cofactor"):
            x, y = getattr(a, name), getattr(b, name)
            assert np.abs(x - y).max() <= 1e-10 * np.abs(y).max(), name

    assert_same(compiled, array)
    for i in (0, 13, 20):  # single calls on the default options
        one = resection(xy[i], XYZ[i], CAMERA, None if sigma is None else sigma[i])
        assert_same(one, resection(xy[i], XYZ[i], CAMERA, None if sigma is None else sigma[i],
                                   lsq.Options(kernel="numpy")))
    exact = resection(*random_problems(7, 10, 30.0, (("volume", 8), ("planar", 8)))[:2], CAMERA,
                      options=lsq.Options(kernel="numba"))
    truth = random_problems(7, 10, 30.0, (("volume", 8), ("planar", 8)))
    assert_truth(exact, truth[2], truth[3], truth[1], 1e-12)


def test_kernel_option_is_checked():
    with pytest.raises(InputError, match="kernel"):
        lsq.Options(kernel="fortran")


@pytest.mark.parametrize("kernel", ["numpy", "numba"])
def test_a_batch_of_cameras_gives_the_per_problem_results(kernel):
    rng = np.random.default_rng(11)
    count = 8
    f = rng.uniform(10.0, 40.0, count)
    x0, y0 = rng.uniform(-0.3, 0.3, (2, count))
    k1 = rng.uniform(-1e-4, 1e-4, count)
    cameras = [closerange.Camera(f[i], x0[i], y0[i], closerange.Brown(k1=k1[i], p1=2e-6)) for i in range(count)]
    xy, XYZ, R, centers = random_problems(12, 10, 25.0, (("volume", 6), ("nearly planar", 2)))
    # measured = the point whose correction is the projection (first order is enough: any xy will do)
    xy = xy + rng.normal(scale=1e-3, size=xy.shape)
    batch = closerange.Camera(f, x0, y0, closerange.Brown(k1=k1, p1=2e-6))
    options = lsq.Options(kernel=kernel)
    together = resection(xy, XYZ, batch, options=options)
    for i in range(count):
        alone = resection(xy[i], XYZ[i], cameras[i], options=options)
        for name in ("R", "center", "residuals", "sigma0", "cofactor"):
            b = getattr(alone, name)
            assert np.abs(getattr(together, name)[i] - b).max() <= 1e-12 * max(np.abs(b).max(), 1e-300), name
        assert str(together.start[i]) == str(alone.start)
    with pytest.raises(InputError, match="camera"):
        resection(xy[:3], XYZ[:3], batch, options=options)


@pytest.mark.parametrize("kernel", ["numpy", "numba"])
def test_collinear_and_nearly_collinear_object_points_are_told_apart(kernel):
    """A line of points is refused (where the 3 x 3 scatter cannot resolve the second singular value, the SVD of
    the points decides); points 1e-4 of their extent off a line are not, and come back to the truth; identical
    points are named, in every kernel."""
    options = lsq.Options(kernel=kernel)
    xy, XYZ, R, centers = random_problems(32, 9, 30.0, [("volume", 3)])
    direction = np.array([1.0, np.sqrt(2.0), -np.pi])
    t = np.random.default_rng(33).uniform(-10.0, 10.0, (3, 9, 1))
    line = centers[:, None] + 40.0 * R[:, :, 2][:, None] * -1.0 + t * direction  # in front of each camera
    offset = 1e-4 * 10.0 * np.random.default_rng(34).normal(size=line.shape)
    for points in (line, line + offset):
        assert (((points - centers[:, None]) @ R)[..., 2] < 0).all()
    with pytest.raises(DegenerateGeometryError, match="all object points are collinear in problem 0"):
        resection(CAMERA.project(R, centers, line), line, CAMERA, options=options)
    thin = line + offset
    eo = resection(CAMERA.project(R, centers, thin), thin, CAMERA, options=options)
    assert_truth(eo, R, centers, thin, 1e-10)
    twice = XYZ.copy()
    twice[2, 7] = twice[2, 4]
    with pytest.raises(InputError, match="object points 4 and 7 are identical in problem 2"):
        resection(xy, twice, CAMERA, options=options)
