"""The compiled residuals and Jacobians of the metric model (bundle/_metric_kernels.py) against the numpy path."""
import numpy as np
import pytest

from closerange.bundle import Control, MetricNetwork, Observations, metric_bundle
from closerange.bundle.metric import CAMERA_PARAMETERS, MetricModel, camera_from_vector
from tests.bundle import metric_network, perturbed_start

pytest.importorskip("numba")

#: two cameras, every Brown coefficient (k3, the affinity and shear included) non-zero
CAMERAS = np.array([[50.0, 0.05, -0.03, 2e-5, -1e-8, 3e-12, 1e-5, -2e-5, 2e-4, -1e-4],
                    [35.0, -0.1, 0.08, -4e-5, 2e-8, -1e-11, -2e-5, 1e-5, -3e-4, 2e-4]])


def _models(net, free, variant, held=()):
    args = (net["image_camera"], free, net["image"], net["xy"][None], "corrected")
    kwargs = {"variant": variant, "point": net["point"], "held": held}
    return MetricModel(*args, kernel="numba", **kwargs), MetricModel(*args, kernel="numpy", **kwargs)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_compiled_residuals_and_jacobians_equal_the_numpy_path(seed):
    rng = np.random.default_rng(seed)
    net = metric_network(m=8, n=30, seed=seed, cameras=CAMERAS, image_camera=np.arange(8) % 2, visibility=0.8)
    free = rng.uniform(size=(2, 10)) < 0.6
    variant = (rng.uniform(size=(2, 10)) < 0.2) if seed % 2 else None
    held = np.array([3, 7]) if seed == 3 else ()
    compiled, numpy = _models(net, free, variant, held)
    assert compiled.compiled is not None and numpy.compiled is None
    R0, C0, X0 = perturbed_start(net, seed, degrees=3.0, fraction=0.02)  # residuals far from zero
    io = CAMERAS[net["image_camera"]] * rng.uniform(0.9, 1.1, (8, 10))
    state = (np.concatenate([C0, R0.reshape(8, 9)], axis=1)[None], io[None])
    if len(held):
        state += (X0[held][None] + 0.01,)
    X = X0[net["point"]][None]
    scale = np.abs(net["xy"]).max()  # v is x_proj - corrected, each of the size of the image coordinates
    v = numpy.residuals(state, X, jacobians=False)
    assert np.abs(v).max() > 1e-2 * scale
    np.testing.assert_allclose(compiled.residuals(state, X, jacobians=False), v, rtol=0, atol=1e-12 * scale)
    expected = numpy.residuals(state, X)
    for got, want in zip(compiled.residuals(state, X), expected, strict=True):
        assert got.shape == want.shape
        column = np.abs(want).max(axis=(0, 1, 2))  # each column to 1e-12 of its largest value
        assert np.all(np.abs(got - want) <= 1e-12 * column), np.max(np.abs(got - want) / column)


def test_compiled_metric_bundle_equals_the_numpy_path():
    net = metric_network(m=8, n=40, seed=4, cameras=CAMERAS[:1])
    xy = net["xy"] + np.random.default_rng(5).normal(scale=1e-3, size=net["xy"].shape)
    network = MetricNetwork(Observations(net["image"], net["point"], xy), net["image_camera"],
                            (camera_from_vector(CAMERAS[0] * 1.01),), free=CAMERA_PARAMETERS[:8],
                            control=Control(np.arange(6), net["points"][:6]))
    R0, C0, X0 = perturbed_start(net, 4, degrees=10.0, fraction=0.05)
    results = [metric_bundle(network, R0, C0, X0, options={"kernel": kernel, "residuals": "corrected"})
               for kernel in ("numba", "numpy")]
    assert results[0].converged and results[1].converged
    assert results[0].iterations == results[1].iterations
    np.testing.assert_allclose(results[0].adjustment.vtpv, results[1].adjustment.vtpv, rtol=1e-10)
    for name in ("points", "centers", "R", "cameras", "residuals", "camera_cov"):
        np.testing.assert_allclose(getattr(results[0], name), getattr(results[1], name), rtol=0,
                                   atol=1e-10 * np.abs(getattr(results[1], name)).max())
