"""Network design: the planned networks, the pre-analysis against independent computations, bad plans."""
import dataclasses
import json
import time

import numpy as np
import pytest
from scipy.stats import chi2

from closerange.bundle.metric import MetricNetwork, metric_bundle
from closerange.bundle.solver import Control, Observations, Options
from closerange.exceptions import InputError
from closerange.io.project import load_project
from closerange.rotation import from_angles, to_angles
from closerange.apps.design import (PlanError, load_object, object_from_option, plan_network, plan_problems,
                                        preanalysis, write_design)
from closerange.simulate.network import pairs_network, points_object, ring_network, strip_network
from tests.helpers import numeric_jacobian

TRIALS = 200


@pytest.fixture(scope="module")
def small():
    """8 images, 34 points (5 control), each point in 2 to 7 images."""
    net = ring_network(images=8, points=30, seed=1, control=5, check=3)
    assert plan_problems(net) == []
    return net


def dense_covariance(net, sigma, convention="phi-omega-kappa"):
    """(A^T P A)^-1 over (Xs, Ys, Zs) and the angles of ``convention`` (its order) of every image and X, Y, Z of
    every free point, A by central differences of the collinearity equations (camera.project), the control
    points fixed."""
    seen = net.visibility()
    free = np.flatnonzero(net.roles != "control")
    m = len(net.R)
    angles = to_angles(net.R, convention)

    def observations(x):
        eo = x[:6 * m].reshape(m, 6)
        X = net.points.copy()
        X[free] = x[6 * m:].reshape(-1, 3)
        R = from_angles(eo[:, 3], eo[:, 4], eo[:, 5], convention)
        return net.camera.project(R, eo[:, :3], X)[seen].ravel()

    x0 = np.concatenate([np.concatenate([net.centers, angles], axis=1).ravel(), net.points[free].ravel()])
    A = numeric_jacobian(observations, x0)
    weights = np.repeat(1.0 / np.broadcast_to(sigma, (len(net.points),))[np.nonzero(seen)[1]] ** 2, 2)
    Q = np.linalg.inv(A.T @ (weights[:, None] * A))
    eo = Q[:6 * m, :6 * m].reshape(m, 6, m, 6)[np.arange(m), :, np.arange(m)]  # (m, 6, 6)
    points = np.zeros((len(net.points), 3, 3))
    blocks = Q[6 * m:, 6 * m:].reshape(len(free), 3, len(free), 3)
    points[free] = blocks[np.arange(len(free)), :, np.arange(len(free))]
    return eo, points


@pytest.mark.parametrize("per_point", [False, True])
def test_preanalysis_equals_the_dense_inverse_of_numerical_normal_equations(small, per_point):
    sigma = np.linspace(0.001, 0.004, len(small.points)) if per_point else 0.002
    eo, points = dense_covariance(small, sigma)
    result = preanalysis(small, sigma=sigma)
    assert result.bundle.converged and result.bundle.iterations == 1
    assert result.point_ids == small.point_ids and result.image_ids == small.image_ids
    free = small.roles != "control"
    np.testing.assert_allclose(result.point_std[free], np.sqrt(np.diagonal(points[free], axis1=1, axis2=2)),
                               rtol=1e-6)
    np.testing.assert_allclose(result.point_cov[free], points[free], rtol=1e-6, atol=1e-6 * np.abs(points).max())
    assert (result.point_std[~free] == 0).all()
    np.testing.assert_allclose(result.semi_axes[free], np.sqrt(np.linalg.eigvalsh(points[free]))[:, ::-1],
                               rtol=1e-6)
    std = np.sqrt(np.diagonal(eo, axis1=1, axis2=2))
    np.testing.assert_allclose(result.center_std, std[:, :3], rtol=1e-6)
    np.testing.assert_allclose(result.angle_std, std[:, 3:], rtol=1e-6)  # the angles, via the angle Jacobian
    np.testing.assert_allclose(result.centers, small.centers, rtol=0, atol=1e-12)  # one step at the truth
    np.testing.assert_allclose(result.points, small.points, rtol=0, atol=1e-12)
    f = result.statistics()
    assert f["sigma_mm"] == (None if per_point else 0.002)
    image = f["images"][2]
    np.testing.assert_allclose(image["std"], np.r_[std[2, :3], np.degrees(std[2, 3:])], rtol=1e-6)
    np.testing.assert_allclose(image["view"], small.R[2] @ [0, 0, -1.0], atol=1e-12)
    assert image["points"] == int(small.visibility()[2].sum())


