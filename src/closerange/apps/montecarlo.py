"""Monte Carlo precision analysis of a project: empirical against predicted standard deviations.

:func:`montecarlo` simulates a project many times over and solves every
simulation the way ``closerange adjust`` does, from scratch: orientation
without approximate values (:func:`closerange.pipeline.orient_network`), the
metric bundle and data snooping (:func:`closerange.pipeline.adjust_project`).

* **The truth.** By default the project's own adjusted solution (images,
  interior orientation, points); or a simulation's known truth ``(R,
  centers, points)``. It defines exact image coordinates for every measured
  image point: the collinearity projection (Lu Jue eq. 1) with the truth's
  cameras, and, for a camera with Brown distortion, the measured point whose
  correction (DESIGN.md, the photogrammetric "backward" model) gives that
  projection (:func:`brown_inverse`). Control and check points get the
  truth's coordinates.
* **A trial** ``k`` draws, from ``numpy.random.default_rng((seed, k))`` and in
  this order: normal errors of every image coordinate with the project's
  own standard deviations; with ``gross_errors``, that many distinct image
  points, in each one coordinate (x or y) and a sign, and adds ``gross_size``
  times that coordinate's standard deviation; with ``control_noise``, normal
  errors of the control coordinates with their standard deviations. Trial
  ``k`` depends on ``(seed, k)`` and the project only, so the results do not
  depend on how the trials are split over workers (bit-identical; BLAS is
  limited to one thread while trials run, in this process and in every
  worker).
* **The prediction** is the a priori covariance (sigma0 = 1) from the normal
  equations at the truth: the cofactors of
  :func:`closerange.pipeline.adjust_project` run on the exact image
  coordinates (same datum, weights and self-calibration as every trial),
  whose solution is the truth itself. Chosen over the cofactor of the
  project's own adjustment because that one is linearised at one noisy
  solution, while the trials scatter around the truth; the extra
  adjustment costs about one trial and also checks that the truth and the
  project fit (its solution must be the truth).
* **Reported**: per point and per orientation parameter (centre, angles in
  the project's output convention and unit) the empirical standard
  deviation, the RMS over the converged trials of estimate - truth, the
  predicted one, their ratio, and the mean error; the share of trials that
  converged with every image and point; with gross errors the detection
  rate of data snooping (the corrupted image point rejected) and its false
  alarms per trial (good image points rejected; the project's family-wise
  ``alpha``, Sidak).

Bad plans are refused before any trial runs (:class:`InputError` naming
them): points measured in fewer than 2 images, images measuring fewer points
than an orientation needs (:data:`closerange.pipeline.MIN_CONTROL_RESECTION`
control points for a resection, else
:data:`closerange.pipeline.MIN_TIE_RESECTION` points), then images that the
project's or the truth's adjustment could not orient (with the reason) and
points it left out.

Parallel runs (the optional extra ``closerange[dask]``, through
:func:`closerange.parallel.run_chunks`): ``workers=N`` starts a
``dask.distributed.LocalCluster`` of N single-threaded worker processes on
the loopback interface for the run; ``scheduler="tcp://host:port"`` uses an
existing cluster. The trials go in chunks (one task per chunk, not per
trial; at most :data:`MAX_CHUNK`, about four chunks per worker), the plan is
shipped to every worker once; the workers import closerange before the clock
of the trials starts (that is start-up, ``MonteCarlo.startup_s``). The workers start
processes by ``spawn``: a script that calls :func:`montecarlo` with workers
needs the ``if __name__ == "__main__":`` guard.
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np

from ..bundle.metric import brown_inverse
from ..bundle.stats import ALPHA
from ..exceptions import CloserangeError, InputError
from ..parallel import run_chunks

__all__ = ["MonteCarlo", "montecarlo", "brown_inverse", "exact_image_points", "point_ids"]

#: most trials in one task of a cluster (smaller chunks: finer progress, more scheduling)
MAX_CHUNK = 25


# --------------------------------------------------------------------------
# exact measurements from a truth
# --------------------------------------------------------------------------
def exact_image_points(project, R, centers, points, cameras=None):
    """Exact measured image coordinates of every measurement of ``project`` from a truth.

    Parameters
    ----------
    project : closerange.io.project.Project
    R : array_like, shape (m, 3, 3)
        Image -> object rotations of ``project.images`` (in that order).
    centers : array_like, shape (m, 3)
    points : array_like, shape (n, 3)
        The points in the order of :func:`point_ids` (the object-point
        table, then points that only the image-point table names).
    cameras : dict, optional
        ``{camera name: 10 interior orientation parameters}``; default the
        project's cameras.

    Returns
    -------
    ndarray, shape (k, 2)
        mm, one row per row of ``project.image_points``: the measured point
        whose Brown correction is the collinearity projection (eq. 1).

    Raises
    ------
    InputError
        A point behind an image (naming both), wrong shapes.

    Examples
    --------
    >>> from closerange.simulate.house import house
    >>> h = house()
    >>> xy = exact_image_points(h.project(), h.R, h.centers, h.points)
    >>> bool(np.abs(xy.reshape(4, 25, 2) - h.image_points(noise_mm=0.0)).max() < 1e-12)
    True
    """
    from ..bundle.metric import camera_vector

    table = project.image_points
    image_names = [image.name for image in project.images]
    ids = point_ids(project)
    m, n = len(image_names), len(ids)
    R, centers, points = (_shaped(a, name, shape) for a, name, shape in (
        (R, "truth R", (m, 3, 3)), (centers, "truth centers", (m, 3)), (points, "truth points", (n, 3))))
    if cameras is None:
        cameras = {spec.name: camera_vector(spec.camera) for spec in project.cameras}
    image_index = {name: j for j, name in enumerate(image_names)}
    point_index = {p: i for i, p in enumerate(ids)}
    j = np.array([image_index[str(i)] for i in table.image], dtype=np.int64)
    i = np.array([point_index[str(p)] for p in table.point], dtype=np.int64)
    camera = np.array([cameras[image.camera] for image in project.images], dtype=float).reshape(m, 10)[j]
    u = np.einsum("kji,kj->ki", R[j], points[i] - centers[j])
    behind = ~(u[:, 2] < 0)
    if behind.any():
        o = int(np.flatnonzero(behind)[0])
        raise InputError(f"project {project.name}: in the truth, point {table.point[o]} lies behind image "
                         f"{table.image[o]}")
    projected = -camera[:, :1] * u[:, :2] / u[:, 2:]
    return camera[:, 1:3] + brown_inverse(projected, camera)


def point_ids(project):
    """The project's point ids in the order of :func:`closerange.pipeline.adjust_project`: the object-point
    table's, then those only the image-point table names."""
    return tuple(dict.fromkeys([str(p) for p in project.object_points.point]
                               + [str(p) for p in project.image_points.point]))


