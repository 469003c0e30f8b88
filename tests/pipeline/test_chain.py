"""The analytical chain on Lu Jue's house: exact without noise, honest precision with noise."""
import numpy as np
import pytest

from closerange import Camera
from closerange.exceptions import InputError
from closerange.pipeline import ImagePoints, analytical_chain, chain_covariance
from closerange.rotation import to_angles
from closerange.simulate.house import house

H = house()
CONTROL = {pid: H.points[H.point_ids.index(pid)] for pid in H.control_ids}


def _image_points(xy):
    return ImagePoints(H.image_ids, H.point_ids, xy)


def test_noise_free_chain_reproduces_the_truth():
    chain = analytical_chain(_image_points(H.image_points(noise_mm=0.0)), H.camera, CONTROL)
    assert np.abs(chain.xyz - H.points).max() < 1e-9  # m, i.e. 1e-6 mm
    assert np.abs(chain.centers - H.centers).max() < 1e-9
    assert np.abs(chain.R - H.R).max() < 1e-11
    # every step on its own: relative orientations against the true relative geometry
    for j, ro in enumerate(chain.relative):
        R_true = H.R[j].T @ H.R[j + 1]
        B_true = H.R[j].T @ (H.centers[j + 1] - H.centers[j])
        np.testing.assert_allclose(ro.R, R_true, atol=1e-12)
        np.testing.assert_allclose(ro.baseline, B_true / np.linalg.norm(B_true), atol=1e-12)
    # strip: image j+1 centre in the frame of image 0, at the scale of the first base
    base0 = np.linalg.norm(H.centers[1] - H.centers[0])
    np.testing.assert_allclose(chain.strip.centers, (H.centers - H.centers[0]) @ H.R[0] / base0, atol=1e-11)
    assert "analytical chain" in chain.summary()


def test_batch_equals_single_runs():
    xy = H.image_points(noise_mm=0.05, seed=3, trials=3)
    batch = analytical_chain(_image_points(xy), H.camera, CONTROL, sigma=0.05)
    for k in range(3):
        one = analytical_chain(_image_points(xy[k]), H.camera, CONTROL, sigma=0.05)
        np.testing.assert_allclose(batch.xyz[k], one.xyz, rtol=0, atol=1e-10)
        np.testing.assert_allclose(batch.centers[k], one.centers, rtol=0, atol=1e-10)


def test_propagated_precision_agrees_with_monte_carlo():
    noise, trials = 0.1, 200
    xy = H.image_points(noise_mm=noise, seed=11, trials=trials)
    chains = analytical_chain(_image_points(xy), H.camera, CONTROL, sigma=noise)
    cov_xyz, cov_eo = chain_covariance(_image_points(H.image_points(noise_mm=0.0)), H.camera, CONTROL, sigma=noise)
    check = [H.point_ids.index(pid) for pid in H.check_ids]
    err = (chains.xyz - H.points)[:, check]  # (trials, 22, 3)
    empirical = np.sqrt(np.mean(err**2, axis=(0, 1)))
    predicted = np.sqrt(np.mean(np.diagonal(cov_xyz, axis1=1, axis2=2)[check], axis=0))
    ratio = empirical / predicted
    assert np.all((ratio > 0.9) & (ratio < 1.1)), ratio
    d_angles = np.angle(np.exp(1j * (to_angles(chains.R) - to_angles(H.R))))
    d_eo = np.concatenate([chains.centers - H.centers, d_angles], axis=-1)  # (trials, 4, 6)
    empirical = np.sqrt(np.mean(d_eo**2, axis=(0, 1)))
    predicted = np.sqrt(np.mean(np.diagonal(cov_eo, axis1=1, axis2=2), axis=0))
    ratio = empirical / predicted
    assert np.all((ratio > 0.88) & (ratio < 1.12)), ratio


def test_image_points_from_records_and_duplicates():
    rows = [(i, p, *xy) for i, img in zip(H.image_ids, H.image_points(noise_mm=0.0)) for p, xy in zip(H.point_ids, img)]
    ip = ImagePoints.from_records(rows)
    np.testing.assert_array_equal(ip.xy, H.image_points(noise_mm=0.0))
    with pytest.raises(InputError, match=r"row 101: point 1 is measured twice in image 1 \(first in row 1\)"):
        ImagePoints.from_records(rows + [rows[0]])
    with pytest.raises(InputError, match=r"row 3 .*finite"):
        ImagePoints.from_records(rows[:2] + [(1, 3, float("nan"), 0.0)])
    with pytest.raises(InputError, match="duplicate point id 2"):
        ImagePoints(H.image_ids, (1, 2, 2), np.zeros((4, 3, 2)))


@pytest.mark.parametrize("mutate, message", [
    (lambda xy, c: (xy, dict(list(c.items())[:2])), "at least 3 control points, got 2"),
    (lambda xy, c: (xy, {**c, 99: (0, 0, 0)}), "control point 99 is not measured"),
    (lambda xy, c: (xy, {**c, 25: (0, np.nan, 0)}), "control point 25: X, Y, Z must be three finite"),
    (lambda xy, c: (_unseen(xy, 4), c), "fewer than two images cannot be intersected: 5"),
    (lambda xy, c: (_few_shared(xy), c), "images 2 and 3 share 7 points; relative orientation needs at least 8"),
])
def test_bad_input_is_named(mutate, message):
    xy, control = mutate(H.image_points(noise_mm=0.0), dict(CONTROL))
    with pytest.raises(InputError, match=message):
        analytical_chain(_image_points(xy), H.camera, control)


def _unseen(xy, k):
    xy = xy.copy()
    xy[1:, k] = np.nan  # point k+1 only in image 1
    return xy


def _few_shared(xy):
    xy = xy.copy()
    xy[2, 7:] = np.nan  # image 3 keeps 7 points, all also in image 2
    xy[3, :7] = np.nan
    return xy


def test_cameras_must_match_images():
    with pytest.raises(InputError, match="one Camera or a sequence of 4"):
        analytical_chain(_image_points(H.image_points(noise_mm=0.0)), [Camera(50.0)] * 3, CONTROL)
