"""Orientation of a whole network without approximate values (closerange.pipeline.orient_network)."""
import numpy as np
import pytest

from closerange.pipeline import ImagePoints, orient_network
from closerange.rotation import from_angles
from closerange.simulate.house import house
from closerange.simulate.network import look_at, ring_network


def _orient(net, xy=None, control=True, **kwargs):
    xy = net.image_points(0.0) if xy is None else xy
    ctrl = np.flatnonzero(net.roles == "control") if control else np.zeros(0, int)
    return orient_network(ImagePoints(net.image_ids, net.point_ids, xy), [net.camera] * len(net.image_ids),
                          (ctrl, net.points[ctrl]), sigma=net.sigma_mm, **kwargs)


def _similar(a, b):
    """Largest difference of all point distances, relative to the largest distance (frame-free shape)."""
    da, db = (np.linalg.norm(x[:, None] - x[None], axis=-1) for x in (a, b))
    scale = np.sum(da * db) / np.sum(da * da)
    return np.abs(scale * da - db).max() / db.max()


def test_look_at_points_the_camera_axis_at_the_target_with_the_given_roll():
    centers = np.array([[10.0, 0, 0], [0, -5, 5], [3, 4, -2]])
    R = look_at(centers, [0.0, 0, 0], np.radians([0.0, 90.0, 180.0]))
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), (3, 3, 3)), atol=1e-15)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, rtol=1e-15)
    axis = -R[:, :, 2]  # the camera looks along its -z
    np.testing.assert_allclose(axis, -centers / np.linalg.norm(centers, axis=1, keepdims=True), atol=1e-15)
    # kappa = 0: image x horizontal; the roll turns image x about the axis by kappa
    assert abs(R[0, 2, 0]) < 1e-15
    level = look_at(centers[1:2], [0.0, 0, 0], np.zeros(1))[0]
    np.testing.assert_allclose(R[1][:, 0], level @ from_angles(0.0, 0.0, np.pi / 2)[:, 0], atol=1e-15)


def test_ring_network_resects_on_control_then_grows_to_every_image_exactly():
    net = ring_network(images=24, points=150, seed=3)
    o = _orient(net)
    assert o.oriented.all() and o.failed == [] and o.frame == "object"
    assert {m["method"] for m in o.methods} <= {"resection"}
    np.testing.assert_allclose(o.centers, net.centers, atol=1e-9)
    np.testing.assert_allclose(o.R, net.R, atol=1e-12)
    seen = net.visibility().sum(axis=0) >= 2
    np.testing.assert_allclose(o.points[seen], net.points[seen], atol=1e-9)


def test_house_takes_the_strip_chain_where_no_image_sees_four_control_points():
    h = house()
    ctrl = [h.point_ids.index(p) for p in h.control_ids]
    o = orient_network(ImagePoints(h.image_ids, h.point_ids, h.image_points(0.0)), [h.camera] * 4,
                       (ctrl, h.points[ctrl]), sigma=0.1)
    assert [m["method"] for m in o.methods] == ["strip chain"] * 4
    np.testing.assert_allclose(o.centers, h.centers, atol=1e-10)
    np.testing.assert_allclose(o.points, h.points, atol=1e-10)


def test_without_control_the_network_is_oriented_in_the_model_frame_of_the_best_pair():
    net = ring_network(images=16, points=120, seed=4)
    o = _orient(net, control=False)
    assert o.frame == "model" and o.oriented.all()
    assert o.methods[0]["method"] == "relative orientation" and o.methods[2]["method"] == "resection"
    first = [int(np.flatnonzero(np.array(net.image_ids) == m["image"])[0]) for m in o.methods[:2]]
    np.testing.assert_allclose(o.R[first[0]], np.eye(3), atol=1e-15)
    assert abs(np.linalg.norm(o.centers[first[1]] - o.centers[first[0]]) - 1.0) < 1e-12  # base 1
    seen = np.isfinite(o.points[:, 0])
    assert seen.sum() > 100 and _similar(o.points[seen], net.points[seen]) < 1e-10


