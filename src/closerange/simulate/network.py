"""Synthetic camera networks around an object, and simulated projects from them.

A :class:`Network` is the truth of a simulation: object points (with the
normal of the surface they lie on, for visibility), images (rotation image ->
object and perspective centre, DESIGN.md conventions), one camera with its
format, and the roles of the points. :meth:`Network.image_points` draws
measurements; :meth:`Network.project` turns them into a
:class:`closerange.io.project.Project` that ``closerange adjust`` solves.

Visibility (decided here, documented for the user): an image sees a point
when the point is in front of it, inside its format, and, where the point
has a surface normal, on the side of the surface facing the camera with the
ray at most :data:`MAX_INCIDENCE` from the normal (a simple occlusion model
for a convex object).

:func:`ring_network` builds the standard convergent network of close-range
photogrammetry: images on rings at several heights around a box-shaped
object, each looking at the object's centre, rolled by a random angle
(kappa up to 180 degrees, so "big rotations" are the rule, not the
exception).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera import Camera
from ..exceptions import InputError
from ..rotation import from_angles

__all__ = ["Network", "ring_network", "box_points", "look_at", "simulated_project", "MAX_INCIDENCE"]

#: largest angle (rad) between a surface normal and the ray to an image that still sees the point
MAX_INCIDENCE = np.radians(75.0)


@dataclass
class Network:
    """The truth of a simulated network (see the module docstring).

    ``points`` (n, 3) and ``normals`` (n, 3) (zero: seen from everywhere),
    ``roles`` (n,) ``"control" | "check" | "tie"``, ``R`` (m, 3, 3) image ->
    object, ``centers`` (m, 3), ``camera`` (mm), ``format`` (width, height)
    mm, ``sigma_mm`` the image-measurement standard deviation.
    """

    name: str
    point_ids: tuple
    points: np.ndarray
    normals: np.ndarray
    roles: np.ndarray
    image_ids: tuple
    R: np.ndarray
    centers: np.ndarray
    camera: Camera
    format: tuple
    sigma_mm: float

    def visibility(self):
        """(m, n) bool: which image sees which point."""
        u = np.einsum("mji,mnj->mni", self.R, self.points[None] - self.centers[:, None])  # image space
        xy = -self.camera.f * u[..., :2] / u[..., 2:]
        inside = (np.abs(xy[..., 0]) <= self.format[0] / 2) & (np.abs(xy[..., 1]) <= self.format[1] / 2)
        to_camera = self.centers[:, None] - self.points[None]
        cos = np.einsum("mni,ni->mn", to_camera, self.normals) / np.linalg.norm(to_camera, axis=-1)
        facing = (np.linalg.norm(self.normals, axis=-1) == 0) | (cos >= np.cos(MAX_INCIDENCE))
        return (u[..., 2] < 0) & inside & facing

    def image_points(self, noise_mm=None, seed=0):
        """(m, n, 2) measurements in mm, NaN where not seen; normal errors of ``noise_mm`` (default sigma_mm)
        from ``numpy.random.default_rng(seed)``."""
        noise = self.sigma_mm if noise_mm is None else float(noise_mm)
        if not (np.isfinite(noise) and noise >= 0):
            raise InputError(f"noise must be a non-negative number of mm, got {noise_mm!r}")
        xy = self.camera.project(self.R, self.centers, self.points)
        xy = xy + np.random.default_rng(seed).normal(scale=noise, size=xy.shape)
        return np.where(self.visibility()[..., None], xy, np.nan)

    def project(self, noise_mm=None, seed=0, calibrate=(), datum="control"):
        """A :class:`closerange.io.project.Project` of this network's simulated measurements."""
        return simulated_project(self.name, self.camera, self.image_ids, self.point_ids,
                                 self.image_points(noise_mm, seed), self.sigma_mm, self.points, self.roles,
                                 calibrate=calibrate, datum=datum, camera_format=self.format)


def simulated_project(name, cameras, image_ids, point_ids, xy, sigma_mm, points, roles, calibrate=(),
                      datum="control", image_camera=None, camera_format=None):
    """A project from dense simulated measurements.

    Parameters
    ----------
    name : str
    cameras : Camera or sequence of Camera
        One camera for all images (named ``"camera"``), or one per camera
        (named ``"camera1"``, ...) with ``image_camera`` giving each image's.
    image_ids, point_ids : sequences (m,), (n,)
        Written as strings.
    xy : array_like, shape (m, n, 2)
        mm, NaN where not measured.
    sigma_mm : float
    points : array_like, shape (n, 3)
        The given coordinates of control and check points (tie points are
        written without coordinates).
    roles : sequence of str, (n,)
    calibrate : sequence of str
        Free interior orientation parameters of every camera.
    datum : str
    image_camera : sequence of int, optional
    camera_format : (width, height) mm, optional

    Returns
    -------
    closerange.io.project.Project
    """
    from ..io.project import CameraSpec, DatumSpec, ImagePointTable, ImageSpec, ObjectPointTable, Project

    single = isinstance(cameras, Camera)
    cameras = [cameras] if single else list(cameras)
    names = ["camera"] if single else [f"camera{c + 1}" for c in range(len(cameras))]
    image_camera = np.zeros(len(image_ids), np.int64) if image_camera is None else np.asarray(image_camera)
    specs = tuple(CameraSpec(name=n, camera=c, calibrate=tuple(calibrate), sigma=float(sigma_mm),
                             format=None if camera_format is None else tuple(float(v) for v in camera_format))
                  for n, c in zip(names, cameras))
    images = tuple(ImageSpec(name=str(i), camera=names[c]) for i, c in zip(image_ids, image_camera))
    xy = np.asarray(xy, dtype=float)
    j, k = np.nonzero(np.isfinite(xy[..., 0]))
    image_names = np.array([str(i) for i in image_ids])
    ids = np.array([str(p) for p in point_ids])
    table = ImagePointTable(image=image_names[j], point=ids[k], xy=xy[j, k], sigma=np.full((len(j), 2), sigma_mm),
                            line=np.arange(2, len(j) + 2))
    roles = np.asarray(roles, dtype=str)
    XYZ = np.where((roles == "tie")[:, None], np.nan, np.asarray(points, dtype=float))
    objects = ObjectPointTable(point=ids, XYZ=XYZ, sigma=np.full((len(ids), 3), np.nan), role=roles,
                               line=np.arange(2, len(ids) + 2))
    return Project(name=name, cameras=specs, images=images, image_points=table, object_points=objects,
                   datum=DatumSpec(kind=datum))


