"""Photographs of a planar target rendered through a known camera: the truth of ``closerange calibrate``'s tests.

:func:`render_plane` images a flat texture (a ChArUco board drawn by OpenCV,
:func:`board_texture`) lying in the object plane ``Z = 0`` through a metric
camera with closerange's own distortion model, by inverse mapping: every
output (sub-)pixel is a *measured* image point, whose photogrammetric
("backward") Brown correction (docs/CONVENTIONS.md) is evaluated directly, no
iteration; its ray ``X - C = lambda R (corrected, -f)`` meets the plane at
the texture point whose grey value the pixel gets (``cv2.remap``, bilinear).
The truth is therefore exactly closerange's model: the camera's ``f, x0, y0,
k1 ... b2`` are what ``closerange calibrate`` must recover.

Pixels: column right, row down, origin at the upper-left *corner* of the
image (closerange's convention, docs/CONVENTIONS.md: ``x = col * ps``, ``y = -row *
ps``), so pixel ``(i, j)`` covers columns ``j .. j + 1``. Each pixel is the
mean of ``supersample**2`` samples on a regular grid inside it (the sensor
integrates over the pixel), then blurred by a Gaussian of ``blur`` pixels
and given normal grey-value noise; the result is an 8-bit grey image.

The texture: board point ``(X, Y)`` in mm (object frame: X right, Y up, Z
towards the camera) is at texture column ``X / mm_per_texel`` and row ``-Y /
mm_per_texel`` (corner origin), the frame of :func:`board_texture`.

:func:`look_at` gives camera poses (:func:`board_views` random ones): a view direction from a centre to a
target point with a roll about it (any rotation, strongly oblique and rolled
views included).
"""
from __future__ import annotations

import numpy as np

from .._util.optional import opencv
from ..exceptions import InputError

__all__ = ["board_texture", "render_plane", "look_at", "board_views", "write_board_photographs"]

#: grey value of the background (no texture: off the board, or the ray misses the plane)
BACKGROUND = 128.0


def board_texture(board, mm_per_texel, margin_mm=0.0):
    """A ChArUco or ArUco grid board as a texture of the object plane.

    Parameters
    ----------
    board : cv2.aruco.CharucoBoard or cv2.aruco.GridBoard
        Its lengths (square, marker, separation) in mm.
    mm_per_texel : float
    margin_mm : float
        White margin around the board, mm (the board's corner stays at the texture corner plus the margin).

    Returns
    -------
    texture : (H, W) uint8
    origin : (2,) float
        Object (X, Y) mm of the texture's upper-left corner.
    """
    cv2 = opencv()

    if hasattr(board, "getChessboardSize"):
        size = np.asarray(board.getChessboardSize(), dtype=float) * board.getSquareLength()
    elif hasattr(board, "getMarkerSeparation"):
        n = np.asarray(board.getGridSize(), dtype=float)
        size = n * board.getMarkerLength() + (n - 1) * board.getMarkerSeparation()
    else:
        raise InputError("board_texture needs a ChArUco or ArUco grid board (cv2.aruco.CharucoBoard, GridBoard)")
    texels = np.round(size / mm_per_texel).astype(int)
    image = board.generateImage(tuple(int(v) for v in texels), marginSize=0, borderBits=1)
    margin = int(round(margin_mm / mm_per_texel))
    image = cv2.copyMakeBorder(image, margin, margin, margin, margin, cv2.BORDER_CONSTANT, value=255)
    return image, np.array([-margin * mm_per_texel, margin * mm_per_texel])


def look_at(center, target, roll=0.0):
    """Image -> object rotation of a camera at ``center`` looking at ``target``, rolled by ``roll`` (rad).

    The image's -z axis points at the target; at zero roll the image x axis is horizontal (in the object's
    X-Y plane), a view straight down (along -Z) taking x along X. Batched: ``center`` and ``target`` (..., 3),
    ``roll`` (...,); returns (..., 3, 3).
    """
    center, target = np.asarray(center, dtype=float), np.asarray(target, dtype=float)
    view = target - center
    view = view / np.linalg.norm(view, axis=-1, keepdims=True)
    up = np.broadcast_to([0.0, 0.0, 1.0], view.shape)
    x = np.cross(view, up)
    straight = np.linalg.norm(x, axis=-1) < 1e-9
    x = np.where(straight[..., None], np.broadcast_to([1.0, 0.0, 0.0], view.shape), x)
    x = x / np.linalg.norm(x, axis=-1, keepdims=True)
    y = np.cross(-view, x)  # z = -view, y = z cross x
    roll = np.asarray(roll, dtype=float)[..., None]
    xr, yr = np.cos(roll) * x + np.sin(roll) * y, -np.sin(roll) * x + np.cos(roll) * y
    return np.stack([xr, yr, -view], axis=-1)


