"""Scale bars from a board's known geometry, and several boards in one scene: the free network of
``closerange measure --free-network`` (:mod:`closerange.apps.measure`).

A free network of a board measures its points as tie points, without coordinates: the datum is the inner
constraints of a rigid motion (``inner-7`` with distances), the scale comes from bars between points whose
positions on the board are known. :func:`bar_pairs` takes a board's two diagonals (its farthest pair, then the
pair farthest apart across it), :func:`scale_bars` those of every board, each with a standard deviation
(:data:`BAR_RELATIVE_SIGMA` of its length by default: the board's printing accuracy).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._util.optional import opencv
from ..exceptions import InputError

__all__ = ["Boards", "bar_pairs", "scale_bars", "BAR_RELATIVE_SIGMA"]

#: a scale bar's default standard deviation, relative to its length: a board's printing accuracy, 0.05 mm over
#: 250 mm (a board printed or milled for calibration; a poster from an office printer: measure it and give
#: ``sigma``)
BAR_RELATIVE_SIGMA = 2e-4


@dataclass(frozen=True)
class Boards:
    """Several boards in one scene (``--target`` given more than once; ``targets``: parsed
    :class:`closerange.apps.measure.Target` objects), each in its own frame: ChArUco or ArUco
    boards whose markers differ (another dictionary family, e.g. 4X4 and 5X5: OpenCV's 4X4_50 is the first 50 of
    4X4_100, so those two cannot be told apart), each point id prefixed by the board's number, ``1:0``, ``2:17``.
    A free network only (the boards' relative positions are unknown): each board gets its own scale bars."""

    targets: tuple

    def __post_init__(self):
        targets = tuple(self.targets)
        object.__setattr__(self, "targets", targets)
        plain = [str(t) for t in targets if t.kind not in ("charuco", "aruco")]
        if plain:
            raise InputError(f"--target {plain[0]}: several targets in one scene must be ChArUco or ArUco boards (a "
                             "chessboard's, circle grid's or PhotoModeler grid's points cannot be told from another "
                             "board's)")
        bits = [_marker_bits(t) for t in targets]
        for i in range(len(targets)):
            for j in range(i):
                if _confusable(bits[i], bits[j]):
                    raise InputError(f"--target {targets[j]} and --target {targets[i]} have ArUco markers alike: "
                                     "their points cannot be told apart (give the boards dictionaries of different "
                                     "marker sizes, e.g. 4X4_50 and 5X5_50)")

    def parts(self):
        """``((target, id prefix), ...)``: ``"1:"``, ``"2:"``, ... in the order given."""
        return tuple((t, f"{k + 1}:") for k, t in enumerate(self.targets))

    def object_points(self):
        """Every board's points, ids prefixed, each board in its own frame (``Target.object_points``)."""
        points = [(prefix, *t.object_points()) for t, prefix in self.parts()]
        return np.concatenate([np.char.add(p, ids) for p, ids, _ in points]), np.concatenate([x for *_, x in points])

    def __str__(self):
        return " + ".join(str(t) for t in self.targets)


def _marker_bits(target):
    """(marker size, (k, s, s) bits of the board's markers, the dictionary's correction bits) of a ChArUco or ArUco
    board."""
    cv2 = opencv()
    board = target.board()
    dictionary = board.getDictionary()
    codes = np.asarray(dictionary.bytesList)[np.asarray(board.getIds()).ravel()]
    size = int(dictionary.markerSize)
    bits = np.array([cv2.aruco.Dictionary.getBitsFromByteList(c[None], size) for c in codes])  # a few hundred
    return size, bits.astype(np.int8), int(dictionary.maxCorrectionBits)


def _confusable(a, b):
    """Whether the detector of board ``a`` can read a marker of board ``b`` as one of its own (same marker size, a
    Hamming distance within the correction bits of either dictionary, in any of the four rotations)."""
    (size_a, bits_a, correct_a), (size_b, bits_b, correct_b) = a, b
    if size_a != size_b:
        return False
    turned = np.concatenate([np.rot90(bits_b, r, axes=(1, 2)) for r in range(4)]).reshape(-1, size_b ** 2)
    distance = (bits_a.reshape(-1, 1, size_a ** 2) != turned[None]).sum(axis=-1)
    return bool(distance.min() <= max(correct_a, correct_b))


def bar_pairs(XYZ):
    """(b, 2) indices of the scale bars across points ``XYZ`` (n, 3): the farthest pair, then the pair farthest
    apart perpendicular to it (for a rectangular board: its two diagonals), unless all points lie on the first
    bar's line. Ties: the first pair in the points' order.

    Examples
    --------
    >>> grid = np.array([[x, y, 0.0] for y in (0, 1, 2) for x in (0, 1, 2, 3)])  # 4 x 3 points, row by row
    >>> bar_pairs(grid).tolist()
    [[0, 11], [3, 8]]
    """
    XYZ = np.asarray(XYZ, dtype=float)
    d = np.linalg.norm(XYZ[:, None] - XYZ[None], axis=-1)
    first = np.unravel_index(np.argmax(d), d.shape)
    longest = d[first]
    u = (XYZ[first[1]] - XYZ[first[0]]) / longest
    across = XYZ - np.outer(XYZ @ u, u)  # the points projected onto the plane perpendicular to the first bar
    d = np.linalg.norm(across[:, None] - across[None], axis=-1)
    second = np.unravel_index(np.argmax(d), d.shape)
    if d[second] <= 1e-9 * longest:
        return np.array([first])
    return np.array([first, second])


def scale_bars(target, seen, sigma=None):
    """The boards' geometry as scale bars (:class:`closerange.io.project.DistanceTable`): on each board of
    ``target`` (a :class:`closerange.apps.measure.Target` or :class:`Boards`), among its points of known position
    (``Target.known``) whose ids are in ``seen`` (those measured in two images or more), the two diagonals of
    :func:`bar_pairs`. ``sigma``: each bar's standard deviation in the target's unit, 0 fixed; None:
    :data:`BAR_RELATIVE_SIGMA` of its length. InputError when no board has two such points."""
    from ..io.project import DistanceTable

    if sigma is not None and not (np.isfinite(sigma) and sigma >= 0):
        raise InputError(f"--bar-sigma must be a length of the target's unit (0: fixed bars), got {sigma!r}")
    ends, lengths = [], []
    for board, prefix in target.parts():
        ids, XYZ = board.object_points()
        usable = board.known(ids) & np.isin(np.char.add(prefix, ids), list(seen))
        if usable.sum() >= 2:
            pairs = bar_pairs(XYZ[usable])
            ends.append(np.char.add(prefix, ids[usable][pairs]))
            lengths.append(np.linalg.norm(np.diff(XYZ[usable][pairs], axis=1)[:, 0], axis=1))
    if not ends:
        raise InputError(f"a free network needs a scale bar: no target of {target} has two points of known position "
                         "measured in two images or more")
    ends, length = np.concatenate(ends), np.concatenate(lengths)
    sigma = BAR_RELATIVE_SIGMA * length if sigma is None else np.full(len(length), float(sigma))
    return DistanceTable(ends[:, 0], ends[:, 1], length, np.where(sigma > 0, sigma, np.nan))
