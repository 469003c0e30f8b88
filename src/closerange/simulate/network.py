"""Synthetic camera networks around an object, and simulated projects from them.

A :class:`Network` is the truth of a simulation: object points (with the
normal of the surface they lie on, for visibility), images (rotation image ->
object and perspective centre, docs/CONVENTIONS.md conventions), one camera with its
format, and the roles of the points. :meth:`Network.image_points` draws
measurements; :meth:`Network.project` turns them into a
:class:`closerange.io.project.Project` that ``closerange adjust`` solves.

Visibility (decided here, documented for the user): an image sees a point
when the point is in front of it, inside its format, and, where the point
has a surface normal, on the side of the surface facing the camera with the
ray at most :data:`MAX_INCIDENCE` from the normal (a simple occlusion model
for a convex object).

The object (:class:`SurveyObject`) is a box (:func:`box_object`: random
points on its four walls and roof), a facade (:func:`facade_object`: a wall
with relief) or any points (:func:`points_object`, e.g. read from a CSV file
by :func:`closerange.apps.design.load_object`). Three networks are
planned around it, every image rolled by a random angle (kappa up to 180
degrees, so "big rotations" are the rule, not the exception):

* :func:`ring_network`: the standard convergent network of close-range
  photogrammetry, images on rings at several heights, each looking at the
  object's centre;
* :func:`pairs_network`: convergent pairs, two images a base apart at each
  station around the object, their axes meeting at its centre at a chosen
  angle;
* :func:`strip_network`: a facade strip, parallel images along a wall with
  convergent images at both ends.
"""
from __future__ import annotations

from dataclasses import dataclass
from numbers import Integral

import numpy as np

from ..camera import Camera
from ..exceptions import InputError
from ..rotation import from_angles

