"""The case study of Lu Jue, section 4: a house photographed by 4 oblique images.

What the paper states, used as given: the house spans (0, 0, 0)-(10, 10, 10) m
with the top of the roof at (5, 5, 11) m; the four images of Table 1
(phi-omega-kappa, degrees); interior orientation x0 = y0 = 0, f = 50 mm;
points 23, 24, 25 are control, all others check points; image errors about
0.1 mm.

What the paper does not state, and closerange decides (documented here):

* the 25 points. Figure 1 shows the corners, the roof and windows; we number
  them so:

  ====== =============================================================
  1-4    foot of the walls, (0,0,0) (10,0,0) (10,10,0) (0,10,0)
  5-8    eaves, the same corners at Z = 10 m
  9      top of the roof (5, 5, 11)
  10-13  window in the wall X = 10: Y 3..7, Z 4..7
  14-17  window in the wall Y = 10: X 3..7, Z 4..7
  18-21  window in the wall X = 0:  Y 3..7, Z 4..7
  22-25  ground marks at the middle of each wall's foot:
         (5, 0, 0) (10, 5, 0) (5, 10, 0) (0, 5, 0)
  ====== =============================================================

  so the control points 23, 24, 25 are the marks in front of the walls
  X = 10, Y = 10 and X = 0, the walls the cameras look at.
* visibility: every point is measured in every image (a simulation without
  occlusion, as the paper's Figure 1 suggests: all points are drawn in every
  view). All points lie in front of every camera, 4.7 to 19.4 m away. Table 1
  puts images 2 and 4 close to the eaves, so their image coordinates reach
  175 mm from the principal point (74 degrees off the axis): no format limit
  is applied, the paper gives none.
* noise: independent normal errors of ``noise_mm`` on x and y.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera import Camera
from ..exceptions import InputError
from ..rotation import from_angles

__all__ = ["House", "house", "TABLE_1", "PAPER"]

#: Lu Jue, Table 1: Xs, Ys, Zs (m), phi, omega, kappa (degrees, phi-omega-kappa)
TABLE_1 = np.array([
    [18.0, 5.0, 12.0, -30.0, 0.0, 0.0],
    [16.0, 16.0, 12.0, -30.0, 0.0, -20.0],
    [5.0, 18.0, 12.0, 0.0, -30.0, 0.0],
    [-6.0, 16.0, 12.0, 30.0, 0.0, 20.0],
])

#: Lu Jue's published results (section 4, Figure 2 text and Table 2)
PAPER = {
    "check_rmse_mm": [0.416, 0.101, 0.279],
    "check_max_point": 2,
    "check_max_mm": [0.891, 0.228, -0.662],
    # image, dXs, dYs, dZs (mm), dphi, domega, dkappa (arc seconds)
    "eo_differences": [
        [1, 0.1205, 0.0946, 0.0223, 2.251, 1.371, 1.198],
        [2, 0.1142, 0.0775, 0.1076, 2.549, 1.354, 1.250],
        [3, 0.0250, 0.0461, 0.0411, 2.560, 2.591, 1.874],
        [4, -0.0042, 0.0344, 0.0234, 1.898, 3.248, 1.066],
    ],
    "noise_mm": 0.1,
}

#: edges of the house drawn in the figures, as pairs of point ids
EDGES = (
    [(1, 2), (2, 3), (3, 4), (4, 1), (5, 6), (6, 7), (7, 8), (8, 5), (1, 5), (2, 6), (3, 7), (4, 8),
     (5, 9), (6, 9), (7, 9), (8, 9)]
    + [(a, b) for w in (10, 14, 18) for a, b in ((w, w + 1), (w + 1, w + 2), (w + 2, w + 3), (w + 3, w))]
)

_POINTS = np.array([
    [0, 0, 0], [10, 0, 0], [10, 10, 0], [0, 10, 0],
    [0, 0, 10], [10, 0, 10], [10, 10, 10], [0, 10, 10],
    [5, 5, 11],
    [10, 3, 4], [10, 7, 4], [10, 7, 7], [10, 3, 7],
    [3, 10, 4], [7, 10, 4], [7, 10, 7], [3, 10, 7],
    [0, 7, 4], [0, 3, 4], [0, 3, 7], [0, 7, 7],
    [5, 0, 0], [10, 5, 0], [5, 10, 0], [0, 5, 0],
], dtype=float)


@dataclass(frozen=True)
class House:
    """The simulated project: truth and the means to observe it.

    ``point_ids`` (25,), ``points`` (25, 3) m, ``control_ids`` (23, 24, 25),
    ``image_ids`` (1..4), ``camera``, ``R`` (4, 3, 3) and ``centers`` (4, 3)
    the true exterior orientations.
    """

    point_ids: tuple
    points: np.ndarray
    control_ids: tuple
    image_ids: tuple
    camera: Camera
    R: np.ndarray
    centers: np.ndarray

    @property
    def check_ids(self):
        return tuple(i for i in self.point_ids if i not in self.control_ids)

    def image_points(self, noise_mm=0.1, seed=0, trials=None):
        """Simulated measurements ``(4, 25, 2)`` in mm, or ``(trials, 4, 25, 2)``.

        Errors are normal with standard deviation ``noise_mm`` from
        ``numpy.random.default_rng(seed)``; trial ``k`` of a batch uses the
        seed ``(seed, k)``, so a trial does not depend on how many are drawn.
        """
        if not (np.isfinite(noise_mm) and noise_mm >= 0):
            raise InputError(f"noise must be a non-negative number of mm, got {noise_mm!r}")
        exact = self.camera.project(self.R, self.centers, self.points)
        if trials is None:
            return exact + np.random.default_rng(seed).normal(scale=noise_mm, size=exact.shape)
        noise = [np.random.default_rng((seed, k)).normal(scale=noise_mm, size=exact.shape) for k in range(trials)]
        return exact + np.stack(noise)

    def project(self, noise_mm=0.1, seed=0):
        """The simulation as a project for ``closerange adjust``: the measurements of
        :meth:`image_points` (same noise for the same seed), control points 23-25 fixed, all others check
        points, the image sigma ``noise_mm`` (the paper's 0.1 mm when the noise is 0)."""
        from .network import simulated_project

        roles = ["control" if p in self.control_ids else "check" for p in self.point_ids]
        return simulated_project("house", self.camera, self.image_ids, self.point_ids,
                                 self.image_points(noise_mm, seed), noise_mm or PAPER["noise_mm"], self.points, roles)


def house():
    """The house of Lu Jue's section 4 (see the module docstring).

    Examples
    --------
    >>> h = house()
    >>> h.points.shape, h.control_ids
    ((25, 3), (23, 24, 25))
    >>> round(float(np.abs(h.image_points(noise_mm=0.0)).max()), 1)
    174.0
    """
    R = from_angles(*TABLE_1[:, 3:].T, degrees=True)
    return House(
        point_ids=tuple(range(1, 26)),
        points=_POINTS.copy(),
        control_ids=(23, 24, 25),
        image_ids=(1, 2, 3, 4),
        camera=Camera(50.0),
        R=R,
        centers=TABLE_1[:, :3].copy(),
    )