def test_omega_phi_kappa_angles_come_in_its_order(small):
    """The angles' precision of omega-phi-kappa against the dense inverse over (omega, phi, kappa), named so."""
    eo, _ = dense_covariance(small, 0.002, "omega-phi-kappa")
    result = preanalysis(small, sigma=0.002, convention="omega-phi-kappa")
    std = np.sqrt(np.diagonal(eo, axis1=1, axis2=2))[:, 3:]
    np.testing.assert_allclose(result.angle_std, std, rtol=1e-6)
    f = result.statistics()
    assert f["angles"]["names"] == ["omega", "phi", "kappa"]
    np.testing.assert_allclose([i["std"][3:] for i in f["images"]], np.degrees(std), rtol=1e-6)
    median = np.degrees(np.median(std, axis=0))
    assert " ".join(f"{n} {v:.3g}" for n, v in zip(("omega", "phi", "kappa"), median)) in result.summary()
    assert not np.allclose(std[:, 0], std[:, 1], rtol=0.01)  # the order is visible in the figures


def test_a_monte_carlo_of_noisy_bundles_scatters_as_predicted(small):
    """200 noise draws (seeds (1, k)), one batched bundle from the truth: RMS error / predicted std per coordinate
    within the chi bounds of 200 draws (family-wise 1e-4, both sides)."""
    predicted = preanalysis(small)
    seen = small.visibility()
    j, k = np.nonzero(seen)
    exact = small.camera.project(small.R, small.centers, small.points)[j, k]
    noise = np.stack([np.random.default_rng((1, t)).normal(scale=small.sigma_mm, size=exact.shape)
                      for t in range(TRIALS)])
    control = np.flatnonzero(small.roles == "control")
    network = MetricNetwork(Observations(j, k, exact + noise, small.sigma_mm), (0,) * len(small.R), (small.camera,),
                            control=Control(control, small.points[control]))
    result = metric_bundle(network, small.R, small.centers, small.points,
                           Options(method="gauss-newton", max_iterations=10, step_tolerance=1e-10, covariance=False))
    assert result.converged.all()
    free = small.roles != "control"
    point_rms = np.sqrt(np.mean((result.points - small.points) ** 2, axis=0))[free]
    d_angles = np.angle(np.exp(1j * (to_angles(result.R) - to_angles(small.R))))
    center_rms = np.sqrt(np.mean((result.centers - small.centers) ** 2, axis=0))
    angle_rms = np.sqrt(np.mean(d_angles ** 2, axis=0))
    ratios = np.concatenate([(point_rms / predicted.point_std[free]).ravel(),
                             (center_rms / predicted.center_std).ravel(), (angle_rms / predicted.angle_std).ravel()])
    alpha = 1e-4 / len(ratios)
    low, high = np.sqrt(chi2.ppf([alpha / 2, 1 - alpha / 2], TRIALS) / TRIALS)  # 0.75, 1.27
    print(f"{len(ratios)} ratios: {ratios.min():.3f} ... {ratios.max():.3f}, mean {ratios.mean():.4f}; "
          f"bounds {low:.3f} - {high:.3f}")
    assert low < ratios.min() and ratios.max() < high
    assert 0.95 < ratios.mean() < 1.05
    assert 0.97 < np.mean(result.sigma0) < 1.03  # the noise is what the weights say


def test_a_50_image_ring_is_analysed_in_under_a_second():
    preanalysis(ring_network(images=8, points=40, seed=1))  # warm: imports
    net = ring_network()
    start = time.perf_counter()
    result = preanalysis(net)
    elapsed = time.perf_counter() - start
    print(f"pre-analysis of a 50-image ring, {len(net.points)} points, "
          f"{result.adjustment.n_observations // 2} image points: {elapsed:.3f} s "
          f"(solver {result.adjustment.time_s:.3f} s)")
    assert elapsed < 5  # the figure is 1 s; 5 keeps a loaded CI machine green
    f = result.statistics()
    assert len(f["images"]) == 50 and len(f["points"]) == 404 and f["problems"] == []
    axes = {p["point"]: p["axes"][0] for p in f["points"]}
    worst = f["worst_points"]
    assert len(worst) == 10 and [axes[p] for p in worst] == sorted(axes.values(), reverse=True)[:10]
    json.dumps(f)  # serialisable


