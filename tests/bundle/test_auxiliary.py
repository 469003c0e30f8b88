"""Prior exterior orientation (GNSS/INS) as observations: a simulated block georeferenced by its observed
perspective centres alone, against its known truth."""
import numpy as np
import pytest

from closerange import Camera
from closerange.bundle.auxiliary import ExteriorPriors, exterior_observations
from closerange.bundle.metric import MetricNetwork, metric_bundle
from closerange.bundle.solver import Observations
from closerange.bundle.stats import residual_statistics
from closerange.exceptions import InputError
from closerange.rotation import from_angles, to_angles

CAMERA = Camera(35.0)
SIGMA_XY, SIGMA_C = 0.002, 0.02  # mm, m


def _block(m=8, n=40, seed=0):
    """A ring of m convergent images (heights and tilts varied) around n points in a 20 m cube."""
    rng = np.random.default_rng(seed)
    XYZ = rng.uniform(-10, 10, (n, 3))
    az = np.linspace(0, 2 * np.pi, m, endpoint=False)
    C = np.c_[45 * np.cos(az), 45 * np.sin(az), 15 + 5 * np.sin(3 * az)]
    R = []
    for c in C:
        z = c / np.linalg.norm(c)  # the image's z axis points back from the object to the centre
        x = np.cross([0.0, 0.0, 1.0], z)
        x /= np.linalg.norm(x)
        R.append(np.c_[x, np.cross(z, x), z])
    R = np.array(R) @ from_angles(0.0, 0.0, np.radians(30.0) * np.arange(m))  # rolled images
    xy = CAMERA.project(R, C, XYZ)
    return XYZ, R, C, xy


def _network(xy, centers, sigma_c=SIGMA_C, angles=None, angles_sigma=np.inf):
    m, n = xy.shape[:2]
    obs = Observations(np.repeat(np.arange(m), n), np.tile(np.arange(n), m), xy.reshape(-1, 2), SIGMA_XY)
    priors = ExteriorPriors(np.arange(m), centers, np.full((m, 3), sigma_c),
                            np.zeros((m, 3)) if angles is None else angles, np.full((m, 3), angles_sigma),
                            "omega-phi-kappa")
    return MetricNetwork(obs, (0,) * m, (CAMERA,), priors=priors)


def test_a_block_georeferenced_by_its_centres_alone_reproduces_the_truth_without_noise():
    XYZ, R, C, xy = _block()
    net = _network(xy, C)
    result = metric_bundle(net, from_angles(*(to_angles(R) + 0.02).T), C + 0.5, XYZ + 0.3)
    assert result.converged and "direct georeferencing" in result.adjustment.datum
    np.testing.assert_allclose(result.points, XYZ, rtol=0, atol=1e-9)
    np.testing.assert_allclose(result.centers, C, rtol=0, atol=1e-9)
    m, n = xy.shape[:2]
    # n: image coordinates and the 3 m centre coordinates; u: 6 m + 3 n; no conditions
    assert int(result.redundancy) == 2 * m * n + 3 * m - 6 * m - 3 * n
    stats = residual_statistics(result.adjustment)
    assert float(stats.total_redundancy) == pytest.approx(int(result.redundancy), abs=1e-8)
    assert stats.outer_w.shape == (2 * m, 3) and np.isnan(stats.outer_w[m:]).all()  # angles not observed


def test_the_angle_priors_have_an_exact_jacobian_and_vanish_at_the_truth():
    XYZ, R, C, xy = _block()
    m = len(R)
    angles = to_angles(R, "omega-phi-kappa")
    outer = exterior_observations(ExteriorPriors(np.arange(m), C, np.ones((m, 3)), angles, np.ones((m, 3)),
                                                 "omega-phi-kappa"), m)
    state = (np.concatenate([C, R.reshape(m, 9)], axis=1)[None],)
    v, J = outer.residuals(state)
    assert np.abs(v).max() < 1e-12
    from closerange.rotation import exp_so3
    for a in range(3):  # the rotation increment of every image about each object axis, central differences
        t = np.zeros(3)
        t[a] = 1e-6
        moved = [np.concatenate([C, (exp_so3(s * t) @ R).reshape(m, 9)], axis=1)[None] for s in (1, -1)]
        numeric = (outer.residuals((moved[0],), False) - outer.residuals((moved[1],), False))[0, m:] / 2e-6
        np.testing.assert_allclose(numeric, J[0, m:, :, 3 + a - 3], rtol=0, atol=1e-8)


