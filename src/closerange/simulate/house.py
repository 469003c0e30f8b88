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
from ..rotation import from_angles, to_angles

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


_ARCSEC = 180.0 / np.pi * 3600.0


@dataclass
class HouseStudy:
    """The house case study run through the chain (see :func:`study`).

    Differences are computed - true: ``check_differences_mm`` (n_check, 3),
    ``eo_differences`` (4, 6) in mm and arc seconds; predictions are the
    chain's propagated standard deviations for the same noise
    (``*_per_mm`` for 1 mm of image noise, so they scale linearly).
    """

    noise_mm: float
    seed: int
    house: House
    chain: object
    check_ids: tuple
    check_differences_mm: np.ndarray
    eo_differences: np.ndarray
    check_std_per_mm: np.ndarray
    eo_std_per_mm: np.ndarray

    @property
    def check_rmse_mm(self):
        return np.sqrt(np.mean(self.check_differences_mm**2, axis=0))

    @property
    def check_max(self):
        """(point id, (dX, dY, dZ) mm) of the check point with the largest error."""
        k = int(np.argmax(np.linalg.norm(self.check_differences_mm, axis=1)))
        return self.check_ids[k], self.check_differences_mm[k]

    @property
    def predicted_check_std_mm(self):
        """RMS over the check points of the predicted standard deviations, per axis."""
        return self.noise_mm * np.sqrt(np.mean(self.check_std_per_mm**2, axis=0))

    def statistics(self):
        """The figures as a JSON-serialisable dict (the demo's ``--json``)."""
        max_id, max_d = self.check_max
        return {
            "noise_mm": self.noise_mm,
            "seed": self.seed,
            "check_points": [
                {"id": pid, "dX_mm": d[0], "dY_mm": d[1], "dZ_mm": d[2]}
                for pid, d in zip(self.check_ids, self.check_differences_mm.tolist())
            ],
            "check_rmse_mm": self.check_rmse_mm.tolist(),
            "check_max_mm": max_d.tolist(),
            "check_max_point": max_id,
            "predicted_check_std_mm": self.predicted_check_std_mm.tolist(),
            "eo_differences": [
                dict(zip(("image", "dXs_mm", "dYs_mm", "dZs_mm", "dphi_arcsec", "domega_arcsec", "dkappa_arcsec"),
                         [image] + d))
                for image, d in zip(self.house.image_ids, self.eo_differences.tolist())
            ],
            "predicted_eo_std": [
                dict(zip(("image", "Xs_mm", "Ys_mm", "Zs_mm", "phi_arcsec", "omega_arcsec", "kappa_arcsec"),
                         [image] + d))
                for image, d in zip(self.house.image_ids, (self.noise_mm * self.eo_std_per_mm).tolist())
            ],
            "paper": PAPER,
            "implied_noise_mm": self.implied_noise_mm(),
        }

    def implied_noise_mm(self):
        """Image noise at which our predicted precision equals the paper's figures.

        The chain is linear in the noise to first order, so the predicted
        standard deviations scale with it: ``noise = paper RMS / (RMS per mm)``,
        once from the check-point RMS (all three axes pooled) and once from
        Table 2 (all 24 EO differences pooled, as RMS against the predicted
        standard deviations per mm).
        """
        paper_check = np.asarray(PAPER["check_rmse_mm"])
        per_mm = np.sqrt(np.mean(self.check_std_per_mm**2, axis=0))
        table2 = np.asarray(PAPER["eo_differences"])[:, 1:]
        return {
            "from_check_points": float(np.sqrt(np.mean(paper_check**2) / np.mean(per_mm**2))),
            "from_table_2": float(np.sqrt(np.mean((table2 / self.eo_std_per_mm) ** 2))),
        }

    def summary(self):
        """The demo's printout: ours beside the paper's, and what explains the difference."""
        s = self.statistics()
        lines = [
            "Lu Jue, section 4: the house, 4 oblique images, control points 23, 24, 25",
            f"image noise {self.noise_mm:g} mm (seed {self.seed}); {len(self.check_ids)} check points",
            "",
            "Check points, computed - true (mm)",
            f"  {'point':>5} {'dX':>9} {'dY':>9} {'dZ':>9}",
        ]
        for pid, d in zip(self.check_ids, self.check_differences_mm):
            lines.append(f"  {pid:>5} {d[0]:9.3f} {d[1]:9.3f} {d[2]:9.3f}")
        rmse, pred, paper = self.check_rmse_mm, self.predicted_check_std_mm, PAPER["check_rmse_mm"]
        max_id, max_d = self.check_max
        lines += [
            "",
            f"  {'':24}{'X':>9} {'Y':>9} {'Z':>9}",
            f"  {'RMS, ours':24}" + "".join(f"{v:9.3f} " for v in rmse),
            f"  {'predicted sd, ours':24}" + "".join(f"{v:9.3f} " for v in pred),
            f"  {'RMS, paper':24}" + "".join(f"{v:9.3f} " for v in paper),
            f"  largest error: point {max_id} ({max_d[0]:.3f}, {max_d[1]:.3f}, {max_d[2]:.3f}) mm; "
            f"paper: point {PAPER['check_max_point']} ({', '.join(f'{v:.3f}' for v in PAPER['check_max_mm'])}) mm",
            "",
            "Exterior orientation from resection, computed - true (mm, arc seconds) [predicted sd]",
            f"  {'image':>5} {'dXs':>9} {'dYs':>9} {'dZs':>9} {'dphi':>9} {'domega':>9} {'dkappa':>9}",
        ]
        eo_sd = self.noise_mm * self.eo_std_per_mm
        for i, image in enumerate(self.house.image_ids):
            lines.append(f"  {image:>5} " + " ".join(f"{v:9.4f}" if k < 3 else f"{v:9.3f}"
                                                   for k, v in enumerate(self.eo_differences[i])))
            lines.append(f"  {'sd':>5} " + " ".join(f"{v:9.4f}" if k < 3 else f"{v:9.3f}" for k, v in enumerate(eo_sd[i])))
            lines.append(f"  {'paper':>5} " + " ".join(f"{v:9.4f}" if k < 3 else f"{v:9.3f}"
                                                   for k, v in enumerate(PAPER["eo_differences"][i][1:])))
        implied = s["implied_noise_mm"]
        lines += ["", "Ours against the paper's"]
        ratio = np.asarray(paper) / np.where(pred > 0, pred, np.nan)
        if self.noise_mm > 0:
            lines.append(
                f"  The paper's check-point RMS is {', '.join(f'{r:.3g}' for r in ratio)} times (X, Y, Z) the "
                f"precision our chain predicts for {self.noise_mm:g} mm of image noise on this geometry; "
                f"its Table 2 differences are {np.sqrt(np.mean((np.asarray(PAPER['eo_differences'])[:, 1:] / eo_sd) ** 2)):.3g} "
                "times (RMS over all 24) our predicted standard deviations."
            )
        lines.append(
            f"  Both are explained by the noise level, not by the geometry or the method: our predictions "
            f"match the paper's check points for an image noise of {implied['from_check_points']:.2g} mm and its "
            f"Table 2 for {implied['from_table_2']:.2g} mm, both far below the stated 0.1 mm "
            f"(ratio {0.1 / implied['from_check_points']:.0f} and {0.1 / implied['from_table_2']:.0f}); the paper's "
            "figures are one draw each, so they scatter about these values (an RMS over 22 points by ~15 %, a single "
            "EO difference by its whole sd). The 25 points and their visibility are ours (the paper lists neither); "
            "run `closerange demo house --noise "
            f"{implied['from_check_points']:.2g}` to see figures of the paper's size."
        )
        return "\n".join(lines)


