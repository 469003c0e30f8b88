"""Okamoto's "test with simulation models": the general free network of three convergent images.

What the paper states, used as given: flying height H = 1500 m, principal
distance c = 150 mm, format 23 x 23 cm, three convergent photographs (about
+-20 degrees), 25 object points with about 100 m of height difference, image
coordinates affinely transformed by Table 1 (eq. 13), then perturbed by
normal errors of 5 micrometres; a DLT particular solution with the control
points fixed; approximations for the free network from the same solution
with the control coordinates contaminated by 10 cm errors; the free network
iterated "by replacing the approximation values for the control points by the
true values in each iteration step"; fictitious observations with loose
variances for the orientation elements and the object points; case A with
five well-arranged control points, case B with six somewhat inadequately
arranged ones; Table 2.

What the paper does not state, and closerange decides:

* **geometry.** The three cameras lie on a line along X at Z = 1500 m,
  ``B = H tan 20 deg = 546 m`` apart: the left one tilted by phi = +20 deg
  towards +X, the middle one vertical, the right one phi = -20 deg, so the
  three principal axes meet at the ground origin (Figure 1's "three
  convergent photographs"). The 25 points form a 5 x 5 grid of 400 m spacing
  (X, Y in -800 ... 800 m, the common coverage; images reach 92 mm from the
  principal point of the 115 mm half-format) on a hill of 0 ... 100 m
  (:data:`HEIGHTS`). Point ``5 i + j`` has X = grid[j], Y = grid[i].
* **Table 1's frame.** ``x_c = a1 x + a2 y + a3`` maps the photo coordinates
  (origin at the principal point) into a measuring frame: a3, a6 of 100 to
  180 mm put its origin near or beyond a corner of the 230 mm photo, i.e.
  comparator coordinates of photos placed anywhere on the stage, while a1,
  a2, a4, a5 are a deformation of 1-3 % scale and 2-4 % shear (far more
  than film shrinkage: a deliberate test that the DLT absorbs any affinity).
  The DLT needs no interpretation (a shift moves the principal point). The
  metric camera of the comparison knows f = 150 mm and the shift (a3, a6),
  which fiducial marks would give; it does not know the linear part. The
  undeformed images are the same with a1 = a5 = 1, a2 = a4 = 0.
* **control.** Case A: "an appropriate arrangement of the five control
  points mathematically required" (15 coordinates for 15 datum
  parameters). Five points in terrain whose relief is 6 % of its extent are a
  weak projective datum whatever their arrangement (see the summary: with all
  control near a plane, the 10 planimetric equations of 5 points leave one of
  the 11 parameters that move points within that plane undetermined to first
  order), so "appropriate" is taken as the best-conditioned of all 53130
  choices (smallest mean internal error of the check points, an exhaustive
  search of the S-transformed free-network covariance): points 4, 6, 12,
  18, 20, two opposite corners and the inner diagonal between the other two.
  Case B: six "somewhat inadequately arranged" points: corners and middle of
  the southern edge and of the middle row (points 0, 2, 4, 10, 12, 14), so
  the northern half of the block (Y = 400, 800 m) is extrapolated; its
  particular solution's internal error is 1.9 times the free network's (the
  paper's 1.7), where six points spread over the block give 1.3.
* **the solutions** (all with the general bundle in the 11 DLT parameters,
  :func:`closerange.bundle.general.general_bundle`, started in closed form):
  *particular*: control fixed. *Free network*: the paper's iteration (inner
  constraints ``G^T dx = 0`` over all 25 points, the 15 vectors of eq. 10,
  control approximations reset to the truth before every step), started from
  the particular solution computed with contaminated control. It converges
  linearly, and in case A too slowly to finish (the summary measures and
  predicts the rate), so its limit is also computed directly: the
  solution whose control points differ from the truth by a least-squares
  projective transformation, i.e. the datum of the 15 vectors over the
  control points (in case A, with 15 coordinates for 15 parameters, the
  particular solution itself); the two agree to second order in the control
  misfit (tests/simulate/test_freenet.py: 0.2 mm where the misfit is 12 cm). Its
  internal errors are those of the inner constraints over all 25 points (the
  minimum-trace datum) at that solution.
* **fictitious observations**: corrections ``dx = 0`` with standard
  deviations :data:`LOOSE` times the noise's effect (points: 1000 x 5 cm =
  50 m; each camera parameter: the change that moves the image points by
  1000 x 5 micrometres RMS). They do not enter the final covariance (see
  :mod:`closerange.bundle.solver`).
* **errors**: internal error = RMS over the check points' coordinates of the
  a posteriori standard deviations (sigma0^2 Q); external error = RMS of the
  coordinate differences from the truth; both at ground scale in cm,
  averaged over the seeds. Check points: the points that are not control.
* **seeds**: trial k of ``seed`` draws image noise and contamination from
  ``numpy.random.default_rng((seed, k))``; deformed and undeformed images
  share them.
"""
from __future__ import annotations

