"""Synthetic orientation problems with known truth, shared by the benchmark scripts.

Every generator is deterministic in its ``seed`` and returns noise-free
measurements with the true parameters, in closerange's conventions (DESIGN.md):
image coordinates in mm, x right, y up, the camera looking along -z of its
frame, ``R`` mapping image vectors to object space. :func:`add_noise` adds
the measurement noise separately, so one problem set serves noise-free and
noisy runs.
"""
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from closerange import Camera


def rotation_error(R, R_true):
    """Angle (rad) between rotations, ``|R - R_true|_F = 2 sqrt 2 sin(angle / 2)``; accurate when small."""
    return 2 * np.arcsin(np.minimum(np.linalg.norm(R - R_true, axis=(-2, -1)) / np.sqrt(8), 1.0))


def direction_error(B, B_true):
    """``|B / |B| - B_true / |B_true||`` (rad when small; the sign of the direction counts)."""
    unit = lambda v: v / np.linalg.norm(v, axis=-1, keepdims=True)  # noqa: E731
    return np.linalg.norm(unit(B) - unit(B_true), axis=-1)


def object_size(points):
    """Largest distance of a point from the centroid, (..., n, 3) -> (...)."""
    return np.linalg.norm(points - points.mean(axis=-2, keepdims=True), axis=-1).max(axis=-1)


# --------------------------------------------------------------------------
# space resection
# --------------------------------------------------------------------------
@dataclass
class ResectionProblems:
    image_points: np.ndarray  # (m, n, 2) mm
    object_points: np.ndarray  # (m, n, 3) m
    R: np.ndarray  # (m, 3, 3) image -> object
    center: np.ndarray  # (m, 3)
    camera: Camera
    kind: np.ndarray  # (m,) "volume", "planar", "nearly planar"
    half_field: np.ndarray  # (m,) degrees


def _camera_frame_points(rng, count, n, half_field, kind):
    """Points (count, n, 3) in the image frame, inside the field (half angle, rad), in front (u_z < 0).

    volume: depths 0.5-1.5 d0 along rays spread over the field; planar: a plane
    through (0, 0, -d0) tilted 0-75 degrees from fronto-parallel; nearly planar:
    the same with the points moved off the plane by 1e-3 .. 1e-2 of the extent."""
    t = np.tan(half_field)
    d0 = rng.uniform(5.0, 50.0, (count, 1))
    if kind == "volume":
        rays = np.concatenate([rng.uniform(-t, t, (count, n, 2)), -np.ones((count, n, 1))], axis=-1)
        return rays * (d0 * rng.uniform(0.5, 1.5, (count, n)))[..., None]
    tilt = np.radians(rng.uniform(0, 75, count))
    azimuth = rng.uniform(0, 2 * np.pi, count)
    normal = np.stack([np.sin(tilt) * np.cos(azimuth), np.sin(tilt) * np.sin(azimuth), np.cos(tilt)], axis=-1)
    rays = np.concatenate([rng.uniform(-t, t, (count, 400, 2)), -np.ones((count, 400, 1))], axis=-1)
    depth = -d0 * normal[:, 2:] / np.einsum("ci,cmi->cm", normal, rays)  # ray meets the plane through (0, 0, -d0)
    usable = (depth > 0.3 * d0) & (depth < 3 * d0)
    if not (usable.sum(axis=1) >= n).all():
        raise RuntimeError("too few usable rays for a planar problem; change the seed")
    first = np.argsort(~usable, axis=1, kind="stable")[:, :n]
    u = np.take_along_axis(rays * depth[..., None], first[..., None], axis=1)
    if kind == "nearly planar":
        thickness = 10 ** rng.uniform(-3, -2, (count, 1)) * object_size(u)[:, None]
        u = u + normal[:, None] * (thickness * rng.uniform(-0.5, 0.5, (count, n)))[..., None]
    return u


def resection_problems(seed, count=1000, n=25, f=50.0, half_fields=(45.0, 20.0),
                       mix=(("volume", 0.6), ("planar", 0.2), ("nearly planar", 0.2))):
    """Resection problems: rotations uniform over SO(3), centres in a 200 m cube, n points.

    Half of the problems use a wide field (half angle ``half_fields[0]`` degrees,
    image radius f tan(45 deg) = 50 mm for f = 50 mm), half a normal one; within
    each half the point sets follow ``mix`` (volume, exactly planar, nearly planar)."""
    rng = np.random.default_rng(seed)
    camera = Camera(f, x0=0.1, y0=-0.2)
    R = Rotation.random(count, random_state=rng).as_matrix()
    center = rng.uniform(-100, 100, (count, 3))
    halves = (count + 1) // 2, count // 2
    u, kind, field = [], [], []
    for half, c in zip(half_fields, halves):
        sizes = [int(round(share * c)) for _, share in mix]
        sizes[0] += c - sum(sizes)
        for (name, _), k in zip(mix, sizes):
            u.append(_camera_frame_points(rng, k, n, np.radians(half), name))
            kind += [name] * k
            field += [half] * k
    u = np.concatenate(u)
    XYZ = center[:, None] + np.einsum("cij,cnj->cni", R, u)
    return ResectionProblems(camera.project(R, center, XYZ), XYZ, R, center, camera, np.array(kind), np.array(field))


