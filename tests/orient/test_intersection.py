"""Space intersection (Lu Jue section 3.2): truth from simulation, OpenCV on the same data."""
import cv2
import numpy as np
import pytest
from helpers import assert_jacobian

from closerange import Brown, Camera
from closerange.exceptions import DegenerateGeometryError, InputError
from closerange.orient.intersection import IntersectionModel, intersect, linear_intersection, refine_point
from closerange.rotation import from_angles

CAMERA = Camera(50.0)


def look_at(centers, target, roll):
    """Rotations (image -> object) of cameras at ``centers`` looking at ``target``, rolled by ``roll``."""
    z = centers - target  # the camera looks along its -z
    z = z / np.linalg.norm(z, axis=-1, keepdims=True)
    x = np.cross([0.3, 0.2, 1.0], z)
    x = x / np.linalg.norm(x, axis=-1, keepdims=True)
    y = np.cross(z, x)
    c, s = np.cos(roll)[..., None], np.sin(roll)[..., None]
    return np.stack([c * x + s * y, -s * x + c * y, z], axis=-1)


def convergent_images(m, seed):
    """m cameras 10 m around the origin from all sides (big rotations of every kind)."""
    rng = np.random.default_rng(seed)
    directions = rng.normal(size=(m, 3))
    centers = 10 * directions / np.linalg.norm(directions, axis=1)[:, None]
    return look_at(centers, np.zeros(3), rng.uniform(-np.pi, np.pi, m)), centers


def project(R, centers, points, cameras=None):
    """Image coordinates (..., m, 2) of points (..., 3) in m images."""
    cameras = [CAMERA] * len(R) if cameras is None else cameras
    return np.stack([cam.project(R[j], centers[j], points.reshape(-1, 3)).reshape(points.shape[:-1] + (2,))
                     for j, cam in enumerate(cameras)], axis=-2)


def test_observation_equations_jacobian():
    R, centers = convergent_images(4, 0)
    cameras = [Camera(50.0), Camera(35.0, 0.1, -0.2), Camera(24.0), Camera(100.0, -0.3, 0.0)]
    f = np.array([c.f for c in cameras])
    eq = IntersectionModel(np.zeros((4, 2)), R, centers, f, np.ones((4, 2)))
    x = np.array([0.7, -0.4, 1.1])
    assert_jacobian(lambda x: eq.project(x)[0].ravel(), lambda x: eq.project(x)[1].reshape(8, 3), x)
    xy = project(R, centers, x, cameras) - [[c.x0, c.y0] for c in cameras]
    assert np.allclose(eq.project(x)[0], xy, rtol=0, atol=1e-13)
    assert eq.conditions(x) is None


@pytest.mark.parametrize("m", [2, 3, 4])
def test_noise_free_big_rotations(m):
    R, centers = convergent_images(m, m)
    point = np.array([1.3, -0.8, 0.6])
    xy = project(R, centers, point)
    result = intersect(xy, R, centers, CAMERA)
    assert result.xyz.shape == (3,) and result.cov.shape == (3, 3) and result.residuals.shape == (m, 2)
    assert np.abs(result.xyz - point).max() < 1e-12  # object 10 m across
    assert np.abs(result.residuals).max() < 1e-12
    assert result.converged and int(result.adjustment.redundancy) == 2 * m - 3
    assert np.abs(linear_intersection(xy, R, centers, CAMERA) - point).max() < 1e-12


def test_lu_jue_case_study_cameras_with_distortion():
    """Table 1 of the paper, one camera per image, measurements distorted (backward Brown model)."""
    R = from_angles([-30, -30, 0, 30], [0, 0, -30, 0], [0, -20, 0, 20], degrees=True)
    centers = np.array([[18.0, 5.0, 12.0], [16.0, 16.0, 12.0], [5.0, 18.0, 12.0], [-6.0, 16.0, 12.0]])
    cameras = [Camera(50.0, 0.1, -0.05, Brown(k1=-2e-6, p1=1e-5)), Camera(50.0), Camera(35.0, 0.0, 0.2),
               Camera(50.0, distortion=Brown(k1=3e-6, k2=-1e-10))]
    points = np.array([[5.0, 5.0, 11.0], [0.0, 0.0, 0.0], [10.0, 10.0, 10.0], [10.0, 0.0, 5.0]])
    ideal = project(R, centers, points, cameras)
    measured = ideal.copy()
    for _ in range(30):  # invert the correction: corrected(measured) = ideal
        for j, cam in enumerate(cameras):
            corrected = cam.image_vectors(measured[:, j])[:, :2] + (cam.x0, cam.y0)
            measured[:, j] += ideal[:, j] - corrected
    result = intersect(measured, R, centers, cameras)
    assert np.abs(result.xyz - points).max() < 1e-11
    assert np.abs(intersect(ideal, R, centers, cameras).xyz - points).max() > 1e-4  # distortion matters


