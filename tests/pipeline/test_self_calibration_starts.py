"""closerange adjust calibrating f from any nominal f (0.2x to 5x the truth), on simulated planar and 3-D targets.

Truth: calib1's camera (808 px, Brown distortion) and 7 convergent, rolled views of a 7 x 5 board, flat (Zhang's
planar start) or with points up to 3 cm out of its plane (the DLT start); exact measurements by inverting the
Brown correction.
"""
import numpy as np
import pytest

from closerange.bundle.metric import brown_inverse
from closerange.pipeline import adjust_project
from closerange.rotation import from_angles

from ..calib1 import Calib1, PIXEL_SIZE as PS

CAMERA = np.array([4.0307, 1.8104, -1.0781, 7.55e-3, 2.41e-3, 0.0, 1.85e-3, -1.16e-3, 0.0, 0.0])
GRID = np.stack(np.meshgrid(np.arange(7.0), np.arange(5.0)), -1).reshape(-1, 2) * 2.54
ANGLES = np.radians([[20, 5, 10], [-15, 25, 80], [0, -30, -40], [25, -10, 170], [-20, -20, 260], [30, 20, 120],
                     [-10, 30, -100]])
NOMINAL = (0.2, 0.5, 2.0, 5.0)


def _views(depth, noise_px, seed=0):
    XYZ = np.c_[GRID, depth * np.sin(GRID[:, 0]) * np.cos(GRID[:, 1])]
    R = from_angles(*ANGLES.T)
    centers = XYZ.mean(axis=0) + R @ np.array([0, 0, 60.0])
    image, point = np.repeat(np.arange(7), 35), np.tile(np.arange(35), 7)
    u = np.einsum("kji,kj->ki", R[image], XYZ[point] - centers[image])
    xy = CAMERA[1:3] + brown_inverse(-CAMERA[0] * u[:, :2] / u[:, 2:], CAMERA)
    xy = xy + np.random.default_rng(seed).normal(scale=noise_px * PS, size=xy.shape)
    return Calib1(np.broadcast_to(XYZ, (7, 35, 3)).copy(), (xy / np.array([PS, -PS])).reshape(7, 35, 2), (640, 480),
                  None, None, None), R, centers


@pytest.mark.parametrize("depth,start", [(0.0, "Zhang 2000"), (3.0, "from the DLT")])
def test_noise_free_from_any_nominal_f_the_truth(depth, start):
    data, R, centers = _views(depth, 0.0)
    for k in NOMINAL:
        result = adjust_project(data.project(f=k * CAMERA[0] / PS))
        b = result.bundle
        assert bool(b.converged), (k, b.termination)
        assert start in result.orientation.summary()
        np.testing.assert_allclose(b.cameras[0], CAMERA, rtol=0, atol=1e-9 * CAMERA[0])
        np.testing.assert_allclose(b.centers, centers, rtol=0, atol=1e-8)


@pytest.mark.parametrize("depth,most", [(0.0, 20), (3.0, 20)])
def test_noisy_from_any_nominal_f_one_solution_within_its_precision(depth, most):
    """0.1 px: every start reaches the same minimum (within 1e-3 of a standard deviation) in at most ``most``
    iterations (planar: Zhang's start; 3-D: the DLTs orient, and the bundle starts from their median f, x0,
    y0), within
    4 standard deviations of the truth."""
    data, _, _ = _views(depth, 0.1, seed=4)
    found = []
    for k in NOMINAL:
        b = adjust_project(data.project(f=k * CAMERA[0] / PS)).bundle
        assert bool(b.converged) and int(b.iterations) <= most, (k, int(b.iterations), b.termination)
        std = np.sqrt(np.diagonal(b.camera_cov[0]))[[0, 1, 2, 3, 4, 6, 7]]
        found.append(b.cameras[0][[0, 1, 2, 3, 4, 6, 7]])
        assert np.all(np.abs(found[-1] - CAMERA[[0, 1, 2, 3, 4, 6, 7]]) < 4 * std)
    assert np.all(np.abs(np.array(found) - found[0]) < 1e-3 * std)
