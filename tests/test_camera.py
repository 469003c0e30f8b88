"""Camera model: collinearity against a hand computation, its Jacobian, Brown correction."""
import numpy as np
import pytest

from closerange import Brown, Camera, rotation
from closerange.camera import collinearity
from closerange.exceptions import InputError
from helpers import assert_jacobian

CAM = Camera(50.0, 0.12, -0.07)
R = rotation.from_angles(-30.0, 10.0, -20.0, degrees=True)
CENTER = np.array([18.0, 5.0, 12.0])
POINTS = np.array([[10.0, 0.0, 0.0], [0.0, 10.0, 10.0], [5.0, 5.0, 11.0], [10.0, 10.0, 0.0]])


def test_projection_by_hand():
    # x - x0 = -f (a1 dX + b1 dY + c1 dZ) / (a3 dX + b3 dY + c3 dZ), Lu Jue eq. 1
    d = POINTS - CENTER
    expected_x = CAM.x0 - CAM.f * (d @ R[:, 0]) / (d @ R[:, 2])
    expected_y = CAM.y0 - CAM.f * (d @ R[:, 1]) / (d @ R[:, 2])
    xy, _, _, depth = collinearity(CAM, R, CENTER, POINTS)
    np.testing.assert_allclose(xy, np.stack([expected_x, expected_y], -1), rtol=1e-14)
    assert np.all(depth < 0)  # the house is in front of image 1
    # the image vectors point back along the rays
    v = R @ CAM.image_vectors(xy)[..., None]
    cross = np.cross(v[..., 0], d)
    assert np.abs(cross).max() < 1e-12 * np.abs(d).max() * CAM.f


def test_collinearity_jacobians():
    assert_jacobian(lambda c: collinearity(CAM, R, c, POINTS)[0], lambda c: collinearity(CAM, R, c, POINTS)[1], CENTER)
    assert_jacobian(
        lambda r: collinearity(CAM, r.reshape(3, 3), CENTER, POINTS)[0],
        lambda r: collinearity(CAM, r.reshape(3, 3), CENTER, POINTS)[2],
        R.ravel(),
    )


def test_batched_projection_broadcasts():
    Rs = rotation.from_angles([0.1, 0.2], [0.3, -0.2], [1.0, 2.0])
    centers = np.array([[30.0, 0, 5], [0, 30.0, 5]])
    xy = CAM.project(Rs, centers, POINTS)
    assert xy.shape == (2, 4, 2)
    for k in range(2):
        np.testing.assert_allclose(xy[k], CAM.project(Rs[k], centers[k], POINTS), rtol=1e-15)


def test_brown_correction_by_hand():
    b = Brown(k1=1e-4, k2=-2e-7, k3=3e-10, p1=2e-5, p2=-1e-5, b1=1e-3, b2=-2e-3)
    d = np.array([3.0, -4.0])
    ax, ay = (1 + 1e-3) * 3.0 + (-2e-3) * (-4.0), -4.0
    r2 = ax**2 + ay**2
    radial = 1e-4 * r2 - 2e-7 * r2**2 + 3e-10 * r2**3
    expected = [
        ax + ax * radial + 2e-5 * (r2 + 2 * ax**2) + 2 * (-1e-5) * ax * ay,
        ay + ay * radial + 2 * 2e-5 * ax * ay + (-1e-5) * (r2 + 2 * ay**2),
    ]
    np.testing.assert_allclose(b.correct(d), expected, rtol=1e-15)
    cam = Camera(50.0, 0.5, 0.25, distortion=b)
    np.testing.assert_allclose(cam.image_vectors(d + [0.5, 0.25]), expected + [-50.0], rtol=1e-15)