def test_with_control_in_a_model_frame_absolute_orientation_brings_it_into_the_object_frame():
    net = ring_network(images=16, points=120, seed=5)
    xy = net.image_points(0.0)
    # only 3 control points (too few for a resection in any image), not a strip
    roles = net.roles.copy()
    roles[roles == "control"] = "tie"
    roles[[0, 1, 2]] = "control"
    net.roles = roles
    o = _orient(net, xy)
    assert o.frame == "object" and o.oriented.all()
    assert o.methods[0]["method"] == "relative orientation"
    np.testing.assert_allclose(o.centers, net.centers, atol=1e-8)
    np.testing.assert_allclose(o.R, net.R, atol=1e-10)


def test_a_corrupted_image_is_named_and_the_others_are_oriented():
    net = ring_network(images=20, points=150, seed=6)
    xy = net.image_points(0.0)
    seen = np.isfinite(xy[7, :, 0])
    xy[7, seen] = np.random.default_rng(1).uniform(-12, 12, (int(seen.sum()), 2))
    o = _orient(net, xy)
    assert [f["image"] for f in o.failed] == [net.image_ids[7]]
    assert np.flatnonzero(~o.oriented).tolist() == [7]
    np.testing.assert_allclose(o.centers[o.oriented], net.centers[o.oriented], atol=1e-9)


@pytest.mark.parametrize("case", ["collinear", "few"])
def test_images_that_cannot_be_resected_are_named_with_the_reason(case):
    net = ring_network(images=20, points=150, seed=7)
    xy = net.image_points(0.0)
    seen = np.flatnonzero(np.isfinite(xy[3, :, 0]))
    if case == "collinear":
        t = np.linspace(-5, 5, len(seen))
        xy[3, seen] = np.stack([t, 0.5 * t + 1.0], axis=-1)
        reason = "collinear in the image"
    else:
        xy[3, seen[3:]] = np.nan
        reason = "it sees 3 points with known coordinates"
    o = _orient(net, xy)
    assert [f["image"] for f in o.failed] == [net.image_ids[3]]
    assert reason in o.failed[0]["reason"]
    assert o.oriented.sum() == 19


def test_calibrated_f_starts_from_resection_with_the_given_camera_when_it_fits():
    """f to be calibrated, nominal camera right: every image by resection with it (its distortion applied),
    never the DLT's distortion-free camera; the truth comes back."""
    from closerange import Camera
    from closerange.camera import Brown
    camera = Camera(24.0, 0.1, -0.05, Brown(k1=2e-4, k2=-1e-7))
    net = ring_network(images=12, points=120, seed=5, camera=camera)
    ideal = net.image_points(0.0) - (camera.x0, camera.y0)  # the simulator projects without distortion
    d = ideal.copy()
    for _ in range(60):  # the measured point whose backward correction is the ideal one (fixed point)
        d = d + ideal - camera.distortion.correct(d)
    assert np.nanmax(np.abs(camera.distortion.correct(d) - ideal)) < 1e-13
    o = _orient(net, xy=d + (camera.x0, camera.y0), uncalibrated=np.ones(12, bool))
    assert {m["method"] for m in o.methods} == {"resection"} and o.oriented.all()
    assert all(c is camera for c in o.cameras)
    np.testing.assert_allclose(o.centers, net.centers, atol=1e-8)


def test_calibrated_f_with_a_nominal_f_far_off_falls_back_to_the_dlt_by_its_fit():
    """Nominal f 40 % off: the resection fails its fit test, the DLT fits (non-coplanar control), and its
    interior orientation is used for the rays; the summary says why."""
    from closerange import Camera
    from closerange.pipeline import FIT_SIGMA0
    net = ring_network(images=10, points=150, seed=6, control=30)
    ctrl = np.flatnonzero(net.roles == "control")
    wrong = Camera(net.camera.f * 1.4)
    o = orient_network(ImagePoints(net.image_ids, net.point_ids, net.image_points(0.0)), [wrong] * 10,
                       (ctrl, net.points[ctrl]), sigma=net.sigma_mm, uncalibrated=np.ones(10, bool))
    dlt = [m for m in o.methods if m["method"] == "dlt"]
    assert dlt and "the resection with the given camera fits with sigma0" in dlt[0]["detail"]
    j = net.image_ids.index(dlt[0]["image"])
    assert abs(o.cameras[j].f - net.camera.f) < 1e-6 * net.camera.f
    assert float(dlt[0]["detail"].split("sigma0 ")[1].split(")")[0]) > FIT_SIGMA0