__all__ = ["Network", "SurveyObject", "ring_network", "pairs_network", "strip_network", "box_object",
           "facade_object", "points_object", "box_points", "look_at", "simulated_project", "MAX_INCIDENCE"]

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
    """Rotations (m, 3, 3) image -> object of images at ``centers`` (m, 3) looking at ``target`` (3,) or (m, 3).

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


@dataclass(frozen=True)
class SurveyObject:
    """The object of a planned network.

    ``points`` (n, 3) with their outward surface ``normals`` (n, 3) (zero:
    seen from every side, see :meth:`Network.visibility`), ``roles`` (n,)
    ``"control" | "check" | "tie"``, ``point_ids`` (n,) and the box the
    networks are planned around: ``low`` (3,) its lowest corner, ``size``
    (3,) its extent (object units).
    """

    point_ids: tuple
    points: np.ndarray
    normals: np.ndarray
    roles: np.ndarray
    low: np.ndarray
    size: np.ndarray


def _count(value, name, minimum):
    if not isinstance(value, Integral) or isinstance(value, bool) or value < minimum:
        raise InputError(f"{name} must be an integer of at least {minimum}, got {value!r}")
    return int(value)


def _size(size):
    size = np.asarray(size, dtype=float)
    if size.shape != (3,) or not np.isfinite(size).all() or (size < 0).any() or size[0] <= 0 or size[2] <= 0:
        raise InputError(f"size must be three finite lengths (X, Y, Z; X and Z positive), got {size.tolist()}")
    return size


def _roles(n, first, control, check, rng):
    """Roles of n points: control the ``first`` indices (as many as ``control``), then random others; ``check``
    random others (never one of ``first``)."""
    control, check = _count(control, "control", 0), _count(check, "check", 0)
    first = np.asarray(first, dtype=np.int64)
    rest = np.setdiff1d(np.arange(n), first)
    order = rest[rng.permutation(len(rest))]
    extra = max(0, control - len(first))
    roles = np.full(n, "tie", dtype=object)
    roles[np.r_[first[:control], order[:extra]]] = "control"
    roles[order[extra:extra + check]] = "check"
    return roles.astype(str)


def box_object(size=(10.0, 6.0, 4.0), points=400, control=8, check=10, rng=None):
    """A box (0, 0, 0)-``size``: its four upper corners (seen from every side) and ``points`` random points on
    its four walls and roof (:func:`box_points`).

    ``control`` of the points are control points, the upper corners first, then random ones; ``check`` random
    others are check points. Point ids 1 ... n (integers).

    Examples
    --------
    >>> box = box_object(points=20, rng=np.random.default_rng(0))
    >>> box.points.shape, int((box.roles == "control").sum()), box.size.tolist()
    ((24, 3), 8, [10.0, 6.0, 4.0])
    """
    rng = np.random.default_rng(0) if rng is None else rng
    size = _size(size)
    points = _count(points, "points", 0)
    corners = np.array([[x, y, size[2]] for x in (0.0, size[0]) for y in (0.0, size[1])])
    surface, normals = box_points(size, points, rng)
    X = np.concatenate([corners, surface])
    N = np.concatenate([np.zeros((4, 3)), normals])  # corners: seen from every side
    return SurveyObject(tuple(range(1, len(X) + 1)), X, N, _roles(len(X), np.arange(4), control, check, rng),
                        np.zeros(3), size)


def facade_object(size=(20.0, 0.5, 8.0), points=300, control=8, check=10, rng=None):
    """A facade: the wall Y = 0 facing -Y, ``size[0]`` wide and ``size[2]`` high, with relief up to ``size[1]``
    deep (recesses: 0 <= Y <= size[1]); its four corners and ``points`` random points on it, all facing -Y.

    Roles as :func:`box_object` (the corners first). Point ids 1 ... n.

    Examples
    --------
    >>> wall = facade_object(points=10, control=4, check=0, rng=np.random.default_rng(0))
    >>> wall.points.shape, sorted(set(wall.roles.tolist())), float(wall.normals[:, 1].max())
    ((14, 3), ['control', 'tie'], -1.0)
    """
    rng = np.random.default_rng(0) if rng is None else rng
    size = _size(size)
    points = _count(points, "points", 0)
    corners = np.array([[x, 0.0, z] for x in (0.0, size[0]) for z in (0.0, size[2])])
    X = np.concatenate([corners, rng.uniform(0.0, 1.0, (points, 3)) * size])
    N = np.broadcast_to([0.0, -1.0, 0.0], X.shape).copy()
    return SurveyObject(tuple(range(1, len(X) + 1)), X, N, _roles(len(X), np.arange(4), control, check, rng),
                        np.zeros(3), size)


def points_object(points, normals=None, roles=None, point_ids=None, control=8, check=10, rng=None):
    """An object given as points (e.g. a CAD model's or a previous survey's).

    Parameters
    ----------
    points : array_like, shape (n, 3)
        Object coordinates.
    normals : array_like, shape (n, 3), optional
        Outward surface normals (any length; zero rows, and the default: seen
        from every side).
    roles : sequence of str, optional
        ``"control" | "check" | "tie"`` per point; default: ``control``
        points nearest to the corners of the bounding box (each corner once),
        then random ones, and ``check`` random others.
    point_ids : sequence, optional
        Default 1 ... n.
    control, check : int
    rng : numpy.random.Generator, optional

    Returns
    -------
    SurveyObject
        Planned around the bounding box of the points (each extent at least
        5 % of the largest, so a flat object still has a box).

    Raises
    ------
    InputError
        Wrong shapes, non-finite values, unknown roles, duplicate ids.

    Examples
    --------
    >>> cube = [[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)] + [[0.5, 0.5, 1.0]]
    >>> obj = points_object(cube, control=4, check=1)
    >>> int((obj.roles == "control").sum()), obj.size.tolist()
    (4, [1.0, 1.0, 1.0])
    """
    rng = np.random.default_rng(0) if rng is None else rng
    X = np.array(points, dtype=float)
    if X.ndim != 2 or X.shape[1] != 3 or len(X) == 0:
        raise InputError(f"object points must have shape (n, 3), got {X.shape}")
    bad = np.flatnonzero(~np.isfinite(X).all(axis=1))
    if bad.size:
        raise InputError(f"object point {int(bad[0])} has non-finite coordinates {X[bad[0]].tolist()}")
    N = np.zeros_like(X) if normals is None else np.array(normals, dtype=float)
    if N.shape != X.shape or not np.isfinite(N).all():
        raise InputError(f"normals must be finite and of shape {X.shape}, got {N.shape}")
    ids = tuple(range(1, len(X) + 1)) if point_ids is None else tuple(point_ids)
    if len(ids) != len(X) or len(set(ids)) != len(ids):
        raise InputError(f"point_ids must be {len(X)} different ids, one per point")
    low, high = X.min(axis=0), X.max(axis=0)
    size = np.maximum(high - low, 0.05 * (high - low).max())
    if roles is None:
        corners = low + size * np.array([[i, j, k] for k in (1, 0) for i in (0, 1) for j in (0, 1)])
        nearest = np.argmin(np.linalg.norm(X[None] - corners[:, None], axis=-1), axis=1)
        roles = _roles(len(X), list(dict.fromkeys(nearest.tolist())), control, check, rng)
    else:
        roles = np.asarray(roles, dtype=str)
        unknown = np.flatnonzero(~np.isin(roles, ("control", "check", "tie")))
        if roles.shape != (len(X),) or unknown.size:
            raise InputError(f"roles must be one of 'control', 'check', 'tie' for each of the {len(X)} points"
                             + (f"; point {ids[unknown[0]]} has {roles[unknown[0]]!r}" if unknown.size else ""))
    return SurveyObject(ids, X, N, roles, low, size)


def _survey_object(object_points, default, control, check, rng):
    """``object_points`` as a SurveyObject: None -> ``default(rng)``; points -> :func:`points_object`."""
    if object_points is None:
        return default(rng)
    if isinstance(object_points, SurveyObject):
        return object_points
    return points_object(object_points, control=control, check=check, rng=rng)


def _network(name, obj, centers, target, rng, camera, camera_format, sigma_mm):
    """The Network of images at ``centers`` looking at ``target``, each rolled by a random kappa."""
    camera = Camera(24.0) if camera is None else camera
    camera_format = tuple(float(v) for v in camera_format)
    if len(camera_format) != 2 or not all(np.isfinite(v) and v > 0 for v in camera_format):
        raise InputError(f"camera_format must be (width, height) in mm, both positive, got {camera_format}")
    if not (np.isfinite(sigma_mm) and sigma_mm > 0):
        raise InputError(f"sigma_mm must be a positive number of mm, got {sigma_mm!r}")
    R = look_at(centers, target, rng.uniform(-np.pi, np.pi, len(centers)))
    return Network(name=name, point_ids=obj.point_ids, points=obj.points, normals=obj.normals, roles=obj.roles,
                   image_ids=tuple(f"IMG_{j + 1:03d}" for j in range(len(centers))), R=R, centers=centers,
                   camera=camera, format=camera_format, sigma_mm=float(sigma_mm))


def _stations(count, rings, obj, distance, rng):
    """``count`` positions on ``rings`` ellipses around the object's box (see :func:`ring_network`)."""
    if count < rings:
        raise InputError(f"{count} stations cannot fill {rings} rings: give at least one per ring")
    if not (np.isfinite(distance) and distance > 0):
        raise InputError(f"distance must be a positive number, got {distance!r}")
    size, centre = obj.size, obj.low + obj.size / 2
    per = np.diff(np.linspace(0, count, rings + 1).round().astype(int))
    half = np.linalg.norm(size[:2]) / 2 * distance
    return np.concatenate([
        np.stack([centre[0] + half * np.cos(a), centre[1] + half * size[1] / size[0] * 1.5 * np.sin(a),
                  np.full(k, obj.low[2] + h * size[2])], axis=-1)
        for k, h in zip(per, np.linspace(0.3, 2.2, rings))
        for a in [np.linspace(0, 2 * np.pi, k, endpoint=False) + rng.uniform(0, 2 * np.pi / k)]])