def test_batch_of_10000_with_visibility_matches_one_at_a_time():
    m, N = 4, 10_000
    R, centers = convergent_images(m, 10)
    rng = np.random.default_rng(11)
    points = rng.uniform(-2, 2, size=(N, 3))
    xy = project(R, centers, points) + rng.normal(scale=0.003, size=(N, m, 2))
    observed = rng.random((N, m)) < 0.6
    observed[np.arange(N), rng.integers(0, m, N)] = True
    for j in (0, 1):
        observed[:, j] |= observed.sum(axis=1) < 2
    xy[~observed] = np.nan
    batch = intersect(xy, R, centers, CAMERA, observed=observed)
    assert batch.xyz.shape == (N, 3) and batch.converged.all()
    assert (batch.adjustment.n_observations == 2 * observed.sum(axis=1)).all()
    assert np.isnan(batch.residuals[~observed]).all() and np.isfinite(batch.residuals[observed]).all()
    # one at a time: every visibility pattern, and a random 300 of the points besides
    patterns = np.unique(observed, axis=0, return_index=True)[1]
    for k in np.union1d(patterns, rng.choice(N, 300, replace=False)):
        one = intersect(xy[k], R, centers, CAMERA, observed=observed[k])
        assert np.array_equal(one.xyz, batch.xyz[k]) and np.array_equal(one.cov, batch.cov[k]), k
    # zero weight is the same as leaving the image out
    for k in range(0, N, 50):
        seen = observed[k]
        alone = intersect(xy[k, seen], R[seen], centers[seen], CAMERA)
        assert np.abs(alone.xyz - batch.xyz[k]).max() < 1e-10
        assert np.allclose(alone.cofactor, batch.cofactor[k], rtol=1e-8, atol=0)


def test_per_point_orientations_broadcast():
    R, centers = convergent_images(3, 12)
    points = np.random.default_rng(12).uniform(-1, 1, size=(5, 3))
    xy = project(R, centers, points) + 0.002
    shared = intersect(xy, R, centers, CAMERA)
    per_point = intersect(xy, np.broadcast_to(R, (5, 3, 3, 3)), np.broadcast_to(centers, (5, 3, 3)), CAMERA)
    assert np.allclose(shared.xyz, per_point.xyz, rtol=0, atol=1e-13)
    assert np.allclose(refine_point(xy, R, centers, CAMERA, np.zeros(3)).xyz, shared.xyz, rtol=0, atol=1e-12)


def test_monte_carlo_precision_matches_covariance():
    m, trials, sigma = 4, 400, 0.005
    R, centers = convergent_images(m, 13)
    point = np.array([0.5, 1.0, -0.7])
    ideal = project(R, centers, point)
    noise = np.stack([np.random.default_rng(seed).normal(size=ideal.shape) for seed in range(trials)])
    result = intersect(ideal + sigma * noise, R, centers, CAMERA, sigma=sigma)
    assert result.converged.all()
    predicted = np.sqrt(np.diagonal(result.cofactor.mean(axis=0)))  # sigma given: Q is a priori
    ratio = result.xyz.std(axis=0, ddof=1) / predicted
    assert np.all((ratio > 0.85) & (ratio < 1.15)), ratio
    assert 0.85 < (result.sigma0**2).mean() < 1.15, (result.sigma0**2).mean()  # E[sigma0^2] = 1
    unit = intersect(ideal + sigma * noise, R, centers, CAMERA)  # unit weights: cov = sigma0^2 Q, in mm^2
    ratio = np.diagonal(unit.cov, axis1=1, axis2=2).mean(axis=0) / predicted**2
    assert np.all((ratio > 0.85) & (ratio < 1.15)), ratio


def test_agrees_with_opencv_triangulate_points():
    """cv2.triangulatePoints on the same two images.

    OpenCV's camera looks along +z with y down: its frame is ours flipped by
    F = diag(1, -1, -1), so R_cv = F R^T, t_cv = -F R^T C, and the
    normalised image point is ((x - x0) / f, -(y - y0) / f).
    """
    R, centers = convergent_images(2, 14)
    cam = Camera(35.0, 0.2, -0.1)
    points = np.random.default_rng(14).uniform(-2, 2, size=(20, 3))
    xy = project(R, centers, points, [cam, cam])
    F = np.diag([1.0, -1.0, -1.0])
    P = [np.hstack([F @ R[j].T, (-F @ R[j].T @ centers[j])[:, None]]) for j in range(2)]
    normalised = [np.stack([(xy[:, j, 0] - cam.x0) / cam.f, -(xy[:, j, 1] - cam.y0) / cam.f]) for j in range(2)]
    X_h = cv2.triangulatePoints(P[0], P[1], normalised[0], normalised[1])
    opencv = (X_h[:3] / X_h[3]).T
    ours = intersect(xy, R, centers, cam)
    assert np.abs(opencv - points).max() < 1e-9  # OpenCV reaches the truth too
    assert np.abs(ours.xyz - opencv).max() < 1e-9
    assert np.abs(ours.xyz - points).max() < 1e-12