def test_narrow_points_are_started_and_parallel_ones_left_out_by_id():
    """A point seen in two images whose rays meet at 0.5 degrees gets its linear intersection as a start
    (narrow: not used for resections); one whose two rays are parallel gets no start and is named with the
    reason."""
    net = ring_network(images=12, points=120, seed=7)
    seen = net.visibility()
    narrow, parallel = np.flatnonzero((seen.sum(axis=0) >= 3) & (net.roles == "tie"))[:2]
    for k in (narrow, parallel):  # keep two rays
        seen[np.flatnonzero(seen[:, k])[2:], k] = False
    xy = np.where(seen[..., None], net.image_points(0.0), np.nan)

    def ray_b(k, angle):
        """Image b's measurement of point k replaced by a ray at ``angle`` to image a's, converging on it."""
        a, b = np.flatnonzero(seen[:, k])
        d = net.points[k] - net.centers[a]
        d /= np.linalg.norm(d)
        towards = (net.centers[a] - net.centers[b]) - ((net.centers[a] - net.centers[b]) @ d) * d
        ray = np.cos(angle) * d + np.sin(angle) * towards / np.linalg.norm(towards)
        xy[b, k] = net.camera.project(net.R[b], net.centers[b], (net.centers[b] + ray)[None])[0]

    ray_b(narrow, np.radians(0.5))
    ray_b(parallel, 0.0)
    o = _orient(net, xy=xy)
    assert o.oriented.all()
    reasons = {item["point"]: item["reason"] for item in o.left_out}
    assert reasons == {str(net.point_ids[parallel]): "its rays are parallel"}
    assert o.narrow == (str(net.point_ids[narrow]),) and np.isfinite(o.points[narrow]).all()
    assert not np.isfinite(o.points[parallel]).any()
    assert "1 point(s) without a start value (its rays are parallel)" in o.summary()


@pytest.mark.parametrize("mirror", ["image y down", "left-handed control"])
def test_a_mirrored_network_with_3d_control_is_refused_with_the_fix(mirror):
    """Non-coplanar control: a mirrored image fits no camera, but fits one with y flipped; refused with a
    sentence that says what to fix, naming the image."""
    from closerange.exceptions import DegenerateGeometryError
    net = ring_network(images=8, points=120, seed=8, control=20)
    xy = net.image_points(0.0)
    ctrl = np.flatnonzero(net.roles == "control")
    control = net.points[ctrl]
    if mirror == "image y down":
        xy = xy * [1.0, -1.0]
    else:
        control = control * [1.0, 1.0, -1.0]
    with pytest.raises(DegenerateGeometryError, match=r"image IMG_\d+ is mirrored against the control points.*y must "
                                                      r"point up.*right-handed"):
        orient_network(ImagePoints(net.image_ids, net.point_ids, xy), [net.camera] * 8, (ctrl, control),
                       sigma=net.sigma_mm)


@pytest.mark.parametrize("flip", [[1.0, 1.0, 1.0], [1.0, 1.0, -1.0]], ids=["as given", "left-handed"])
def test_observed_centres_in_a_left_handed_frame_are_refused_not_fitted(flip):
    """No control points: the model frame of the best pair carried onto observed centres (GNSS). A left-handed
    frame of the centres only a reflection fits; refused with the fix, where a similarity would leave the
    centres metres off."""
    from closerange.exceptions import DegenerateGeometryError
    net = ring_network(images=12, points=150, seed=4)
    given = net.centers * flip
    run = lambda: orient_network(ImagePoints(net.image_ids, net.point_ids, net.image_points(0.0)),  # noqa: E731
                                 [net.camera] * 12, (np.zeros(0, int), np.zeros((0, 3))), sigma=net.sigma_mm,
                                 centers=(list(range(12)), given))
    if flip[2] > 0:
        o = run()
        assert o.frame == "object" and o.oriented.all()
        np.testing.assert_allclose(o.centers, net.centers, atol=1e-9)
    else:
        with pytest.raises(DegenerateGeometryError, match=r"the network is mirrored against the control frame: a "
                                                          r"reflection fits .* with RMS .*right-handed"):
            run()