# --------------------------------------------------------------------------
# relative orientation
# --------------------------------------------------------------------------
@dataclass
class RelativeProblems:
    image_points1: np.ndarray  # (m, n, 2) mm, left image
    image_points2: np.ndarray  # (m, n, 2) mm, right image
    R: np.ndarray  # (m, 3, 3) right image -> model frame (the left image's frame)
    baseline: np.ndarray  # (m, 3) right perspective centre in the model frame
    camera: Camera
    kind: np.ndarray  # (m,) "forward", "sideways", "random" baseline


def relative_problems(seed, count=1000, n=30, f=50.0):
    """Image pairs: left camera uniform over SO(3) anywhere; relative rotation uniform in angle
    0-90 degrees about a random axis; baseline along the viewing direction (forward/backward),
    sideways, or in a random direction (a third each), length 0.01-100; n points 2-12 bases
    from the left centre, within 60 (left) and 70 (right) degrees of the viewing directions."""
    rng = np.random.default_rng(seed)
    R1 = Rotation.random(count, random_state=rng).as_matrix()
    axis = rng.normal(size=(count, 3))
    angle = rng.uniform(0, np.pi / 2, count)
    R = Rotation.from_rotvec(angle[:, None] * axis / np.linalg.norm(axis, axis=1)[:, None]).as_matrix()
    kind = np.arange(count) % 3
    t = rng.uniform(0, 2 * np.pi, count)
    forward = np.zeros((count, 3))
    forward[:, 2] = np.where(rng.random(count) < 0.5, -1.0, 1.0)
    sideways = np.stack([np.cos(t), np.sin(t), np.zeros(count)], axis=-1)
    direction = np.select([kind[:, None] == 0, kind[:, None] == 1], [forward, sideways], rng.normal(size=(count, 3)))
    base = 10 ** rng.uniform(-2, 2, count)
    B = direction / np.linalg.norm(direction, axis=1)[:, None] * base[:, None]
    d = rng.normal(size=(count, 3000, 3))
    d /= np.linalg.norm(d, axis=-1)[..., None]
    X = d * rng.uniform(2, 12, (count, 3000, 1)) * base[:, None, None]
    u2 = np.einsum("bji,bnj->bni", R, X - B[:, None, :])
    r2 = np.linalg.norm(u2, axis=-1)
    ok = (-d[..., 2] > np.cos(np.radians(60))) & (-u2[..., 2] > np.cos(np.radians(70)) * r2) & (r2 > base[:, None])
    if not (ok.sum(axis=1) >= n).all():
        raise RuntimeError("too few points in both fields; change the seed")
    X = np.take_along_axis(X, np.argsort(~ok, axis=1, kind="stable")[:, :n, None], axis=1)
    C1 = rng.normal(size=(count, 3)) * 100 * base[:, None]
    world = C1[:, None, :] + np.einsum("bij,bnj->bni", R1, X)
    camera = Camera(f)
    xy1 = camera.project(R1, C1, world)
    xy2 = camera.project(R1 @ R, C1 + np.einsum("bij,bj->bi", R1, B), world)
    return RelativeProblems(xy1, xy2, R, B, camera, np.array(["forward", "sideways", "random"])[kind])


# --------------------------------------------------------------------------
# absolute orientation
# --------------------------------------------------------------------------
@dataclass
class AbsoluteProblems:
    model_points: np.ndarray  # (m, N, 3), the first n[i] points used
    object_points: np.ndarray  # (m, N, 3)
    n: np.ndarray  # (m,) points per problem
    scale: np.ndarray  # (m,)
    R: np.ndarray  # (m, 3, 3) model -> object
    translation: np.ndarray  # (m, 3)
    size: np.ndarray  # (m,) object extent (object_size of the used object points)


def absolute_problems(seed, count=1000, n_range=(4, 20)):
    """Similarities object = t + s R model: 4-20 points, R uniform over SO(3), s log-uniform
    0.01-100, model extent log-uniform 0.1-1000, |t| ~ 1000. Unused slots repeat point 0."""
    rng = np.random.default_rng(seed)
    N = n_range[1]
    n = rng.integers(n_range[0], N + 1, size=count)
    R = Rotation.random(count, random_state=rng).as_matrix()
    scale = 10 ** rng.uniform(-2, 2, count)
    extent = 10 ** rng.uniform(-1, 3, count)
    model = (rng.normal(size=(count, N, 3)) + rng.normal(size=(count, 1, 3))) * extent[:, None, None]
    used = np.arange(N) < n[:, None]
    model = np.where(used[..., None], model, model[:, :1])
    translation = rng.normal(size=(count, 3)) * 1000
    obj = translation[:, None] + scale[:, None, None] * np.einsum("bij,bnj->bni", R, model)
    size = np.array([object_size(o[:k]) for o, k in zip(obj, n)])
    return AbsoluteProblems(model, obj, n, scale, R, translation, size)


def add_noise(seed, shape, sigma):
    """Gaussian noise of standard deviation ``sigma`` (broadcast to ``shape``), its own stream."""
    return np.random.default_rng([seed, 7919]).normal(size=shape) * sigma
