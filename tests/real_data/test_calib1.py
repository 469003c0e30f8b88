"""OpenCV's calib1 (7 real views of a checkerboard): closerange adjust against cv2.calibrateCamera on the same points.

From nominal f 500, 1500 and 3000 px (true about 808) with and without b1: converged in at most 20 iterations,
f and the principal point within 1.5 (``"corrected"``) and 0.35 (``"image"``) of OpenCV's standard deviations
(stdDeviationsIntrinsics of calibrateCameraExtended; its own forward Brown model, so not the same estimator).
"""
import cv2
import numpy as np
import pytest

from closerange.io.project import ProjectError
from closerange.pipeline import adjust_project

from ..calib1 import CALIBRATE, PIXEL_SIZE, read_calib1

DATA = read_calib1()


def _opencv(affinity):
    flags = cv2.CALIB_FIX_K3 | (0 if affinity else cv2.CALIB_FIX_ASPECT_RATIO | cv2.CALIB_USE_INTRINSIC_GUESS)
    K0 = np.array([[640.0, 0, 319.5], [0, 640.0, 239.5], [0, 0, 1]])
    _, K, _, _, _, std, _, _ = cv2.calibrateCameraExtended(
        [x.astype(np.float32) for x in DATA.XYZ], [x.astype(np.float32).reshape(-1, 1, 2) for x in DATA.pixels],
        DATA.size, K0, None, flags=flags, criteria=(cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-12))
    std = std.ravel()
    return np.array([K[1, 1], K[0, 2], K[1, 2]]), np.array([std[1], std[2], std[3]])  # fy, cx, cy


@pytest.mark.parametrize("affinity", [False, True])
@pytest.mark.parametrize("residuals,within", [("corrected", 1.5), ("image", 0.35)])
def test_from_any_nominal_f_closerange_agrees_with_opencv(affinity, residuals, within):
    reference, std = _opencv(affinity)
    calibrate = CALIBRATE + (("b1",) if affinity else ())
    for f in (500, 1500, 3000):
        project = DATA.project(f=f, calibrate=calibrate, adjustment={"residuals": residuals})
        result = adjust_project(project)  # as closerange adjust runs it
        bundle = result.bundle
        assert bool(bundle.converged) and int(bundle.iterations) <= 20, (f, bundle.termination)
        camera = bundle.cameras[0] / PIXEL_SIZE
        mine = np.array([camera[0], camera[1], -camera[2]])  # f (= fy), column and row of the principal point
        assert np.all(np.abs(mine - reference) <= within * std), (f, mine, reference, std)
        assert "Zhang 2000" in result.orientation.summary()


def test_a_wrong_residual_model_is_one_sentence(tmp_path):
    with pytest.raises(ProjectError, match=r"\[adjustment\]: residuals must be one of \"image\", \"corrected\""):
        DATA.write(tmp_path, adjustment={"residuals": "pixels"})


def test_the_planar_start_leaves_a_fixed_principal_point_alone():
    """Only f (and distortion) calibrated: the bundle starts from Zhang's f and keeps the given principal point."""
    result = adjust_project(DATA.project(f=3000, calibrate=("f", "k1", "k2", "p1", "p2")))
    camera = result.bundle.cameras[0] / PIXEL_SIZE
    assert bool(result.bundle.converged) and (camera[1], -camera[2]) == pytest.approx((319.5, 239.5), abs=1e-9)
    assert "Zhang 2000" in result.orientation.summary() and abs(camera[0] - 808) < 40