def _shaped(value, name, shape):
    a = np.asarray(value, dtype=float)
    if a.shape != shape or not np.isfinite(a).all():
        raise InputError(f"{name} must be finite numbers of shape {shape}, got shape {a.shape}")
    return a


# --------------------------------------------------------------------------
# the plan: what every trial needs, shipped once to every worker
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class _Plan:
    """The exact project and how trials perturb it (see the module docstring)."""

    project: object          # exact measurements, control and check points at the truth, no approximations
    seed: int
    gross_errors: int
    gross_size: float
    control: np.ndarray      # rows of the object-point table that get control noise (none: no control noise)
    image_ids: tuple
    point_ids: tuple
    convention: str
    degrees: bool


@dataclass(frozen=True)
class _Trial:
    k: int
    centers: np.ndarray      # (m, 3), NaN for a failed trial
    angles: np.ndarray       # (m, 3), output unit
    points: np.ndarray       # (n, 3)
    converged: bool
    detected: int            # corrupted image points rejected by data snooping
    false_alarms: int        # good image points rejected
    reason: str | None


def _trial(plan, k):
    """Simulate and solve trial ``k`` (module docstring)."""
    from ..pipeline import adjust_project
    from ..rotation import to_angles

    project = plan.project
    table, objects = project.image_points, project.object_points
    rng = np.random.default_rng((plan.seed, k))
    xy = table.xy + rng.normal(size=table.xy.shape) * table.sigma
    corrupted = rng.choice(len(xy), plan.gross_errors, replace=False)
    coordinate = rng.integers(0, 2, plan.gross_errors)
    sign = rng.choice([-1.0, 1.0], plan.gross_errors)
    xy[corrupted, coordinate] += sign * plan.gross_size * table.sigma[corrupted, coordinate]
    XYZ = objects.XYZ.copy()
    XYZ[plan.control] += rng.normal(size=(len(plan.control), 3)) * objects.sigma[plan.control]
    trial = dataclasses.replace(project, image_points=dataclasses.replace(table, xy=xy),
                                object_points=dataclasses.replace(objects, XYZ=XYZ))
    m, n = len(plan.image_ids), len(plan.point_ids)

    def failed(reason):
        return _Trial(k, np.full((m, 3), np.nan), np.full((m, 3), np.nan), np.full((n, 3), np.nan), False, 0, 0,
                      reason)

    try:
        result = adjust_project(trial)
    except CloserangeError as error:
        return failed(str(error))
    if result.images != plan.image_ids:
        missing = [f"{f['image']} ({f['reason']})" for f in result.orientation.failed]
        return failed(f"image(s) not oriented: {'; '.join(missing)}")
    if result.points != plan.point_ids:
        left = sorted(set(plan.point_ids) - set(result.points))
        return failed(f"point(s) left out of the adjustment: {', '.join(left)}")
    bundle = result.bundle
    converged = bool(bundle.converged)
    rejected = {(f.image, f.point) for f in result.statistics().residuals.flagged}
    bad = {(str(table.image[o]), str(table.point[o])) for o in corrupted}
    return _Trial(k, np.asarray(bundle.centers, dtype=float),
                  to_angles(bundle.R, plan.convention, degrees=plan.degrees), np.asarray(bundle.points, dtype=float),
                  converged, len(rejected & bad), len(rejected - bad),
                  None if converged else f"the bundle did not converge ({bundle.termination})")