import functools
import itertools
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from ..bundle import datum
from ..bundle.general import DLTCameras, MetricCameras, general_bundle
from ..bundle.solver import Control, Fictitious, Observations, Options, design_matrix, solve
from ..camera import Camera
from ..exceptions import InputError
from ..orient.dlt import decompose
from ..rotation import from_angles

__all__ = ["FreeNetwork", "FreenetStudy", "freenet", "study", "rank_defect", "TABLE_1", "PAPER", "CONTROL", "HEIGHTS"]

#: Okamoto, Table 1: a1, a2, a3 (mm), a4, a5, a6 (mm) of eq. 13, per photograph
TABLE_1 = np.array([
    [1.03, 0.04, 110.10, 0.02, 0.98, -150.37],
    [0.99, 0.03, 110.94, 0.02, 1.02, 100.25],
    [1.01, -0.03, -100.92, 0.03, 0.98, -180.31],
])

#: Okamoto, Table 2 and the simulation's parameters
PAPER = {
    "A": {"particular": {"sigma0_um": 2.9, "internal_cm": 4.6, "external_cm": 8.2},
          "free_network": {"sigma0_um": 2.7, "internal_cm": 3.0, "external_cm": 6.8}},
    "B": {"particular": {"sigma0_um": 3.1, "internal_cm": 5.3, "external_cm": 6.8},
          "free_network": {"sigma0_um": 2.8, "internal_cm": 3.1, "external_cm": 6.5}},
    "noise_um": 5.0,
    "contamination_m": 0.1,
}

FLYING_HEIGHT = 1500.0  # m
PRINCIPAL_DISTANCE = 150.0  # mm
HALF_FORMAT = 115.0  # mm
CONVERGENCE = 20.0  # degrees
GRID = np.array([-800.0, -400.0, 0.0, 400.0, 800.0])
#: heights (m) of the grid points, row i (Y = GRID[i]), column j (X = GRID[j])
HEIGHTS = np.array([
    [20, 35, 50, 40, 25],
    [30, 60, 75, 55, 35],
    [40, 80, 100, 70, 45],
    [25, 55, 70, 50, 30],
    [0, 20, 40, 30, 15],
], dtype=float)
#: control points of the two cases (indices into the 25 points)
CONTROL = {"A": (4, 6, 12, 18, 20), "B": (0, 2, 4, 10, 12, 14)}
LOOSE = 1000.0  # fictitious standard deviations, in multiples of the noise's effect
_M, _N = 3, 25


