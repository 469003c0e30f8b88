"""Synthetic BAL problems with known truth, for the bundle benchmarks.

:func:`synthetic_problem` builds a convergent network in Snavely's camera model
(:mod:`closerange.io.bal`): a cloud of object points in a box (20 x 20 x 12
units), cameras on a band of a sphere around it (2.5 to 4 box half-widths
away, elevations -20 to 40 degrees) looking at points near its centre with
any roll, f 500-1000 px, small k1 (|k1| <= 0.1) and k2 (|k2| <= 0.02) in
BAL's normalised radius, a 1000 x 1000 px format (|x|, |y| <= 500 with the
origin at the image centre). Each point is observed by 3-10 cameras
(uniformly) chosen at random among those in front of which it projects
inside the format. Everything is vectorised (chunks of points against all
cameras), so 300 cameras / 60,000 points take about a second.

It returns the perturbed start and the truth as two BAL problems with the
same (noisy) observations, so ``cost(truth)`` is the noise floor (about
``m * noise_px^2``) and noise-free data (``noise_px=0``) gives
``cost(truth) = 0``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from closerange.io.bal import BALProblem, reprojection_residuals, rotation_from_rotvec, rotvec_from_rotation

__all__ = ["Perturbation", "synthetic_problem"]

HALF_FORMAT = 500.0  # px: a 1000 x 1000 format, origin at the centre
_CHUNK = 4096  # points per block against all cameras


@dataclass(frozen=True)
class Perturbation:
    """How far the start is from the truth (uniform, per camera or point).

    Fields
    ------
    rotation_deg : float
        Each camera rotated about a random axis by up to this angle.
    position : float
        Camera centres moved by up to this fraction of their distance from the cloud's
        centre, points by up to this fraction of the cloud's half-width, in random directions.
    focal : float
        f scaled by a factor within ``1 +- focal``.
    distortion : float
        k1, k2 scaled by ``1 - distortion`` (1: the start has no distortion, as from Bundler).
    """

    rotation_deg: float = 2.0
    position: float = 0.02
    focal: float = 0.02
    distortion: float = 1.0


def _look_at(centers, targets, roll):
    """BAL rotations (object -> camera) of cameras at ``centers`` looking at ``targets``
    along their -z, rolled by ``roll`` (rad) about the viewing axis; (c, 3, 3)."""
    z = centers - targets
    z /= np.linalg.norm(z, axis=1, keepdims=True)
    x = np.cross([0.0, 0.0, 1.0], z)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y = np.cross(z, x)
    c, s = np.cos(roll)[:, None], np.sin(roll)[:, None]
    x, y = c * x + s * y, -s * x + c * y
    return np.stack([x, y, z], axis=1)  # rows: the camera axes in object space, i.e. R_bal


def _project(R, t, k, points):
    """Snavely projection of points (n, 3) into all cameras: x, y, depth P_z, each (n, c)."""
    Px, Py, Pz = (points @ R[:, i, :].T + t[:, i] for i in range(3))
    px, py = -Px / Pz, -Py / Pz
    r2 = px * px + py * py
    scale = k[:, 0] * (1 + r2 * (k[:, 1] + k[:, 2] * r2))
    return scale * px, scale * py, Pz


def _random_rotvecs(rng, count, max_angle):
    axis = rng.normal(size=(count, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    return axis * rng.uniform(0, max_angle, (count, 1))


def _random_offsets(rng, count, max_length):
    v = rng.normal(size=(count, 3))
    length = rng.uniform(0, 1, (count, 1)) * np.reshape(max_length, (-1, 1))
    return v / np.linalg.norm(v, axis=1, keepdims=True) * length


def synthetic_problem(n_cameras, n_points, views=(3, 10), seed=0, noise_px=0.5, perturb=Perturbation()):
    """A synthetic BAL problem with known truth (see the module docstring).

    Parameters
    ----------
    n_cameras, n_points : int
    views : (int, int)
        Each point is observed by a number of cameras drawn uniformly from this range
        (inclusive), among those that see it.
    seed : int
    noise_px : float
        Standard deviation of the image noise, pixels, per coordinate.
    perturb : Perturbation or dict
        How far the start is from the truth.

    Returns
    -------
    start, truth : BALProblem
        The same observations (sorted by point, then camera), the perturbed and the true
        parameters.

    Examples
    --------
    >>> start, truth = synthetic_problem(10, 200, seed=1)
    >>> start.n_cameras, start.n_points, bool(3 * 200 <= start.observations <= 10 * 200)
    (10, 200, True)
    """
    perturb = Perturbation(**perturb) if isinstance(perturb, dict) else perturb
    rng = np.random.default_rng(seed)
    half = np.array([10.0, 10.0, 6.0])  # the cloud: a box, half-widths
    azimuth = np.linspace(0, 2 * np.pi, n_cameras, endpoint=False) + rng.uniform(-0.5, 0.5, n_cameras) * (
        2 * np.pi / n_cameras)
    elevation = np.radians(rng.uniform(-20, 40, n_cameras))
    distance = rng.uniform(2.5, 4.0, n_cameras) * half[0]
    centers = distance[:, None] * np.stack([np.cos(elevation) * np.cos(azimuth),
                                            np.cos(elevation) * np.sin(azimuth), np.sin(elevation)], axis=1)
    R = _look_at(centers, rng.uniform(-0.2, 0.2, (n_cameras, 3)) * half, rng.uniform(-np.pi, np.pi, n_cameras))
    t = -np.einsum("cij,cj->ci", R, centers)
    k = np.column_stack([rng.uniform(500, 1000, n_cameras), rng.uniform(-0.1, 0.1, n_cameras),
                         rng.uniform(-0.02, 0.02, n_cameras)])

    # points, in chunks against all cameras (in single precision: only the choice of the
    # cameras, with a margin of 0.01 px): keep those seen by at least views[0] cameras
    lo, hi = views
    R32, t32, k32 = (a.astype(np.float32) for a in (R, t, k))
    points, point_index, camera_index = [], [], []
    kept = 0
    while kept < n_points:
        X = rng.uniform(-1, 1, (_CHUNK, 3)) * half
        x, y, depth = _project(R32, t32, k32, X.astype(np.float32))
        inside = HALF_FORMAT - 0.01
        visible = (depth < 0) & (np.abs(x) <= inside) & (np.abs(y) <= inside)
        count = np.minimum(rng.integers(lo, hi + 1, _CHUNK), visible.sum(axis=1))
        good = np.nonzero(count >= lo)[0][:n_points - kept]
        # the count[i] visible cameras with the smallest random keys
        keys = np.where(visible[good], rng.random((good.size, n_cameras)), np.inf)
        threshold = np.take_along_axis(np.sort(keys, axis=1), count[good, None] - 1, axis=1)
        rows, cols = np.nonzero(keys <= threshold)  # row-major: by point, then camera
        points.append(X[good])
        point_index.append(rows + kept)
        camera_index.append(cols)
        kept += good.size
    points = np.concatenate(points)
    point_index, camera_index = np.concatenate(point_index), np.concatenate(camera_index)
    seen = np.bincount(camera_index, minlength=n_cameras)
    if seen.min() < 6:
        raise ValueError(f"camera {int(np.argmin(seen))} sees only {seen.min()} points; use more points")
    cameras = np.column_stack([rotvec_from_rotation(R), t, k])
    exact = reprojection_residuals(BALProblem(camera_index, point_index, np.zeros((len(point_index), 2)),
                                              cameras, points))  # predicted - 0
    xy = exact + rng.normal(0, noise_px, exact.shape)
    truth = BALProblem(camera_index, point_index, xy, cameras, points, name="synthetic truth")

    # the start
    R0 = np.einsum("cij,cjk->cik", R, rotation_from_rotvec(
        _random_rotvecs(rng, n_cameras, np.radians(perturb.rotation_deg))))
    centers0 = centers + _random_offsets(rng, n_cameras, perturb.position * np.linalg.norm(centers, axis=1))
    k0 = k * np.column_stack([rng.uniform(1 - perturb.focal, 1 + perturb.focal, n_cameras),
                              np.full((n_cameras, 2), 1 - perturb.distortion)])
    points0 = points + _random_offsets(rng, n_points, perturb.position * half[0])
    start = BALProblem(camera_index, point_index, xy,
                       np.column_stack([rotvec_from_rotation(R0), -np.einsum("cij,cj->ci", R0, centers0), k0]),
                       points0, name=f"synthetic {n_cameras} cameras / {n_points} points (seed {seed})")
    return start, truth