def _run_chunk(plan, trials):
    """The trials ``trials`` (a chunk): a list of :class:`_Trial`."""
    return [_trial(plan, int(k)) for k in trials]


# --------------------------------------------------------------------------
# the result
# --------------------------------------------------------------------------
@dataclass
class MonteCarlo:
    """Result of :func:`montecarlo`.

    Fields (``T`` trials, ``m`` images, ``n`` points; object units and the
    project's angle unit, ``degrees``)
    ------
    project, object_units, convention, degrees
        The project's name, object units, output angle convention and unit.
    image_ids : (m,) ; point_ids : (n,) ; roles : (n,)
        ``"control" | "check" | "tie"``.
    trials, seed, workers
        ``workers``: dask workers that ran the trials (None: serially in this process).
    truth_centers (m, 3), truth_angles (m, 3), truth_points (n, 3)
    predicted_image_std : (m, 6)
        A priori standard deviations of Xs, Ys, Zs and the three angles (the convention's order) at the truth.
    predicted_point_std : (n, 3)
        Of X, Y, Z (0 for fixed control points).
    centers (T, m, 3), angles (T, m, 3), points (T, n, 3)
        The estimates of every trial, NaN where it failed.
    converged : (T,) bool
        Trials that converged with every image oriented and every point adjusted.
    gross_errors, gross_size, control_noise
        The simulated errors (``gross_size`` in standard deviations).
    detected, false_alarms : (T,) int
        Corrupted image points rejected by data snooping, good ones rejected (0 in failed trials).
    alpha : float
        The family-wise significance of data snooping (the project's).
    failures : list of dict
        ``{"trial", "reason"}`` of every trial that did not converge.
    time_s, startup_s
        The wall time of the whole run, and of starting or connecting to the cluster within it.
    truth_result : closerange.pipeline.ProjectResult
        The adjustment of the exact measurements (the prediction's normal equations).
    """

    project: str
    object_units: str
    convention: str
    degrees: bool
    image_ids: tuple
    point_ids: tuple
    roles: tuple
    trials: int
    seed: int
    workers: int | None
    truth_centers: np.ndarray
    truth_angles: np.ndarray
    truth_points: np.ndarray
    predicted_image_std: np.ndarray
    predicted_point_std: np.ndarray
    centers: np.ndarray
    angles: np.ndarray
    points: np.ndarray
    converged: np.ndarray
    gross_errors: int
    gross_size: float
    control_noise: bool
    detected: np.ndarray
    false_alarms: np.ndarray
    alpha: float
    failures: list
    time_s: float
    startup_s: float
    truth_result: object = dataclasses.field(repr=False)

    def image_errors(self):
        """(T', m, 6) estimate - truth of the converged trials: centre, then angles wrapped to a half turn."""
        ok = self.converged
        half = 180.0 if self.degrees else np.pi
        angles = (self.angles[ok] - self.truth_angles + half) % (2 * half) - half
        return np.concatenate([self.centers[ok] - self.truth_centers, angles], axis=-1)

    def point_errors(self):
        """(T', n, 3) estimate - truth of the converged trials."""
        return self.points[self.converged] - self.truth_points

    @property
    def empirical_image_std(self):
        """(m, 6) RMS of :meth:`image_errors` (NaN without a converged trial)."""
        return _rms(self.image_errors())

    @property
    def empirical_point_std(self):
        """(n, 3) RMS of :meth:`point_errors`."""
        return _rms(self.point_errors())

    @property
    def image_ratio(self):
        """(m, 6) empirical / predicted (NaN where the prediction is 0)."""
        return _ratio(self.empirical_image_std, self.predicted_image_std)

    @property
    def point_ratio(self):
        """(n, 3) empirical / predicted (NaN for fixed coordinates)."""
        return _ratio(self.empirical_point_std, self.predicted_point_std)

    def statistics(self):
        """The Monte Carlo figures as a JSON-serialisable dict (the ``montecarlo`` schema of issue 6)."""
        from ..rotation import angle_names

        point_ratio, image_ratio = self.point_ratio, self.image_ratio
        check = np.array([r == "check" for r in self.roles], dtype=bool)
        mean_error = _mean(self.point_errors())
        ok = self.converged
        return {
            "kind": "montecarlo", "project": self.project, "object_units": self.object_units,
            "trials": int(self.trials), "seed": int(self.seed), "workers": self.workers,
            "converged": float(np.mean(ok)), "time_s": float(self.time_s),
            "angles": {"convention": self.convention, "unit": "deg" if self.degrees else "rad",
                       "names": list(angle_names(self.convention))},
            "noise": {"image": "the project's sigmas", "gross_errors": int(self.gross_errors),
                      "gross_size": float(self.gross_size), "control": bool(self.control_noise)},
            "points": [{"point": p, "role": r, "predicted_std": _list(self.predicted_point_std[i]),
                        "empirical_std": _list(self.empirical_point_std[i]), "ratio": _list(point_ratio[i]),
                        "mean_error": _list(mean_error[i])}
                       for i, (p, r) in enumerate(zip(self.point_ids, self.roles))],
            "images": [{"image": name, "predicted_std": _list(self.predicted_image_std[j]),
                        "empirical_std": _list(self.empirical_image_std[j]), "ratio": _list(image_ratio[j])}
                       for j, name in enumerate(self.image_ids)],
            "ratio_summary": {"check_points": _spread(point_ratio[check]), "points": _spread(point_ratio),
                              "images": _spread(image_ratio)},
            "snooping": None if not self.gross_errors else {
                "gross_errors": int(self.gross_errors * ok.sum()),
                "detected": float(self.detected[ok].sum() / max(1, self.gross_errors * ok.sum())),
                "false_alarms_per_trial": float(np.mean(self.false_alarms[ok])) if ok.any() else None},
            "failures": list(self.failures),
        }

    def summary(self):
        """A short report: the run, the ratios' spread, data snooping, the failures."""
        s = self.statistics()
        where = "serially in this process" if self.workers is None else f"on {self.workers} dask worker(s)"
        ok = int(self.converged.sum())
        unit = s["angles"]["unit"]
        lines = [
            f"Monte Carlo: project {self.project}, {self.trials} trials (seed {self.seed}), solved from scratch "
            f"{where}",
            f"  noise: image coordinates with the project's sigmas; {self.gross_errors} gross error(s) of "
            f"{self.gross_size:g} sigma per trial; control-point noise {'yes' if self.control_noise else 'no'}",
            f"  converged {ok} of {self.trials} ({s['converged']:.3f}); time {self.time_s:.2f} s "
            f"(cluster start-up {self.startup_s:.2f} s)",
            "  predicted: a priori (sigma0 = 1) at the truth (adjustment of the exact measurements); "
            "empirical: RMS of estimate - truth",
            f"  {'ratio empirical / predicted':32}{'count':>7}{'min':>8}{'max':>8}{'mean':>8}",
        ]
        counts = {"check_points": np.isfinite(self.point_ratio[[r == "check" for r in self.roles]]).sum(),
                  "points": np.isfinite(self.point_ratio).sum(), "images": np.isfinite(self.image_ratio).sum()}
        for key, label in (("check_points", "check-point coordinates"), ("points", "point coordinates"),
                           ("images", f"image centres and angles ({unit})")):
            r = s["ratio_summary"][key]
            values = "".join(f"{r[q]:8.3f}" for q in ("min", "max", "mean")) if r else f"{'-':>8}" * 3
            lines.append(f"    {label:30}{int(counts[key]):7d}{values}")
        if s["snooping"] is not None:
            sn = s["snooping"]
            detected = int(self.detected[self.converged].sum())
            lines.append(f"  data snooping (family-wise alpha {self.alpha:g}, Sidak): {detected} of "
                         f"{sn['gross_errors']} gross errors rejected ({sn['detected']:.3f}), "
                         f"{int(self.false_alarms[self.converged].sum())} good image points rejected "
                         f"({sn['false_alarms_per_trial']:.3g} per trial)")
        lines += [f"  trial {f['trial']}: {f['reason']}" for f in self.failures[:10]]
        if len(self.failures) > 10:
            lines.append(f"  ... and {len(self.failures) - 10} more failed trials")
        return "\n".join(lines)