def ring_network(images=50, points=400, rings=2, size=(10.0, 6.0, 4.0), distance=2.0, seed=0,
                 camera=None, camera_format=(36.0, 24.0), sigma_mm=0.002, control=8, check=10, object_points=None):
    """A convergent network: ``images`` on ``rings`` rings around an object (by default a box).

    The rings are ellipses ``distance`` times the box's half-diagonal around
    its centre, at heights from 0.3 to 2.2 times the box's height; every image
    looks at the centre, rolled by a random kappa in (-180, 180] degrees.
    ``control`` of the points (the box's upper corners first, then random
    ones) are control points, ``check`` random others check points. A sparse
    network may leave some points in fewer than two images (the project
    then warns and leaves them out).

    Parameters
    ----------
    images, points, rings : int
        Images, random points on the box (:func:`box_object`), rings.
    size : (3,) float
        The box, object units (m).
    distance : float
    seed : int
        Seed of everything random (points, roles, ring phases, kappa).
    camera : closerange.Camera, optional
        Default ``Camera(24.0)`` (mm).
    camera_format : (width, height) mm
    sigma_mm : float
        Image-measurement standard deviation.
    control, check : int
    object_points : array_like (n, 3) or SurveyObject, optional
        The object instead of the box: points (:func:`points_object`, with
        ``control`` and ``check``) or a whole :class:`SurveyObject`.

    Returns
    -------
    Network

    Examples
    --------
    >>> net = ring_network(images=12, points=60, seed=1)
    >>> net.points.shape, net.R.shape, int(np.median(net.visibility().sum(axis=0)))
    ((64, 3), (12, 3, 3), 3)
    """
    images, rings = _count(images, "images", 1), _count(rings, "rings", 1)
    rng = np.random.default_rng(seed)
    obj = _survey_object(object_points, lambda r: box_object(size, points, control, check, r), control, check, rng)
    centers = _stations(images, rings, obj, distance, rng)
    return _network(f"ring{images}", obj, centers, obj.low + obj.size / 2, rng, camera, camera_format, sigma_mm)