@dataclass(frozen=True)
class FreeNetwork:
    """The simulated project: truth and the means to observe it.

    ``points`` (25, 3) m; ``R`` (3, 3, 3) image -> object and ``centers``
    (3, 3) of the three cameras; ``camera`` the metric camera (f = 150 mm);
    ``affine`` (3, 6) Table 1.
    """

    points: np.ndarray
    R: np.ndarray
    centers: np.ndarray
    camera: Camera
    affine: np.ndarray

    def affine_matrices(self, deformed=True):
        """(3, 3, 3) homogeneous matrices of eq. 13; without deformation only the shift (a3, a6)."""
        a = self.affine
        M = np.zeros((_M, 3, 3))
        M[:, 0], M[:, 1], M[:, 2, 2] = a[:, :3], a[:, 3:], 1.0
        if not deformed:
            M[:, :2, :2] = np.eye(2)
        return M

    def dlt(self, deformed=True):
        """The true DLT parameters (3, 11): ``P = A diag(f, f, 1) diag(1, 1, -1) R^T [I | -C]``."""
        f = self.camera.f
        K = self.affine_matrices(deformed) @ np.diag([f, f, -1.0])
        P = K @ np.swapaxes(self.R, -1, -2) @ np.concatenate(
            [np.broadcast_to(np.eye(3), (_M, 3, 3)), -self.centers[:, :, None]], axis=-1)
        return (P / P[:, 2:3, 3:4]).reshape(_M, 12)[:, :11]

    def shift(self):
        """(3, 2) the comparator shift (a3, a6) a metric camera removes."""
        return self.affine[:, [2, 5]]

    def image_points(self, deformed=True, noise_um=PAPER["noise_um"], seed=0, trials=None):
        """Measured coordinates (3, 25, 2) mm, or (trials, 3, 25, 2); see the module docstring for the seeds."""
        if not (np.isfinite(noise_um) and noise_um >= 0):
            raise InputError(f"noise must be a non-negative number of micrometres, got {noise_um!r}")
        photo = self.camera.project(self.R, self.centers, self.points)
        A = self.affine_matrices(deformed)
        exact = np.einsum("mij,mnj->mni", A[:, :2, :2], photo) + A[:, None, :2, 2]
        noise = _draws(seed, trials)[0]
        return exact + 1e-3 * noise_um * noise

    def project(self, case="B", deformed=True, noise_um=None, seed=0):
        """The simulation as a project for ``closerange adjust``: one camera per image whose f, x0, y0 and
        affinity and shear b1, b2 are calibrated (with the exterior orientation, the 11 parameters of the
        DLT), the control points of ``case`` fixed, all others check points; approximate interior
        orientation f = 150 mm, x0 = y0 = 0."""
        from .network import simulated_project

        noise = PAPER["noise_um"] if noise_um is None else float(noise_um)
        if case not in CONTROL:
            raise InputError(f"case must be one of {sorted(CONTROL)}, got {case!r}")
        roles = ["control" if k in CONTROL[case] else "check" for k in range(_N)]
        return simulated_project(f"freenet-{case}", [Camera(self.camera.f)] * _M, tuple(range(1, _M + 1)),
                                 tuple(range(_N)), self.image_points(deformed, noise, seed),
                                 1e-3 * (noise or PAPER["noise_um"]), self.points, roles,
                                 calibrate=("f", "x0", "y0", "b1", "b2"), image_camera=range(_M))

    def contamination(self, seed=0, trials=None, sigma_m=PAPER["contamination_m"]):
        """Errors (25, 3) m, or (trials, 25, 3), for the contaminated control coordinates."""
        return sigma_m * _draws(seed, trials)[1]

    def observations(self, xy, sigma_mm):
        """Observations of every point in every image from ``xy`` (..., 3, 25, 2)."""
        xy = np.asarray(xy, dtype=float)
        camera, point = np.repeat(np.arange(_M), _N), np.tile(np.arange(_N), _M)
        return Observations(camera, point, xy.reshape(xy.shape[:-3] + (_M * _N, 2)), sigma=sigma_mm)


def _draws(seed, trials):
    """Standard normal image noise (…, 3, 25, 2) and contamination (…, 25, 3) of trial k from rng((seed, k))."""
    if trials is None:
        rng = np.random.default_rng(seed)
        return rng.standard_normal((_M, _N, 2)), rng.standard_normal((_N, 3))
    draws = [_draws((seed, k), None) for k in range(trials)]  # a loop over trials, not points
    return np.stack([d[0] for d in draws]), np.stack([d[1] for d in draws])


def freenet():
    """Okamoto's simulated network (see the module docstring).

    Examples
    --------
    >>> net = freenet()
    >>> net.points.shape, float(np.ptp(net.points[:, 2]))
    ((25, 3), 100.0)
    >>> round(float(np.abs(net.camera.project(net.R, net.centers, net.points)).max()), 1)
    92.4
    """
    base = FLYING_HEIGHT * np.tan(np.radians(CONVERGENCE))
    X, Y = np.meshgrid(GRID, GRID, indexing="xy")
    return FreeNetwork(
        points=np.stack([X.ravel(), Y.ravel(), HEIGHTS.ravel()], axis=-1),
        R=from_angles(np.array([CONVERGENCE, 0.0, -CONVERGENCE]), 0.0, 0.0, degrees=True),
        centers=np.array([[-base, 0.0, FLYING_HEIGHT], [0.0, 0.0, FLYING_HEIGHT], [base, 0.0, FLYING_HEIGHT]]),
        camera=Camera(PRINCIPAL_DISTANCE),
        affine=TABLE_1.copy(),
    )