# --------------------------------------------------------------------------
# bad plans
# --------------------------------------------------------------------------
def test_every_problem_of_a_bad_plan_is_named_before_anything_is_solved(small):
    """A project with a point measured once, an image with 5 points and 2 control points: three sentences."""
    seen, ids = small.visibility(), [str(p) for p in small.point_ids]
    rays = seen.sum(axis=0)
    control = [ids[k] for k in np.flatnonzero(small.roles == "control")]
    # the weak image keeps 5 of its points (those seen in 2 images first); the others stay in 2 images or more
    weak = next(j for j in range(len(seen)) if (seen[j] & (rays == 2)).sum() <= 5 < (seen[j] & (rays > 3)).sum())
    mine = np.flatnonzero(seen[weak])
    kept = sorted(mine, key=lambda k: rays[k] != 2)[:5]
    dropped = {(small.image_ids[weak], ids[k]) for k in mine if k not in kept}
    # the lonely point: a tie point the weak image does not see, seen in other images that see 7 points or more
    lonely = next(k for k in range(len(ids)) if small.roles[k] == "tie" and not seen[weak, k] and rays[k] >= 2)
    project = small.project(noise_mm=0.0)
    table, objects = project.image_points, project.object_points
    first = table.image[table.point == ids[lonely]][0]
    keep = np.array([(i, p) not in dropped and (p != ids[lonely] or i == first)
                     for i, p in zip(table.image, table.point)])
    roles = np.where(np.isin(objects.point, control[2:]), "tie", objects.role)
    project = dataclasses.replace(
        project, image_points=dataclasses.replace(table, image=table.image[keep], point=table.point[keep],
                                                  xy=table.xy[keep], sigma=table.sigma[keep], line=None),
        object_points=dataclasses.replace(objects, role=roles, XYZ=np.where((roles == "tie")[:, None], np.nan,
                                                                            objects.XYZ)))
    weak_control = sum(ids[k] in control[:2] for k in kept)
    expected = [f"point {ids[lonely]} is seen in 1 image ({first}): a point needs 2 images to be intersected",
                f"image {small.image_ids[weak]} sees 5 point(s) ({weak_control} control) that another image sees "
                "too: its orientation needs 6 points, or 4 control points for a resection",
                f"the datum cannot be fixed: 2 control point(s) ({control[0]}, {control[1]}) are seen in 2 images or "
                "more, it needs 3"]
    assert plan_problems(project) == expected
    with pytest.raises(PlanError) as error:
        preanalysis(project)
    assert isinstance(error.value, InputError) and error.value.problems == tuple(expected)
    assert str(error.value) == "plan ring8 has 3 problems:\n" + "\n".join(f"  - {p}" for p in expected)


def test_a_sparse_ring_names_its_points_seen_once_and_can_leave_them_out():
    net = ring_network(images=6, points=30, seed=1, control=3)
    seen = net.visibility()
    rays = seen.sum(axis=0)
    problems = plan_problems(net)
    named = [p.split()[1] for p in problems if p.startswith("point ")]
    assert named == [str(net.point_ids[k]) for k in np.flatnonzero(rays < 2)] and named
    with pytest.raises(PlanError, match="point 9 is seen in 1 image"):
        preanalysis(net)
    result = preanalysis(net, strict=False)
    assert result.problems == tuple(problems)
    assert set(result.point_ids).isdisjoint(int(p) for p in named)
    assert result.statistics()["problems"] == problems
    with pytest.raises(PlanError, match="the datum cannot be fixed: 0 control point"):
        preanalysis(ring_network(images=8, points=30, seed=1, control=0), strict=False)


def test_bad_arguments_are_named(small):
    with pytest.raises(InputError, match="sigma must be a positive number of mm or one per point"):
        preanalysis(small, sigma=-1.0)
    with pytest.raises(InputError, match="must be a closerange.simulate.network.Network or a"):
        preanalysis("ring")
    with pytest.raises(InputError, match="unknown angle convention"):
        preanalysis(small, convention="kappa-phi-omega")


# --------------------------------------------------------------------------
# the networks
# --------------------------------------------------------------------------
def test_convergent_pairs_meet_at_the_centre_at_the_given_angle():
    net = pairs_network(pairs=6, rings=2, convergence=50.0, seed=2)
    axes = -net.R[:, :, 2]
    centre = np.array([5.0, 3.0, 2.0])
    towards = centre - net.centers
    np.testing.assert_allclose(axes, towards / np.linalg.norm(towards, axis=1, keepdims=True), atol=1e-14)
    np.testing.assert_allclose(np.degrees(np.arccos(np.sum(axes[0::2] * axes[1::2], axis=1))), 50.0, rtol=1e-12)
    np.testing.assert_allclose(net.centers[0::2, 2], net.centers[1::2, 2])  # the base is horizontal
    assert plan_problems(net) == []