def test_the_georeferenced_block_agrees_with_its_predicted_precision_monte_carlo():
    """400 noisy sets in one batch (image noise 2 um, centres 2 cm): the mean of d^T C^-1 d over points and
    sets is 3 (the 3-D chi-square's mean) with C the bundle's predicted covariance of each point, and of the
    centres likewise. The points' errors are correlated (the centres' errors move the block as a whole), so
    the standard error of the mean is at most that of 400 independent chi-squares, sqrt(6 / 400) = 0.12."""
    XYZ, R, C, xy = _block()
    rng = np.random.default_rng(7)
    sets = 400
    m, n = xy.shape[:2]
    noisy_xy = xy + rng.normal(scale=SIGMA_XY, size=(sets,) + xy.shape)
    noisy_C = C + rng.normal(scale=SIGMA_C, size=(sets,) + C.shape)
    obs = Observations(np.repeat(np.arange(m), n), np.tile(np.arange(n), m), noisy_xy.reshape(sets, -1, 2), SIGMA_XY)
    priors = ExteriorPriors(np.arange(m), noisy_C, np.full((m, 3), SIGMA_C), np.zeros((m, 3)), np.full((m, 3), np.inf))
    result = metric_bundle(MetricNetwork(obs, (0,) * m, (CAMERA,), priors=priors), R, C, XYZ)
    assert result.converged.all()
    a_priori = 1.0 / np.asarray(result.sigma0)[:, None, None, None] ** 2  # sigma0 = 1: the predicted covariance

    def chi2(d, cov):
        return np.einsum("...i,...i->...", d, np.linalg.solve(cov, d[..., None])[..., 0]).mean()

    assert chi2(result.points - XYZ, result.point_cov * a_priori) == pytest.approx(3.0, abs=0.36)
    assert chi2(result.centers - C, result.eo_cov[..., :3, :3] * a_priori) == pytest.approx(3.0, abs=0.36)


def test_centres_on_one_line_do_not_fix_the_datum():
    XYZ, R, C, xy = _block()
    line = C.copy()
    line[:, 1:] = 0.0
    with pytest.raises(InputError, match="no datum"):
        _network(xy, line)


def test_a_gnss_only_project_through_the_cli(tmp_path):
    """The ring as a project without control points: every image's centre observed (center_sigma, 2 cm),
    no angles, no approximations otherwise: oriented by relative orientation and resections, carried onto the
    observed centres, adjusted; the check points agree with the truth within their predicted precision and
    every centre has its residual and w-test."""
    import dataclasses
    import json

    from typer.testing import CliRunner

    from closerange.cli import app
    from closerange.io.project import write_project
    from closerange.simulate.network import simulated_project

    XYZ, R, C, xy = _block(m=8, n=40, seed=3)
    rng = np.random.default_rng(11)
    m, n = xy.shape[:2]
    roles = ["check"] * 6 + ["tie"] * (n - 6)
    project = simulated_project("gnss", CAMERA, [f"img{j}" for j in range(m)], [f"p{i}" for i in range(n)],
                                xy + rng.normal(scale=SIGMA_XY, size=xy.shape), SIGMA_XY, XYZ, roles)
    observed = C + rng.normal(scale=SIGMA_C, size=C.shape)
    images = tuple(dataclasses.replace(image, center=tuple(c), center_sigma=(SIGMA_C,) * 3)
                   for image, c in zip(project.images, observed))
    folder = write_project(dataclasses.replace(project, images=images), tmp_path / "gnss")
    result = CliRunner().invoke(app, ["adjust", str(folder), "--out", str(tmp_path / "out")])
    assert result.exit_code == 0, result.output
    figures = json.loads((tmp_path / "out" / "result.json").read_text())
    run = figures["run"]
    assert "direct georeferencing" in run["datum"]
    assert run["redundancy"] == 2 * m * n + 3 * m - 6 * m - 3 * n
    ratios = [c["ratio"] for c in figures["check_points"]]
    assert len(ratios) == 6 and max(ratios) < 3.5  # sqrt(T / 3): the 3-D test against the predicted precision
    for image in figures["images"]:
        assert len(image["center_w"]) == 3 and max(abs(w) for w in image["center_w"]) < 4.5
        assert "angles_w" not in image


