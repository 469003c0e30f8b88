"""From photographs to image coordinates: ``closerange measure``.

Targets are detected with OpenCV (``cv2.aruco`` of opencv-python-headless,
the optional extra ``closerange[measure]``), refined to sub-pixel and given
a standard deviation each from the detector's own residual; the result is a
project (:mod:`closerange.io.project`) that ``closerange adjust`` or
``closerange calibrate`` solves.

Targets (:func:`parse_target`, the ``--target`` text):

* ``charuco:COLSxROWS:SQUARE:MARKER:DICT``: a ChArUco board of COLS x ROWS
  squares (side SQUARE, markers of side MARKER, same unit, e.g. mm) with
  ArUco dictionary DICT (``4X4_50``, ``DICT_5X5_100``, ...); the points are
  its inner chessboard corners, ids ``0 ..`` as OpenCV numbers them;
* ``aruco:COLSxROWS:MARKER:SEPARATION:DICT``: an ArUco grid board; the points
  are the four corners of every marker, id ``MARKER_ID.CORNER`` (corner 0 the
  marker's upper left, clockwise);
* ``chessboard:COLSxROWS:SQUARE``: a plain chessboard of COLS x ROWS inner
  corners (OpenCV's pattern size; ``findChessboardCornersSB``), ids ``0 ..``
  row by row from the corner whose first inner square (towards corners 1
  and COLS) is black; found whole or not at all, and a board that looks the
  same turned by 180 degrees (COLS + ROWS even) can be numbered turned
  between images: ChArUco has neither problem;
* ``circles:COLSxROWS:SPACING[:asymmetric]``: a grid of dark circles on a
  light ground (OpenCV's ``findCirclesGrid``), each centre by an ellipse fit
  to sub-pixel points of its edge (:mod:`closerange.apps.circles`); ids
  ``0 ..`` row by row. A symmetric grid looks the same turned by 180 degrees,
  so its numbering can flip between images (then the adjustment rejects
  them): use the asymmetric one for calibration;
* ``pmgrid:COLSxROWS:SPACING``: PhotoModeler's calibration grid, COLS x ROWS
  dark dots SPACING apart (a fraction such as ``1/7`` is allowed), four of
  them, one dot in from the corners, control marks ringed by one to four
  segments; the centres by the same ellipse fits, the dots identified from
  the marks (:func:`closerange.apps.circles.identify_photomodeler_grid`),
  any rotation. Ids: the mark with k segments ``100k`` (PhotoModeler's
  numbers), the other dots ``0 ..`` row by row from the corner beside mark
  1001 towards mark 1002. Object frame: X from mark 1003 towards 1004, Y
  from 1003 towards 1001, in SPACING's unit, so that the marks are at (0, 0),
  (d, 0), (0, d), (d, d), d = (COLS - 3) SPACING: with ``pmgrid:10x10:1/7``
  those of DBAT's camcal project (a 1 m square). The marks are the control
  points; the other dots are tie points (a printed sheet is not flat), their
  nominal positions only approximations;

Sub-pixel refinement and precision. ChArUco, ArUco and chessboard corners
are refined by ``cv2.cornerSubPix`` (Förstner's operator: the point that
every image gradient in a window points away from, in the least-squares
sense) with a window per corner that stays inside the corner's gap (ChArUco
corners start from their markers' local homographies); the same least squares then
gives the corner's covariance from its residuals (:func:`corner_covariance`):
each window pixel i is an observation ``g_i^T p_i = g_i^T q`` (gradient
``g_i``, position ``p_i``) with the window's Gaussian weight ``w_i``, so
``N = sum w g g^T``, ``s0^2 = sum w (g^T (p - q))^2 / (n - 2)`` and ``cov =
s0^2 N^-1``. These residuals are mostly the corner's blur (gradients off the
edge lines), not the image noise: the figure ranks corners by sharpness and
contrast, and stays nearly the same when the noise grows. Circle centres get
the RMS ``s_r`` of their edge points about the fitted ellipse per axis
(:mod:`closerange.apps.circles`). Both are relative weights: the
adjustment's sigma0 scales them (the covariances it reports are a
posteriori), and the project's data snooping is Pope's tau test, which
estimates sigma0 (``test = "tau"``; Baarda's w-test takes the a priori
figures as right).

Pixels: OpenCV puts the centre of the first pixel at 0, closerange (DESIGN.md)
the corner of the image: ``col = u + 0.5``, ``row = v + 0.5``; mm ``x = col *
ps``, ``y = -row * ps``.

The board is a known object: its points are control points (fixed, the
board's own unit, X right and Y up on the board, Z = 0 its plane, towards
the camera), the datum of the project; a board's points are taken as
exactly planar and exactly spaced, as OpenCV's calibration does.

A free network instead (``free_network``, ``--free-network``): the board's
points are tie points without coordinates, the datum the inner constraints
(``inner-7``, a rigid motion: the scale is observed), and the board's
geometry enters only as scale bars in ``distances.csv``, its two diagonals
among the points of known position measured in two images or more
(:mod:`closerange.apps.boards`), with a standard deviation of ``bar_sigma``
(the target's unit; 0 fixed; default 2e-4 of the bar's length). The board
is then measured, not assumed flat and exactly printed. Several boards in
one scene (``--target`` more than once: ChArUco or ArUco boards whose
markers differ, :class:`closerange.apps.boards.Boards`) are a free network
only, each board with its own bars, each point id prefixed by its board's
number (``1:0``, ``2:17``).

The camera: one for all images (the images must have one size), from
``--pixel-size`` and ``--focal`` (mm) or, where not given, the first image's
EXIF (``FocalLength`` and ``FocalPlaneXResolution`` / ``Unit``, read with
Pillow when installed); the principal point starts at the image centre, the
distortion at zero.
"""
from __future__ import annotations