def test_summary_and_inputs_kept():
    R, centers = convergent_images(3, 15)
    xy = project(R, centers, np.array([0.1, 0.2, 0.3])) + [[0.002, -0.001], [0.0, 0.003], [-0.002, 0.0]]
    kept = (xy.copy(), R.copy(), centers.copy())
    text = intersect(xy, R, centers, CAMERA, sigma=[0.003, 0.003, 0.005]).summary()
    for word in ("space intersection", "redundancy", "sigma0", "v^T P v", "X Y Z", "RMS image residual", "converged"):
        assert word in text
    many = intersect(np.stack([xy, xy]), R, centers, CAMERA).summary()
    assert "problems" in many and "std X Y Z (median)" in many
    for before, after in zip(kept, (xy, R, centers)):
        assert np.array_equal(before, after)


def test_bad_input():
    R, centers = convergent_images(3, 16)
    points = np.array([[0.1, 0.2, 0.3], [0.5, -0.5, 0.2]])
    xy = project(R, centers, points)
    with pytest.raises(InputError, match=r"xy must have shape \(\.\.\., m, 2\)"):
        intersect(xy[..., :1], R, centers, CAMERA)
    with pytest.raises(InputError, match=r"R must have shape \(m, 3, 3\) .* m = 3 images"):
        intersect(xy, R[:2], centers, CAMERA)
    with pytest.raises(InputError, match=r"centers must have shape"):
        intersect(xy, R, centers[:, :2], CAMERA)
    with pytest.raises(InputError, match="cameras must be a closerange.Camera or a sequence of 3"):
        intersect(xy, R, centers, [CAMERA, CAMERA])
    bad = xy.copy()
    bad[1, 2, 0] = np.nan
    with pytest.raises(InputError, match=r"xy of point \(1,\) in image 2 is NaN"):
        intersect(bad, R, centers, CAMERA)
    bad_centers = centers.copy()
    bad_centers[1, 0] = np.inf
    with pytest.raises(InputError, match="centers contains NaN or infinite values for image 1"):
        intersect(xy, R, bad_centers, CAMERA)
    with pytest.raises(InputError, match="R of image 0 is not a rotation"):
        intersect(xy, R * [[[2.0]], [[1.0]], [[1.0]]], centers, CAMERA)
    observed = np.array([[True, True, True], [False, True, False]])
    with pytest.raises(InputError, match=r"point \(1,\) is observed in 1 image\(s\); intersection needs at least 2"):
        intersect(xy, R, centers, CAMERA, observed=observed)
    with pytest.raises(InputError, match="the point is observed in 1 image"):
        intersect(xy[0, :1], R[:1], centers[:1], CAMERA)
    with pytest.raises(InputError, match="observed must be a boolean array"):
        intersect(xy, R, centers, CAMERA, observed=np.ones((2, 3)))
    with pytest.raises(InputError, match="sigma must be positive"):
        intersect(xy, R, centers, CAMERA, sigma=-1.0)
    with pytest.raises(InputError, match="do not broadcast"):
        intersect(xy, R, centers, CAMERA, sigma=np.ones((3, 3)))
    # parallel rays: the second image sits on the first one's ray to the point
    same = np.stack([R[0], R[0]])
    along = np.stack([centers[0], 0.5 * (centers[0] + points[0])])
    xy_parallel = np.stack([project(same, along, points[1]), project(same, along, points[0])])
    with pytest.raises(DegenerateGeometryError, match=r"rays of point \(1,\) are parallel"):
        intersect(xy_parallel, same, along, CAMERA)
    # a point 3 m behind image 0 projects like one in front, but the rays meet behind it
    behind = centers[0] * (1 + 3 / np.linalg.norm(centers[0]))
    xy_behind = np.stack([xy[0], project(R, centers, behind)])
    with pytest.raises(DegenerateGeometryError, match=r"point \(1,\) lies behind image 0"):
        intersect(xy_behind, R, centers, CAMERA)