# --------------------------------------------------------------------------
# distances (scale bars)
# --------------------------------------------------------------------------
BARS = np.array([[0, 1], [2, 3]])  # two scale bars between points 0-1 and 2-3
SIGMA_BAR = 0.0005  # m


def _free_network(xy, bars=None, lengths=None, sigma=SIGMA_BAR):
    from closerange.bundle.auxiliary import Distances
    m, n = xy.shape[-3:-1]
    obs = Observations(np.repeat(np.arange(m), n), np.tile(np.arange(n), m), xy.reshape(xy.shape[:-3] + (-1, 2)),
                       SIGMA_XY)
    distances = None if bars is None else Distances(bars, lengths, np.full(len(bars), sigma))
    return MetricNetwork(obs, (0,) * m, (CAMERA,), datum="inner-7", distances=distances)


def test_two_scale_bars_give_a_free_network_its_true_scale_without_noise():
    """The ring in the inner-7 datum started at half its size: with two bars of the true lengths the bundle
    finds the true shape and size (every distance between points to 1e-9 m), and the redundancy is one more
    than without the bars (2 observations more, 6 inner constraints instead of 7)."""
    XYZ, R, C, xy = _block()
    lengths = np.linalg.norm(XYZ[BARS[:, 0]] - XYZ[BARS[:, 1]], axis=1)
    with_bars = metric_bundle(_free_network(xy, BARS, lengths), R, 0.5 * C, 0.5 * XYZ)
    without = metric_bundle(_free_network(xy), R, C, XYZ)
    assert with_bars.converged and int(with_bars.redundancy) == int(without.redundancy) + 1
    assert "6 rigid motion" in with_bars.adjustment.datum
    pairs = np.triu_indices(len(XYZ), 1)
    true = np.linalg.norm(XYZ[pairs[0]] - XYZ[pairs[1]], axis=1)
    est = np.linalg.norm(with_bars.points[pairs[0]] - with_bars.points[pairs[1]], axis=1)
    np.testing.assert_allclose(est, true, rtol=0, atol=1e-9)
    stats = residual_statistics(with_bars.adjustment)
    assert float(stats.total_redundancy) == pytest.approx(int(with_bars.redundancy), abs=1e-8)


def test_scale_bars_distances_agree_with_their_predicted_precision_monte_carlo():
    """300 noisy sets (image noise, bar lengths with 0.5 mm noise): the error of the distance between two
    points that are not bar ends, over its predicted standard deviation (from the full cofactor matrix of the
    points), has standard deviation 1 (its standard error about 0.04) and no bias; and every set's error is
    within 4 predicted standard deviations."""
    XYZ, R, C, xy = _block()
    rng = np.random.default_rng(5)
    sets = 300
    lengths = np.linalg.norm(XYZ[BARS[:, 0]] - XYZ[BARS[:, 1]], axis=1)
    noisy = xy + rng.normal(scale=SIGMA_XY, size=(sets,) + xy.shape)
    bar = lengths + rng.normal(scale=SIGMA_BAR, size=(sets, 2))
    result = metric_bundle(_free_network(noisy, BARS, bar), R, C, XYZ, {"full_point_covariance": True})
    assert result.converged.all()
    a, b = 10, 25  # a distance across the object, between points that are not bar ends
    diff = result.points[:, a] - result.points[:, b]
    d = np.linalg.norm(diff, axis=-1)
    u = diff / d[:, None]
    J = np.zeros((sets, 3 * len(XYZ)))
    J[:, 3 * a:3 * a + 3], J[:, 3 * b:3 * b + 3] = u, -u
    Q = result.adjustment.point_cofactor_full
    std = np.sqrt(np.einsum("si,sij,sj->s", J, Q, J))  # a priori sigma0 = 1
    z = (d - np.linalg.norm(XYZ[a] - XYZ[b])) / std
    assert np.std(z) == pytest.approx(1.0, abs=0.13) and abs(np.mean(z)) < 0.2 and np.abs(z).max() < 4.0