import re
from fractions import Fraction
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..camera import Camera
from .._util.optional import opencv
from . import boards, circles
from .boards import Boards
from ..exceptions import InputError

__all__ = ["Target", "parse_target", "Detection", "Measurement", "corner_covariance", "detect", "detect_boards",
           "measure", "read_exif_camera", "write_measurement", "MIN_POINTS", "MIN_HALF_WINDOW", "WEIGHTS"]

#: fewest target points an image needs (a resection on the board)
MIN_POINTS = 6
#: the image points' standard deviations: the detector's own, or their median for all
WEIGHTS = ("detector", "equal")
#: ``cornerSubPix``'s window half-size at most, pixels; and the part of the distance to the nearest other edge
#: that its diagonal may cover
MAX_HALF_WINDOW = 7
#: corners whose window would be smaller are left out: so foreshortened that their squares' gaps are 3-4 pixels
#: (a 2-pixel window moved corners of 65-70 degree views by 0.4 px RMS, 3 pixels and more: 0.03-0.06 px)
MIN_HALF_WINDOW = 3
WINDOW_SHARE = 0.8
_SUBPIX = (3, 100, 1e-4)  # cv2.TERM_CRITERIA_EPS + COUNT, iterations, epsilon (px)
_INCH_MM = {2: 25.4, 3: 10.0, 4: 1.0, 5: 0.001}  # EXIF FocalPlaneResolutionUnit -> mm
#: PhotoModeler's numbers of a pmgrid's marks, with 1, 2, 3, 4 ring segments
PMGRID_MARKS = ["1001", "1002", "1003", "1004"]


@dataclass(frozen=True)
class Target:
    """A target of ``--target`` (module docstring): ``kind`` charuco | aruco | chessboard | circles | pmgrid,
    ``cols``, ``rows``, the lengths ``square`` (charuco, chessboard: square; aruco: marker; circles, pmgrid:
    spacing), ``marker``
    (charuco: marker; aruco: separation), ``dictionary`` (OpenCV's name), ``asymmetric`` (circles)."""

    kind: str
    cols: int
    rows: int
    square: float
    marker: float = 0.0
    dictionary: str = ""
    asymmetric: bool = False

    def board(self):
        """The OpenCV board (None for chessboards and circles)."""
        cv2 = opencv()
        if self.kind in ("chessboard", "circles", "pmgrid"):
            return None
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        if self.kind == "charuco":
            return cv2.aruco.CharucoBoard((self.cols, self.rows), self.square, self.marker, dictionary)
        return cv2.aruco.GridBoard((self.cols, self.rows), self.square, self.marker, dictionary)

    def object_points(self):
        """``(ids (n,) str, XYZ (n, 3))``: every point of the target in the object frame (X right, Y up on
        the board, Z = 0), in the target's unit."""
        if self.kind == "charuco":
            xyz = self.board().getChessboardCorners().reshape(-1, 3)
            ids = np.arange(len(xyz)).astype(str)
        elif self.kind == "aruco":
            board = self.board()
            xyz = np.concatenate([np.asarray(c, dtype=float).reshape(4, 3) for c in board.getObjPoints()])
            ids = np.array([f"{m}.{c}" for m in np.asarray(board.getIds()).ravel() for c in range(4)])
        elif self.kind == "pmgrid":
            i, j = np.divmod(np.arange(self.cols * self.rows), self.cols)
            xyz = np.stack([j - 1.0, self.rows - 2.0 - i, np.zeros(len(i))], axis=-1) * self.square
            ids = np.arange(len(xyz)).astype(str).astype(object)
            ids[self.marks()] = PMGRID_MARKS
            return ids.astype(str), xyz
        else:  # chessboard corners and circles, row by row as OpenCV orders them
            i, j = np.divmod(np.arange(self.cols * self.rows), self.cols)
            x = (2 * j + i % 2) * self.square if self.asymmetric else j * self.square
            xyz = np.stack([x, i * self.square, np.zeros_like(x, dtype=float)], axis=-1).astype(float)
            ids = np.arange(len(xyz)).astype(str)
        return ids, np.asarray(xyz, dtype=float) * (1.0, -1.0, 1.0) + 0.0

    def marks(self):
        """pmgrid: the grid indices (row by row from the top left) of the marks with 1, 2, 3, 4 ring segments."""
        c, r = self.cols, self.rows
        return np.array([c + 1, 2 * c - 2, (r - 2) * c + 1, (r - 1) * c - 2])

    def roles(self, ids):
        """The role of each of ``ids`` in a project: control, except the dots of a pmgrid (tie points)."""
        ids = np.asarray(ids, dtype=str)
        if self.kind != "pmgrid":
            return np.full(len(ids), "control")
        return np.where(np.isin(ids, PMGRID_MARKS), "control", "tie")

    def known(self, ids):
        """(k,) bool: which of ``ids`` have known positions on the target (the points a scale bar may join): every
        point, except the dots of a pmgrid (only its marks' square is known)."""
        return self.roles(ids) == "control"

    def parts(self):
        """``((target, id prefix),)``: the boards of a scene (:class:`Boards`), here one without a prefix."""
        return ((self, ""),)

    def __str__(self):
        if self.kind == "pmgrid":
            return f"pmgrid:{self.cols}x{self.rows}:{self.square:.12g}"
        if self.kind == "charuco":
            return f"charuco:{self.cols}x{self.rows}:{self.square:g}:{self.marker:g}:{self.dictionary[5:]}"
        if self.kind == "aruco":
            return f"aruco:{self.cols}x{self.rows}:{self.square:g}:{self.marker:g}:{self.dictionary[5:]}"
        if self.kind == "chessboard":
            return f"chessboard:{self.cols}x{self.rows}:{self.square:g}"
        return f"circles:{self.cols}x{self.rows}:{self.square:g}" + (":asymmetric" if self.asymmetric else "")


