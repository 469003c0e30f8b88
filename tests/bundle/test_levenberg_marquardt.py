"""Levenberg-Marquardt: Gauss-Newton's iterations on a well-posed problem, and convergence in a curved valley
(a self-calibration on a planar target from a nominal f 0.2x to 5x the truth) where Ceres' trust region crawls."""
import numpy as np
import pytest

from closerange import Camera, resection
from closerange.bundle.metric import MetricNetwork, metric_bundle
from closerange.bundle.solver import Control, Observations

from ..pipeline.test_self_calibration_starts import CAMERA, _views
from .test_metric import SELF_CALIBRATION, metric_network, perturbed_start

PS = 0.005


def test_a_well_posed_problem_takes_the_gauss_newton_iterations():
    net = metric_network(m=8, n=40, seed=1)
    rng = np.random.default_rng(2)
    obs = Observations(net["image"], net["point"], net["xy"] + rng.normal(scale=0.002, size=net["xy"].shape), 0.002)
    network = MetricNetwork(obs, net["image_camera"], (Camera(net["cameras"][0][0] * 1.01),), free=("f", "x0", "y0"),
                            control=Control(np.arange(6), net["points"][:6]))
    R0, C0, X0 = perturbed_start(net, 1, degrees=3.0, fraction=0.02)
    runs = {method: metric_bundle(network, R0, C0, X0, {"method": method, "step_tolerance": 1e-8})
            for method in ("gauss-newton", "levenberg-marquardt")}
    gn, lm = runs["gauss-newton"], runs["levenberg-marquardt"]
    assert gn.converged and lm.converged and int(lm.iterations) == int(gn.iterations)
    assert np.asarray(lm.adjustment.history["accepted"], bool).all()
    np.testing.assert_allclose(lm.points, gn.points, rtol=0, atol=1e-9)
    np.testing.assert_allclose(lm.cameras, gn.cameras, rtol=0, atol=1e-12)


def _bare(data, f, options):
    """The bundle alone from every view resected with the nominal f (no planar start)."""
    camera = Camera(f, *CAMERA[1:3])
    xy = data.xy_mm()
    views = [resection(xy[j], data.XYZ[j], camera, sigma=0.1 * PS) for j in range(7)]
    obs = Observations(np.repeat(np.arange(7), 35), np.tile(np.arange(35), 7), xy.reshape(-1, 2), 0.1 * PS)
    network = MetricNetwork(obs, (0,) * 7, (camera,), free=SELF_CALIBRATION[:3] + ("k1", "k2", "p1", "p2"),
                            control=Control(np.arange(35), data.XYZ[0]))
    return metric_bundle(network, np.array([o.R for o in views]), np.array([o.center for o in views]), data.XYZ[0],
                         {"method": "levenberg-marquardt", "step_tolerance": 1e-8, "precision_tolerance": 1e-3,
                          "max_iterations": 200, **options})


@pytest.mark.parametrize("k", [0.2, 5.0])
def test_a_planar_self_calibration_converges_from_any_nominal_f(k):
    data, _, _ = _views(0.0, 0.1, seed=4)
    ours = _bare(data, k * CAMERA[0], {})
    ceres = _bare(data, k * CAMERA[0], {"initial_damping": 1e-4, "backtracking": 0})  # Ceres' trust region alone
    assert bool(ours.converged) and int(ours.iterations) <= 40, int(ours.iterations)
    std = np.sqrt(np.diagonal(ours.camera_cov[0]))[:3]
    reference = _bare(data, CAMERA[0], {})  # from the true f
    assert np.all(np.abs(ours.cameras[0, :3] - reference.cameras[0, :3]) < 1e-3 * std)
    # measured: 32 and 20 iterations here against 39 and 30 (Gauss-Newton: 11, and a rank defect from 5x)
    assert int(ours.iterations) < int(ceres.iterations) or not bool(ceres.converged)



def test_a_defect_met_during_the_iterations_names_the_starting_values():
    """calib1 (7 real views of a board), the views resected with a nominal f of 3000 px (true about 808),
    Gauss-Newton: regular at the start, it diverges into a singular system. The message says that and names
    the starting values; the same network from the true f is regular throughout."""
    import pytest

    from closerange import Camera
    from closerange.bundle import Control, Observations
    from closerange.bundle.metric import MetricNetwork, metric_bundle
    from closerange.exceptions import DatumDefectError
    from closerange.orient.resection import resection

    from ..calib1 import CALIBRATE, PIXEL_SIZE, read_calib1

    data = read_calib1()
    xy = data.xy_mm()
    m, n = data.XYZ.shape[:2]
    obs = Observations(np.repeat(np.arange(m), n), np.tile(np.arange(n), m), xy.reshape(-1, 2), 0.1 * PIXEL_SIZE)

    def run(f):
        camera = Camera(f * PIXEL_SIZE, 319.5 * PIXEL_SIZE, -239.5 * PIXEL_SIZE)
        views = [resection(xy[j], data.XYZ[j], camera, sigma=0.1 * PIXEL_SIZE) for j in range(m)]
        network = MetricNetwork(obs, (0,) * m, (camera,), free=CALIBRATE, control=Control(np.arange(n), data.XYZ[0]))
        return metric_bundle(network, np.array([o.R for o in views]), np.array([o.center for o in views]),
                             data.XYZ[0], {"method": "gauss-newton", "max_iterations": 100})

    with pytest.raises(DatumDefectError, match=r"regular at the start and became singular at iteration \d+.*"
                                               r"starting values"):
        run(3000.0)
    assert run(808.0).converged