def _mean(values):
    """Mean over the trials (first axis), NaN without any."""
    return np.mean(values, axis=0) if len(values) else np.full(values.shape[1:], np.nan)


def _rms(errors):
    return np.sqrt(_mean(errors**2))


def _ratio(empirical, predicted):
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(predicted > 0, empirical / predicted, np.nan)


def _list(values):
    """Floats, None for NaN (strict JSON)."""
    return [float(v) if np.isfinite(v) else None for v in np.ravel(values)]


def _spread(ratios):
    r = np.ravel(ratios)
    r = r[np.isfinite(r)]
    return {"min": float(r.min()), "max": float(r.max()), "mean": float(r.mean())} if r.size else None


# --------------------------------------------------------------------------
# the public function
# --------------------------------------------------------------------------
def montecarlo(project, trials, seed=0, workers=None, scheduler=None, gross_errors=0, gross_size=20.0,
               control_noise=False, progress=None, truth=None):
    """Monte Carlo of a project: each trial new noise, solved from scratch; empirical against predicted precision.

    See the module docstring for the truth, the draws, the prediction and
    what is reported.

    Parameters
    ----------
    project : closerange.io.project.Project
        Datum ``"control"`` or ``"minimal"`` (the trials are compared with
        the truth in the datum of the given coordinates).
    trials : int
        Number of trials (>= 1).
    seed : int
        Trial ``k`` draws from ``numpy.random.default_rng((seed, k))``.
    workers : int, optional
        Run on a dask ``LocalCluster`` of this many single-threaded worker
        processes on 127.0.0.1 (needs ``closerange[dask]``); default: serially
        in this process.
    scheduler : str, optional
        Address of an existing dask scheduler (``"tcp://host:port"``) to run on instead.
    gross_errors : int
        Gross errors per trial, each in one coordinate of a distinct random image point.
    gross_size : float
        Their size in standard deviations of the coordinate (default 20).
    control_noise : bool
        Also perturb the control coordinates with their standard deviations
        (the project's control points must have them).
    progress : callable, optional
        ``progress(done, total)`` after every finished trial (serial) or chunk of trials (dask).
    truth : (R, centers, points) or object with ``R``, ``centers``, ``points``, optional
        A simulation's truth: ``R`` (m, 3, 3) image -> object and ``centers``
        (m, 3) of ``project.images`` in order, ``points`` (n, 3) in the order
        of :func:`point_ids` (e.g. :func:`closerange.simulate.house.house` or a
        :class:`closerange.simulate.network.Network`); the interior
        orientation is the project's. Default: the project's own adjusted solution.

    Returns
    -------
    MonteCarlo

    Raises
    ------
    InputError
        Bad arguments; a bad plan (module docstring), naming the points and
        images, before any trial runs; dask not installed when asked for.

    References
    ----------
    Lu Jue, eq. 1 (collinearity) and section 4 (the house). W. Baarda (1968),
    data snooping. Z. Sidak (1967).

    Examples
    --------
    >>> from closerange.simulate.house import house
    >>> h = house()
    >>> mc = montecarlo(h.project(noise_mm=0.1), trials=4, truth=h)
    >>> mc.points.shape, float(mc.converged.mean())
    ((4, 25, 3), 1.0)
    >>> (1e3 * mc.predicted_point_std[mc.point_ids.index("1")]).round(2).tolist()  # check point 1, mm
    [29.98, 36.17, 47.12]
    """
    from ..bundle.metric import camera_from_vector, camera_vector
    from ..pipeline import adjust_project
    from ..rotation import angle_covariance, to_angles

    start = time.perf_counter()
    trials, seed, gross_errors, workers = _checked_arguments(project, trials, seed, workers, scheduler, gross_errors,
                                                             gross_size, control_noise)
    table, objects = project.image_points, project.object_points
    role = np.asarray(objects.role, dtype=str)
    control = np.flatnonzero(role == "control")
    _check_plan(project)
    ids = point_ids(project)
    cameras = {spec.name: camera_vector(spec.camera) for spec in project.cameras}
    if truth is None:
        first = adjust_project(project)
        _check_result(project, first)
        b = first.bundle
        truth = (b.R, b.centers, b.points)
        cameras.update({c.camera: [value.value for value in c.parameters.values()]
                        for c in first.statistics().cameras})
    R, centers, points = (truth.R, truth.centers, truth.points) if hasattr(truth, "points") else truth
    xy = exact_image_points(project, R, centers, points, cameras)
    index = {p: i for i, p in enumerate(ids)}
    given = np.asarray(points, dtype=float)[[index[str(p)] for p in objects.point]]
    exact = dataclasses.replace(
        project,
        cameras=tuple(dataclasses.replace(spec, camera=camera_from_vector(cameras[spec.name]))
                      for spec in project.cameras),
        images=tuple(dataclasses.replace(image, center=None, angles=None) for image in project.images),
        image_points=dataclasses.replace(table, xy=xy),
        object_points=dataclasses.replace(objects, XYZ=np.where((role == "tie")[:, None], np.nan, given)),
        warnings=())
    truth_result = adjust_project(exact)
    _check_result(project, truth_result)
    b = truth_result.bundle
    m = len(project.images)
    eo = 6 * np.arange(m)[:, None] + np.arange(6)
    eo_cofactor = b.cofactor[eo[:, :, None], eo[:, None, :]]
    angle_std = np.sqrt(np.diagonal(angle_covariance(np.asarray(R, dtype=float), eo_cofactor[:, 3:, 3:],
                                                     project.angle_convention), axis1=-2, axis2=-1))
    predicted_image = np.concatenate([np.sqrt(np.diagonal(eo_cofactor, axis1=-2, axis2=-1))[:, :3],
                                      np.degrees(angle_std) if project.degrees else angle_std], axis=-1)
    predicted_point = np.sqrt(np.clip(np.diagonal(b.adjustment.point_cofactor, axis1=-2, axis2=-1), 0, None))
    plan = _Plan(exact, seed, gross_errors, float(gross_size), control if control_noise else np.zeros(0, np.int64),
                 tuple(image.name for image in project.images), ids, project.angle_convention, bool(project.degrees))
    say = progress or (lambda done, total: None)
    serial = workers is None and scheduler is None
    size = 1 if serial else max(1, min(MAX_CHUNK, math.ceil(trials / (4 * (workers or 2)))))
    chunks = [range(k, min(k + size, trials)) for k in range(0, trials, size)]
    run = run_chunks(_run_chunk, plan, chunks, workers, scheduler,
                     progress=lambda done, total: say(min(trials, done * size), trials))
    records, used, startup = [r for chunk in run.results for r in chunk], run.workers, run.startup_s
    stack = {name: np.stack([getattr(r, name) for r in records]) for name in ("centers", "angles", "points")}
    converged = np.array([r.converged for r in records], dtype=bool)
    role_of = dict(zip((str(p) for p in objects.point), role))
    return MonteCarlo(
        project=project.name, object_units=project.object_units, convention=project.angle_convention,
        degrees=bool(project.degrees), image_ids=plan.image_ids, point_ids=ids,
        roles=tuple(str(role_of.get(p, "tie")) for p in ids), trials=trials, seed=seed, workers=used,
        truth_centers=np.asarray(centers, dtype=float),
        truth_angles=to_angles(np.asarray(R, dtype=float), project.angle_convention, degrees=bool(project.degrees)),
        truth_points=np.asarray(points, dtype=float), predicted_image_std=predicted_image,
        predicted_point_std=predicted_point, converged=converged, gross_errors=gross_errors,
        gross_size=float(gross_size), control_noise=bool(control_noise),
        detected=np.array([r.detected for r in records]), false_alarms=np.array([r.false_alarms for r in records]),
        alpha=float(project.adjustment.get("alpha", ALPHA)),
        failures=[{"trial": r.k, "reason": r.reason} for r in records if r.reason is not None],
        time_s=time.perf_counter() - start, startup_s=startup, truth_result=truth_result, **stack)