# --------------------------------------------------------------------------
# the study
# --------------------------------------------------------------------------
@dataclass
class FreenetStudy:
    """The simulation run over many seeds (see :func:`study`).

    ``runs[case][images][solution]`` holds per-seed arrays (seeds,) of
    ``sigma0_um``, ``sigma0_fictitious_um``, ``internal_cm``,
    ``internal_apriori_cm``, ``external_cm``, ``external_3d_cm``,
    ``iterations``, ``converged`` (and ``external_inner_cm`` for the free
    networks: the errors S-transformed into the inner datum, the figure the
    internal errors predict); ``images`` is ``"deformed"`` or
    ``"undeformed"``; ``solution`` one of ``"particular"``,
    ``"free_network"``, ``"paper_iteration"``, ``"metric_free_network"``.
    ``diagnostics[case]`` the convergence rates of the paper's iteration;
    ``five_point_search`` the best and median internal error over all choices
    of five control points (noise-free covariance, cm).
    """

    seeds: int
    seed: int
    noise_um: float
    iterations: int
    network: FreeNetwork
    runs: dict
    diagnostics: dict
    rank_defect_general: int
    rank_defect_metric: int
    five_point_search: dict

    def statistics(self):
        """The figures as a JSON-serialisable dict (the demo's ``--json``)."""
        def mean(a):
            return float(np.mean(a))

        def sd(a):
            return float(np.std(a, ddof=1)) if len(a) > 1 else 0.0

        def figures(run, paper_keys=True):
            out = {}
            for key in ("sigma0_um", "internal_cm", "external_cm"):
                out[key] = mean(run[key])
                out[key + "_sd"] = sd(run[key])
            out["iterations"] = mean(run["iterations"])
            out["converged"] = mean(run["converged"])
            for key in ("sigma0_fictitious_um", "internal_apriori_cm", "external_3d_cm", "external_inner_cm"):
                if key in run:
                    out[key] = mean(run[key])
            out["empirical_cm"] = float(np.sqrt(np.mean(run["external_cm"] ** 2)))
            if "external_inner_cm" in run:
                out["empirical_inner_cm"] = float(np.sqrt(np.mean(run["external_inner_cm"] ** 2)))
            out["predicted_cm"] = float(np.sqrt(np.mean(run["internal_apriori_cm"] ** 2)))
            return out

        cases = {}
        for case in CONTROL:
            deformed = self.runs[case]["deformed"]
            entry = {"particular": figures(deformed["particular"]), "free_network": figures(deformed["free_network"])}
            paper = deformed["paper_iteration"]
            entry["free_network"]["paper_iteration"] = {
                "iterations_run": mean(paper["iterations"]),
                "converged": mean(paper["converged"]),
                "external_cm": mean(paper["external_cm"]),
                **self.diagnostics[case],
            }
            entry["control_points"] = list(CONTROL[case])
            entry["metric_comparison"] = {
                images: {"general_15": figures(self.runs[case][images]["free_network"]),
                         "metric_7": figures(self.runs[case][images]["metric_free_network"])}
                for images in ("deformed", "undeformed")
            }
            cases[case] = entry
        return {
            "cases": cases,
            "rank_defect_general": self.rank_defect_general,
            "rank_defect_metric": self.rank_defect_metric,
            "seeds": self.seeds,
            "seed": self.seed,
            "noise_um": self.noise_um,
            "max_iterations_paper_iteration": self.iterations,
            "five_point_search": self.five_point_search,
            "paper": PAPER,
        }

    def summary(self):
        """Ours beside Table 2, and what explains each difference."""
        s = self.statistics()
        lines = [
            "Okamoto, test with simulation models: 3 convergent images (+-20 deg), H = 1500 m, c = 150 mm,",
            f"25 points, 100 m relief, Table 1 affinity, noise {self.noise_um:g} um; {self.seeds} seeds "
            f"(seed {self.seed}); mean over the seeds [sd]",
            f"measured rank defect of the normal equations without control: general (DLT) "
            f"{self.rank_defect_general}, metric {self.rank_defect_metric}",
            "",
            f"  {'case':<5}{'solution':<14}{'sigma0 (um)':>22}{'internal (cm)':>24}{'external (cm)':>24}{'iter':>7}",
            f"  {'':<19}{'ours':>13}{'paper':>9}{'ours':>15}{'paper':>9}{'ours':>15}{'paper':>9}",
        ]
        for case in CONTROL:
            for name, label in (("particular", "particular"), ("free_network", "free net")):
                ours, paper = s["cases"][case][name], PAPER[case][name]
                cells = "".join(f"{ours[k]:>8.2f} [{ours[k + '_sd']:.2f}]{paper[k]:>7.1f}"
                                for k in ("sigma0_um", "internal_cm", "external_cm"))
                iters = ours["paper_iteration"]["iterations_run"] if name == "free_network" else ours["iterations"]
                lines.append(f"  {case:<5}{label:<14}{cells}{iters:>7.0f}")
        lines += ["", "What explains the differences (all computed here):"]
        lines += [f"  - {sentence}" for sentence in self._explanations(s)]
        return "\n".join(lines)

    def _explanations(self, s):
        out = []
        A, B = s["cases"]["A"], s["cases"]["B"]
        fict = [s["cases"][c][k]["sigma0_fictitious_um"] for c in CONTROL for k in ("particular", "free_network")]
        out.append(
            f"sigma0: ours is the simulated {self.noise_um:g} um; the paper's 2.9, 2.7, 3.1, 2.8 um follow when the "
            "fictitious observations are counted as observations (A's particular solution: redundancy 150 + 93 - "
            "93 = 150 instead of 57; the free network 165 instead of 57): that gives "
            + ", ".join(f"{v:.2f}" for v in fict) + " um. Loose fictitious observations have redundancy numbers "
            "near 1 but residuals near 0, so counting them biases sigma0 low by sqrt(57 / 150) and sqrt(57 / 165).")
        for case, entry in (("A", A), ("B", B)):
            out += self._case_explanations(case, entry, s["five_point_search"])
        for case in CONTROL:
            cmp = s["cases"][case]["metric_comparison"]
            g_d, m_d = cmp["deformed"]["general_15"], cmp["deformed"]["metric_7"]
            g_u, m_u = cmp["undeformed"]["general_15"], cmp["undeformed"]["metric_7"]
            out.append(
                f"case {case}, 15 against 7 datum parameters (free networks tied to the same control): with Table "
                f"1's affinity the general network's external error is {g_d['external_cm']:.1f} cm, the metric "
                f"camera's {m_d['external_cm']:.0f} cm (sigma0 {m_d['sigma0_um']:.0f} um: it cannot absorb the "
                f"unknown affinity); without the affinity the metric network gives {m_u['external_cm']:.1f} cm "
                f"against {g_u['external_cm']:.1f} cm (6 instead of 11 unknowns per image, and 7 datum parameters "
                f"fitted to {3 * len(CONTROL[case])} control coordinates): the "
                + ("general" if g_d["external_cm"] < m_d["external_cm"] else "metric")
                + " datum is better with deformed images, the "
                + ("metric" if m_u["external_cm"] < g_u["external_cm"] else "general") + " one without.")
        return out


    def _case_explanations(self, case, entry, search):
        """The sentences on case A or B: internal and external errors, convergence (computed here)."""
        out = []
        part, free = entry["particular"], entry["free_network"]
        scale = part["sigma0_fictitious_um"] / part["sigma0_um"]
        text = (
            f"case {case} internal errors: particular {part['internal_cm']:.1f} cm (datum: the control points), "
            f"free network {free['internal_cm']:.1f} cm (inner constraints over all 25 points, the least trace "
            "of all datums) - the same network seen from two datums, as the scatter over the seeds confirms "
            f"({part['empirical_cm']:.1f} cm, and {free['empirical_inner_cm']:.1f} cm after an S-transformation "
            f"into the inner datum). With the paper's sigma0 they would read {part['internal_cm'] * scale:.1f} "
            f"and {free['internal_cm'] * scale:.1f} cm (paper {PAPER[case]['particular']['internal_cm']} and "
            f"{PAPER[case]['free_network']['internal_cm']}); the remaining factor "
            f"{free['internal_cm'] * scale / PAPER[case]['free_network']['internal_cm']:.2f} of the free network is "
            "no convention but geometry the paper leaves open (the extent of the block, the camera positions).")
        if case == "A":
            text += (
                f" Five control points are a weak projective datum in this terrain: of all 53130 choices the "
                f"best (ours) gives {search['best_cm']:.0f} cm and the median {search['median_cm']:.0f} cm, "
                f"against {search['free_cm']:.1f} cm for the free network (noise-free covariance), because with "
                "the control within a few per cent of a plane, 5 points give 10 planimetric equations for the "
                "11 datum parameters that move points within it (8 of a homography of the plane, 3 at first "
                "order in the heights): one combination is fixed only at second order in relief / extent "
                "(6 %). The paper's 4.6 cm needs an object much less flat than 100 m of relief over the 1.6 km "
                "the points span here (the paper gives no extent).")
        else:
            text += (
                f" The northern half of the block is extrapolated: {part['internal_cm'] / free['internal_cm']:.1f} "
                "times the free network (paper 1.7).")
        out.append(text)
        d = entry["free_network"]["paper_iteration"]
        if case == "A":
            verdict = ("identical: with five control points (15 coordinates for the 15 datum parameters) the "
                       "converged free network is the particular solution, the inner constraints change the "
                       "covariance, not the points, so the paper's 8.2 against 6.8 cm cannot both be converged "
                       f"(the seed-to-seed spread of one external error is {part['external_cm_sd']:.1f} cm here)")
        else:
            better = free["external_cm"] < part["external_cm"]
            verdict = ("the free network fits the six control points by a least-squares projective "
                       "transformation instead of passing through them, which "
                       + ("improves" if better else "worsens")
                       + f" the external error by {abs(part['external_cm'] - free['external_cm']):.1f} cm "
                       "(paper: improves by 0.3 cm, one draw); with error-free control the particular solution "
                       "uses 3 constraints more than the 15-parameter fit")
        out.append(
            f"case {case} external errors: particular {part['external_cm']:.1f} cm, free network "
            f"{free['external_cm']:.1f} cm: {verdict}. As mean 3D lengths they are "
            f"{part['external_3d_cm']:.1f} and {free['external_3d_cm']:.1f} cm.")
        out.append(
            f"case {case} convergence: the paper's iteration (inner constraints over all points, control reset "
            "to the truth before every step) converges linearly, at one minus the least share of a datum "
            f"motion carried by the control points ({d['control_share_min']:.2g}, against "
            f"{d['control_share_uniform']:.2f} for a motion spread evenly): {d['rate_predicted']:.4f} per "
            f"iteration, so a million-fold reduction of the start's datum error takes "
            f"{d['iterations_needed']:.0f} iterations. Over the last {d['rate_window']} of its "
            f"{self.iterations} iterations the step shrank by {d['rate_measured']:.4f} per iteration; {d['converged'] * 100:.0f} % of the seeds "
            f"converged (external error then {d['external_cm']:.1f} cm): the paper's 'converged very slowly'. "
            f"The particular solution takes {part['iterations']:.0f} Gauss-Newton iterations from the closed-form "
            f"start, the converged free network {free['iterations']:.0f} when its datum is put on the control "
            "points directly.")
        return out