def pairs_network(pairs=8, points=400, rings=2, convergence=40.0, size=(10.0, 6.0, 4.0), distance=2.0, seed=0,
                  camera=None, camera_format=(36.0, 24.0), sigma_mm=0.002, control=8, check=10, object_points=None):
    """Convergent pairs: ``pairs`` stations around an object (by default a box), two images at each.

    The stations lie on ``rings`` rings as the images of
    :func:`ring_network`. At a station at distance ``d`` from the object's
    centre the two images stand ``d tan(convergence / 2)`` to either side,
    horizontally and perpendicular to the direction to the centre, and both
    look at the centre: their axes meet there at ``convergence`` degrees.
    Each image is rolled by a random kappa. Images ``IMG_001`` and
    ``IMG_002`` are the first pair, and so on. Other parameters as
    :func:`ring_network`.

    Returns
    -------
    Network

    Examples
    --------
    >>> net = pairs_network(pairs=4, points=60, rings=1, convergence=60.0)
    >>> axes = -net.R[:, :, 2]  # the viewing directions
    >>> round(float(np.degrees(np.arccos(axes[0] @ axes[1]))), 6)
    60.0
    """
    pairs, rings = _count(pairs, "pairs", 1), _count(rings, "rings", 1)
    if not (np.isfinite(convergence) and 0 < convergence < 180):
        raise InputError(f"convergence must be an angle between 0 and 180 degrees, got {convergence!r}")
    rng = np.random.default_rng(seed)
    obj = _survey_object(object_points, lambda r: box_object(size, points, control, check, r), control, check, rng)
    centre = obj.low + obj.size / 2
    stations = _stations(pairs, rings, obj, distance, rng)
    towards = centre - stations
    side = np.stack([-towards[:, 1], towards[:, 0], np.zeros(pairs)], axis=-1)
    side *= (np.linalg.norm(towards, axis=-1) * np.tan(np.radians(convergence) / 2)
             / np.linalg.norm(side, axis=-1))[:, None]
    centers = np.stack([stations - side, stations + side], axis=1).reshape(-1, 3)
    return _network(f"pairs{pairs}", obj, centers, centre, rng, camera, camera_format, sigma_mm)