def test_a_free_network_scaled_by_two_bars_through_the_cli(tmp_path):
    """The ring as a project, datum inner-7, no control and no approximations, two scale bars in
    distances.csv ([files] distances): the orientation's model frame is scaled by the bars and the bundle
    gives the true size: the distances between check points agree with the truth within 3 predicted standard
    deviations (from the points' covariances, cross covariance of the two points bounded by
    Cauchy-Schwarz), the redundancy is one more than without the bars, and each bar has its residual and
    w-test in result.json."""
    import dataclasses
    import json

    from typer.testing import CliRunner

    from closerange.cli import app
    from closerange.io.project import DistanceTable, write_project
    from closerange.simulate.network import simulated_project

    XYZ, R, C, xy = _block(m=8, n=40, seed=4)
    rng = np.random.default_rng(12)
    m, n = xy.shape[:2]
    ids = [f"p{i}" for i in range(n)]
    project = simulated_project("bars", CAMERA, [f"img{j}" for j in range(m)], ids,
                                xy + rng.normal(scale=SIGMA_XY, size=xy.shape), SIGMA_XY, XYZ, ["tie"] * n,
                                datum="inner-7")
    lengths = np.linalg.norm(XYZ[BARS[:, 0]] - XYZ[BARS[:, 1]], axis=1) + rng.normal(scale=SIGMA_BAR, size=2)
    bars = DistanceTable([ids[i] for i in BARS[:, 0]], [ids[i] for i in BARS[:, 1]], lengths, [SIGMA_BAR] * 2)
    runs = {}
    for name, table in (("bars", bars), ("none", None)):
        folder = write_project(dataclasses.replace(project, distances=table), tmp_path / name)
        result = CliRunner().invoke(app, ["adjust", str(folder), "--out", str(tmp_path / f"out-{name}")])
        assert result.exit_code == 0, result.output
        runs[name] = json.loads((tmp_path / f"out-{name}" / "result.json").read_text())
    figures = runs["bars"]
    assert figures["run"]["redundancy"] == runs["none"]["run"]["redundancy"] + 1
    assert "6 rigid motion" in figures["run"]["datum"]
    assert [(d["point1"], d["point2"]) for d in figures["distances"]] == [("p0", "p1"), ("p2", "p3")]
    assert all(d["w"] is not None and abs(d["w"]) < 4 for d in figures["distances"])
    points = {p["point"]: p for p in figures["points"]}
    for a, b in ((10, 25), (5, 30), (12, 39)):
        pa, pb = points[ids[a]], points[ids[b]]
        diff = np.subtract(pa["XYZ"], pb["XYZ"])
        u = diff / np.linalg.norm(diff)
        bound = np.abs(u) @ np.add(pa["std"], pb["std"])  # >= the distance's true std (Cauchy-Schwarz)
        assert abs(np.linalg.norm(diff) - np.linalg.norm(XYZ[a] - XYZ[b])) < 3 * bound


def test_fixed_scale_bars_hold_their_length():
    """Bars without a standard deviation (sigma 0: fixed), given 0.1 % longer than the truth: with noisy images
    the adjusted lengths equal the given ones to 100 times FIXED_DISTANCE (relative), the covariances stay
    finite, and the redundancy counts them as it counts weighted bars."""
    from closerange.bundle.auxiliary import FIXED_DISTANCE
    XYZ, R, C, xy = _block()
    lengths = np.linalg.norm(XYZ[BARS[:, 0]] - XYZ[BARS[:, 1]], axis=1) * 1.001  # a scale off by 1e-3
    noisy = xy + np.random.default_rng(2).normal(scale=SIGMA_XY, size=xy.shape)
    fixed = metric_bundle(_free_network(noisy, BARS, lengths, sigma=0.0), R, C, XYZ)
    weighted = metric_bundle(_free_network(noisy, BARS, lengths), R, C, XYZ)
    adjusted = np.linalg.norm(fixed.points[BARS[:, 0]] - fixed.points[BARS[:, 1]], axis=1)
    np.testing.assert_allclose(adjusted, lengths, rtol=100 * FIXED_DISTANCE, atol=0)
    assert int(fixed.redundancy) == int(weighted.redundancy) and fixed.converged
    assert np.isfinite(fixed.point_cov).all()