def study(seeds=100, seed=0, noise_um=PAPER["noise_um"], iterations=100, options=None):
    """Run Okamoto's simulation over many seeds (see the module docstring).

    Parameters
    ----------
    seeds : int
        Number of trials (noise and contamination draws), run as one batch.
    seed : int
        Seed of the draws; trial k uses ``numpy.random.default_rng((seed, k))``.
    noise_um : float
        Image noise (micrometres); 0 gives the noise-free network.
    iterations : int
        Iterations allowed to the paper's free-network iteration.
    options : closerange.bundle.solver.Options, optional
        For the Gauss-Newton solutions (particular, limits, metric).

    Returns
    -------
    FreenetStudy
        ``.summary()`` (text: ours beside Table 2 with the explanations) and
        ``.statistics()`` (JSON): ``{"cases": {"A": {"particular": {...},
        "free_network": {...}, "control_points", "metric_comparison"}, "B":
        ...}, "rank_defect_general", "rank_defect_metric", "seeds", ...}``.
        Each solution has ``sigma0_um``, ``internal_cm``, ``external_cm``,
        ``iterations`` (means over the seeds), their ``*_sd``, and
        ``sigma0_fictitious_um`` (counting fictitious observations),
        ``internal_apriori_cm``, ``external_3d_cm``, ``empirical_cm`` (RMS of
        the errors over seeds and check points) against ``predicted_cm``
        (RMS a priori standard deviation). ``free_network`` is the converged
        limit of the paper's iteration (``iterations``: its Gauss-Newton
        steps with the datum on the control points; internal errors from the
        inner constraints over all points, ``empirical_inner_cm`` the errors
        S-transformed into that datum); ``free_network.paper_iteration`` the
        paper's iteration as run (``iterations_run``, ``converged``,
        ``external_cm``, measured and predicted rates, ``iterations_needed``).

    Examples
    --------
    >>> result = study(seeds=2, iterations=3)
    >>> s = result.statistics()
    >>> s["rank_defect_general"], s["rank_defect_metric"], sorted(s["cases"])
    (15, 7, ['A', 'B'])
    """
    if not (isinstance(seeds, (int, np.integer)) and seeds >= 1):
        raise InputError(f"seeds must be a positive integer, got {seeds!r}")
    if not (isinstance(iterations, (int, np.integer)) and iterations >= 1):
        raise InputError(f"iterations must be a positive integer, got {iterations!r}")
    options = Options(max_iterations=30) if options is None else options
    net = freenet()
    noise_mm = 1e-3 * noise_um
    sigma_mm = noise_mm if noise_um > 0 else 1e-3  # weights for noise-free data: any scale
    contamination = net.contamination(seed, seeds)
    runs = {case: {} for case in CONTROL}
    for images in ("deformed", "undeformed"):
        xy = net.image_points(images == "deformed", noise_um, seed, seeds)
        obs = net.observations(xy, sigma_mm)
        metric_obs = net.observations(xy - net.shift()[:, None, :], sigma_mm)
        L_true = net.dlt(images == "deformed")
        general_fict = _fictitious(DLTCameras(), L_true, net, obs, sigma_mm)
        metric = MetricCameras(net.camera)
        metric_fict = _fictitious(metric, MetricCameras.state(net.R, net.centers), net, obs, sigma_mm)
        for case, control in CONTROL.items():
            index = np.array(control)
            check = np.setdiff1d(np.arange(_N), index)
            truth = net.points[index]
            particular = general_bundle(obs, Control(index, truth), fictitious=general_fict, options=options)
            contaminated = general_bundle(obs, Control(index, truth + contamination[:, index]),
                                          fictitious=general_fict, options=options)
            start_points = contaminated.points.copy()
            start_points[:, index] = truth
            limit = solve(DLTCameras(), contaminated.cameras, start_points, obs, fictitious=general_fict,
                          datum=datum.projective(points=control), options=options)
            inner = solve(DLTCameras(), limit.cameras, limit.points, obs, fictitious=general_fict,
                          datum=datum.projective(), options=Options(max_iterations=2))
            d = decompose(contaminated.cameras)
            metric_limit = solve(metric, MetricCameras.state(d.R, d.center), start_points, metric_obs,
                                 fictitious=metric_fict, datum=datum.similarity(points=control), options=options)
            metric_inner = solve(metric, metric_limit.cameras, metric_limit.points, metric_obs,
                                 fictitious=metric_fict, datum=datum.similarity(), options=Options(max_iterations=2))
            G_general = datum.projective_vectors(L_true, net.points)[1].reshape(3 * _N, 15)
            G_metric = datum.similarity_vectors(net.centers, net.points)[1].reshape(3 * _N, 7)
            run = {
                "particular": _figures(particular, net, check, noise_um),
                "free_network": _figures(inner, net, check, noise_um, G_general, limit.iterations),
                "metric_free_network": _figures(metric_inner, net, check, noise_um, G_metric,
                                                metric_limit.iterations),
            }
            if images == "deformed":
                paper = general_bundle(obs, Control(index, truth, mode="reset"),
                                       start=(contaminated.cameras, contaminated.points), fictitious=general_fict,
                                       datum=datum.projective(),
                                       options=Options(max_iterations=iterations,
                                                       step_tolerance=options.step_tolerance))
                run["paper_iteration"] = _figures(paper, net, check, noise_um)
                runs[case]["diagnostics"] = _convergence(paper, G_general, index)
            runs[case][images] = run
    diagnostics = {case: runs[case].pop("diagnostics") for case in CONTROL}
    obs = net.observations(net.image_points(True, 0.0), 1.0)
    state = MetricCameras.state(net.R, net.centers)
    metric_obs = net.observations(net.image_points(False, 0.0) - net.shift()[:, None, :], 1.0)
    return FreenetStudy(
        seeds=int(seeds), seed=int(seed), noise_um=float(noise_um), iterations=int(iterations), network=net,
        runs=runs, diagnostics=diagnostics,
        rank_defect_general=rank_defect(DLTCameras(), net.dlt(True), net.points, obs),
        rank_defect_metric=rank_defect(MetricCameras(net.camera), state, net.points, metric_obs),
        five_point_search={**_five_point_summary(), "best": list(_five_point_summary()["best"])},
    )


