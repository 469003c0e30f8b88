"""Camera calibration from photographs of a board: ``closerange calibrate``.

:func:`calibrate` measures the target (:func:`closerange.apps.measure.measure`),
then adjusts the images with self-calibration of the chosen parameters and data
snooping, as ``closerange adjust`` does (:func:`closerange.pipeline.adjust_project`:
the board's points are fixed control, no approximate values are needed);
:func:`calibrate_project` does the same for a project measured elsewhere.

The parameters calibrated by default (:data:`DEFAULT_PARAMETERS`): ``f x0 y0
k1 k2 k3 p1 p2 b1``, nine, as many as OpenCV's default model determines
(``fx fy cx cy k1 k2 p1 p2 k3``; ``b1``, the affinity, is its ``fy / fx - 1``)
and the model of DBAT's camcal calibration (``cc px py as K1 K2 K3 P1 P2``),
with each distortion parameter's significance reported, as DBAT does
(:func:`significance`), and the insignificant ones named with the
``--parameters`` that leaves them out (:func:`not_significant`). Why: a
reprojection RMS is an in-sample figure, and a model with fewer parameters
fits the same detections less closely by what the extra parameters absorb of
the noise, ``sqrt((n - u) / (n - u - 2))`` for two more (n coordinates, u
unknowns): over 40 rendered sets (benchmarks/bench_calibrate.py, README) the
former default ``f x0 y0 k1 k2 p1 p2`` had an RMS 0.10 % above OpenCV's
default on the same detections (median; the count predicts 0.16 %; up to 0.8 %
where k3 happened to fit the detector's errors), and below it in 12 % of the
sets, while with the same parameters the two agree within 0.04 % (closerange
at the minimum of the same image-space cost: an independent minimiser from its
solution finds nothing lower). The nine reach OpenCV's RMS (median ratio
0.99994, 95 % of the sets below 1.0008, lower in 60 %; with 27 px of
distortion, where OpenCV's forward model departs from the lens, median 0.9978,
lower in 80 %). A parameter that the images show to be zero costs precision
of its correlated partners (k2 with k3: -0.98), not honesty: the predicted
standard deviations match the Monte Carlo scatter either way. The two models
are not nested (closerange corrects the measured point, OpenCV distorts the
projected one), so neither is always the lower.

What comes out (:func:`write_calibration`):

* ``camera.json``: ``units`` "mm", ``f``, ``x0``, ``y0`` (mm, ``x = col * ps``,
  ``y = -row * ps`` as pixel projects convert), ``k1 ... b2`` (closerange's
  photogrammetric Brown correction, DESIGN.md), ``std`` with the same keys
  (null: not calibrated), ``correlations`` of the calibrated ones, ``rms_px``
  (the reprojection RMS, pixels, OpenCV's definition: the root of the mean
  squared distance between each detected point and the projection of its
  board point through the adjusted camera, distortion applied forward by
  inverting the correction, :func:`closerange.bundle.metric.brown_inverse`,
  over the observations data snooping kept), ``rms_all_px`` (the same over
  every detection of the points still adjusted), ``rejected`` (the detections data snooping
  rejected, with those of the points it removed), ``sigma0``, ``pixel_size``, ``width``,
  ``height``, ``significance`` (per distortion parameter DBAT's ``p`` and
  whether it passes), ``not_significant`` and ``without_not_significant``
  (the ``--parameters`` without them), ``not_determined``: sentences naming
  the parameters the images do not determine, and ``correlated``: the pairs
  correlated beyond :data:`CORRELATION_LIMIT`;
* ``opencv.json``: the camera matrix and ``dist_coeffs`` ``(k1, k2, p1, p2,
  k3)`` for ``cv2.undistort`` and friends (OpenCV's pixel origin: the centre
  of the first pixel, half a pixel from closerange's), with ``fit_rms_px``:
  OpenCV's forward model fitted to the Brown correction
  (:func:`closerange.io.colmap.forward_distortion`), the RMS of that fit over
  the image;
* ``colmap/cameras.txt`` (with empty images.txt, points3D.txt): the camera as
  COLMAP's OPENCV model (no k3: fitted with k1 k2 p1 p2,
  :func:`closerange.io.colmap.camera_from_closerange`);
* the result files of ``closerange adjust`` (``result.json``, the CSV files,
  ``report.html``) and the measured project in ``project/``.

Neither export holds the shear ``b2``: with b2 calibrated, ``camera.json``
says so (``export``) and neither is written.

Not determined (:func:`not_determined`): a parameter correlated beyond
:data:`UNDETERMINED_LIMIT` with another calibrated one, and ``f`` correlated
so with an image's distance from the board (its perspective centre along its
viewing direction): a planar board seen only frontally leaves ``f`` and the
distance one unknown (Zhang's degenerate case: parallel board planes); tilted
views separate them. Pairs correlated beyond :data:`CORRELATION_LIMIT` are
named too (``correlated``): determined, but each absorbs part of the
other's error.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..exceptions import InputError

__all__ = ["DEFAULT_PARAMETERS", "CORRELATION_LIMIT", "UNDETERMINED_LIMIT", "SIGNIFICANCE_ALPHA", "CALIBRATION_FILES",
           "Calibration", "calibrate", "calibrate_project", "not_determined", "significance", "not_significant",
           "reprojection_errors", "check_calibration_folder", "write_calibration"]

#: the interior orientation calibrated by default
DEFAULT_PARAMETERS = ("f", "x0", "y0", "k1", "k2", "k3", "p1", "p2", "b1")
#: |correlation| beyond which two parameters are reported as not determined apart
CORRELATION_LIMIT = 0.95
#: |correlation| beyond which two parameters are reported as not determined apart (measured: f with an image's
#: distance 0.9996-0.9998 for boards within 10 degrees of frontal, 0.997 for OpenCV's calib1 views tilted 29-55
#: degrees, 0.98 for the rendered views tilted 13-41 degrees)
UNDETERMINED_LIMIT = 0.999
#: OpenCV's dist_coeffs, in its order
OPENCV_TERMS = ("k1", "k2", "p1", "p2", "k3")
#: DBAT's level of its significance test of the distortion parameters (:func:`significance`): p >= 0.95
SIGNIFICANCE_ALPHA = 0.05
#: the images of a calibration: 3 at least (Zhang: a plane's views fix 2 conditions each on the 5 intrinsics)
MIN_IMAGES = 3


def significance(values, cov, free):
    """DBAT's significance test of the distortion parameters (Börlin & Grussenmeyer 2014): each of ``k1 k2 k3
    b1 b2`` alone, ``p1 p2`` together, against zero: ``p = F_chi2(x^T C^-1 x; dof)`` with ``C`` the a-posteriori
    covariance; significant when ``p >= 1 -`` :data:`SIGNIFICANCE_ALPHA`. ``values`` (10,), ``cov`` (10, 10),
    ``free`` (10,) bool in the order of :data:`closerange.bundle.metric.CAMERA_PARAMETERS`. Returns ``{name:
    {"p": float, "dof": int, "significant": bool}}`` for the free distortion parameters.

    Examples
    --------
    >>> s = significance(np.r_[4, 0, 0, 3e-3, 1e-5, 0, 0, 0, 0, 0], np.diag(np.r_[1, 1, 1, 1e-8, 1e-10, 1, 1, 1, 1, 1]),
    ...                  np.r_[[True] * 5, [False] * 5])
    >>> {k: (round(v["p"], 4), v["significant"]) for k, v in s.items()}
    {'k1': (1.0, True), 'k2': (0.6827, False)}
    """
    import scipy.stats

    from ..bundle.metric import CAMERA_PARAMETERS

    index = {p: q for q, p in enumerate(CAMERA_PARAMETERS)}
    groups = [("k1",), ("k2",), ("k3",), ("p1", "p2"), ("b1",), ("b2",)]
    out = {}
    for group in groups:
        q = [index[p] for p in group if free[index[p]]]
        if not q:
            continue
        x = np.asarray(values, dtype=float)[q]
        with np.errstate(all="ignore"):
            statistic = float(x @ np.linalg.solve(np.asarray(cov, dtype=float)[np.ix_(q, q)], x))
        p = float(scipy.stats.chi2.cdf(statistic, len(q))) if np.isfinite(statistic) else float("nan")
        for k in q:
            out[CAMERA_PARAMETERS[k]] = {"p": p, "dof": len(q), "significant": bool(p >= 1 - SIGNIFICANCE_ALPHA)}
    return out


def not_significant(tests):
    """What :func:`significance`'s ``tests`` find not significant: ``(names, sentences)``; the highest calibrated
    radial term when it fails (a lower one is tested again without it: k2 and k3 correlate by -0.98 typically),
    p1 and p2 when they fail together, b1 and b2 each."""
    radial = [p for p in ("k3", "k2", "k1") if p in tests][:1]
    failed = [p for p in radial + ["p1", "b1", "b2"] if p in tests and not tests[p]["significant"]]
    failed += ["p2"] if "p1" in failed else []
    return failed, [f"{'p1 and p2' if p == 'p1' else p} (p = {tests[p]['p']:.2f} < {1 - SIGNIFICANCE_ALPHA:g}): the "
                    "images do not show it apart from zero" for p in failed if p != "p2"]


def reprojection_errors(result):
    """Pixel misfits of every measurement of the oriented images, image space: measured minus the board point
    projected through the adjusted camera with the distortion applied forward (the measured point whose Brown
    correction is the collinearity projection), in column and row pixels.

    ``result`` a :class:`closerange.pipeline.ProjectResult` of a one-camera pixel project. Returns ``(errors
    (k, 2), kept (k,) bool)``, ``kept`` False for the observations data snooping rejected.
    """
    from ..bundle.metric import brown_inverse

    b, table, obs = result.bundle, result.project.image_points, result.statistics().observations
    image = {n: i for i, n in enumerate(result.images)}
    point = {p: i for i, p in enumerate(result.points) if np.isfinite(b.points[i]).all()}  # NaN: left out
    rows = np.array([n in image and p in point for n, p in zip(table.image, table.point)], dtype=bool)
    j = np.array([image[n] for n in table.image[rows]], dtype=np.int64)
    i = np.array([point[p] for p in table.point[rows]], dtype=np.int64)
    cam = np.broadcast_to(b.cameras[0], (len(j), 10))  # one camera (calibrate_project)
    u = np.einsum("kji,kj->ki", b.R[j], b.points[i] - b.centers[j])
    measured = cam[:, 1:3] + brown_inverse(-cam[:, :1] * u[:, :2] / u[:, 2:], cam)
    ps = result.project.cameras[0].pixel_size
    kept = set(zip(obs.image, obs.point))
    return ((table.xy[rows] - measured) * (1 / ps, -1 / ps),
            np.array([(n, p) in kept for n, p in zip(table.image[rows], table.point[rows])], dtype=bool))


def _board_tilts(result):
    """Degrees between each image's viewing direction and the normal of a planar board lying in Z = 0 (None when
    the control points are not all in that plane)."""
    objects = result.project.object_points
    control = objects.XYZ[objects.role == "control"]
    if not len(control) or np.abs(control[:, 2]).max() > 1e-9 * max(1.0, np.abs(control).max()):
        return None
    view = np.einsum("mij,j->mi", result.bundle.R, [0.0, 0.0, -1.0])
    return np.degrees(np.arccos(np.clip(np.abs(view[:, 2]), 0.0, 1.0)))


def not_determined(result, j=0):
    """What the images do not determine in camera ``j`` (module docstring), from the adjustment's covariance:
    ``(not_determined, correlated)``, two lists of sentences: parameters correlated beyond
    :data:`UNDETERMINED_LIMIT` with another one or (``f``) with an image's distance from the board, and pairs
    of interior orientation parameters correlated beyond :data:`CORRELATION_LIMIT`."""
    from ..bundle.metric import CAMERA_PARAMETERS
    from ..bundle.stats import correlations

    b = result.bundle
    free = np.flatnonzero(b.free[j])
    undetermined, correlated = [], []
    if len(free) > 1:
        r = correlations(b.camera_cov[j][np.ix_(free, free)])
        for p, q in zip(*np.triu_indices(len(free), 1)):
            pair = f"{CAMERA_PARAMETERS[free[p]]} and {CAMERA_PARAMETERS[free[q]]}"
            if abs(r[p, q]) > UNDETERMINED_LIMIT:
                undetermined.append(f"{pair} are not determined apart (correlation {r[p, q]:+.4f})")
            elif abs(r[p, q]) > CORRELATION_LIMIT:
                correlated.append(f"{pair} are correlated {r[p, q]:+.3f}: each absorbs part of the other's error "
                                  "(their standard deviations say how much)")
    if b.free[j][0]:
        fi = list(b.parameter_names).index(f"f[{j}]")  # MetricModel's names of the outer unknowns
        cov = b.cov
        view = np.einsum("mij,j->mi", b.R, [0.0, 0.0, -1.0])                 # (m, 3) viewing directions
        rows = 6 * np.arange(len(view))[:, None] + np.arange(3)              # the centre's columns of each image
        c_fd = np.einsum("mi,mi->m", cov[fi][rows], view)
        var_d = np.einsum("mi,mij,mj->m", view, cov[rows[:, :, None], rows[:, None, :]], view)
        with np.errstate(all="ignore"):
            r = c_fd / np.sqrt(var_d * cov[fi, fi])
        if np.isfinite(r).any() and np.nanmax(np.abs(r)) > UNDETERMINED_LIMIT:
            worst = int(np.nanargmax(np.abs(r)))
            tilts = _board_tilts(result)
            tilt = "" if tilts is None else f"; the views are at most {tilts.max():.0f} degrees off the board's normal"
            undetermined.append(f"f is not determined apart from the distance to the board (correlation "
                                f"{r[worst]:+.4f} with image {result.images[worst]}'s{tilt}): tilt the views, 30 "
                                "degrees or more in different directions")
    return undetermined, correlated


@dataclass
class Calibration:
    """Result of :func:`calibrate`: ``measurement`` (None for :func:`calibrate_project`), ``result`` (the
    :class:`closerange.pipeline.ProjectResult`), ``camera`` (``camera.json``'s content), ``opencv`` and
    ``colmap`` (the exports with their fit), ``reprojection_px`` (k, 2) of every detection, ``kept`` (k,) those
    data snooping kept, ``rms_px`` over these."""

    measurement: object
    result: object
    camera: dict
    opencv: dict
    colmap: object
    colmap_fit_px: float
    reprojection_px: np.ndarray
    kept: np.ndarray
    rms_px: float

    @property
    def status(self):
        return self.result.status

    def summary(self):
        c = self.camera
        lines = ([self.measurement.summary(), ""] if self.measurement is not None else []) + [
            self.result.summary(), "",
            f"closerange calibrate: {len(self.result.images)} images, sigma0 {c['sigma0']:.4g}, reprojection RMS "
            f"{self.rms_px:.4g} px (OpenCV's definition; {c['rms_all_px']:.4g} px over all {len(self.kept)} "
            f"detections of the adjusted points; {c['rejected']} rejected by data snooping, with those of points it "
            "removed)",
            "camera (mm; x = col * ps, y = -row * ps; Brown's backward correction; p: DBAT's significance test)"]
        for name in ("f", "x0", "y0", "k1", "k2", "k3", "p1", "p2", "b1", "b2"):
            std, test = c["std"][name], c["significance"].get(name)
            if std is not None or c[name]:
                lines.append(f"  {name:3s} {c[name]: .10g}" + (f"  +- {std:.3g}" if std is not None else "  (fixed)") +
                             (f"  p = {test['p']:.2f}" + ("" if test["dof"] == 1 else " (p1 p2 together)")
                              if test else ""))
        lines += [f"not determined: {s}" for s in c["not_determined"]]
        lines += [f"note: {s}" for s in c["correlated"]]
        lines += [f"not significant: {s}" for s in c["not_significant"]]
        if c["not_significant"]:
            lines.append(f"  without them: --parameters {c['without_not_significant']} (then test again; the other "
                         "parameters' standard deviations shrink, the reprojection RMS grows by what these fitted)")
        if self.opencv is None:
            return "\n".join(lines + [c.get("export", "no OpenCV or COLMAP camera written: the image size is unknown")])
        lines.append(f"OpenCV camera matrix fx {self.opencv['camera_matrix'][0][0]:.6g} fy "
                     f"{self.opencv['camera_matrix'][1][1]:.6g} cx {self.opencv['camera_matrix'][0][2]:.6g} cy "
                     f"{self.opencv['camera_matrix'][1][2]:.6g}, dist_coeffs "
                     f"{' '.join(f'{v:.6g}' for v in self.opencv['dist_coeffs'])} (model fit "
                     f"{self.opencv['fit_rms_px']:.2g} px RMS)")
        return "\n".join(lines)


def calibrate_project(project, parameters=DEFAULT_PARAMETERS, progress=None, measurement=None):
    """Self-calibrate ``parameters`` of a one-camera pixel project (its board's points as control) and derive
    the exports (module docstring). Returns a :class:`Calibration`."""
    import dataclasses

    from ..bundle.metric import CAMERA_PARAMETERS
    from ..io.colmap import camera_from_closerange, forward_distortion
    from ..pipeline import adjust_project

    bad = [p for p in parameters if p not in CAMERA_PARAMETERS]
    if bad:
        raise InputError(f"--parameters names {', '.join(bad)}, not among {' '.join(CAMERA_PARAMETERS)}")
    if len(project.cameras) != 1 or project.cameras[0].units != "pixels":
        raise InputError(f"project {project.name}: calibration needs exactly one camera in pixels")
    if len(project.images) < MIN_IMAGES:
        raise InputError(f"project {project.name}: {len(project.images)} images with target points, a calibration "
                         f"needs {MIN_IMAGES} at least (and views tilted in different directions)")
    spec = dataclasses.replace(project.cameras[0], calibrate=tuple(parameters))
    project = dataclasses.replace(project, cameras=(spec,), adjustment={"residuals": "image", **project.adjustment})
    result = adjust_project(project, progress=progress)
    b = result.bundle
    figures = result.statistics().to_dict()
    ps = spec.pixel_size
    width, height = (int(round(v / ps)) for v in spec.format) if spec.format else (None, None)
    values = b.cameras[0]
    std = np.sqrt(np.clip(np.diagonal(b.camera_cov[0]), 0, None))
    errors, kept = reprojection_errors(result)
    detected = result.project.image_points.xy / (ps, -ps)
    area = [float(v) for v in np.r_[detected.min(axis=0), detected.max(axis=0)]]
    undetermined, correlated = not_determined(result)
    tests = significance(values, b.camera_cov[0], b.free[0])
    insignificant = not_significant(tests)
    rms = float(np.sqrt(np.mean(np.sum(errors[kept] ** 2, axis=1))))
    camera_json = {"units": "mm", **{p: float(v) for p, v in zip(CAMERA_PARAMETERS, values)},
                   "std": {p: float(std[q]) if b.free[0, q] else None for q, p in enumerate(CAMERA_PARAMETERS)},
                   "rms_px": rms, "rms_all_px": float(np.sqrt(np.mean(np.sum(errors ** 2, axis=1)))),
                   "rejected": int(len(result.project.image_points.image) - kept.sum()), "sigma0": float(b.sigma0), "redundancy": int(b.redundancy),
                   "pixel_size": float(ps), "width": width, "height": height, "calibrated_area": area,
                   "pixel_origin": "the image's upper-left corner: the first pixel's centre is column 0.5, row 0.5",
                   "model": "closerange photogrammetric Brown correction (DESIGN.md): the measured point is corrected",
                   "correlations": figures["cameras"][0]["correlations"],
                   "pixels": figures["cameras"][0]["pixels"],
                   "not_determined": undetermined, "correlated": correlated, "significance": tests,
                   "not_significant": insignificant[1],
                   "without_not_significant": ",".join(p for p in parameters if p not in insignificant[0]),
                   "images": list(result.images),
                   "status": result.status}
    opencv, colmap, fit = None, None, float("nan")
    try:
        colmap, fit = camera_from_closerange(b.camera(0), "OPENCV", width, height, ps, area=area) if width else \
            (None, fit)
    except InputError as error:  # the shear b2: neither OpenCV's calibration model nor COLMAP's has it
        camera_json["export"] = f"no OpenCV or COLMAP camera written: {error}"
    if colmap is not None:
        (fx, fy, cx, cy), c, opencv_fit = forward_distortion(b.camera(0), OPENCV_TERMS, width, height, ps, area)
        opencv = {"image_size": [width, height],
                  "camera_matrix": [[fx, 0.0, cx - 0.5], [0.0, fy, cy - 0.5], [0.0, 0.0, 1.0]],
                  "dist_coeffs": [c[t] for t in OPENCV_TERMS], "fit_rms_px": opencv_fit,
                  "note": "OpenCV's pixel origin is the centre of the first pixel (closerange's: its corner); "
                          "fit_rms_px: the forward model fitted to closerange's Brown correction over the calibrated "
                          "area (the detections' bounding box: the calibration says nothing beyond it)"}
    return Calibration(measurement, result, camera_json, opencv, colmap, fit, errors, kept, rms)


def calibrate(paths, target, pixel_size=None, focal=None, parameters=DEFAULT_PARAMETERS, snooping=True,
              weights="equal", progress=None, measured=None):
    """Measure ``target`` in the images, then self-calibrate (module docstring).

    Parameters
    ----------
    paths : sequence of image paths
    target : str or closerange.apps.measure.Target
    pixel_size, focal : float, optional
        Nominal values, mm, where the images carry no EXIF.
    parameters : sequence of str
        The interior orientation to calibrate (:data:`closerange.bundle.metric.CAMERA_PARAMETERS`).
    snooping : bool
        Data snooping of the detections (Baarda's w-test, family-wise 5 %).
    weights : {"equal", "detector"}
        The detections' standard deviations (:meth:`closerange.apps.measure.Measurement.project`): "equal"
        (default) the median of the detector's for every point, "detector" each its own. Measured over 40
        rendered sets with the default nine (README): the same precision, honest either way (RMS error /
        predicted sd 0.96-1.08 and 0.97-1.15), and a 0.45 % higher reprojection RMS (median) with the
        detector's, which minimise the weighted residuals, not the RMS.
    progress : callable, optional
        ``progress(step)`` with each step of the adjustment.
    measured : callable, optional
        ``measured(done, total)`` after each image is measured.

    Returns
    -------
    Calibration
    """
    import dataclasses

    from .measure import measure

    measurement = measure(paths, target, pixel_size, focal, progress=measured)
    project = measurement.project(parameters, name="calibration", weights=weights)
    if not snooping:
        project = dataclasses.replace(project, adjustment={**project.adjustment, "snooping": False})
    return calibrate_project(project, parameters, progress, measurement)


#: what a calibration folder holds besides the result files of closerange adjust
CALIBRATION_FILES = ("camera.json", "opencv.json", "colmap", "project")


def check_calibration_folder(folder, inputs=()):
    """InputError unless ``folder`` may be replaced by a calibration (``closerange.report.results.check_output_folder``:
    new, or holding only what a calibration writes, and none of ``inputs``, the photographs)."""
    from ..report.results import RESULT_FILES, check_output_folder

    check_output_folder(folder, inputs, RESULT_FILES + CALIBRATION_FILES)


def write_calibration(calibration, folder):
    """Replace ``folder`` by the calibration: ``camera.json``, ``opencv.json``, the result files (one atomic
    exchange of the folder, ``closerange.io.files.replace_folder``), then ``colmap/`` and ``project/`` in it
    (module docstring). Refused when the folder holds anything else or a photograph (:func:`check_calibration_folder`).
    Returns the paths written."""
    from ..io.colmap import ColmapModel, write_colmap
    from ..io.files import replace_folder
    from ..io.project import write_project
    from ..report.results import render_files

    folder = Path(folder)
    inputs = calibration.measurement.paths if calibration.measurement is not None else ()
    check_calibration_folder(folder, inputs)
    files = render_files(calibration.result.statistics().to_dict())
    files["camera.json"] = json.dumps(calibration.camera, indent=2) + "\n"
    if calibration.opencv is not None:
        files["opencv.json"] = json.dumps(calibration.opencv, indent=2) + "\n"
    paths = list(replace_folder(folder, files))
    if calibration.colmap is not None:
        paths.append(write_colmap(ColmapModel([calibration.colmap], []), folder / "colmap") / "cameras.txt")
    paths.append(write_project(calibration.result.project, folder / "project"))
    return paths