_FORMS = {"charuco": "charuco:COLSxROWS:SQUARE:MARKER:DICT", "aruco": "aruco:COLSxROWS:MARKER:SEPARATION:DICT",
          "chessboard": "chessboard:COLSxROWS:SQUARE", "circles": "circles:COLSxROWS:SPACING[:asymmetric]",
          "pmgrid": "pmgrid:COLSxROWS:SPACING"}


def parse_target(text):
    """A :class:`Target` from its ``--target`` text (module docstring); InputError naming what is wrong.

    Examples
    --------
    >>> t = parse_target("charuco:9x7:20:15:4X4_50")
    >>> t.kind, t.cols, t.rows, t.square, t.marker, t.dictionary
    ('charuco', 9, 7, 20.0, 15.0, 'DICT_4X4_50')
    >>> parse_target("circles:4x11:20:asymmetric").asymmetric
    True
    >>> parse_target("pmgrid:10x10:1/7").object_points()[1][[11, 18, 81, 88]].round(12).tolist()
    [[0.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]
    """
    parts = str(text).strip().split(":")
    kind = parts[0].lower()
    if kind not in _FORMS:
        raise InputError(f"--target {text!r}: the kind must be charuco, aruco, chessboard, circles or pmgrid "
                         f"({'; '.join(_FORMS.values())})")
    form = _FORMS[kind]
    n = {"charuco": (5,), "aruco": (5,), "chessboard": (3,), "circles": (3, 4), "pmgrid": (3,)}[kind]
    grid = re.fullmatch(r"(\d+)[xX](\d+)", parts[1]) if len(parts) > 1 else None
    if len(parts) not in n or grid is None:
        raise InputError(f"--target {text!r} must read {form}")
    cols, rows = int(grid[1]), int(grid[2])
    try:
        lengths = [float(Fraction(v)) for v in parts[2:3 if kind in ("chessboard", "circles", "pmgrid") else 4]]
    except (ValueError, ZeroDivisionError):
        raise InputError(f"--target {text!r}: the lengths must be numbers ({form})") from None
    if not all(np.isfinite(v) and v > 0 for v in lengths):
        raise InputError(f"--target {text!r}: the lengths must be positive ({form})")
    if kind == "circles":
        if len(parts) == 4 and parts[3].lower() not in ("asymmetric", "asym"):
            raise InputError(f"--target {text!r}: the last field may only be 'asymmetric' ({form})")
        if cols < 2 or rows < 2:
            raise InputError(f"--target {text!r}: a grid needs at least 2 x 2 circles")
        return Target("circles", cols, rows, lengths[0], asymmetric=len(parts) == 4)
    if kind == "pmgrid":
        if cols < 4 or rows < 4:
            raise InputError(f"--target {text!r}: PhotoModeler's grid has its marks one dot in from the corners: "
                             "at least 4 x 4 dots")
        return Target("pmgrid", cols, rows, lengths[0])
    if kind == "chessboard":
        if cols < 3 or rows < 3:
            raise InputError(f"--target {text!r}: OpenCV finds chessboards of at least 3 x 3 inner corners")
        return Target("chessboard", cols, rows, lengths[0])
    if kind == "charuco" and (cols < 2 or rows < 2 or lengths[1] >= lengths[0]):
        raise InputError(f"--target {text!r}: a ChArUco board needs at least 2 x 2 squares and markers smaller "
                         "than its squares")
    name = parts[4].upper().replace("H", "h") if "APRILTAG" in parts[4].upper() else parts[4].upper()
    name = name if name.startswith("DICT_") else f"DICT_{name}"
    cv2 = opencv()
    known = re.fullmatch(r"DICT_(\d+X\d+_\d+|ARUCO_\w+|APRILTAG_\w+)", name)
    if not (known and isinstance(getattr(cv2.aruco, name, None), int)):
        raise InputError(f"--target {text!r}: {parts[4]!r} is not an ArUco dictionary of OpenCV (e.g. 4X4_50, "
                         "5X5_100, 6X6_250, ARUCO_ORIGINAL, APRILTAG_36h11)")
    target = Target(kind, cols, rows, lengths[0], lengths[1], name)
    markers = (cols * rows) // 2 if kind == "charuco" else cols * rows
    size = len(cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name)).bytesList)
    if markers > size:
        raise InputError(f"--target {text!r}: the board has {markers} markers, more than dictionary {name} holds "
                         f"({size})")
    return target


@dataclass(frozen=True)
class Detection:
    """The target points found in one image: ``ids`` (k,) str, ``xy`` (k, 2) column and row in pixels
    (closerange's corner origin), ``sigma`` (k, 2) their standard deviations, pixels; ``reason`` why nothing
    was kept (empty when points were found); ``left_out`` corners found but too foreshortened to refine
    (:data:`MIN_HALF_WINDOW`)."""

    image: str
    ids: np.ndarray
    xy: np.ndarray
    sigma: np.ndarray
    reason: str = ""
    left_out: int = 0