def _fictitious(model, state, net, obs, sigma_mm):
    """Loose fictitious observations: LOOSE times the noise's effect (module docstring)."""
    single = Observations(obs.camera, obs.point, np.zeros((_M * _N, 2)))
    _, J, _ = model.project(state[single.camera], net.points[single.point])
    per_camera = np.stack([np.sqrt(np.mean(np.sum(J[single.camera == j] ** 2, axis=1), axis=0))
                           for j in range(_M)])  # a loop over the three cameras
    scale = FLYING_HEIGHT / (1e-3 * PRINCIPAL_DISTANCE)  # image mm -> ground mm
    return Fictitious(camera_sigma=LOOSE * sigma_mm / per_camera, point_sigma=LOOSE * sigma_mm * scale * 1e-3)


def _figures(result, net, check, noise_um, G=None, iterations=None):
    """Per-seed figures of one solution (module docstring for the definitions)."""
    errors = (result.points - net.points) * 100.0  # cm, (seeds, 25, 3)
    variance = np.diagonal(result.point_cofactor, axis1=-2, axis2=-1)[:, check] * 1e4  # a priori, cm^2
    out = {
        "sigma0_um": result.sigma0 * noise_um,
        "sigma0_fictitious_um": result.sigma0_with_fictitious * noise_um,
        "internal_apriori_cm": np.sqrt(variance.mean(axis=(1, 2))) * (1.0 if noise_um else 0.0),  # Q: a priori
        "external_cm": np.sqrt(np.mean(errors[:, check] ** 2, axis=(1, 2))),
        "external_3d_cm": np.mean(np.linalg.norm(errors[:, check], axis=-1), axis=1),
        "iterations": result.iterations if iterations is None else iterations,
        "converged": result.converged,
    }
    out["internal_cm"] = out["internal_apriori_cm"] * result.sigma0
    if G is not None:
        flat = errors.reshape(len(errors), -1)
        inner = flat - (G @ np.linalg.lstsq(G, flat.T, rcond=None)[0]).T  # S-transformation into the inner datum
        out["external_inner_cm"] = np.sqrt(np.mean(inner.reshape(errors.shape)[:, check] ** 2, axis=(1, 2)))
    return out


