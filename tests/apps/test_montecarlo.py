"""Monte Carlo of projects: empirical scatter against the predicted precision, determinism over workers,
data snooping, control-point noise, bad plans, exact measurements with distortion.

Bounds. Trial errors are (to first order) normal with the predicted standard
deviation and mean zero, so for N trials ``N (empirical / predicted)^2`` is
chi-square with N degrees of freedom, and the mean error over N trials is
normal with sd ``predicted / sqrt(N)``. The bounds below are these
distributions' quantiles at a family-wise 1 % over all ratios a test checks
(Sidak, as if independent: the correlated ratios exceed it less often).
"""
import dataclasses
import json

import numpy as np
import pytest
from scipy import stats

from closerange import Camera
from closerange.bundle.metric import brown_correction, camera_vector
from closerange.camera import Brown
from closerange.exceptions import InputError
from closerange.pipeline import adjust_project
from closerange.simulate.house import house
from closerange.apps.montecarlo import brown_inverse, exact_image_points, montecarlo
from closerange.simulate.network import ring_network

H = house()
CHECK = [str(p) for p in H.check_ids]
FAMILY_ALPHA = 0.01


def _per_test(count):
    return -np.expm1(np.log1p(-FAMILY_ALPHA) / count)


def chi_bounds(trials, count):
    """(low, high) of empirical / predicted std for ``count`` ratios of ``trials`` trials each."""
    a0 = _per_test(count)
    return tuple(np.sqrt(stats.chi2.ppf([a0 / 2, 1 - a0 / 2], trials) / trials))


def _with_rows(project, keep):
    t = project.image_points
    return dataclasses.replace(project, image_points=type(t)(*(getattr(t, n)[keep] for n in type(t)._SPEC)))


@pytest.fixture(scope="module")
def house_run():
    """200 trials of the house, serially, against the house's own truth."""
    return montecarlo(H.project(noise_mm=0.1), trials=200, truth=H)


def test_house_scatter_matches_the_prediction(house_run):
    mc = house_run
    assert mc.converged.all() and mc.failures == []
    check = [mc.point_ids.index(p) for p in CHECK]
    ratios = np.concatenate([mc.point_ratio[check].ravel(), mc.image_ratio.ravel()])  # 66 + 24
    low, high = chi_bounds(200, len(ratios))  # 0.81, 1.20
    assert low < ratios.min() and ratios.max() < high, (ratios.min(), ratios.max())
    assert 0.95 < mc.point_ratio[check].mean() < 1.05
    # no bias: the mean error of each check-point coordinate within its normal bound
    z = np.abs(mc.point_errors()[:, check].mean(axis=0)) / (mc.predicted_point_std[check] / np.sqrt(200))
    assert z.max() < stats.norm.isf(_per_test(z.size) / 2)
    # fixed control points: predicted and empirical exactly 0, no ratio
    control = [mc.point_ids.index(str(p)) for p in H.control_ids]
    assert (mc.predicted_point_std[control] == 0).all() and (mc.empirical_point_std[control] == 0).all()
    assert np.isnan(mc.point_ratio[control]).all()
    # the truth's adjustment (the prediction's normal equations) reproduces the truth
    assert np.abs(mc.truth_result.bundle.points - H.points).max() < 1e-9
    assert np.abs(mc.truth_result.bundle.centers - H.centers).max() < 1e-9


def test_statistics_follow_the_schema(house_run):
    s = house_run.statistics()
    json.dumps(s, allow_nan=False)
    assert list(s) == ["kind", "project", "object_units", "trials", "seed", "workers", "converged", "time_s",
                       "angles", "noise", "points", "images", "ratio_summary", "snooping", "failures"]
    assert (s["kind"], s["project"], s["trials"], s["seed"], s["workers"], s["converged"]) == (
        "montecarlo", "house", 200, 0, None, 1.0)
    assert s["angles"] == {"convention": "phi-omega-kappa", "unit": "deg", "names": ["phi", "omega", "kappa"]}
    assert s["noise"] == {"image": "the project's sigmas", "gross_errors": 0, "gross_size": 20.0, "control": False}
    assert s["snooping"] is None and s["failures"] == []
    point = s["points"][0]
    assert list(point) == ["point", "role", "predicted_std", "empirical_std", "ratio", "mean_error"]
    assert (point["point"], point["role"]) == ("1", "check")
    assert point["ratio"] == pytest.approx(np.array(point["empirical_std"]) / point["predicted_std"], rel=1e-12)
    assert s["points"][22]["ratio"] == [None, None, None]  # control point 23, fixed
    image = s["images"][0]
    assert list(image) == ["image", "predicted_std", "empirical_std", "ratio"] and len(image["ratio"]) == 6
    check = np.array([p["ratio"] for p in s["points"] if p["role"] == "check"])
    assert s["ratio_summary"]["check_points"] == pytest.approx(
        {"min": check.min(), "max": check.max(), "mean": check.mean()}, rel=1e-12)
    assert set(s["ratio_summary"]) == {"check_points", "points", "images"}
    text = house_run.summary()
    assert "200 trials" in text and "converged 200 of 200" in text


