"""Circular targets in photographs: sub-pixel centres by ellipse fits to their edges, ring-coded marks, and the
identification of OpenCV's circle grids and PhotoModeler's calibration grid.

A circle on a plane is imaged as (nearly) an ellipse; its centre is measured in three steps, all images' blobs at
once (arrays over blobs, rays and samples; no loop over targets):

1. :func:`find_blobs`: the dark connected components of an adaptive threshold (each pixel against the mean of
   a window of 1/20 of the image width) whose second moments describe a filled ellipse (area within
   :data:`FILL` of ``pi a b``): a rough centre, semi-axes and orientation each;
2. :func:`fit_ellipses`: along :data:`RAYS` rays from the rough centre through the rough ellipse, the grey
   values are sampled (bilinear) out to twice its size; each ray's edge point is where the profile crosses
   the level midway between the blob's inside and its surroundings (their medians), interpolated linearly
   between samples; a conic fitted to the edge points by linear least squares (each blob's 5 x 5 normal
   equations, in coordinates centred and scaled per blob), twice, the second time without the edge points
   beyond 3 times the first fit's RMS residual (the Sampson distance), gives the centre. Its standard
   deviation per axis is taken as the RMS ``s_r`` of the edge points about the ellipse: the figure that
   independent edge errors would give, ``s_r sqrt(2 / n)`` for n edge points, describes the edge's noise
   only, not what moves the whole edge (blur, JPEG blocks, the print): measured 4 times too small on rendered
   circles (0.005 px against errors of 0.020 px RMS, where ``s_r`` is 0.034 px) and 12 times on DBAT's real
   photographs (0.011 px against the bundle's 0.13 px, ``s_r`` 0.08 px);
3. the centre of the ellipse is taken as the image of the circle's centre: under perspective they differ by
   a fraction of a pixel for large, strongly tilted targets (not corrected).

:func:`ring_segments` reads ring-coded marks: the number of dark arcs on ellipses concentric with a target,
:data:`RING_SCALES` times its size (PhotoModeler's calibration grid marks its four control points by one to four
ring segments between 2.6 and 4.3 times the dot's radius), where the ground between dot and ring
(:data:`GAP_SCALES`) and around the ring (:data:`OUTSIDE_SCALE`) is bright; 0 for a plain dot, -1 when the
reading is not clear.

:func:`identify_photomodeler_grid` numbers the dots of PhotoModeler's calibration grid (``pmgrid`` targets of
:mod:`closerange.apps.measure`): the homography of the four marks' nominal positions, then growing from them,
each dot predicted by the homography of all identified dots plus the mean misfit of the identified ones nearby
(weights ``exp(-d^2 / 2)``, d in grid spacings: this follows the lens distortion and a sheet that is not flat)
and taken where one blob lies within :data:`GRID_TOLERANCE` of the local spacing.

Pixels: OpenCV's frame (the first pixel's centre at 0); :mod:`closerange.apps.measure` converts.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from .._util.optional import opencv

__all__ = ["Blobs", "find_blobs", "fit_ellipses", "ring_segments", "identify_photomodeler_grid", "RAYS",
           "RING_SCALES", "GAP_SCALES", "OUTSIDE_SCALE", "GRID_TOLERANCE", "FILL"]

#: rays per target, and samples per ray out to twice the rough ellipse
RAYS, SAMPLES = 96, 97
#: a filled ellipse: the blob's area within this share of pi a b (a, b from its second moments)
FILL = 0.15
#: smallest blob, pixels; an adaptive threshold's offset, grey values below the window's mean
MIN_AREA, THRESHOLD_OFFSET = 12, 10
#: smallest contrast between a target and its ground, grey values
MIN_CONTRAST = 20.0
#: edge points that must be found, share of the rays
MIN_EDGE_SHARE = 0.75
#: where ring segments are read, where the ground must be bright (times the target's semi-axes), and how dark it
#: may be there (share of the samples)
RING_SCALES, GAP_SCALES, OUTSIDE_SCALE, DARK_SHARE = (3.0, 3.4, 3.8), (1.6, 2.2), 5.0, 0.03
#: a grid point is taken where a blob lies within this share of the local grid spacing of its prediction
GRID_TOLERANCE = 0.3


@dataclass(frozen=True)
class Blobs:
    """Rough ellipses: ``centre`` (k, 2) px (OpenCV's frame), ``axes`` (k, 2) semi-axes (major, minor) px,
    ``angle`` (k,) rad of the major axis from the column axis."""

    centre: np.ndarray
    axes: np.ndarray
    angle: np.ndarray

    def __len__(self):
        return len(self.centre)

    def take(self, index):
        """The blobs at ``index`` (an index array or a boolean mask)."""
        return Blobs(self.centre[index], self.axes[index], self.angle[index])


def find_blobs(gray):
    """The dark, filled, elliptical blobs of a grey image (module docstring, step 1), as :class:`Blobs`."""
    cv2 = opencv()
    g = cv2.GaussianBlur(np.asarray(gray, dtype=np.uint8), (0, 0), 1.0)
    block = max(15, g.shape[1] // 20) | 1
    binary = cv2.adaptiveThreshold(g, 255, cv2.ADAPTIVE_THRESH_MEAN_C, cv2.THRESH_BINARY_INV, block, THRESHOLD_OFFSET)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(binary, connectivity=8)
    rows, cols = np.nonzero(labels)
    label = labels[rows, cols]
    area = np.bincount(label, minlength=n).astype(float)
    with np.errstate(all="ignore"):
        mean = np.stack([np.bincount(label, cols, n), np.bincount(label, rows, n)], axis=-1) / area[:, None]
        du, dv = cols - mean[label, 0], rows - mean[label, 1]
        cov = np.stack([np.bincount(label, du * du, n), np.bincount(label, du * dv, n),
                        np.bincount(label, dv * dv, n)], axis=-1) / area[:, None] + 1.0 / 12  # + a pixel's own
    root = np.sqrt(((cov[:, 0] - cov[:, 2]) / 2) ** 2 + cov[:, 1] ** 2)
    major, minor = (cov[:, 0] + cov[:, 2]) / 2 + root, (cov[:, 0] + cov[:, 2]) / 2 - root
    with np.errstate(all="ignore"):
        axes = 2 * np.sqrt(np.stack([major, np.maximum(minor, 0)], axis=-1))
        fill = area / (np.pi * axes[:, 0] * axes[:, 1])
    x, y, w, h = stats[:, 0], stats[:, 1], stats[:, 2], stats[:, 3]
    inside = (x > 0) & (y > 0) & (x + w < g.shape[1]) & (y + h < g.shape[0])
    good = (area >= MIN_AREA) & (np.abs(fill - 1) <= FILL) & inside & (np.arange(n) > 0)
    angle = 0.5 * np.arctan2(2 * cov[:, 1], cov[:, 0] - cov[:, 2])
    return Blobs(mean[good], axes[good], angle[good])


def _ellipse_points(blobs, scales, angles):
    """Points ``centre + s (a cos t u + b sin t v)`` (k, len(angles), len(scales)) x and y, (u, v) the axes."""
    a, b = blobs.axes[:, 0, None], blobs.axes[:, 1, None]
    c, s = np.cos(blobs.angle)[:, None], np.sin(blobs.angle)[:, None]
    ex, ey = a * np.cos(angles), b * np.sin(angles)
    dx, dy = ex * c - ey * s, ex * s + ey * c                                  # (k, rays)
    scales = np.asarray(scales, dtype=float)
    return (blobs.centre[:, 0, None, None] + dx[..., None] * scales,
            blobs.centre[:, 1, None, None] + dy[..., None] * scales)


def _sample(gray, x, y, border=np.nan):
    """Bilinear grey values at (x, y) of any shape (OpenCV's pixel frame: pixel (i, j) at x = j, y = i);
    ``border`` where a sample needs a pixel outside the image."""
    g = np.asarray(gray, dtype=float)
    with np.errstate(invalid="ignore"):
        j0, i0 = np.floor(x), np.floor(y)
    inside = (j0 >= 0) & (i0 >= 0) & (j0 < g.shape[1] - 1) & (i0 < g.shape[0] - 1)
    j, i = np.where(inside, j0, 0).astype(np.int64), np.where(inside, i0, 0).astype(np.int64)
    u, v = x - j, y - i
    value = ((1 - v) * ((1 - u) * g[i, j] + u * g[i, j + 1]) + v * ((1 - u) * g[i + 1, j] + u * g[i + 1, j + 1]))
    return np.where(inside, value, border)


def _conic_centres(px, py, use):
    """Batched conic fits ``A x^2 + B xy + C y^2 + D x + E y = 1`` (coordinates centred and scaled per blob) to
    edge points (k, n) where ``use``; returns centres (k, 2), Sampson residuals (k, n) px, ellipse (k,) bool."""
    w = use.astype(float)
    count = np.maximum(w.sum(axis=1), 1.0)
    mx, my = (np.where(use, px, 0).sum(axis=1) / count, np.where(use, py, 0).sum(axis=1) / count)
    x, y = np.where(use, px - mx[:, None], 0), np.where(use, py - my[:, None], 0)
    scale = np.sqrt((x * x + y * y).sum(axis=1) / count) + 1e-12
    x, y = x / scale[:, None], y / scale[:, None]
    M = np.stack([x * x, x * y, y * y, x, y], axis=-1) * w[..., None]
    N = np.einsum("kni,knj->kij", M, M) + 1e-12 * np.eye(5)
    A, B, C, D, E = np.linalg.solve(N, np.einsum("kni,kn->ki", M, w)[..., None])[..., 0].T
    det = 4 * A * C - B * B
    with np.errstate(all="ignore"):
        x0, y0 = (B * E - 2 * C * D) / det, (B * D - 2 * A * E) / det
        q = (A[:, None] * x * x + B[:, None] * x * y + C[:, None] * y * y + D[:, None] * x + E[:, None] * y - 1)
        gradient = np.hypot(2 * A[:, None] * x + B[:, None] * y + D[:, None], B[:, None] * x + 2 * C[:, None] * y +
                            E[:, None])
        residual = np.where(use, q / gradient * scale[:, None], np.nan)
    return np.stack([mx + x0 * scale, my + y0 * scale], axis=-1), residual, det > 0


def fit_ellipses(gray, blobs):
    """Sub-pixel centres of the :class:`Blobs` (module docstring, step 2).

    Returns ``(centre (k, 2) px, sigma (k, 2) px, level (k,) the edge's grey value, good (k,) bool)``: ``good``
    False where too few edge points were found (another target or the image border within twice the blob's
    size), the contrast is below :data:`MIN_CONTRAST`, or the points fit no ellipse.
    """
    k = len(blobs)
    if not k:
        return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0), np.zeros(0, dtype=bool)
    s = np.linspace(0.0, 2.0, SAMPLES)
    x, y = _ellipse_points(blobs, s, np.linspace(0, 2 * np.pi, RAYS, endpoint=False))   # (k, rays, samples)
    v = _sample(gray, x, y)
    inner = np.nanmedian(v[:, :, s <= 0.4].reshape(k, -1), axis=1)
    outer = np.nanmedian(v[:, :, (s >= 1.4) & (s <= 1.8)].reshape(k, -1), axis=1)
    level = 0.5 * (inner + outer)
    bright = (v >= level[:, None, None]) & (s >= 0.5)
    i1 = np.argmax(bright, axis=2)                                                       # the first bright sample
    found = bright.any(axis=2) & np.isfinite(v).all(axis=2)
    i1 = np.clip(i1, 1, SAMPLES - 1)
    v0, v1 = (np.take_along_axis(v, i[..., None], axis=2)[..., 0] for i in (i1 - 1, i1))
    with np.errstate(all="ignore"):
        t = s[i1 - 1] + np.clip((level[:, None] - v0) / (v1 - v0), 0, 1) * (s[1] - s[0])
    use = found & (t > 0.6) & (t < 1.5)
    px = blobs.centre[:, 0, None] + (x[:, :, 1] - blobs.centre[:, 0, None]) / s[1] * t
    py = blobs.centre[:, 1, None] + (y[:, :, 1] - blobs.centre[:, 1, None]) / s[1] * t
    centre, residual, ellipse = _conic_centres(px, py, use)
    with np.errstate(all="ignore"):
        rms = np.sqrt(np.nanmean(residual ** 2, axis=1))
    use &= np.abs(np.nan_to_num(residual, nan=np.inf)) <= 3 * rms[:, None] + 1e-3
    centre, residual, ellipse = _conic_centres(px, py, use)
    n = use.sum(axis=1)
    with np.errstate(all="ignore"):
        s_r = np.sqrt(np.nansum(residual ** 2, axis=1) / np.maximum(n - 5, 1))
    sigma = np.repeat(np.maximum(s_r, 1e-3)[:, None], 2, axis=1)
    moved = np.linalg.norm(centre - blobs.centre, axis=1)
    good = ((n >= MIN_EDGE_SHARE * RAYS) & ellipse & (outer - inner >= MIN_CONTRAST) & np.isfinite(centre).all(axis=1)
            & (moved < 0.5 * blobs.axes[:, 1]))
    return centre, sigma, level, good


def ring_segments(gray, blobs, level):
    """The number of ring segments around each blob (module docstring): (k,) int, -1 where unclear."""
    k = len(blobs)
    if not k:
        return np.zeros(0, dtype=np.int64)
    angles = np.linspace(0, 2 * np.pi, 360, endpoint=False)
    x, y = _ellipse_points(blobs, RING_SCALES + GAP_SCALES + (OUTSIDE_SCALE,), angles)
    dark = _sample(gray, x, y, border=0.0) < level[:, None, None]                     # (k, 360, scales)
    ring, ground = dark[..., :len(RING_SCALES)], dark[..., len(RING_SCALES):]
    starts = (ring & ~np.roll(ring, 1, axis=1)).sum(axis=1)                            # runs on each ring (k, 3)
    clear = (ground.mean(axis=1) <= DARK_SHARE).all(axis=1) & (starts == starts[:, :1]).all(axis=1)
    return np.where(clear, starts[:, 0], -1)


def _homography(src, dst):
    """The least-squares plane homography (normalised DLT) mapping src (n, 2) to dst (n, 2), n >= 4."""
    def normalise(p):
        m, s = p.mean(axis=0), np.sqrt(2) / np.mean(np.linalg.norm(p - p.mean(axis=0), axis=1))
        return np.array([[s, 0, -s * m[0]], [0, s, -s * m[1]], [0, 0, 1]])
    T, U = normalise(src), normalise(dst)
    a = (T @ np.c_[src, np.ones(len(src))].T).T
    b = (U @ np.c_[dst, np.ones(len(dst))].T).T
    zero = np.zeros((len(a), 3))
    A = np.concatenate([np.c_[a, zero, -b[:, :1] * a], np.c_[zero, a, -b[:, 1:2] * a]])
    H = np.linalg.svd(A)[2][-1].reshape(3, 3)
    return np.linalg.inv(U) @ H @ T


def _apply(H, p):
    q = np.c_[p, np.ones(len(p))] @ H.T
    return q[:, :2] / q[:, 2:]


def _grow(grid, centres, assigned):
    """Identify the blobs ``centres`` (k, 2) with the points of ``grid`` (g, 2, in spacings) from the
    ``assigned`` (g,) blob indices (-1: not yet), growing outwards (module docstring); returns the assignment."""
    assigned = assigned.copy()
    for _ in range(len(grid)):
        known = assigned >= 0
        H = _homography(grid[known], centres[assigned[known]])
        misfit = centres[assigned[known]] - _apply(H, grid[known])
        d2 = ((grid[:, None] - grid[None, known]) ** 2).sum(axis=-1)
        w = np.exp(-d2 / 2)
        support = w.sum(axis=1)
        predicted = _apply(H, grid) + (w @ misfit) / np.maximum(support, 1e-300)[:, None]
        spacing = np.linalg.norm(_apply(H, grid + (0.5, 0.0)) - _apply(H, grid - (0.5, 0.0)), axis=1)
        spacing = np.minimum(spacing, np.linalg.norm(_apply(H, grid + (0.0, 0.5)) - _apply(H, grid - (0.0, 0.5)),
                                                     axis=1))
        distance = np.linalg.norm(predicted[:, None] - centres[None], axis=-1)         # (g, k)
        taken = np.zeros(len(centres), dtype=bool)
        taken[assigned[known]] = True
        distance[:, taken] = np.inf
        nearest = np.argmin(distance, axis=1)
        close = distance[np.arange(len(grid)), nearest] < GRID_TOLERANCE * spacing
        mutual = np.argmin(distance, axis=0)[nearest] == np.arange(len(grid))
        new = ~known & (support > np.exp(-1.5 ** 2 / 2)) & close & mutual
        if not new.any():
            return assigned
        assigned[new] = nearest[new]
    return assigned


def identify_photomodeler_grid(centres, codes, grid, marks):
    """Number the blobs of a PhotoModeler calibration grid.

    Parameters
    ----------
    centres : (k, 2)
        Blob centres, px.
    codes : (k,) int
        Their ring segments (:func:`ring_segments`).
    grid : (g, 2)
        The nominal grid, in spacings (any plane frame).
    marks : (4,) int
        The grid indices of the marks with 1, 2, 3 and 4 ring segments.

    Returns
    -------
    (g,) int: the blob of each grid point, -1 where none was found; or a str: why the grid was not identified.
    """
    options = [np.flatnonzero(codes == n) for n in range(1, 5)]
    missing = [n + 1 for n, o in enumerate(options) if not len(o)]
    if missing:
        return (f"the grid's control mark{'s' if len(missing) > 1 else ''} with "
                f"{' and '.join(map(str, missing))} ring segment(s) not found")
    best = None
    for combination in itertools.islice(itertools.product(*options), 64):  # more than one candidate: the best fit
        assigned = np.full(len(grid), -1)
        assigned[marks] = combination
        assigned = _grow(grid, centres, assigned)
        if best is None or (assigned >= 0).sum() > (best >= 0).sum():
            best = assigned
    return best