def _convergence(paper, G, index):
    """Measured and predicted rate of the paper's iteration, and the conditioning of the control datum."""
    rows = (3 * index[:, None] + np.arange(3)).ravel()
    share = scipy.linalg.eigh(G[rows].T @ G[rows], G.T @ G, eigvals_only=True)
    rate = 1.0 - share.min()
    steps = np.asarray(paper.history["step"])
    tail = steps[-21:]
    with np.errstate(divide="ignore", invalid="ignore"):
        ratios = np.exp(np.nanmean(np.log(tail[1:] / tail[:-1]), axis=0))
    return {
        "rate_measured": float(np.nanmedian(ratios)) if np.isfinite(ratios).any() else float("nan"),
        "rate_window": len(tail) - 1,
        "rate_predicted": float(rate),
        "iterations_needed": float(np.log(1e-6) / np.log(rate)),
        "control_share_min": float(share.min()),
        "control_share_uniform": len(index) / _N,
    }


@functools.lru_cache(maxsize=1)
def _five_point_summary():
    """The search over all five-point control choices, for the summary (the geometry is fixed: cached)."""
    subsets, rms, free_rms = _five_point_search(freenet(), PAPER["noise_um"] * 1e-3)
    best = int(np.argmin(rms))
    return {"best": subsets[best].tolist(), "best_cm": float(rms[best]), "median_cm": float(np.median(rms)),
            "case_A_cm": float(rms[np.flatnonzero((subsets == CONTROL["A"]).all(axis=1))[0]]),
            "free_cm": free_rms, "choices": len(subsets)}