def test_correction_jacobian_equals_central_differences_one_camera_and_a_batch():
    b = Brown(k1=1e-4, k2=-2e-7, k3=3e-10, p1=2e-5, p2=-1e-5, b1=1e-3, b2=-2e-3)
    cam = Camera(50.0, 0.5, 0.25, distortion=b)
    xy = np.random.default_rng(5).uniform(-15, 15, (6, 2))
    J = cam.correction_jacobian(xy)
    assert J.shape == (6, 2, 2)
    for k in range(6):
        assert_jacobian(lambda p: cam.corrected(p), lambda p: cam.correction_jacobian(p), xy[k], rtol=1e-8)
    # one camera per problem: each problem's Jacobian is its own camera's
    batch = Camera(np.array([50.0, 35.0]), np.array([0.5, -0.3]), 0.25,
                   Brown(k1=np.array([1e-4, -3e-5]), p2=np.array([0.0, 2e-5])))
    Jb = batch.correction_jacobian(np.stack([xy, xy]))
    for k, one in enumerate((Camera(50.0, 0.5, 0.25, Brown(k1=1e-4)), Camera(35.0, -0.3, 0.25, Brown(k1=-3e-5, p2=2e-5)))):
        np.testing.assert_allclose(Jb[k], one.correction_jacobian(xy), rtol=1e-15)
    np.testing.assert_array_equal(Camera(50.0).correction_jacobian(xy), np.broadcast_to(np.eye(2), (6, 2, 2)))


@pytest.mark.parametrize("kwargs, message", [
    ({"f": -5.0}, "positive"),
    ({"f": float("nan")}, "finite"),
    ({"f": 50.0, "x0": "a"}, "x0"),
    ({"f": 50.0, "distortion": (1, 2)}, "distortion"),
])
def test_bad_camera(kwargs, message):
    with pytest.raises(InputError, match=message):
        Camera(**kwargs)


def test_a_batch_of_cameras_is_each_camera():
    f, x0 = np.array([50.0, 20.0, 35.0]), np.array([0.1, -0.2, 0.0])
    k1 = np.array([1e-4, 0.0, -2e-5])
    batch = Camera(f, x0, 0.3, Brown(k1=k1, p2=1e-6))
    assert batch.shape == (3,)
    Rs = rotation.from_angles([0.1, 0.2, -0.4], [0.3, -0.2, 0.1], [1.0, 2.0, 3.0])
    centers = np.array([[30.0, 0, 5], [0, 30.0, 5], [2, 3, 40.0]])
    xy = batch.project(Rs, centers, POINTS)
    measured = xy + 0.01
    for k in range(3):
        single = Camera(f[k], x0[k], 0.3, Brown(k1=k1[k], p2=1e-6))
        np.testing.assert_allclose(xy[k], single.project(Rs[k], centers[k], POINTS), rtol=1e-15)
        np.testing.assert_allclose(batch.image_vectors(measured)[k], single.image_vectors(measured[k]), rtol=1e-15)
        np.testing.assert_allclose(batch.corrected(measured)[k], single.corrected(measured[k]), rtol=1e-15)
        for a, b in zip(collinearity(batch, Rs, centers, POINTS), collinearity(single, Rs[k], centers[k], POINTS)):
            np.testing.assert_allclose(a[k], b, rtol=1e-15)
        assert batch.take(np.array([k])).f[0] == f[k]
    assert batch.flat((2, 3)).f.tolist() == f.tolist() * 2
    assert batch == Camera(f.copy(), x0.copy(), 0.3, Brown(k1=k1.copy(), p2=1e-6)) and len({batch, batch}) == 1
    assert batch != Camera(f, x0, 0.3) and Camera(50.0) == Camera(50.0)


@pytest.mark.parametrize("kwargs, message", [
    ({"f": [50.0, -1.0]}, r"f\[1\] must be positive, got -1\.0"),
    ({"f": [50.0, np.nan]}, r"camera f\[1\] must be a finite number"),
    ({"f": 50.0, "x0": [0.0, 1e200]}, r"camera x0\[1\] = 1e\+200 is outside"),
    ({"f": [50.0, 20.0], "x0": [0.0, 1.0, 2.0]}, "do not broadcast"),
    ({"f": [50.0, 20.0], "distortion": Brown(k1=[0.0, 1.0, 2.0])}, "do not broadcast"),
    ({"f": ["a"]}, "array of real numbers"),
])
def test_bad_batch_of_cameras(kwargs, message):
    with pytest.raises(InputError, match=message):
        Camera(**kwargs)