def _count(value, name, low):
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or value < low:
        raise InputError(f"{name} must be an integer >= {low}, got {value!r}")
    return int(value)


def _check_plan(project):
    """Points measured in fewer than 2 images, images measuring fewer points than an orientation needs (4
    control points for a resection, else 6 points): InputError naming them all."""
    from ..pipeline import MIN_CONTROL_RESECTION, MIN_TIE_RESECTION

    table = project.image_points
    image, point = np.asarray(table.image, dtype=str), np.asarray(table.point, dtype=str)
    rays = dict(zip(*np.unique(point, return_counts=True)))
    control = np.asarray(project.object_points.point, dtype=str)[np.asarray(project.object_points.role) == "control"]
    seen = dict(zip(*np.unique(image, return_counts=True)))
    seen_control = dict(zip(*np.unique(image[np.isin(point, control)], return_counts=True)))
    problems = []
    few = [p for p in point_ids(project) if rays.get(p, 0) < 2]
    if few:
        problems.append(f"point(s) {', '.join(few)} are measured in fewer than 2 images")
    blind = [f"{name} ({seen.get(name, 0)} points, {seen_control.get(name, 0)} control)"
             for name in (image.name for image in project.images)
             if seen.get(name, 0) < MIN_TIE_RESECTION and seen_control.get(name, 0) < MIN_CONTROL_RESECTION]
    if blind:
        problems.append(f"image(s) {', '.join(blind)} measure fewer points than an orientation needs "
                        f"({MIN_CONTROL_RESECTION} control points for a resection, else {MIN_TIE_RESECTION} points)")
    _refuse(project, problems)


