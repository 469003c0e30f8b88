"""Lu Jue's case study, section 4 (the house of :mod:`closerange.simulate.house`), run as the paper does:
the analytical chain on 4 oblique images and 3 control points, against the truth and the bundle
(``closerange demo house``)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..rotation import to_angles
from ..simulate.house import PAPER, House, house

__all__ = ["HouseStudy", "study"]

_ARCSEC = 180.0 / np.pi * 3600.0
_EO_KEYS = ("dXs_mm", "dYs_mm", "dZs_mm", "dphi_arcsec", "domega_arcsec", "dkappa_arcsec")
_SD_KEYS = ("Xs_mm", "Ys_mm", "Zs_mm", "phi_arcsec", "omega_arcsec", "kappa_arcsec")


@dataclass
class HouseStudy:
    """The house case study (see :func:`study`). Differences are computed - true.

    ``check_differences_mm`` (22, 3): check points from the chain;
    ``bundle``: :func:`closerange.pipeline.adjust_project` of the same
    measurements (:meth:`House.project`), the rigorous simultaneous solution
    that ``closerange adjust`` gives.
    ``eo_differences`` (4, 6), mm and arc seconds: space resection of each
    image on the known coordinates of all 25 points (the paper's Table 2
    evaluation); ``chain_eo_differences``: the chain's own final
    orientations (resection on the chain's object points). The ``*_per_mm``
    arrays are the predicted standard deviations for 1 mm of image noise
    (they scale linearly with the noise): the chain's propagated covariance
    for the check points and the chain EO, the resection's own covariance
    for ``eo_differences``.
    """

    noise_mm: float
    seed: int
    house: House
    chain: object
    check_ids: tuple
    check_differences_mm: np.ndarray
    eo_differences: np.ndarray
    chain_eo_differences: np.ndarray
    check_std_per_mm: np.ndarray
    eo_std_per_mm: np.ndarray
    chain_eo_std_per_mm: np.ndarray
    bundle: object = None

    @property
    def bundle_check_rmse_mm(self):
        """RMS (3,) of the check points after the bundle adjustment (closerange adjust of the same data)."""
        return 1e3 * np.asarray(self.bundle.statistics().check_rmse)

    @property
    def bundle_predicted_check_std_mm(self):
        """RMS (3,) over the check points of the bundle's predicted (a priori) standard deviations for the
        simulated noise."""
        b = self.bundle.bundle
        index = [self.bundle.points.index(str(p)) for p in self.check_ids]
        std = np.sqrt(np.diagonal(b.point_cov[index], axis1=-2, axis2=-1)) / float(b.sigma0)
        return 1e3 * self.noise_mm / (self.noise_mm or PAPER["noise_mm"]) * np.sqrt(np.mean(std**2, axis=0))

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

    def implied_noise_mm(self):
        """Image noise at which our predicted precision equals the paper's figures.

        To first order every result scales with the image noise, so
        ``noise = paper figure / (predicted sd per mm)``, pooled as an RMS:
        from the check-point RMS (three axes), from Table 2 read as resection
        on the known points (24 values), and from Table 2 read as the chain's
        orientations.
        """
        paper_check = np.asarray(PAPER["check_rmse_mm"])
        per_mm = np.sqrt(np.mean(self.check_std_per_mm**2, axis=0))
        table2 = np.asarray(PAPER["eo_differences"])[:, 1:]
        return {
            "from_check_points": float(np.sqrt(np.mean((paper_check / per_mm) ** 2))),
            "from_table_2_resection": float(np.sqrt(np.mean((table2 / self.eo_std_per_mm) ** 2))),
            "from_table_2_chain": float(np.sqrt(np.mean((table2 / self.chain_eo_std_per_mm) ** 2))),
        }

    def statistics(self):
        """The figures as a JSON-serialisable dict (the demo's ``--json``)."""
        max_id, max_d = self.check_max
        images = self.house.image_ids

        def rows(keys, values):
            return [dict(zip(("image",) + keys, [image] + v)) for image, v in zip(images, values.tolist())]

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
            "eo_differences": rows(_EO_KEYS, self.eo_differences),
            "predicted_eo_std": rows(_SD_KEYS, self.noise_mm * self.eo_std_per_mm),
            "chain_eo_differences": rows(_EO_KEYS, self.chain_eo_differences),
            "predicted_chain_eo_std": rows(_SD_KEYS, self.noise_mm * self.chain_eo_std_per_mm),
            "implied_noise_mm": self.implied_noise_mm(),
            "bundle": {"check_rmse_mm": self.bundle_check_rmse_mm.tolist(),
                       "predicted_check_std_mm": self.bundle_predicted_check_std_mm.tolist(),
                       "sigma0": float(self.bundle.bundle.sigma0),
                       "redundancy": int(self.bundle.bundle.redundancy)},
            "paper": PAPER,
        }

    def summary(self):
        """The demo's printout: ours beside the paper's, and what explains the difference."""
        lines = [
            "Lu Jue, section 4: the house, 4 oblique images, control points 23, 24, 25",
            f"image noise {self.noise_mm:g} mm (seed {self.seed}); {len(self.check_ids)} check points; "
            "the chain: relative orientations 1-2, 2-3, 3-4, bridging, strip, intersection, "
            "absolute orientation, resections",
            "",
            "Check points, computed - true (mm)",
            f"  {'point':>5} {'dX':>9} {'dY':>9} {'dZ':>9}",
        ]
        for pid, d in zip(self.check_ids, self.check_differences_mm):
            lines.append(f"  {pid:>5} {d[0]:9.3f} {d[1]:9.3f} {d[2]:9.3f}")
        max_id, max_d = self.check_max
        lines += [
            "",
            f"  {'':28}{'X':>9} {'Y':>9} {'Z':>9}",
            f"  {'RMS, ours':28}" + "".join(f"{v:9.3f} " for v in self.check_rmse_mm),
            f"  {'predicted sd (covariance)':28}" + "".join(f"{v:9.3f} " for v in self.predicted_check_std_mm),
            f"  {'RMS, paper':28}" + "".join(f"{v:9.3f} " for v in PAPER["check_rmse_mm"]),
            f"  largest error: point {max_id} ({max_d[0]:.3f}, {max_d[1]:.3f}, {max_d[2]:.3f}) mm; "
            f"paper: point {PAPER['check_max_point']} ({', '.join(f'{v:.3f}' for v in PAPER['check_max_mm'])}) mm",
            f"  {'RMS, bundle adjustment':28}" + "".join(f"{v:9.3f} " for v in self.bundle_check_rmse_mm),
            f"  {'predicted sd (bundle)':28}" + "".join(f"{v:9.3f} " for v in self.bundle_predicted_check_std_mm),
            "  (the bundle: closerange adjust of the same measurements, the chain as approximations, control "
            f"fixed; sigma0 {float(self.bundle.bundle.sigma0):.3f}, redundancy {int(self.bundle.bundle.redundancy)})",
        ]
        paper_eo = np.asarray(PAPER["eo_differences"])[:, 1:]
        for title, diff, per_mm, with_paper in (
            ("Space resection on the known coordinates of all 25 points (the paper's Table 2)",
             self.eo_differences, self.eo_std_per_mm, True),
            ("The chain's own orientations (resection on the chain's object points)",
             self.chain_eo_differences, self.chain_eo_std_per_mm, False),
        ):
            lines += ["", f"{title}, computed - true (mm, arc seconds)",
                      f"  {'image':>5} {'dXs':>9} {'dYs':>9} {'dZs':>9} {'dphi':>9} {'domega':>9} {'dkappa':>9}"]
            for i, image in enumerate(self.house.image_ids):
                rows = [(str(image), diff[i]), ("sd", self.noise_mm * per_mm[i])]
                if with_paper:
                    rows.append(("paper", paper_eo[i]))
                for label, values in rows:
                    lines.append(f"  {label:>5} " + " ".join(
                        f"{v:9.4f}" if k < 3 else f"{v:9.3f}" for k, v in enumerate(values)))
        implied = self.implied_noise_mm()
        lines += [
            "",
            "Ours against the paper's",
            "  To first order every error scales with the image noise, so the noise that would make our "
            "predicted precision equal the paper's figures is: "
            f"{1e3 * implied['from_check_points']:.2f} um from its check-point RMS, "
            f"{1e3 * implied['from_table_2_resection']:.2f} um from its Table 2 read as resection on the known "
            f"points, and {1e3 * implied['from_table_2_chain']:.2f} um if Table 2 were the chain's orientations.",
            *_explain(implied),
            "  The 25 points and their visibility are ours (the paper lists neither), so the figures of a single "
            "point (the paper's largest error is at its point 2) cannot be compared one to one.",
        ]
        return "\n".join(lines)


def _explain(implied):
    """Sentences on what the implied noise levels say (computed, not assumed)."""
    check, resec, chain = (implied[k] for k in ("from_check_points", "from_table_2_resection", "from_table_2_chain"))
    spread = max(check, resec) / min(check, resec)
    if spread > 2.0 or chain / check < spread and check / chain < spread:
        return [f"  The check points and Table 2 imply noise levels {spread:.1f} times apart: no single "
                "noise level explains the paper's figures on this geometry."]
    noise = np.sqrt(check * resec)
    return [
        f"  The first two agree to a factor {spread:.2f} (single draws scatter: an RMS over 22 correlated check "
        f"points, 24 single EO differences); the third is {max(check, chain) / min(check, chain):.1f} times off. "
        "So the paper's Table 2 is resection on the known points, and its figures correspond to an image noise "
        f"of about {1e3 * noise:.1f} um, {0.1 / noise:.0f} times less than the 0.1 mm it states. With 0.1 mm our "
        "errors are as large as our covariance predicts, which a Monte Carlo over many seeds confirms "
        "(benchmarks/house_montecarlo.py).",
    ]


def study(noise_mm=PAPER["noise_mm"], seed=0, options=None):
    """Run Lu Jue's case study: simulate, orient, compare with the truth.

    The image points of the 4 images (noise ``noise_mm``, ``seed``) go
    through :func:`closerange.pipeline.analytical_chain` with points 23-25 as
    control; the check points and the chain's orientations are compared with
    the truth, with the chain's propagated covariance as prediction. Each
    image is also resected on the known coordinates of all 25 points, as the
    paper's Table 2 does, with the resection's own covariance as prediction.
    """
    from ..orient.resection import resection
    from ..pipeline import ImagePoints, adjust_project, analytical_chain, chain_covariance

    h = house()
    xy = h.image_points(noise_mm=noise_mm, seed=seed)
    ip = ImagePoints(h.image_ids, h.point_ids, xy)
    control = {pid: h.points[h.point_ids.index(pid)] for pid in h.control_ids}
    sigma = noise_mm if noise_mm > 0 else None
    chain = analytical_chain(ip, h.camera, control, sigma=sigma, options=options)
    cov_xyz, cov_eo = chain_covariance(ip, h.camera, control, sigma=1.0, options=options)
    known = resection(xy, h.points, h.camera, sigma=1.0, options=options)  # the 4 images as one batch
    check = [h.point_ids.index(pid) for pid in h.check_ids]
    units = np.r_[[1e3] * 3, [_ARCSEC] * 3]

    def eo_difference(R, centers):
        d_angles = np.angle(np.exp(1j * (to_angles(R) - to_angles(h.R))))
        return np.concatenate([centers - h.centers, d_angles], axis=1) * units

    def sd(cov):
        return np.sqrt(np.diagonal(cov, axis1=-2, axis2=-1)) * units

    return HouseStudy(
        noise_mm=float(noise_mm), seed=int(seed), house=h, chain=chain, check_ids=h.check_ids,
        check_differences_mm=(chain.xyz - h.points)[check] * 1e3,
        eo_differences=eo_difference(known.R, known.center),
        chain_eo_differences=eo_difference(chain.R, chain.centers),
        check_std_per_mm=np.sqrt(np.diagonal(cov_xyz, axis1=1, axis2=2))[check] * 1e3,
        eo_std_per_mm=sd(known.eo_cov(a_priori=True)),
        chain_eo_std_per_mm=sd(cov_eo),
        bundle=adjust_project(h.project(noise_mm, seed)),
    )