def corner_covariance(gray, uv, half):
    """Covariances of sub-pixel corners from Förstner's least squares at them (module docstring).

    Parameters
    ----------
    gray : (H, W) array
    uv : (k, 2)
        Corners in OpenCV's pixel frame (centre of the first pixel at 0).
    half : int or (k,) int
        Window half-size of each corner, pixels (the window is ``2 half + 1`` square, weights
        ``exp(-r^2 / half^2)`` as ``cv2.cornerSubPix``'s).

    Returns
    -------
    (k, 2, 2), pixels^2; NaN for a corner whose window leaves the image or has no gradient.

    Examples
    --------
    >>> img = np.zeros((21, 21)); img[:10, :10] = img[10:, 10:] = 200.0
    >>> img += np.random.default_rng(1).normal(0, 2, img.shape)
    >>> cov = corner_covariance(img, [[9.5, 9.5]], 4)
    >>> bool(0 < cov[0, 0, 0] < 0.01 and 0 < cov[0, 1, 1] < 0.01)
    True
    """
    cv2 = opencv()
    g = np.asarray(gray, dtype=np.float32)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3) / 8.0
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3) / 8.0
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    half = np.broadcast_to(np.asarray(half, dtype=np.int64), (len(uv),))[:, None]  # (k, 1)
    widest = int(half.max(initial=0))
    offsets = np.arange(-widest, widest + 1)
    ox, oy = (a.ravel() for a in np.meshgrid(offsets, offsets))
    own = (np.abs(ox) <= half) & (np.abs(oy) <= half)                    # (k, n): each corner's own window
    base = np.round(uv).astype(np.int64)
    cols, rows = base[:, :1] + ox, base[:, 1:] + oy                      # (k, n)
    inside = (~own | (cols >= 0) & (cols < g.shape[1]) & (rows >= 0) & (rows < g.shape[0])).all(axis=1)
    cols, rows = np.clip(cols, 0, g.shape[1] - 1), np.clip(rows, 0, g.shape[0] - 1)
    G = np.stack([gx[rows, cols], gy[rows, cols]], axis=-1).astype(float)  # (k, n, 2)
    P = np.stack([cols, rows], axis=-1) - uv[:, None, :]                  # p - q
    w = own * np.exp(-((cols - uv[:, :1]) ** 2 + (rows - uv[:, 1:]) ** 2) / half ** 2)
    N = np.einsum("kn,kni,knj->kij", w, G, G)
    e = np.einsum("kni,kni->kn", G, P)
    s0 = np.einsum("kn,kn->k", w, e * e) / ((2 * half[:, 0] + 1) ** 2 - 2)
    with np.errstate(all="ignore"):
        cov = s0[:, None, None] * np.linalg.inv(N + 1e-300 * np.eye(2))
    good = inside & (np.linalg.det(N) > 0)
    cov[~good] = np.nan
    return cov


def _refine_corners(gray, uv, half):
    """``cv2.cornerSubPix`` of (k, 2) corners, each with its own window half-size ``half`` (k,) (one call per
    size), then their standard deviations (:func:`corner_covariance`)."""
    cv2 = opencv()
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, _SUBPIX[1], _SUBPIX[2])
    refined = np.empty((len(uv), 2))
    for h in np.unique(half):  # one OpenCV call per window size, at most MAX_HALF_WINDOW - MIN_HALF_WINDOW + 1
        rows = half == h
        refined[rows] = cv2.cornerSubPix(gray, np.ascontiguousarray(uv[rows], dtype=np.float32).reshape(-1, 1, 2),
                                         (int(h), int(h)), (-1, -1), criteria).reshape(-1, 2)
    return refined, np.sqrt(np.diagonal(corner_covariance(gray, refined, half), axis1=1, axis2=2))


def _half_windows(distance):
    """Window half-sizes (k,) for corners whose nearest other edge is ``distance`` (k,) pixels away in any
    direction: the square window of half-size h reaches ``h sqrt(2)`` along its diagonals, so ``h = WINDOW_SHARE
    distance / sqrt(2)``, between 2 and :data:`MAX_HALF_WINDOW`. Per corner, because a tilted board is
    foreshortened differently across the image (one window for all corners of a 55-degree view took in the
    markers' edges and moved corners by up to 1.3 px in the tests)."""
    return np.clip(np.floor(WINDOW_SHARE * np.asarray(distance) / np.sqrt(2)), 2, MAX_HALF_WINDOW).astype(np.int64)


def _nearest(points, others):
    """(k,) distance from each point to the nearest of ``others`` (j, 2)."""
    return np.sqrt(((points[:, None, :] - others[None, :, :]) ** 2).sum(axis=-1).min(axis=1))