def _checked_arguments(project, trials, seed, workers, scheduler, gross_errors, gross_size, control_noise):
    """The counts of :func:`montecarlo` checked (InputError naming the argument at fault)."""
    trials, seed, gross_errors = (_count(v, name, low) for v, name, low in (
        (trials, "trials", 1), (seed, "seed", 0), (gross_errors, "gross_errors", 0)))
    if workers is not None:
        workers = _count(workers, "workers", 1)
    if workers is not None and scheduler is not None:
        raise InputError("give workers (a local cluster) or scheduler (an existing one), not both")
    if scheduler is not None and not isinstance(scheduler, str):
        raise InputError(f"scheduler must be an address such as 'tcp://host:8786', got {scheduler!r}")
    if not (isinstance(gross_size, (int, float, np.number)) and np.isfinite(gross_size) and gross_size > 0):
        raise InputError(f"gross_size must be a positive number of standard deviations, got {gross_size!r}")
    if project.datum.kind not in ("control", "minimal"):
        raise InputError(f"project {project.name}: datum {project.datum.kind!r} gives coordinates in a frame of the "
                         "approximations, which differ from trial to trial; the Monte Carlo compares with the truth "
                         "in the frame of the control points: use datum 'control' or 'minimal'")
    objects = project.object_points
    if gross_errors > len(project.image_points.xy):
        raise InputError(f"gross_errors {gross_errors} exceeds the project's {len(project.image_points.xy)} image "
                         "points")
    control = np.flatnonzero(np.asarray(objects.role, dtype=str) == "control")
    if control_noise and not np.isfinite(objects.sigma[control]).all():
        fixed = [str(p) for p in objects.point[control][~np.isfinite(objects.sigma[control]).all(axis=1)]]
        raise InputError(f"control_noise needs standard deviations of the control points; project {project.name} "
                         f"fixes {', '.join(fixed)} (no sX, sY, sZ)")
    return trials, seed, gross_errors, workers


def _check_result(project, result):
    """Images the adjustment could not orient, points it left out: InputError."""
    s = result.statistics()
    problems = [f"image {f['image']} cannot be oriented: {f['reason']}" for f in s.failed_images]
    problems += list(s.warnings)
    _refuse(project, problems)


def _refuse(project, problems):
    if problems:
        raise InputError(f"project {project.name} is not a plan every trial can solve: " + "; ".join(problems))