def strip_network(images=12, points=300, rows=1, ends=2, convergence=35.0, size=(20.0, 0.5, 8.0), distance=None,
                  seed=0, camera=None, camera_format=(36.0, 24.0), sigma_mm=0.002, control=8, check=10,
                  object_points=None):
    """A facade strip: parallel images along a wall, with convergent images at both ends.

    The wall is the object's face of least Y, seen from -Y (by default a
    facade, :func:`facade_object`, ``size[0]`` wide, ``size[2]`` high).
    ``images - 2 ends`` images stand on ``rows`` lines at ``distance`` from
    the wall (default: the short side of the format covers 1.2 times a row's
    height), evenly from one end of the wall to the other, and look straight
    at it; at each end ``ends`` more images, at heights spread over the
    wall, are turned inwards by ``convergence`` degrees. Each image is rolled
    by a random kappa. Other parameters as :func:`ring_network`.

    Returns
    -------
    Network

    Raises
    ------
    InputError
        Fewer than two parallel images per row, a bad angle or distance.

    Examples
    --------
    >>> net = strip_network(images=10, ends=1)
    >>> axes = -net.R[:, :, 2]
    >>> (axes[1].round(12) + 0.0).tolist(), round(float(np.degrees(np.arccos(axes[0, 1]))), 6)
    ([0.0, 1.0, 0.0], 35.0)
    """
    images, rows, ends = _count(images, "images", 1), _count(rows, "rows", 1), _count(ends, "ends", 0)
    parallel = images - 2 * ends
    if parallel < 2 * rows:
        raise InputError(f"a strip of {images} images with {ends} convergent images at each end has {parallel} "
                         f"parallel images: {rows} row(s) need at least {2 * rows}")
    if not (np.isfinite(convergence) and 0 <= convergence < 90):
        raise InputError(f"convergence must be an angle from 0 to 90 degrees, got {convergence!r}")
    rng = np.random.default_rng(seed)
    obj = _survey_object(object_points, lambda r: facade_object(size, points, control, check, r), control, check,
                         rng)
    f = (Camera(24.0) if camera is None else camera).f
    if distance is None:
        distance = 1.2 * obj.size[2] / rows * f / min(camera_format)
    if not (np.isfinite(distance) and distance > 0):
        raise InputError(f"distance must be a positive length, got {distance!r}")
    (x0, wall, z0), (width, _, height) = obj.low, obj.size
    per = np.diff(np.linspace(0, parallel, rows + 1).round().astype(int))
    line = np.concatenate([np.stack([np.linspace(x0, x0 + width, k), np.full(k, z0 + height * (r + 0.5) / rows)],
                                    axis=-1) for r, k in enumerate(per)])
    z_ends = z0 + height * (np.arange(ends) + 0.5) / max(ends, 1)
    inward = distance * np.tan(np.radians(convergence))
    x = np.concatenate([line[:, 0], np.full(ends, x0), np.full(ends, x0 + width)])
    z = np.concatenate([line[:, 1], z_ends, z_ends])
    centers = np.stack([x, np.full(images, wall - distance), z], axis=-1)
    shift = np.concatenate([np.zeros(parallel), np.full(ends, inward), np.full(ends, -inward)])
    target = np.stack([x + shift, np.full(images, wall), z], axis=-1)
    order = np.r_[parallel:parallel + ends, :parallel, parallel + ends:images]  # left end, the strip, right end
    return _network(f"strip{images}", obj, centers[order], target[order], rng, camera, camera_format, sigma_mm)