def _local_start(board, ids, uv, marker_corners, marker_ids):
    """Each chessboard corner predicted by the homography of the detected markers that touch it (one or two:
    every inner corner touches two white squares), where it can be; else OpenCV's. A local homography follows
    the perspective and the lens distortion near the corner, where OpenCV's interpolation was found several
    pixels off in strongly tilted views (too far for a window that must stay inside the corner's gap).

    Batched: the normalised DLT of every corner at once, board coordinates relative to the corner (so that the
    prediction is the homography's third column) in squares, pixels relative to OpenCV's corner.
    """
    square = board.getSquareLength()
    chess = board.getChessboardCorners().reshape(-1, 3)[ids, :2]                       # (k, 2)
    board_ids = np.asarray(board.getIds()).ravel()
    order = np.argsort(board_ids)
    which = order[np.searchsorted(board_ids[order], marker_ids)]
    objects = np.asarray(board.getObjPoints(), dtype=float)[which][:, :, :2]          # (d, 4, 2)
    near = np.linalg.norm(objects.mean(axis=1)[None] - chess[:, None], axis=-1) < 0.75 * square  # (k, d)
    use = np.repeat(near, 4, axis=1)                                                   # (k, 4d)
    X = (objects.reshape(1, -1, 2) - chess[:, None]) / square                         # (k, 4d, 2)
    scale = 0.5 * square / board.getMarkerLength() * np.median(
        np.linalg.norm(marker_corners - np.roll(marker_corners, 1, axis=1), axis=-1))
    x = (marker_corners.reshape(1, -1, 2) - uv[:, None]) / scale
    one, zero = np.ones(X.shape[:2]), np.zeros(X.shape[:2])
    rows_u = np.stack([X[..., 0], X[..., 1], one, zero, zero, zero, -x[..., 0] * X[..., 0], -x[..., 0] * X[..., 1],
                       -x[..., 0]], axis=-1)
    rows_v = np.stack([zero, zero, zero, X[..., 0], X[..., 1], one, -x[..., 1] * X[..., 0], -x[..., 1] * X[..., 1],
                       -x[..., 1]], axis=-1)
    A = np.concatenate([rows_u, rows_v], axis=1) * np.concatenate([use, use], axis=1)[..., None]
    H = np.linalg.eigh(np.einsum("kri,krj->kij", A, A))[1][:, :, 0].reshape(-1, 3, 3)  # the null vector of A
    with np.errstate(all="ignore"):
        start = uv + scale * H[:, :2, 2] / H[:, 2:, 2]
    good = (use.sum(axis=1) >= 4) & np.isfinite(start).all(axis=1)
    return np.where(good[:, None], start, uv)


def _detect_charuco(gray, target, board):
    """ChArUco corners, started from their markers' local homographies (:func:`_local_start`), each with a
    window inside its square's corner: the nearest marker is a corner of a marker (the markers sit in the white
    squares, ``(square - marker) / 2`` off both edges)."""
    cv2 = opencv()
    corners, ids, marker_corners, marker_ids = cv2.aruco.CharucoDetector(board).detectBoard(gray)
    if marker_ids is None or not len(marker_ids):
        return None, "no ArUco marker of the board found"
    if ids is None or len(ids) < MIN_POINTS:
        return None, (f"{0 if ids is None else len(ids)} chessboard corners found ({len(marker_ids)} markers), "
                      f"fewer than {MIN_POINTS}")
    ids = np.asarray(ids).ravel()
    markers = np.asarray(marker_corners, dtype=float).reshape(-1, 4, 2)
    uv = _local_start(board, ids, np.asarray(corners, dtype=float).reshape(-1, 2), markers,
                      np.asarray(marker_ids).ravel())
    half = _half_windows(_nearest(uv, markers.reshape(-1, 2)))
    return (ids, uv, half), ""


def _detect_aruco(gray, target, board):
    """The corners of an ArUco grid board's markers, each with a window that stays off the other markers and
    inside the marker's black border (one bit of ``side / (bits + 2)``)."""
    cv2 = opencv()
    dictionary = board.getDictionary()
    marker_corners, marker_ids, _ = cv2.aruco.ArucoDetector(dictionary).detectMarkers(gray)
    known = np.asarray(board.getIds()).ravel()
    if marker_ids is None or not np.isin(np.asarray(marker_ids).ravel(), known).any():
        return None, "no ArUco marker of the board found"
    marker_ids = np.asarray(marker_ids).ravel()
    keep = np.isin(marker_ids, known)
    markers = np.asarray(marker_corners, dtype=float).reshape(-1, 4, 2)[keep]
    if 4 * len(markers) < MIN_POINTS:
        return None, f"{len(markers)} marker(s) found: {4 * len(markers)} corners, fewer than {MIN_POINTS}"
    uv = markers.reshape(-1, 2)
    owner = np.repeat(np.arange(len(markers)), 4)
    d = np.sqrt(((uv[:, None, :] - uv[None, :, :]) ** 2).sum(axis=-1))
    d[owner[:, None] == owner[None, :]] = np.inf
    side = np.linalg.norm(markers - np.roll(markers, 1, axis=1), axis=-1).reshape(-1)  # the sides at each corner
    other = d.min(axis=1) if len(markers) > 1 else np.full(len(uv), np.inf)
    half = _half_windows(np.minimum(other, np.sqrt(2) * side / (dictionary.markerSize + 2)))
    ids = np.array([f"{m}.{c}" for m in marker_ids[keep] for c in range(4)])
    return (ids, uv, half), ""