def test_workers_give_bit_identical_estimates(house_run):
    """12 trials on a LocalCluster of 1 worker and on an existing cluster of 2 (loopback) equal the first 12 of
    the serial run."""
    import dask
    from dask.distributed import LocalCluster

    project = H.project(noise_mm=0.1)
    done = []
    one = montecarlo(project, trials=12, truth=H, workers=1)
    with dask.config.set({"distributed.worker.profile.enabled": False}), LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None) as cluster:
        two = montecarlo(project, trials=12, truth=H, scheduler=cluster.scheduler_address,
                         progress=lambda k, total: done.append((k, total)))
    assert (one.workers, two.workers) == (1, 2)
    for name in ("centers", "angles", "points"):
        serial = getattr(house_run, name)[:12]
        assert np.array_equal(getattr(one, name), serial) and np.array_equal(getattr(two, name), serial), name
    assert done[-1] == (12, 12) and len(done) > 1 and [k for k, _ in done] == sorted(k for k, _ in done)
    assert one.startup_s > 0 and one.time_s > one.startup_s


def test_data_snooping_finds_each_gross_error():
    """One 20-sigma gross error per trial in a 20-image ring: rejected every time; false alarms as alpha allows."""
    net = ring_network(images=20, points=40, seed=1, distance=3.0)  # every point in 5 images or more
    project = dataclasses.replace(net.project(), adjustment={"alpha": 0.05})
    mc = montecarlo(project, trials=20, seed=3, truth=net, gross_errors=1)
    assert mc.converged.all()
    s = mc.statistics()["snooping"]
    assert s["gross_errors"] == 20 and s["detected"] == 1.0
    # good image points rejected: at most as many as a family-wise alpha of 5 % per trial allows (binomial, 0.1 %)
    assert mc.false_alarms.sum() <= stats.binom.isf(0.001, 20, 0.05)
    assert s["false_alarms_per_trial"] == mc.false_alarms.mean()
    assert "data snooping" in mc.summary()


def test_control_noise_enters_the_scatter():
    """Weighted control (30 mm, about the points' own precision) perturbed in every trial: ratios near 1.

    Without the control noise (measured once) the prediction is 1.6 times too large: check-point ratios 0.50-0.85,
    control X, Y 0.26-0.42, all below the lower bound."""
    project = H.project(noise_mm=0.1)
    objects = project.object_points
    sigma = np.where((objects.role == "control")[:, None], np.full((25, 3), 0.03), np.nan)
    project = dataclasses.replace(project, object_points=dataclasses.replace(objects, sigma=sigma))
    mc = montecarlo(project, trials=60, seed=1, truth=H, control_noise=True)
    assert mc.converged.all() and mc.statistics()["noise"]["control"] is True
    ratios = np.concatenate([mc.point_ratio.ravel(), mc.image_ratio.ravel()])
    ratios = ratios[np.isfinite(ratios)]  # control Z: 3 weighted points fix the plane, no redundancy
    low, high = chi_bounds(60, len(ratios))
    assert low < ratios.min() and ratios.max() < high, (ratios.min(), ratios.max())


def test_default_truth_is_the_projects_own_solution():
    project = H.project(noise_mm=0.1, seed=5)
    mc = montecarlo(project, trials=2)
    own = adjust_project(project).bundle
    np.testing.assert_array_equal(mc.truth_points, own.points)
    np.testing.assert_array_equal(mc.truth_centers, own.centers)
    assert np.abs(mc.truth_result.bundle.points - own.points).max() < 1e-9
    assert mc.converged.all()