def test_a_facade_strip_looks_at_the_wall_with_convergent_ends():
    net = strip_network(images=12, ends=2, convergence=30.0, rows=1)
    axes = -net.R[:, :, 2]
    np.testing.assert_allclose(axes[2:10], np.broadcast_to([0.0, 1.0, 0.0], (8, 3)), atol=1e-14)
    np.testing.assert_allclose(axes[:2], np.broadcast_to([np.sin(np.radians(30)), np.cos(np.radians(30)), 0], (2, 3)),
                               atol=1e-14)
    np.testing.assert_allclose(axes[10:], np.broadcast_to([-np.sin(np.radians(30)), np.cos(np.radians(30)), 0],
                                                          (2, 3)), atol=1e-14)
    np.testing.assert_allclose(net.centers[:, 1], -9.6)  # 1.2 x 8 m high wall x f 24 / 24 mm: 9.6 m away
    np.testing.assert_allclose(net.centers[2:10, 0], np.linspace(0, 20, 8))
    assert (net.points[:, 1] >= 0).all() and (net.points[:, 1] <= 0.5).all() and (net.normals == [0, -1, 0]).all()
    result = preanalysis(net)  # looking along +Y: gimbal lock of phi-omega-kappa, so omega-phi-kappa
    assert result.convention == "omega-phi-kappa" and result.warnings == ()
    assert np.isfinite(result.angle_std).all() and result.angle_std.max() < 1e-3
    locked = preanalysis(net, convention="phi-omega-kappa")
    assert "IMG_003" in locked.warnings[0] and "gimbal lock of phi-omega-kappa" in locked.warnings[0]
    with pytest.raises(InputError, match="has 2 parallel images: 2 row"):
        strip_network(images=6, ends=2, rows=2)


def test_an_object_given_as_points_gets_corner_control_and_its_box():
    rng = np.random.default_rng(3)
    X = rng.uniform([2, 1, 0], [8, 5, 3], (40, 3))
    obj = points_object(X, control=6, check=4, rng=rng)
    corners = np.array([[x, y, z] for z in (X[:, 2].max(), X[:, 2].min()) for x in (X[:, 0].min(), X[:, 0].max())
                        for y in (X[:, 1].min(), X[:, 1].max())])
    nearest = [int(np.argmin(np.linalg.norm(X - c, axis=1))) for c in corners]
    assert set(np.flatnonzero(obj.roles == "control")) == set(list(dict.fromkeys(nearest))[:6])
    assert (obj.roles == "check").sum() == 4
    np.testing.assert_allclose(obj.low, X.min(axis=0))
    np.testing.assert_allclose(obj.size, X.max(axis=0) - X.min(axis=0))
    net = ring_network(images=10, object_points=obj)
    np.testing.assert_allclose(net.points, X)
    towards = (X.min(axis=0) + X.max(axis=0)) / 2 - net.centers
    np.testing.assert_allclose(-net.R[:, :, 2], towards / np.linalg.norm(towards, axis=1, keepdims=True), atol=1e-14)


def test_an_object_file_is_read_with_ids_roles_and_normals(tmp_path):
    path = tmp_path / "object.csv"
    path.write_text("point,X,Y,Z,role,nX,nY,nZ\nA,0,0,0,control,0,0,1\nB,1,0,0,check,0,0,1\n"
                    "C,0,2,0,tie,0,0,1\n")
    obj = load_object(path)
    assert obj.point_ids == ("A", "B", "C") and obj.roles.tolist() == ["control", "check", "tie"]
    np.testing.assert_array_equal(obj.points, [[0, 0, 0], [1, 0, 0], [0, 2, 0]])
    np.testing.assert_array_equal(obj.normals, [[0, 0, 1]] * 3)
    assert object_from_option(str(path)).point_ids == ("A", "B", "C")
    assert object_from_option("12x5x3") == (12.0, 5.0, 3.0)
    path.write_text("point,X,Y,Z\nA,0,0,0\nB,1,zero,0\n")
    with pytest.raises(InputError, match=r"object\.csv line 3: Y = 'zero' is not a number"):
        load_object(path)
    path.write_text("point,X,Y\nA,0,0\n")
    with pytest.raises(InputError, match="line 1: the header lacks the column"):
        load_object(path)
    with pytest.raises(InputError, match="neither a box WxDxH"):
        object_from_option(str(tmp_path / "missing.csv"))


def test_closerange_design_writes_a_project_that_the_preanalysis_of_the_project_reproduces(tmp_path):
    net = plan_network("ring", images=12, rings=2, points=60, f=20.0, camera_format=(36.0, 24.0), sigma_mm=0.003)
    analysis = preanalysis(net)
    paths = write_design(net, analysis, tmp_path / "plan")
    assert [p.name for p in paths] == ["plan", "design.json", "design.html"]
    assert json.loads(paths[1].read_text()) == json.loads(json.dumps(analysis.statistics()))
    assert 'data-figures="1"' in paths[2].read_text()
    project = load_project(paths[0])
    assert project.cameras[0].camera.f == 20.0 and project.cameras[0].sigma == 0.003
    again = preanalysis(project)  # oriented from scratch, no approximate values
    index = [again.point_ids.index(str(p)) for p in analysis.point_ids]
    np.testing.assert_allclose(again.point_std[index], analysis.point_std, rtol=1e-8)
    np.testing.assert_allclose(again.angle_std, analysis.angle_std, rtol=1e-8)
    assert again.statistics()["angles"] == analysis.statistics()["angles"]
    with pytest.raises(InputError, match="even number of images"):
        plan_network("pairs", images=7)
