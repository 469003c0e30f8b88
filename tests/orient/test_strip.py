"""Bridging (eq. 14) and strip formation (eqs. 15-17) against a simulated strip."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from closerange.exceptions import DegenerateGeometryError, InputError
from closerange.orient.strip import ScaleModel, bridge, form_strip
from helpers import assert_jacobian

RNG = np.random.default_rng(42)


def _strip(m=6):
    """True image rotations (image -> object) and centres of a strip with big rotations."""
    R = Rotation.random(m, random_state=RNG).as_matrix()
    centers = np.cumsum(RNG.normal(scale=3.0, size=(m, 3)), axis=0)
    return R, centers


def _relative(R, centers):
    """Dependent relative orientations of consecutive pairs, unit bases, and the true model scales."""
    pairs, bases = [], []
    for j in range(len(R) - 1):
        B = R[j].T @ (centers[j + 1] - centers[j])
        bases.append(np.linalg.norm(B))
        pairs.append((R[j].T @ R[j + 1], B / bases[-1]))
    return pairs, np.array(bases)


def test_bridging_recovers_the_scale_and_its_jacobian():
    R, centers = _strip(3)
    pairs, bases = _relative(R, centers)
    X = RNG.normal(scale=5.0, size=(7, 3))  # common points, object frame
    left = (X - centers[0]) @ R[0] / bases[0]  # model 0: frame of image 0, scale of base 0
    right = (X - centers[1]) @ R[1] / bases[1]
    b = bridge(left, right, *pairs[0])
    assert b.scale == pytest.approx(bases[1] / bases[0], rel=1e-13)
    assert np.abs(b.residuals).max() < 1e-12
    assert int(b.adjustment.redundancy) == 7 * 3 - 1
    model = ScaleModel(left, right, *pairs[0])
    assert_jacobian(lambda k: -model.linearize(k)[0], lambda k: model.linearize(k)[1], np.array([0.7]))
    assert "scale k" in b.summary()


def test_strip_of_six_images_equals_the_truth_in_the_first_frame():
    R, centers = _strip(6)
    pairs, bases = _relative(R, centers)
    X = RNG.normal(scale=5.0, size=(10, 3))
    models = [(X - centers[j]) @ R[j] / bases[j] for j in range(5)]
    bridgings = [bridge(models[j], models[j + 1], *pairs[j]) for j in range(4)]
    strip = form_strip(pairs, bridgings)
    np.testing.assert_allclose(strip.R, R[0].T @ R, atol=1e-13)
    np.testing.assert_allclose(strip.centers, (centers - centers[0]) @ R[0] / bases[0], atol=1e-12)
    np.testing.assert_allclose(strip.model_scales, bases / bases[0], rtol=1e-12)
    assert "strip of 6 images" in strip.summary()


def test_batched_strip_equals_single():
    runs = [_strip(4) for _ in range(3)]
    singles, batch_pairs, batch_models = [], [], []
    for R, centers in runs:
        pairs, bases = _relative(R, centers)
        X = RNG.normal(scale=5.0, size=(6, 3))
        models = [(X - centers[j]) @ R[j] / bases[j] for j in range(3)]
        singles.append(form_strip(pairs, [bridge(models[j], models[j + 1], *pairs[j]) for j in range(2)]))
        batch_pairs.append(pairs)
        batch_models.append(models)
    stacked = [tuple(np.stack([p[j][i] for p in batch_pairs]) for i in range(2)) for j in range(3)]
    models = [np.stack([m[j] for m in batch_models]) for j in range(3)]
    strip = form_strip(stacked, [bridge(models[j], models[j + 1], *stacked[j]) for j in range(2)])
    for k in range(3):
        np.testing.assert_allclose(strip.centers[k], singles[k].centers, atol=1e-13)
        np.testing.assert_allclose(strip.R[k], singles[k].R, atol=1e-14)


def test_bad_input():
    with pytest.raises(InputError, match="same shape"):
        bridge(np.zeros((3, 3)), np.zeros((2, 3)), np.eye(3), np.ones(3))
    with pytest.raises(InputError, match="NaN"):
        bridge(np.full((3, 3), np.nan), np.ones((3, 3)), np.eye(3), np.ones(3))
    pair = (np.eye(3), np.array([1.0, 0, 0]))
    with pytest.raises(InputError, match="needs 1 bridgings, got 0"):
        form_strip([pair, pair], [])
    flipped = bridge(-np.ones((2, 3)) + [1, 0, 0], np.ones((2, 3)), np.eye(3), [1.0, 0, 0])
    with pytest.raises(DegenerateGeometryError, match="non-positive scale"):
        form_strip([pair, pair], [flipped])