def _detect_chessboard(gray, target):
    """The inner corners of a plain chessboard (``cv2.findChessboardCornersSB``, all or nothing), each with a
    window that stays off its neighbours (the square window's diagonal within half the distance to the nearest
    other corner)."""
    cv2 = opencv()
    found, corners = cv2.findChessboardCornersSB(gray, (target.cols, target.rows), flags=cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not found:
        return None, f"no {target.cols} x {target.rows} chessboard found"
    uv = np.asarray(corners, dtype=float).reshape(-1, 2)
    c = target.cols
    cells = np.array([[0, 1, c, c + 1], [1, 2, c + 1, c + 2]])                   # the first two inner squares
    grey = gray[tuple(np.round(uv[cells].mean(axis=1)[:, ::-1]).astype(int).T)]
    if grey[0] > grey[1]:  # corner 0 is the one whose first inner square is black: OpenCV started at the far end
        uv = uv[::-1]
    d = np.sqrt(((uv[:, None] - uv[None]) ** 2).sum(axis=-1))
    np.fill_diagonal(d, np.inf)
    return (np.arange(len(uv)), uv, _half_windows(0.5 * d.min(axis=1))), ""


def _detect_circles(gray, target):
    """Grid order from ``findCirclesGrid``, each centre by the ellipse fit of the blob nearest to OpenCV's
    (:mod:`closerange.apps.circles`)."""
    cv2 = opencv()
    flags = cv2.CALIB_CB_ASYMMETRIC_GRID if target.asymmetric else cv2.CALIB_CB_SYMMETRIC_GRID
    found, centres = cv2.findCirclesGrid(gray, (target.cols, target.rows), flags=flags)
    if not found:
        return None, f"no {target.cols} x {target.rows} circle grid found"
    centres = centres.reshape(-1, 2).astype(float)
    blobs = circles.find_blobs(gray)
    if not len(blobs):
        return None, "no circle outline found"
    distance = np.linalg.norm(blobs.centre[None] - centres[:, None], axis=-1)
    nearest = np.argmin(distance, axis=1)
    blobs = blobs.take(nearest)
    xy, sigma, _, good = circles.fit_ellipses(gray, blobs)
    good &= distance[np.arange(len(centres)), nearest] < blobs.axes[:, 1]
    if good.sum() < MIN_POINTS:
        return None, f"{int(good.sum())} circle centres fitted, fewer than {MIN_POINTS}"
    ids = np.arange(len(centres)).astype(str)
    return (ids[good], xy[good], sigma[good]), ""


def _detect_pmgrid(gray, target):
    """PhotoModeler's calibration grid: every dark elliptical blob's centre, the marks' ring segments, the grid
    identified from the marks (:mod:`closerange.apps.circles`)."""
    blobs = circles.find_blobs(gray)
    xy, sigma, level, good = circles.fit_ellipses(gray, blobs)
    blobs, xy, sigma, level = blobs.take(good), xy[good], sigma[good], level[good]
    codes = circles.ring_segments(gray, blobs, level)
    ids, XYZ = target.object_points()
    grid = XYZ[:, :2] / target.square
    assigned = circles.identify_photomodeler_grid(xy, codes, grid, target.marks())
    if isinstance(assigned, str):
        return None, f"{assigned} ({len(blobs)} dots)"
    found = assigned >= 0
    if found.sum() < MIN_POINTS:
        return None, f"{int(found.sum())} dots of the grid identified, fewer than {MIN_POINTS}"
    return (ids[found], xy[assigned[found]], sigma[assigned[found]]), ""


def detect(gray, target, name="image"):
    """The target's points in one grey image (:class:`Detection`; ``reason`` says why none were kept).

    ChArUco, ArUco and chessboard corners are refined by ``cv2.cornerSubPix`` with a window inside the corner's gap and
    get Förstner's covariance (:func:`corner_covariance`); circle centres come from ellipse fits.
    """
    gray = np.asarray(gray)
    empty = Detection(name, np.array([], dtype=str), np.zeros((0, 2)), np.zeros((0, 2)))
    left_out = 0
    if target.kind in ("circles", "pmgrid"):
        found, reason = (_detect_circles if target.kind == "circles" else _detect_pmgrid)(gray, target)
        if found is None:
            return Detection(name, empty.ids, empty.xy, empty.sigma, reason)
        ids, uv, sigma = found
    else:
        if target.kind == "chessboard":
            found, reason = _detect_chessboard(gray, target)
        else:
            board = target.board()
            found, reason = (_detect_charuco if target.kind == "charuco" else _detect_aruco)(gray, target, board)
        if found is None:
            return Detection(name, empty.ids, empty.xy, empty.sigma, reason)
        ids, uv, half = found
        resolvable = half >= MIN_HALF_WINDOW
        left_out = int((~resolvable).sum())
        ids, uv, half = ids[resolvable], uv[resolvable], half[resolvable]
        uv, sigma = _refine_corners(gray, uv, half) if len(uv) else (uv, uv)
    good = np.isfinite(sigma).all(axis=1) & (sigma > 0).all(axis=1)
    if good.sum() < MIN_POINTS:
        return Detection(name, empty.ids, empty.xy, empty.sigma,
                         f"{int(good.sum())} points with a sub-pixel precision (others at the image border"
                         + (f", {left_out} too foreshortened" if left_out else "") + f"), fewer than {MIN_POINTS}")
    return Detection(name, np.asarray(ids).astype(str)[good], uv[good] + 0.5, sigma[good], left_out=left_out)


def detect_boards(gray, target, name="image"):
    """:func:`detect` of every board of ``target`` (a :class:`Target` or :class:`Boards`) in one image, the ids
    prefixed, in one :class:`Detection`; ``reason`` (nothing found on any board) names each board's."""
    found = [(prefix, detect(gray, board, name)) for board, prefix in target.parts()]
    if len(found) == 1:
        return found[0][1]
    kept = [(prefix, d) for prefix, d in found if not d.reason]
    if not kept:
        return Detection(name, np.array([], dtype=str), np.zeros((0, 2)), np.zeros((0, 2)),
                         "; ".join(f"board {prefix[:-1]}: {d.reason}" for prefix, d in found))
    return Detection(name, np.concatenate([np.char.add(prefix, d.ids) for prefix, d in kept]),
                     np.concatenate([d.xy for _, d in kept]), np.concatenate([d.sigma for _, d in kept]),
                     left_out=sum(d.left_out for _, d in found))


def read_exif_camera(path):
    """``(focal mm, pixel size mm)`` from an image's EXIF, None for each that it does not give (or without
    Pillow). The pixel size is ``FocalPlaneResolutionUnit / FocalPlaneXResolution``."""
    try:
        from PIL import Image
    except ImportError:
        return None, None
    try:
        with Image.open(path) as image:
            exif = image.getexif()
            sub = exif.get_ifd(0x8769)
    except (OSError, ValueError):
        return None, None
    focal = sub.get(0x920A) or exif.get(0x920A)
    resolution = sub.get(0xA20E) or exif.get(0xA20E)
    unit = sub.get(0xA210) or exif.get(0xA210) or 2
    try:
        focal = float(focal) if focal else None
        pixel = _INCH_MM[int(unit)] / float(resolution) if resolution and int(unit) in _INCH_MM else None
    except (TypeError, ValueError, ZeroDivisionError):
        return None, None
    return (focal if focal and np.isfinite(focal) and focal > 0 else None,
            pixel if pixel and np.isfinite(pixel) and pixel > 0 else None)


@dataclass(frozen=True)
class Measurement:
    """What :func:`measure` found: the target (a :class:`Target`, or :class:`Boards` in one scene), the image
    ``size`` (width, height px), the camera's ``pixel_size`` and ``focal`` (mm) and where they came from
    (``camera_source``), one :class:`Detection` per image (``detections``, in the order given), the images where
    nothing was kept (``failed``: (name, reason)) and ``time_s``."""

    target: Target | Boards
    size: tuple
    pixel_size: float
    focal: float
    camera_source: str
    detections: tuple
    failed: tuple = ()
    time_s: float = 0.0
    paths: tuple = field(default=(), compare=False)

    @property
    def found(self):
        """The detections with points."""
        return tuple(d for d in self.detections if not d.reason)

    def opencv_points(self, kept=None):
        """The detections as ``cv2.calibrateCamera`` takes them: per image with points, the board points (float32
        (k, 3)) and the detections in OpenCV's pixel frame (float32 (k, 2), the first pixel's centre at 0:
        ``col - 0.5``, ``row - 0.5``); ``kept``: only the (image, point id) pairs in this set."""
        if isinstance(self.target, Boards):
            raise InputError(f"a calibration takes one board, not {self.target}")
        ids, XYZ = self.target.object_points()
        position = {p: i for i, p in enumerate(ids)}
        objects, pixels = [], []
        for d in self.found:
            keep = np.array([kept is None or (d.image, p) in kept for p in d.ids], dtype=bool)
            objects.append(XYZ[[position[p] for p in d.ids[keep]]].astype(np.float32))
            pixels.append((d.xy[keep] - 0.5).astype(np.float32))
        return objects, pixels

    def project(self, calibrate=(), name="measure", weights="detector", free_network=False, bar_sigma=None):
        """The measurements as a :class:`closerange.io.project.Project`: one camera in pixels (``calibrate``
        the parameters to self-calibrate), the board's measured points as fixed control (datum "control"; a
        pmgrid's dots as tie points with their nominal positions as approximations);
        ``weights`` "detector": every point with its detector's standard deviation, "equal": every point with
        their median (the camera's ``sigma`` either way).

        ``free_network``: the board's points as tie points without coordinates instead, datum "inner-7", and
        the board's geometry as scale bars (:meth:`scale_bars`, ``bar_sigma``) in the project's distances."""
        from ..io.project import CameraSpec, DatumSpec, ImagePointTable, ImageSpec, ObjectPointTable, Project

        found = self.found
        if not found:
            raise InputError("no image has target points: " + "; ".join(f"{n}: {r}" for n, r in self.failed))
        ps = self.pixel_size
        width, height = self.size
        sigma_px = float(np.median(np.concatenate([d.sigma for d in found]).ravel()))
        camera = Camera(self.focal, width / 2 * ps, -height / 2 * ps)
        spec = CameraSpec("camera", camera, tuple(calibrate), sigma_px * ps, units="pixels", pixel_size=ps,
                          format=(width * ps, height * ps))
        images = [ImageSpec(d.image, "camera") for d in found]
        image = np.concatenate([np.full(len(d.ids), d.image) for d in found])
        point = np.concatenate([d.ids for d in found])
        xy = np.concatenate([d.xy for d in found]) * (ps, -ps)
        sigma = np.concatenate([d.sigma for d in found]) * ps
        if weights not in WEIGHTS:
            raise InputError(f"weights must be one of {', '.join(WEIGHTS)}, got {weights!r}")
        if weights == "equal":
            sigma = np.full_like(sigma, spec.sigma)
        ids, XYZ = self.target.object_points()
        measured = np.isin(ids, point)
        k = int(measured.sum())
        if isinstance(self.target, Boards) and not free_network:
            raise InputError(f"several boards ({self.target}) are a free network: each in its own frame, their "
                             "relative positions unknown (give --free-network)")
        if free_network:
            objects = ObjectPointTable(ids[measured], np.full((k, 3), np.nan), np.full((k, 3), np.nan),
                                       np.full(k, "tie"))
            datum, distances = DatumSpec("inner-7"), self.scale_bars(bar_sigma)
        else:
            objects = ObjectPointTable(ids[measured], XYZ[measured], np.full((k, 3), np.nan),
                                       self.target.roles(ids[measured]))
            datum, distances = DatumSpec("control"), None
        return Project(name, [spec], images, ImagePointTable(image, point, xy, sigma), objects, datum,
                       angle_convention="omega-phi-kappa", degrees=True, object_units="target unit",
                       adjustment={"test": "tau"}, distances=distances)

    def scale_bars(self, sigma=None):
        """The boards' geometry as scale bars of a free network (:func:`closerange.apps.boards.scale_bars`) from
        the points measured in two images or more."""
        ids, counts = np.unique(np.concatenate([d.ids for d in self.found]), return_counts=True)
        return boards.scale_bars(self.target, ids[counts >= 2], sigma)

    def summary(self):
        lines = [f"closerange measure: target {self.target}, {len(self.detections)} images of "
                 f"{self.size[0]} x {self.size[1]} px ({self.camera_source}: focal {self.focal:g} mm, pixel size "
                 f"{self.pixel_size:g} mm), {self.time_s:.2f} s"]
        found = self.found
        if found:
            sigma = np.concatenate([d.sigma for d in found])
            lines.append(f"{len(found)} images with points: {sum(len(d.ids) for d in found)} points, "
                         f"{min(len(d.ids) for d in found)}-{max(len(d.ids) for d in found)} per image, detector "
                         f"standard deviation median {np.median(sigma):.3g} px (5-95 %: "
                         f"{np.percentile(sigma, 5):.3g}-{np.percentile(sigma, 95):.3g})")
            left_out = sum(d.left_out for d in found)
            if left_out:
                lines.append(f"{left_out} corners left out as too foreshortened to refine (a window of less than "
                             f"{MIN_HALF_WINDOW} px fits their squares' gaps)")
        lines += [f"nothing found in {name}: {reason}" for name, reason in self.failed]
        return "\n".join(lines)


def measure(paths, target, pixel_size=None, focal=None, progress=None, sensor_width=None):
    """Detect ``target`` in the images at ``paths`` (module docstring).

    Parameters
    ----------
    paths : sequence of str or Path
        Image files (any format OpenCV reads); an image's name in the project is its file name.
    target : Target or str, or a sequence of them
        Several: :class:`Boards` in one scene (a free network).
    pixel_size, focal : float, optional
        mm; where not given, the first image's EXIF.
    progress : callable, optional
        ``progress(done, total)`` after each image.
    sensor_width : float, optional
        mm, instead of ``pixel_size``: the pixel size is the sensor width over the image width.

    Returns
    -------
    Measurement

    Raises
    ------
    InputError
        No images, an image that cannot be read, two names alike, no pixel size or focal length (neither
        given nor in the EXIF), a bad target.
    """
    import time

    cv2 = opencv()
    start = time.perf_counter()
    targets = [target] if isinstance(target, (str, Target, Boards)) else list(target)
    if not targets:
        raise InputError("closerange measure needs a --target")
    targets = [parse_target(t) if isinstance(t, str) else t for t in targets]
    target = Boards(tuple(targets)) if len(targets) > 1 else targets[0]
    paths = [Path(p) for p in paths]
    if not paths:
        raise InputError("closerange measure needs at least one image")
    names = [p.name for p in paths]
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise InputError(f"two images have the file name {repeated[0]} (images are named by their file names)")
    source = "given"
    if sensor_width is not None:
        if pixel_size is not None:
            raise InputError("give --pixel-size or --sensor-width, not both")
        if not (np.isfinite(sensor_width) and sensor_width > 0):
            raise InputError(f"--sensor-width must be a positive number of mm, got {sensor_width!r}")
        first = cv2.imread(str(paths[0]), cv2.IMREAD_GRAYSCALE)
        if first is None:
            raise InputError(f"{paths[0]}: cannot be read as an image")
        pixel_size = float(sensor_width) / first.shape[1]
    if pixel_size is None or focal is None:
        exif_focal, exif_pixel = read_exif_camera(paths[0])
        missing = [what for what, given, found in (("--focal", focal, exif_focal),
                                                   ("--pixel-size", pixel_size, exif_pixel)) if given is None and
                   found is None]
        if missing:
            raise InputError(f"{paths[0].name} has no EXIF {' and '.join(missing)[2:].replace('--', '')}: give "
                             f"{' and '.join(missing)} (mm)")
        source = "EXIF" if focal is None and pixel_size is None else "given and EXIF"
        focal, pixel_size = focal if focal is not None else exif_focal, pixel_size or exif_pixel
    for what, value in (("--focal", focal), ("--pixel-size", pixel_size)):
        if not (np.isfinite(value) and value > 0):
            raise InputError(f"{what} must be a positive number of mm, got {value!r}")
    detections, failed, size = [], [], None
    for k, path in enumerate(paths):
        gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if gray is None:
            raise InputError(f"{path}: cannot be read as an image")
        if size is None:
            size = (gray.shape[1], gray.shape[0])
        if (gray.shape[1], gray.shape[0]) != size:
            d = Detection(path.name, np.array([], str), np.zeros((0, 2)), np.zeros((0, 2)),
                          f"{gray.shape[1]} x {gray.shape[0]} px, not the {size[0]} x {size[1]} of the first image "
                          "(one camera)")
        else:
            d = detect_boards(gray, target, path.name)
        detections.append(d)
        if d.reason:
            failed.append((d.image, d.reason))
        if progress is not None:
            progress(k + 1, len(paths))
    return Measurement(target, size, float(pixel_size), float(focal), source, tuple(detections), tuple(failed),
                       time.perf_counter() - start, tuple(paths))


def write_measurement(measurement, folder, calibrate=(), free_network=False, bar_sigma=None):
    """Write :meth:`Measurement.project` as a project folder (``closerange.io.project.write_project``) with
    ``detections.csv``: every image and why nothing was found in it. Returns the folder."""
    from ..io.files import csv_text, write_text_atomic
    from ..io.project import write_project

    project = measurement.project(calibrate, name=Path(folder).name or "measure", free_network=free_network,
                                  bar_sigma=bar_sigma)
    folder = write_project(project, folder)
    rows = [(d.image, len(d.ids), d.reason) for d in measurement.detections]
    write_text_atomic(folder / "detections.csv", csv_text(["image", "points", "reason"], rows))
    return folder