def _five_point_search(net, sigma_mm):
    """Every choice of 5 control points: the particular solution's internal error of the check points.

    With 15 coordinates for 15 datum parameters the control datum is minimal,
    so its covariance is the S-transformation of the free network's:
    ``x_new = x - G G_c^-1 x_c``. Returns (subsets (53130, 5), RMS a priori
    standard deviation (cm) of the check points' coordinates, inf where the
    five points do not fix the datum) and the free network's figure.
    """
    L = net.dlt(True)
    obs = net.observations(net.image_points(True, 0.0), sigma_mm)
    free = solve(DLTCameras(), L, net.points, obs, datum=datum.projective(),
                 options=Options(max_iterations=1, full_point_covariance=True))
    Q = free.point_cofactor_full * 1e4  # cm^2
    G = datum.projective_vectors(L, net.points)[1].reshape(3 * _N, 15)
    subsets = np.array(list(itertools.combinations(range(_N), 5)))
    rows = (3 * subsets[:, :, None] + np.arange(3)).reshape(len(subsets), 15)
    Gc = G[rows]
    sv = np.linalg.svd(Gc, compute_uv=False)
    ok = sv[:, -1] > 1e-10 * sv[:, 0]
    M = G @ np.linalg.inv(np.where(ok[:, None, None], Gc, np.eye(15)))  # (S, 75, 15)
    Qc = np.swapaxes(Q[:, rows], 0, 1)  # (S, 75, 15)
    Qcc = Q[rows[:, :, None], rows[:, None, :]]
    var = np.diagonal(Q)[None] - 2.0 * np.sum(M * Qc, axis=-1) + np.sum((M @ Qcc) * M, axis=-1)
    check = np.ones_like(var, dtype=bool)
    check[np.arange(len(subsets))[:, None], rows] = False
    rms = np.where(ok, np.sqrt(np.abs(np.where(check, var, 0.0).sum(axis=1)) / (3 * (_N - 5))), np.inf)
    free_rms = float(np.sqrt(np.mean(np.diagonal(Q))))
    return subsets, rms, free_rms


def rank_defect(model, cameras, points, observations):
    """Numerical rank defect of the equilibrated normal matrix of the network without control."""
    A, _, p = design_matrix(model, cameras, points, observations)
    N = A.T @ (A * p[:, None])
    d = 1.0 / np.sqrt(np.diagonal(N))
    sv = np.linalg.svd(N * d[:, None] * d[None, :], compute_uv=False)
    return int(np.sum(sv <= 1e-10 * sv[0]))