def test_bad_plans_are_named_before_any_trial():
    project = H.project(noise_mm=0.1)
    table = project.image_points
    calls = []

    def refused(p, match):
        with pytest.raises(InputError, match=match):
            montecarlo(p, trials=5, truth=H, progress=lambda k, n: calls.append(k))

    # point 5 only in image 1, point 9 nowhere
    once = ~(((table.point == "5") & (table.image != "1")) | (table.point == "9"))
    refused(_with_rows(project, once), r"point\(s\) 5, 9 are measured in fewer than 2 images")
    # image 4 sees 5 points, no control
    few = (table.image != "4") | np.isin(table.point, ["1", "2", "3", "4", "5"])
    refused(_with_rows(project, few), r"image\(s\) 4 \(5 points, 0 control\) measure fewer points")
    # image 3's measurements are not a central projection of its points: its orientation fails (the project's own
    # adjustment, run for the default truth)
    xy = table.xy.copy()
    xy[table.image == "3"] = np.random.default_rng(0).uniform(-50, 50, (25, 2))
    with pytest.raises(InputError, match="image 3 cannot be oriented: resection on its 25 intersected points"):
        montecarlo(dataclasses.replace(project, image_points=dataclasses.replace(table, xy=xy)), trials=5,
                   progress=lambda k, n: calls.append(k))
    assert calls == []


def test_bad_arguments():
    project = H.project()
    for kwargs, match in (({"trials": 0}, "trials must be an integer >= 1"),
                          ({"trials": 2, "seed": -1}, "seed must be"),
                          ({"trials": 2, "workers": 2, "scheduler": "tcp://127.0.0.1:1"}, "not both"),
                          ({"trials": 2, "gross_size": 0.0}, "gross_size"),
                          ({"trials": 2, "control_noise": True}, "fixes 23, 24, 25")):
        with pytest.raises(InputError, match=match):
            montecarlo(project, truth=H, **kwargs)
    with pytest.raises(InputError, match="datum 'inner-7'"):
        montecarlo(dataclasses.replace(project, datum=dataclasses.replace(project.datum, kind="inner-7")), 2)
    with pytest.raises(InputError, match=r"truth points must be finite numbers of shape \(25, 3\)"):
        montecarlo(project, 2, truth=(H.R, H.centers, H.points[:24]))


def test_brown_inverse():
    """The measured point whose correction is the given one: one point and a batch, a strong lens."""
    lens = Brown(k1=-2e-4, k2=3e-7, k3=-1e-10, p1=2e-5, p2=-1e-5, b1=1e-4, b2=-5e-5)
    camera = camera_vector(Camera(24.0, 0.1, -0.2, lens))
    corrected = np.random.default_rng(2).uniform(-18, 18, (3, 50, 2))
    d = brown_inverse(corrected, camera)
    assert d.shape == (3, 50, 2) and np.abs(brown_correction(d, camera)[0] - corrected).max() < 1e-12
    assert np.abs(d - corrected).max() > 0.5  # the distortion is not negligible
    one = brown_inverse(corrected[0, 0], camera)
    assert one.shape == (2,) and np.abs(one - d[0, 0]).max() < 1e-12
    assert np.array_equal(brown_inverse(corrected, camera_vector(Camera(24.0))), corrected)


def test_exact_measurements_with_distortion_reproduce_the_truth():
    """The exact image points of a distorted camera, adjusted, give back the truth."""
    project = H.project(noise_mm=0.1)
    lens = Camera(50.0, 0.05, -0.03, Brown(k1=2e-6, p1=1e-6, p2=-2e-6))
    project = dataclasses.replace(project, cameras=(dataclasses.replace(project.cameras[0], camera=lens),))
    xy = exact_image_points(project, H.R, H.centers, H.points)
    plain = exact_image_points(H.project(), H.R, H.centers, H.points)
    assert 0.1 < np.abs(xy - plain).max() < 10  # mm: the lens moves the points
    exact = dataclasses.replace(project, image_points=dataclasses.replace(project.image_points, xy=xy))
    result = adjust_project(exact).bundle
    assert np.abs(result.points - H.points).max() < 1e-8 and np.abs(result.centers - H.centers).max() < 1e-8


def test_the_planned_50_image_ring_converges_in_every_trial_without_approximations():
    net = ring_network(images=50)
    result = montecarlo(net.project(), 3, seed=5, truth=net)
    assert result.converged.all() and result.failures == []
    errors = result.point_errors()[:, np.array(result.roles) != "control"]
    assert np.abs(errors / result.predicted_point_std[np.array(result.roles) != "control"]).max() < 6
