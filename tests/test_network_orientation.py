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
