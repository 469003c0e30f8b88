"""Simulated networks for the bundle tests: convergent images of any rotation, known truth."""
import numpy as np

from closerange import Camera
from closerange.bundle import MetricCameras, Observations
from closerange.orient.dlt import dlt_projection


def look_at(center, target):
    """Image -> object rotation of a camera at ``center`` looking at ``target`` (along its -z)."""
    w = center - target
    w = w / np.linalg.norm(w)
    x = np.cross([0.3, 1.0, 0.2], w)
    x = x / np.linalg.norm(x)
    return np.stack([x, np.cross(w, x), w], axis=1)


def network(m=4, n=15, seed=0, visibility=1.0, f=50.0):
    """m cameras around a box of n points; returns a dict with the truth and the observations.

    ``L`` (m, 11) DLT parameters of affine cameras (principal point, affinity, shear
    differing per image), ``state`` (m, 12) metric states, ``camera`` the metric camera,
    ``points`` (n, 3), ``camera_index``/``point_index`` (k,) and the exact image
    coordinates ``xy_dlt`` and ``xy_metric`` (k, 2). With ``visibility < 1`` each point is
    dropped from some images but stays in at least 2, and every image keeps >= 8 points.
    """
    rng = np.random.default_rng(seed)
    points = rng.uniform(-5, 5, (n, 3)) * [1.0, 1.0, 0.6]
    angles = np.linspace(0, 2 * np.pi, m, endpoint=False) + rng.uniform(-0.3, 0.3, m)
    centers = np.stack([25 * np.cos(angles), 25 * np.sin(angles), rng.uniform(-8, 12, m)], axis=-1)
    R = np.stack([look_at(c, rng.normal(scale=0.5, size=3)) for c in centers])
    K = np.zeros((m, 3, 3))
    K[:, 0, 0] = f * rng.uniform(0.97, 1.03, m)
    K[:, 1, 1] = f
    K[:, 0, 1] = rng.uniform(-1, 1, m)
    K[:, :2, 2] = rng.uniform(-2, 2, (m, 2))
    K[:, 2, 2] = 1.0
    P = K @ np.diag([1.0, 1.0, -1.0]) @ np.swapaxes(R, -1, -2) @ np.concatenate(
        [np.broadcast_to(np.eye(3), (m, 3, 3)), -centers[:, :, None]], axis=-1)
    L = (P / P[:, 2:3, 3:4]).reshape(m, 12)[:, :11]
    visible = np.ones((m, n), dtype=bool)
    if visibility < 1:
        drop = rng.uniform(size=(m, n)) > visibility
        for i in range(n):  # keep every point in at least two images (test set-up only)
            keep = rng.choice(m, 2, replace=False)
            drop[keep, i] = False
        visible = ~drop
    camera_index, point_index = np.nonzero(visible)
    camera = Camera(f)
    state = MetricCameras.state(R, centers)
    metric = MetricCameras(camera)
    xy_metric = metric.project(state[camera_index], points[point_index])[0]
    xy_dlt = dlt_projection(L[camera_index], points[point_index][:, None])[0][:, 0]
    return {
        "L": L, "state": state, "camera": camera, "points": points, "R": R, "centers": centers,
        "camera_index": camera_index, "point_index": point_index, "xy_dlt": xy_dlt, "xy_metric": xy_metric,
        "visible": visible,
    }


def observations(net, kind="dlt", noise=0.0, seed=1, trials=None, sigma=None):
    """Observations of ``net`` with normal noise (mm); ``trials`` adds a batch dimension."""
    xy = net["xy_" + kind]
    shape = xy.shape if trials is None else (trials,) + xy.shape
    noisy = xy + np.random.default_rng(seed).normal(scale=noise, size=shape) if noise else np.broadcast_to(xy, shape)
    return Observations(net["camera_index"], net["point_index"], noisy, sigma=sigma)