def study(noise_mm=PAPER["noise_mm"], seed=0, options=None):
    """Run Lu Jue's case study: simulate, orient by the chain, compare with the truth.

    The image points of the 4 images (noise ``noise_mm``, ``seed``) go
    through :func:`closerange.pipeline.analytical_chain` with points 23-25 as
    control; check points and the resection EO are compared with the truth,
    and the chain's propagated covariance gives the predicted precision.
    """
    from ..pipeline import ImagePoints, analytical_chain, chain_covariance

    h = house()
    xy = h.image_points(noise_mm=noise_mm, seed=seed)
    ip = ImagePoints(h.image_ids, h.point_ids, xy)
    control = {pid: h.points[h.point_ids.index(pid)] for pid in h.control_ids}
    sigma = noise_mm if noise_mm > 0 else None
    chain = analytical_chain(ip, h.camera, control, sigma=sigma, options=options)
    cov_xyz, cov_eo = chain_covariance(ip, h.camera, control, sigma=1.0, options=options)
    check = [h.point_ids.index(pid) for pid in h.check_ids]
    d_xyz = (chain.xyz - h.points)[check] * 1e3
    d_angles = _angle_difference(chain.R, h.R) * _ARCSEC
    d_eo = np.concatenate([(chain.centers - h.centers) * 1e3, d_angles], axis=1)
    sd_xyz = np.sqrt(np.diagonal(cov_xyz, axis1=1, axis2=2))[check] * 1e3
    sd_eo = np.sqrt(np.diagonal(cov_eo, axis1=1, axis2=2)) * np.r_[[1e3] * 3, [_ARCSEC] * 3]
    return HouseStudy(noise_mm=float(noise_mm), seed=int(seed), house=h, chain=chain, check_ids=h.check_ids,
                      check_differences_mm=d_xyz, eo_differences=d_eo, check_std_per_mm=sd_xyz, eo_std_per_mm=sd_eo)


def _angle_difference(R, R_true, convention="phi-omega-kappa"):
    d = to_angles(R, convention) - to_angles(R_true, convention)
    return np.angle(np.exp(1j * d))