def render_plane(texture, origin, mm_per_texel, camera, R, center, size, pixel_size, supersample=3, blur=0.6,
                 noise=1.5, seed=0):
    """Photograph the texture of the plane ``Z = 0`` through ``camera`` (module docstring).

    Parameters
    ----------
    texture : (H, W) uint8
    origin : (2,)
        Object (X, Y) of the texture's upper-left corner, mm.
    mm_per_texel : float
    camera : closerange.Camera
        In mm (its Brown distortion, if any, is the backward model of docs/CONVENTIONS.md).
    R : (3, 3)
        Image -> object rotation.
    center : (3,)
        Perspective centre, mm.
    size : (width, height)
        Pixels.
    pixel_size : float
        mm per pixel.
    supersample : int
        Samples per pixel side.
    blur : float
        Standard deviation of the Gaussian blur, pixels (0: none).
    noise : float
        Standard deviation of the grey-value noise.
    seed : int or sequence
        Of ``numpy.random.default_rng``.

    Returns
    -------
    (height, width) uint8
    """
    cv2 = opencv()

    width, height = (int(v) for v in size)
    s = int(supersample)
    if s < 1 or width < 1 or height < 1:
        raise InputError("render_plane: size and supersample must be positive")
    step = (np.arange(s) + 0.5) / s
    cols = (np.arange(width)[:, None] + step).ravel()
    rows = (np.arange(height)[:, None] + step).ravel()
    xy = np.stack(np.broadcast_arrays(cols[None, :] * pixel_size, -rows[:, None] * pixel_size), axis=-1)
    v = camera.image_vectors(xy)
    ray = v @ np.asarray(R, dtype=float).T
    center = np.asarray(center, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -center[2] / ray[..., 2]
        X = center[0] + t * ray[..., 0]
        Y = center[1] + t * ray[..., 1]
        hit = t > 0
        u = np.where(hit, (X - origin[0]) / mm_per_texel - 0.5, -1e6).astype(np.float32)  # cv2: texel centres
        w = np.where(hit, (origin[1] - Y) / mm_per_texel - 0.5, -1e6).astype(np.float32)
    fine = cv2.remap(texture.astype(np.float32), u, w, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                     borderValue=BACKGROUND)
    image = fine.reshape(height, s, width, s).mean(axis=(1, 3))
    if blur > 0:
        image = cv2.GaussianBlur(image, (0, 0), blur)
    image = image + np.random.default_rng(seed).normal(0.0, noise, image.shape)
    return np.clip(np.round(image), 0, 255).astype(np.uint8)


def board_views(n, target, distance, tilt=(15.0, 55.0), seed=0, spread=0.1):
    """``n`` random views of a board: centres at ``distance`` (range (lo, hi) or one value) from points near
    the board's middle ``target`` (3,), tilted ``tilt`` degrees (lo, hi) off the board's normal in random
    directions, looking at a point within ``spread`` times the distance of ``target``, with any roll.

    Returns ``(R (n, 3, 3), centers (n, 3))``.
    """
    rng = np.random.default_rng(seed)
    lo, hi = np.broadcast_to(np.asarray(distance, dtype=float), (2,))
    t = np.radians(rng.uniform(tilt[0], tilt[1], n))
    azimuth = rng.uniform(0, 2 * np.pi, n)
    d = rng.uniform(lo, hi, n)
    centers = np.asarray(target, float) + d[:, None] * np.stack(
        [np.sin(t) * np.cos(azimuth), np.sin(t) * np.sin(azimuth), np.cos(t)], axis=-1)
    aims = np.asarray(target, float) + spread * d[:, None] * rng.normal(0, 1, (n, 3)) * (1.0, 1.0, 0.0)
    return look_at(centers, aims, rng.uniform(-np.pi, np.pi, n)), centers


def write_board_photographs(folder, board, camera, R, centers, size, pixel_size, mm_per_texel=0.25, margin_mm=10.0,
                            seed=0, **render):
    """Render ``board`` (a ChArUco or ArUco grid board, mm) from every pose ``(R[k], centers[k])``
    (:func:`render_plane`, the noise of view k seeded ``(seed, k)``; ``render``: its supersample, blur, noise) and
    write the views as PNG files ``view00.png ...`` into ``folder``; returns their paths."""
    cv2 = opencv()
    from pathlib import Path

    texture, origin = board_texture(board, mm_per_texel, margin_mm)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for k in range(len(R)):
        image = render_plane(texture, origin, mm_per_texel, camera, R[k], centers[k], size, pixel_size,
                             seed=(seed, k), **render)
        paths.append(folder / f"view{k:02d}.png")
        cv2.imwrite(str(paths[-1]), image)
    return paths