def look_at(centers, target, kappa):
    """Rotations (m, 3, 3) image -> object of images at ``centers`` (m, 3) looking at ``target`` (3,).

    The camera's -z axis points at the target; ``kappa`` (m,) rad rolls the
    image about it (0: image x horizontal, y up).
    """
    centers = np.asarray(centers, dtype=float)
    back = centers - np.asarray(target, dtype=float)
    z = back / np.linalg.norm(back, axis=-1, keepdims=True)  # image +z, away from the object
    x = np.cross([0.0, 0.0, 1.0], z)
    x /= np.linalg.norm(x, axis=-1, keepdims=True)
    y = np.cross(z, x)
    level = np.stack([x, y, z], axis=-1)  # columns: the image axes in object space
    return level @ from_angles(np.zeros_like(kappa), np.zeros_like(kappa), kappa)


def box_points(size, count, rng):
    """``count`` random points on the four walls and the roof of a box (0, 0, 0)-``size``, with their outward
    normals: (count, 3), (count, 3)."""
    size = np.asarray(size, dtype=float)
    faces = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1]], dtype=float)
    face = rng.integers(0, len(faces), count)
    normal = faces[face]
    X = rng.uniform(0.0, 1.0, (count, 3)) * size
    on = np.abs(normal) > 0
    X[on] = np.where(normal[on] > 0, size[np.nonzero(on)[1]], 0.0)
    return X, normal


def ring_network(images=50, points=400, rings=2, size=(10.0, 6.0, 4.0), distance=2.0, seed=0,
                 camera=None, camera_format=(36.0, 24.0), sigma_mm=0.002, control=8, check=10):
    """A convergent network: ``images`` on ``rings`` rings around a box-shaped object.

    The rings are ellipses ``distance`` times the box's half-diagonal around
    its centre, at heights from 0.3 to 2.2 times the box's height; every image
    looks at the centre, rolled by a random kappa in (-180, 180] degrees.
    ``control`` of the points (the box's upper corners first, then random
    ones) are control points, ``check`` random others check points. A sparse
    network may leave some points in fewer than two images (the project
    then warns and leaves them out).

    Returns
    -------
    Network

    Examples
    --------
    >>> net = ring_network(images=12, points=60, seed=1)
    >>> net.points.shape, net.R.shape, int(np.median(net.visibility().sum(axis=0)))
    ((64, 3), (12, 3, 3), 3)
    """
    rng = np.random.default_rng(seed)
    size = np.asarray(size, dtype=float)
    camera = Camera(24.0) if camera is None else camera
    corners = np.array([[x, y, size[2]] for x in (0.0, size[0]) for y in (0.0, size[1])])
    surface, normals = box_points(size, points, rng)
    X = np.concatenate([corners, surface])
    N = np.concatenate([np.zeros((4, 3)), normals])  # corners: seen from every side
    n = len(X)
    order = 4 + rng.permutation(points)
    roles = np.full(n, "tie", dtype=object)
    roles[np.r_[np.arange(min(4, control)), order[:max(0, control - 4)]]] = "control"
    roles[order[max(0, control - 4):max(0, control - 4) + check]] = "check"
    per = np.diff(np.linspace(0, images, rings + 1).round().astype(int))
    centre = size / 2
    half = np.linalg.norm(size[:2]) / 2 * distance
    centers = np.concatenate([
        np.stack([centre[0] + half * np.cos(a), centre[1] + half * size[1] / size[0] * 1.5 * np.sin(a),
                  np.full(k, h * size[2])], axis=-1)
        for k, h in zip(per, np.linspace(0.3, 2.2, rings))
        for a in [np.linspace(0, 2 * np.pi, k, endpoint=False) + rng.uniform(0, 2 * np.pi / k)]])
    R = look_at(centers, centre, rng.uniform(-np.pi, np.pi, images))
    return Network(name=f"ring{images}", point_ids=tuple(range(1, n + 1)), points=X, normals=N,
                   roles=roles.astype(str), image_ids=tuple(f"IMG_{j + 1:03d}" for j in range(images)), R=R,
                   centers=centers, camera=camera, format=tuple(camera_format), sigma_mm=float(sigma_mm))
