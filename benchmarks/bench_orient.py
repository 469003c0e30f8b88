"""Orientation steps side by side with their peers: time, success and accuracy in one process.

    python benchmarks/bench_orient.py [--problems 1000] [--noise 0.0 | --noise MM] [--seed S]
                                      [--peer-defaults] [--repro-dir DIR]

Generates, with a fixed seed, the problem sets of the acceptance (benchmarks/_problems.py):

* space resection: 25 points, rotations uniform over SO(3), f = 50 mm, half the
  problems over a wide field (45 degrees half angle), half over a normal one
  (20 degrees); 60 % volumes, 20 % planes, 20 % nearly planar sets
  (thickness 1e-3 .. 1e-2 of the extent);
* relative orientation: 30 points, relative rotation up to 90 degrees about any
  axis, baseline forward, sideways or in any direction (a third each);
* absolute orientation: 4-20 points, rotations uniform over SO(3), scale 0.01-100;
* the minimal solvers alone (noise-free runs only): the 5-point essential matrix on the
  first 5 points of the relative set and P3P on 3 points of the resection set, against
  OpenCV (findEssentialMat on 5 points, which returns every solution; solveP3P P3P and
  AP3P) and PoseLib (essential_matrix_5pt, relpose_5pt; p3p, Lambda Twist): solved rate
  = the truth among the returned solutions, and time per problem, side by side;

and times closerange (one batched call for all problems, and a per-problem
loop) against the peers a user would pick instead, in one process on one
thread: OpenCV (solvePnP SQPNP / ITERATIVE; findEssentialMat RANSAC or the
8-point fundamental matrix without RANSAC, + recoverPose; estimateAffine3D),
PoseLib and pycolmap when installed, the classical resection in three angles
from the aerial start (undamped Gauss-Newton, and scipy's Levenberg-Marquardt),
and Umeyama's closed form (per problem and batched).

Noise-free (``--noise 0``): success = the solution within 1e-8 of the truth
(rotation in rad, centre / object size, baseline direction, scale and
translation / object size), and within 1e-4 to show approximate answers.
Noisy (``--noise MM``: image noise in mm; absolute orientation gets object
noise of 1e-4 x MM / 0.01 of the object size): the error RMS against the
truth, its ratio to closerange's on the problems both solve, and how often each
method reaches the smallest least-squares misfit of all (sum of squared
reprojection errors; Sampson sum for relative orientation; sum of squared
residuals for absolute orientation).
Problems closerange does not solve are saved for reproduction (seed, index,
arrays, every method's errors) in ``--repro-dir``.
"""
import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "VECLIB_MAXIMUM_THREADS",
             "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"  # before numpy is imported: one thread everywhere

import argparse  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from importlib import metadata  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import scipy  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402

cv2.setNumThreads(1)
try:
    import poselib
except ImportError:  # optional peer
    poselib = None
try:
    import pycolmap
except ImportError:  # optional peer
    pycolmap = None

from closerange.camera import collinearity  # noqa: E402
from closerange.orient.absolute import absolute_orientation  # noqa: E402
from closerange.orient._minimal import five_point_essential, p3p  # noqa: E402
from closerange.orient.relative import coplanarity, relative_orientation  # noqa: E402
from closerange.orient.resection import resection  # noqa: E402
from closerange.rotation import from_angles  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _problems import (  # noqa: E402
    absolute_problems,
    add_noise,
    direction_error,
    object_size,
    relative_problems,
    resection_problems,
    rotation_error,
)

F = np.diag([1.0, -1.0, -1.0])  # OpenCV/PoseLib/COLMAP camera frame = F x ours (looks along +z, y down)
EXACT, APPROXIMATE = 1e-8, 1e-4  # noise-free success thresholds
FOUND = 1e-2  # noisy runs: a solution in the right basin (rad, relative)
LEAN_TRIALS = 10  # minimum RANSAC trials of PoseLib / pycolmap unless --peer-defaults
MISFIT_TOLERANCE = 1e-6  # noisy runs: misfits within this relative amount count as equal ...
WRONG_MINIMUM = 1e-2  # ... and closerange's misfit this much above another method's is saved as a failure
SAME_ACCURACY = 1e-3  # RMS errors within this relative amount count as equal in the verdict
NOISE_REFERENCE = 0.01  # mm of image noise that corresponds to a relative 1e-4 for absolute orientation


# --------------------------------------------------------------------------
# timing helpers
# --------------------------------------------------------------------------
def batched(call):
    """(seconds, result or the exception) of one call."""
    t0 = time.perf_counter()
    try:
        result = call()
    except Exception as error:  # noqa: BLE001 - reported, not hidden
        result = error
    return time.perf_counter() - t0, result


def looped(call, inputs):
    """(seconds, results) of ``call(*args)`` for every ``args`` in ``inputs``; a failure gives the exception."""
    results = []
    t0 = time.perf_counter()
    for args in inputs:
        try:
            results.append(call(*args))
        except Exception as error:  # noqa: BLE001 - a failed problem counts as not solved
            results.append(error)
    return time.perf_counter() - t0, results


def stack(results, convert, shapes):
    """Arrays of the converted per-problem results; NaN where a problem failed."""
    out = [np.full((len(results),) + s, np.nan) for s in shapes]
    for i, r in enumerate(results):
        if r is None or isinstance(r, Exception):
            continue
        try:
            values = convert(r)
        except Exception:  # noqa: BLE001 - an unusable answer (e.g. E of the wrong shape) is a failure
            continue
        for o, v in zip(out, values):
            o[i] = v
    return out


# --------------------------------------------------------------------------
# OpenCV / PoseLib / COLMAP conventions: x_cv = F u, u = R^T (X - C), image point (x, -y)
# --------------------------------------------------------------------------
def pose_from_cv(R_cv, t):
    """(R image -> object, centre) from a world -> camera pose of OpenCV's frame."""
    return R_cv.T @ F, -R_cv.T @ np.ravel(t)


def relative_from_cv(R_cv, t):
    """(R right -> model frame, unit baseline) from x2_cv = R_cv x1_cv + t."""
    B = -F @ R_cv.T @ np.ravel(t)
    return F @ R_cv.T @ F, B / np.linalg.norm(B)


def K_matrix(camera):
    return np.array([[camera.f, 0, camera.x0], [0, camera.f, -camera.y0], [0, 0, 1.0]])


def poselib_camera(camera):
    return {"model": "PINHOLE", "width": 200, "height": 200,
            "params": [camera.f, camera.f, camera.x0, -camera.y0]}


def colmap_camera(camera):
    return pycolmap.Camera(model="PINHOLE", width=200, height=200,
                           params=[camera.f, camera.f, camera.x0, -camera.y0])


# --------------------------------------------------------------------------
# the classical approach: three angles from the aerial default start
# --------------------------------------------------------------------------
def _factors(phi, omega, kappa):
    """Rphi, Romega, Rkappa of the phi-omega-kappa convention (DESIGN.md) and their derivatives."""
    def axis(a, i, j):  # M[i, j] = -sin a, M[j, i] = sin a
        c, s = np.cos(a), np.sin(a)
        M, dM = np.eye(3), np.zeros((3, 3))
        M[i, i] = M[j, j] = c
        M[i, j], M[j, i] = -s, s
        dM[i, i] = dM[j, j] = -s
        dM[i, j], dM[j, i] = -c, c
        return M, dM

    return axis(phi, 0, 2), axis(omega, 1, 2), axis(kappa, 0, 1)


def _angle_collinearity(p, xy, XYZ, camera):
    """Misclosures (2n,) and their Jacobian (2n, 6) in (phi, omega, kappa, Xs, Ys, Zs)."""
    (Rp, dRp), (Ro, dRo), (Rk, dRk) = _factors(*p[:3])
    d_angles = np.stack([dRp @ Ro @ Rk, Rp @ dRo @ Rk, Rp @ Ro @ dRk], axis=-1).reshape(9, 3)
    computed, d_center, d_R, _ = collinearity(camera, Rp @ Ro @ Rk, p[3:], XYZ)
    J = np.concatenate([d_R.reshape(-1, 9) @ d_angles, d_center.reshape(-1, 3)], axis=1)
    return (computed - xy).ravel(), J


def aerial_start(xy, XYZ, camera):
    """phi = omega = kappa = 0, centre above the centroid at the height that gives the image its
    measured spread (f x object spread / image spread), as for a vertical aerial photograph."""
    mean = XYZ.mean(axis=0)
    spread_object = np.sqrt(((XYZ[:, :2] - mean[:2]) ** 2).sum(axis=1).mean())
    spread_image = np.sqrt(((xy - xy.mean(axis=0)) ** 2).sum(axis=1).mean())
    return np.r_[0.0, 0.0, 0.0, mean[:2], mean[2] + camera.f * spread_object / spread_image]


def aerial_levenberg_marquardt(xy, XYZ, camera):
    """Collinearity in three angles + centre, MINPACK Levenberg-Marquardt from the aerial start."""
    p = least_squares(lambda p: _angle_collinearity(p, xy, XYZ, camera)[0], aerial_start(xy, XYZ, camera),
                      jac=lambda p: _angle_collinearity(p, xy, XYZ, camera)[1], method="lm",
                      xtol=1e-12, ftol=1e-12, gtol=1e-12).x
    return from_angles(*p[:3]), p[3:]


def aerial_gauss_newton(xy, XYZ, camera, iterations=30):
    """The same, undamped Gauss-Newton as classical aerial resection programs iterate it."""
    p = aerial_start(xy, XYZ, camera)
    for _ in range(iterations):
        misclosure, J = _angle_collinearity(p, xy, XYZ, camera)
        dp = np.linalg.lstsq(J, -misclosure, rcond=None)[0]
        p = p + dp
        if not np.isfinite(p).all() or np.linalg.norm(dp) <= 1e-12 * (np.linalg.norm(p) + 1e-12):
            break
    return from_angles(*p[:3]), p[3:]


# --------------------------------------------------------------------------
# Umeyama (1991), per problem and batched with weights (zero = padding)
# --------------------------------------------------------------------------
def umeyama(model, obj):
    """obj = t + s R model, least squares (Umeyama 1991, eqs. 34-43)."""
    mu_m, mu_o = model.mean(axis=0), obj.mean(axis=0)
    dm, do = model - mu_m, obj - mu_o
    U, D, Vt = np.linalg.svd(do.T @ dm / len(model))
    S = np.diag([1.0, 1.0, np.sign(np.linalg.det(U) * np.linalg.det(Vt))])
    R = U @ S @ Vt
    s = np.trace(np.diag(D) @ S) / (dm**2).sum(axis=1).mean()
    return s, R, mu_o - s * R @ mu_m


def umeyama_batched(model, obj, w):
    """The same for a batch (m, N, 3) with point weights w (m, N)."""
    w = w / w.sum(axis=1, keepdims=True)
    mu_m, mu_o = np.einsum("bn,bni->bi", w, model), np.einsum("bn,bni->bi", w, obj)
    dm, do = model - mu_m[:, None], obj - mu_o[:, None]
    U, D, Vt = np.linalg.svd(np.einsum("bn,bni,bnj->bij", w, do, dm))
    d = np.sign(np.linalg.det(U) * np.linalg.det(Vt))
    S = np.ones_like(D)
    S[:, 2] = d
    R = U @ (S[..., None] * Vt)
    s = (D * S).sum(axis=1) / np.einsum("bn,bni->b", w, dm**2)
    return s, R, mu_o - s[:, None] * np.einsum("bij,bj->bi", R, mu_m)


# --------------------------------------------------------------------------
# the three steps: each returns a title and rows, closerange batched and looped first
# --------------------------------------------------------------------------
@dataclass
class Row:
    name: str
    seconds: float
    rotation: np.ndarray  # (m,) rotation error (rad), NaN where the method gave no solution
    position: np.ndarray  # (m,) centre / baseline direction / scale-and-translation error (relative)
    misfit: np.ndarray  # (m,) the least-squares objective at the solution (the one closerange minimises)
    note: str = ""


def closerange_rows(batch_call, loop_call, inputs, fields, shapes, make_row):
    """closerange batched (one call) and looped over the problems."""
    seconds, result = batched(batch_call)
    if isinstance(result, Exception):
        count = len(inputs)
        rows = [make_row("closerange batched", seconds, [np.full((count,) + s, np.nan) for s in shapes],
                         f"raised {type(result).__name__}: {result}")]
    else:
        rows = [make_row("closerange batched", seconds, [getattr(result, f) for f in fields])]
    seconds, out = looped(loop_call, inputs)
    rows.append(make_row("closerange loop", seconds, stack(out, lambda r: [getattr(r, f) for f in fields], shapes),
                         _note(out)))
    return rows


def bench_resection(count, noise, seed, threshold, trials, repro):
    p = resection_problems(seed, count)
    xy = p.image_points + add_noise(seed, p.image_points.shape, noise)
    XYZ, camera = p.object_points, p.camera
    size = object_size(XYZ)
    shapes = [(3, 3), (3,)]

    def row(name, seconds, solution, note=""):
        R, C = solution
        misfit = ((camera.project(R, C, XYZ) - xy) ** 2).sum(axis=(-2, -1))  # v^T v (mm^2)
        return Row(name, seconds, rotation_error(R, p.R), np.linalg.norm(C - p.center, axis=-1) / size, misfit, note)

    inputs = list(zip(xy, XYZ))
    rows = closerange_rows(lambda: resection(xy, XYZ, camera), lambda a, b: resection(a, b, camera), inputs,
                           ("R", "center"), shapes, row)
    K = K_matrix(camera)
    xy_cv = np.ascontiguousarray(xy * [1.0, -1.0])
    for name, flag in (("OpenCV solvePnP SQPNP", cv2.SOLVEPNP_SQPNP),
                       ("OpenCV solvePnP ITERATIVE", cv2.SOLVEPNP_ITERATIVE)):
        seconds, out = looped(lambda a, b, flag=flag: cv2.solvePnP(a, b, K, None, flags=flag), zip(XYZ, xy_cv))
        rows.append(row(name, seconds, stack(out, lambda r: pose_from_cv(cv2.Rodrigues(r[1])[0], r[2]) if r[0]
                                             else None, shapes), _note(out)))
    if poselib is not None:
        cam = poselib_camera(camera)
        ransac = {"max_reproj_error": threshold, **({} if trials is None else {"min_iterations": trials})}
        seconds, out = looped(lambda a, b: poselib.estimate_absolute_pose(a, b, cam, ransac, {}), zip(xy_cv, XYZ))
        rows.append(row("PoseLib estimate_absolute_pose", seconds,
                        stack(out, lambda r: pose_from_cv(r[0].R, r[0].t), shapes), _note(out)))
    if pycolmap is not None:
        cam = colmap_camera(camera)
        options = pycolmap.AbsolutePoseEstimationOptions()
        options.ransac.max_error = threshold
        options.ransac.random_seed = seed
        if trials is not None:
            options.ransac.min_num_trials = trials
        seconds, out = looped(lambda a, b: pycolmap.estimate_and_refine_absolute_pose(a, b, cam, options),
                              zip(xy_cv, XYZ))
        rows.append(row("pycolmap estimate_and_refine_abs", seconds,
                        stack(out, lambda r: pose_from_cv(r["cam_from_world"].rotation.matrix(),
                                                          r["cam_from_world"].translation), shapes), _note(out)))
    for name, solve in (("aerial start, Gauss-Newton in 3 angles", aerial_gauss_newton),
                        ("aerial start, scipy LM in 3 angles", aerial_levenberg_marquardt)):
        seconds, out = looped(lambda a, b, solve=solve: solve(a, b, camera), inputs)
        rows.append(row(name, seconds, stack(out, lambda r: r, shapes), _note(out)))
    repro("resection", rows, dict(image_points=xy, object_points=XYZ, R_true=p.R, center_true=p.center,
                                  kind=p.kind, half_field=p.half_field, camera_f=camera.f, camera_x0=camera.x0,
                                  camera_y0=camera.y0))
    kinds = ", ".join(f"{k} {(p.kind == k).sum()}" for k in dict.fromkeys(p.kind))
    title = (f"space resection: {count} problems, 25 points, R uniform over SO(3), f = 50 mm, "
             f"half field 45 / 20 deg; {kinds}")
    return title, rows


def bench_relative(count, noise, seed, threshold, trials, repro):
    p = relative_problems(seed, count)
    xy1 = p.image_points1 + add_noise(seed, p.image_points1.shape, noise)
    xy2 = p.image_points2 + add_noise(seed + 1, p.image_points2.shape, noise)
    camera, base = p.camera, np.linalg.norm(p.baseline, axis=-1)
    v1, v2 = camera.image_vectors(xy1), camera.image_vectors(xy2)
    shapes = [(3, 3), (3,)]

    def row(name, seconds, solution, note=""):
        R, B = solution
        F_, _, _, dv1, dv2 = coplanarity(B / np.linalg.norm(B, axis=-1, keepdims=True), R, v1, v2)
        misfit = (F_**2 / ((dv1[..., :2] ** 2).sum(-1) + (dv2[..., :2] ** 2).sum(-1))).sum(-1)  # Sampson (mm^2)
        return Row(name, seconds, rotation_error(R, p.R), direction_error(B, p.baseline), misfit, note)

    rows = closerange_rows(lambda: relative_orientation(xy1, xy2, camera, base=base),
                           lambda a, b, c: relative_orientation(a, b, camera, base=c), list(zip(xy1, xy2, base)),
                           ("R", "baseline"), shapes, row)
    K = K_matrix(camera)
    p1, p2 = np.ascontiguousarray(xy1 * [1.0, -1.0]), np.ascontiguousarray(xy2 * [1.0, -1.0])

    def opencv_ransac(a, b):
        E, mask = cv2.findEssentialMat(a, b, K, method=cv2.RANSAC, prob=0.999, threshold=threshold)
        return cv2.recoverPose(E[:3], a, b, K, mask=mask)

    def opencv_8point(a, b):  # every point, no sampling: the linear 8-point fundamental matrix
        fundamental, _ = cv2.findFundamentalMat(a, b, cv2.FM_8POINT)
        return cv2.recoverPose(K.T @ fundamental @ K, a, b, K)

    for name, solve in (("OpenCV findEssentialMat RANSAC+recoverP.", opencv_ransac),
                        ("OpenCV 8-point (no RANSAC)+recoverPose", opencv_8point)):
        seconds, out = looped(solve, zip(p1, p2))
        rows.append(row(name, seconds, stack(out, lambda r: relative_from_cv(r[1], r[2]), shapes), _note(out)))
    if poselib is not None:
        cam = poselib_camera(camera)
        ransac = {"max_epipolar_error": threshold, **({} if trials is None else {"min_iterations": trials})}
        seconds, out = looped(lambda a, b: poselib.estimate_relative_pose(a, b, cam, cam, ransac, {}), zip(p1, p2))
        rows.append(row("PoseLib estimate_relative_pose", seconds,
                        stack(out, lambda r: relative_from_cv(r[0].R, r[0].t), shapes), _note(out)))
    if pycolmap is not None:
        cam = colmap_camera(camera)
        options = pycolmap.RANSACOptions(max_error=threshold, random_seed=seed)
        if trials is not None:
            options.min_num_trials = trials

        def colmap(a, b):
            estimate = pycolmap.estimate_relative_pose(cam, a, cam, b, options)
            refined = pycolmap.refine_relative_pose(estimate["cam2_from_cam1"], cam, a, cam, b,
                                                    estimate["inlier_mask"])
            return refined["cam2_from_cam1"] if isinstance(refined, dict) else refined

        seconds, out = looped(colmap, zip(p1, p2))
        rows.append(row("pycolmap estimate+refine_relative", seconds,
                        stack(out, lambda r: relative_from_cv(r.rotation.matrix(), r.translation), shapes),
                        _note(out)))
    repro("relative", rows, dict(image_points1=xy1, image_points2=xy2, R_true=p.R, baseline_true=p.baseline,
                                 kind=p.kind, camera_f=camera.f))
    kinds = ", ".join(f"{k} {(p.kind == k).sum()}" for k in dict.fromkeys(p.kind))
    title = (f"relative orientation: {count} pairs, 30 points, relative rotation 0-90 deg about any axis, "
             f"base 0.01-100; baselines {kinds}")
    return title, rows


def bench_absolute(count, noise, seed, repro):
    p = absolute_problems(seed, count)
    relative_noise = 1e-4 * noise / NOISE_REFERENCE
    obj = p.object_points + add_noise(seed, p.object_points.shape, relative_noise * p.size[:, None, None])
    model, n = p.model_points, p.n
    used = (np.arange(model.shape[1]) < n[:, None]).astype(float)
    shapes = [(), (3, 3), (3,)]

    def row(name, seconds, solution, note=""):
        s, R, t = solution
        v = t[:, None] + s[:, None, None] * np.einsum("bij,bnj->bni", R, model) - obj
        misfit = (used * (v**2).sum(-1)).sum(-1)
        position = np.maximum(np.abs(s / p.scale - 1), np.linalg.norm(t - p.translation, axis=-1) / p.size)
        return Row(name, seconds, rotation_error(R, p.R), position, misfit, note)

    inputs = [(m[:k], o[:k]) for m, o, k in zip(model, obj, n)]
    rows = closerange_rows(lambda: absolute_orientation(model, obj, used), absolute_orientation, inputs,
                           ("scale", "R", "translation"), shapes, row)
    rows[0].name = "closerange batched (padded)"
    seconds, solution = batched(lambda: umeyama_batched(model, obj, used))
    rows.append(row("Umeyama batched (numpy)", seconds, solution))
    seconds, out = looped(umeyama, inputs)
    rows.append(row("Umeyama loop (numpy)", seconds, stack(out, lambda r: r, shapes), _note(out)))
    seconds, out = looped(lambda a, b: cv2.estimateAffine3D(a, b, force_rotation=True), inputs)
    rows.append(row("OpenCV estimateAffine3D (Umeyama)", seconds,
                    stack(out, lambda r: (r[1], r[0][:, :3], r[0][:, 3]), shapes), _note(out)))
    if pycolmap is not None:
        seconds, out = looped(pycolmap.estimate_sim3d, inputs)
        rows.append(row("pycolmap estimate_sim3d", seconds,
                        stack(out, lambda r: (r.scale, r.rotation.matrix(), r.translation), shapes), _note(out)))
    repro("absolute", rows, dict(model_points=model, object_points=obj, n=n, scale_true=p.scale, R_true=p.R,
                                 translation_true=p.translation))
    title = (f"absolute orientation: {count} problems, {n.min()}-{n.max()} points, R uniform over SO(3), "
             "scale 0.01-100, model extent 0.1-1000")
    if noise:
        title += f"; object noise {relative_noise:.0e} x object size"
    return title, rows


def _relative_truth_cv(p):
    """The true essential matrices in OpenCV's convention, x2_cv^T E x1_cv = 0, unit norm (m, 3, 3)."""
    E = np.cross(p.baseline[:, None, :], np.swapaxes(p.R, -1, -2)).transpose(0, 2, 1)  # ours: v1^T [B]x R v2 = 0
    E = F @ np.swapaxes(E, -1, -2) @ F
    return E / np.linalg.norm(E, axis=(-2, -1), keepdims=True)


def _closest(candidates, truth):
    """Smallest max-abs difference (up to sign, after unit Frobenius norm) of candidates (m, k, 3, 3) to truth."""
    c = candidates / np.linalg.norm(candidates, axis=(-2, -1), keepdims=True)
    d = np.minimum(np.abs(c - truth[:, None]).max(axis=(-2, -1)), np.abs(c + truth[:, None]).max(axis=(-2, -1)))
    return np.nanmin(np.where(np.isfinite(d), d, np.inf), axis=1)


def _padded(results, convert, width, shape):
    """(m, width) + shape array of each problem's list of solutions, NaN padded."""
    out = np.full((len(results), width) + shape, np.nan)
    for i, r in enumerate(results):
        if r is None or isinstance(r, Exception):
            continue
        values = [convert(x) for x in r][:width]
        if values:
            out[i, :len(values)] = values
    return out


def _pose_error(R, C, R_true, C_true, size):
    """(m, k) max(rotation error, centre error / size) of candidate poses (m, k, 3, 3), (m, k, 3)."""
    return np.maximum(rotation_error(R, R_true[:, None]), np.linalg.norm(C - C_true[:, None], axis=-1) / size[:, None])


def bench_minimal(count, seed):
    """The minimal solvers alone on noise-free minimal problems: 5-point essential matrix and P3P.

    Solved = the truth among the returned solutions (E to unit norm and up to sign; pose: rotation in
    rad and centre / object size) within 1e-8 and 1e-6; solutions = returned per problem."""
    rows = []
    p = relative_problems(seed, count, n=5)
    truth = _relative_truth_cv(p)
    camera = p.camera
    v1, v2 = camera.image_vectors(p.image_points1), camera.image_vectors(p.image_points2)
    x1, x2 = (np.ascontiguousarray((F @ v[..., None])[..., 0] / np.linalg.norm(v, axis=-1, keepdims=True))
              for v in (v1, v2))  # unit bearing vectors in OpenCV's / PoseLib's frame
    to_cv = lambda E: F @ np.swapaxes(E, -1, -2) @ F  # noqa: E731 - our v1^T E v2 = 0 -> x2^T E_cv x1 = 0

    seconds, (E, real) = batched(lambda: five_point_essential(v1, v2))
    rows.append(("closerange five_point_essential batched", seconds, _closest(to_cv(E), truth), real.sum(-1)))
    seconds, out = looped(lambda a, b: five_point_essential(a, b), zip(v1, v2))
    E = np.stack([to_cv(e) for e, _ in out])
    rows.append(("closerange five_point_essential loop", seconds, _closest(E, truth),
                 np.array([r.sum() for _, r in out])))
    base = np.linalg.norm(p.baseline, axis=-1)
    seconds, ro = batched(lambda: relative_orientation(p.image_points1, p.image_points2, camera, base=base))
    R = _padded([[(ro.R[i], ro.baseline[i])] + ro.alternatives[i] for i in range(count)], lambda a: a[0], 10, (3, 3))
    B = _padded([[(ro.R[i], ro.baseline[i])] + ro.alternatives[i] for i in range(count)], lambda a: a[1], 10, (3,))
    error = np.maximum(rotation_error(R, p.R[:, None]), direction_error(B, p.baseline[:, None]))
    rows.append(("closerange relative_orientation(5 pts)", seconds, np.nanmin(np.where(np.isfinite(error), error,
                                                                                     np.inf), axis=1),
                 np.isfinite(error).sum(-1)))
    K = np.eye(3)
    seconds, out = looped(lambda a, b: cv2.findEssentialMat(a[:, :2] / a[:, 2:], b[:, :2] / b[:, 2:], K,
                                                            method=cv2.RANSAC, prob=0.999, threshold=1e-6)[0],
                          zip(x1, x2))
    E = _padded([None if r is None or isinstance(r, Exception) else r.reshape(-1, 3, 3) for r in out],
                lambda e: e, 10, (3, 3))
    rows.append(("OpenCV findEssentialMat (5 pts)", seconds, _closest(E, truth), np.isfinite(E[..., 0, 0]).sum(-1)))
    if poselib is not None:
        seconds, out = looped(poselib.essential_matrix_5pt, zip(x1, x2))
        E = _padded(out, lambda e: e, 10, (3, 3))
        rows.append(("PoseLib essential_matrix_5pt", seconds, _closest(E, truth), np.isfinite(E[..., 0, 0]).sum(-1)))
        seconds, out = looped(poselib.relpose_5pt, zip(x1, x2))
        R = _padded(out, lambda c: relative_from_cv(c.R, c.t)[0], 10, (3, 3))
        B = _padded(out, lambda c: relative_from_cv(c.R, c.t)[1], 10, (3,))
        error = np.maximum(rotation_error(R, p.R[:, None]), direction_error(B, p.baseline[:, None]))
        rows.append(("PoseLib relpose_5pt (poses)", seconds, np.nanmin(np.where(np.isfinite(error), error, np.inf),
                                                                         axis=1), np.isfinite(error).sum(-1)))
    tables = [(f"5-point relative orientation: {count} noise-free problems of 5 points (the relative set)", rows)]

    rows = []
    q = resection_problems(seed, count, n=3)
    camera, size = q.camera, object_size(q.object_points)
    rays = camera.image_vectors(q.image_points)
    seconds, (R, C, real) = batched(lambda: p3p(rays, q.object_points))
    R, C = np.where(real[..., None, None], R, np.nan), np.where(real[..., None], C, np.nan)
    error = _pose_error(R, C, q.R, q.center, size)
    rows.append(("closerange p3p (Grunert) batched", seconds, np.nanmin(np.where(np.isfinite(error), error, np.inf),
                                                                         axis=1), np.isfinite(error).sum(-1)))
    seconds, eo = batched(lambda: resection(q.image_points, q.object_points, camera))
    solutions = [[(eo.R[i], eo.center[i])] + eo.alternatives[i] for i in range(count)]
    error = _pose_error(_padded(solutions, lambda a: a[0], 4, (3, 3)), _padded(solutions, lambda a: a[1], 4, (3,)),
                        q.R, q.center, size)
    rows.append(("closerange resection(3 pts)", seconds, np.nanmin(np.where(np.isfinite(error), error, np.inf),
                                                                    axis=1), np.isfinite(error).sum(-1)))
    K = K_matrix(camera)
    xy_cv = np.ascontiguousarray(q.image_points * [1.0, -1.0])
    for name, flag in (("OpenCV solveP3P P3P", cv2.SOLVEPNP_P3P), ("OpenCV solveP3P AP3P", cv2.SOLVEPNP_AP3P)):
        seconds, out = looped(lambda a, b, flag=flag: cv2.solveP3P(a, b, K, None, flags=flag), zip(q.object_points,
                                                                                                     xy_cv))
        poses = [None if isinstance(r, Exception) else [pose_from_cv(cv2.Rodrigues(rv)[0], tv)
                                                         for rv, tv in zip(r[1], r[2])] for r in out]
        error = _pose_error(_padded(poses, lambda a: a[0], 4, (3, 3)), _padded(poses, lambda a: a[1], 4, (3,)),
                            q.R, q.center, size)
        rows.append((name, seconds, np.nanmin(np.where(np.isfinite(error), error, np.inf), axis=1),
                     np.isfinite(error).sum(-1)))
    if poselib is not None:
        bearings = (F @ rays[..., None])[..., 0]
        bearings = np.ascontiguousarray(bearings / np.linalg.norm(bearings, axis=-1, keepdims=True))
        seconds, out = looped(poselib.p3p, zip(bearings, q.object_points))
        poses = [None if isinstance(r, Exception) else [pose_from_cv(c.R, c.t) for c in r] for r in out]
        error = _pose_error(_padded(poses, lambda a: a[0], 4, (3, 3)), _padded(poses, lambda a: a[1], 4, (3,)),
                            q.R, q.center, size)
        rows.append(("PoseLib p3p (Lambda Twist)", seconds, np.nanmin(np.where(np.isfinite(error), error, np.inf),
                                                                       axis=1), np.isfinite(error).sum(-1)))
    tables.append((f"P3P: {count} noise-free problems of 3 points (the resection set: R uniform over SO(3); "
                   f"{', '.join(f'{k} {(q.kind == k).sum()}' for k in dict.fromkeys(q.kind))})", rows))
    return tables


def print_minimal(tables, count):
    """Solved rate (truth among the solutions) and time per problem, side by side."""
    lines = []
    for title, rows in tables:
        print(f"\n== {title}")
        print(f"  {'method':<42}{'us/problem':>11}{'/cr-batch':>10}{'<=1e-8 %':>10}{'<=1e-6 %':>10}"
              f"{'worst err':>11}{'solutions':>10}")
        for name, seconds, error, solutions in rows:
            print(f"  {name:<42}{1e6 * seconds / count:>11.1f}{seconds / rows[0][1]:>10.2f}"
                  f"{100 * np.mean(error <= EXACT):>10.1f}{100 * np.mean(error <= 1e-6):>10.1f}"
                  f"{np.max(error):>11.1e}{np.mean(solutions):>10.2f}")
        lines.append(f"{title.split(':')[0]}: solved (<= 1e-6) " + ", ".join(
            f"{name} {100 * np.mean(error <= 1e-6):.1f} % in {1e6 * seconds / count:.1f} us"
            for name, seconds, error, _ in rows))
    return lines


def _note(results):
    """'k calls failed, first ...' or ''."""
    failed = [(i, r) for i, r in enumerate(results) if r is None or isinstance(r, Exception)]
    if not failed:
        return ""
    i, first = failed[0]
    text = "returned None" if first is None else f"{type(first).__name__}: {str(first)[:120]}"
    return f"{len(failed)} calls failed, first problem {i}: {text}"


# --------------------------------------------------------------------------
# tables, reproductions and verdict
# --------------------------------------------------------------------------
def _error(row):
    return np.nan_to_num(np.maximum(row.rotation, row.position), nan=np.inf)


def _rms(a):
    a = a[np.isfinite(a)]
    return np.sqrt(np.mean(a**2)) if a.size else np.nan


def _least_misfit(rows, tolerance=MISFIT_TOLERANCE):
    """(methods, problems): whether a method reaches the smallest misfit of all methods (to ``tolerance``)."""
    misfit = np.stack([np.nan_to_num(r.misfit, nan=np.inf) for r in rows])
    return misfit <= misfit.min(axis=0) * (1 + tolerance) + 1e-300


def print_table(title, rows, count, noisy):
    ref_batch, ref_loop = rows[0].seconds, rows[1].seconds
    print(f"\n== {title}")
    head = f"  {'method':<40}{'us/problem':>11}{'/cr-batch':>10}{'/cr-loop':>9}"
    if not noisy:
        print(head + f"{'<=1e-8 %':>10}{'<=1e-4 %':>10}{'median err':>12}{'worst err':>11}")
    else:
        print(head + f"{'found %':>9}{'rot RMS urad':>14}{'pos RMS ppm':>13}{'rot/cr':>8}{'pos/cr':>8}"
              f"{'least misfit %':>16}")
        least = _least_misfit(rows)
    ref = _error(rows[0])
    for k, r in enumerate(rows):
        err = _error(r)
        line = (f"  {r.name:<40}{1e6 * r.seconds / count:>11.1f}{r.seconds / ref_batch:>10.2f}"
                f"{r.seconds / ref_loop:>9.2f}")
        if not noisy:
            line += (f"{100 * np.mean(err <= EXACT):>10.1f}{100 * np.mean(err <= APPROXIMATE):>10.1f}"
                     f"{np.median(err):>12.1e}{err.max():>11.1e}")
        else:
            both = (err <= FOUND) & (ref <= FOUND)
            ratio = [(_rms(e[both]) / _rms(c[both])) if both.any() else np.nan
                     for e, c in ((r.rotation, rows[0].rotation), (r.position, rows[0].position))]
            line += (f"{100 * np.mean(err <= FOUND):>9.1f}{1e6 * _rms(r.rotation):>14.3g}"
                     f"{1e6 * _rms(r.position):>13.3g}{ratio[0]:>8.3f}{ratio[1]:>8.3f}{100 * least[k].mean():>16.1f}")
        print(line + (f"   [{r.note}]" if r.note else ""))


def make_repro(directory, seed, noise, noisy):
    """A function that saves, per step, the problems closerange (batched or looped) did not solve:
    noise-free, an error above 1e-8; noisy, an error above FOUND or a misfit more than WRONG_MINIMUM
    above another method's."""
    def repro(step, rows, arrays):
        bad = np.zeros(len(rows[0].rotation), dtype=bool)
        for r in rows[:2]:
            bad |= _error(r) > (FOUND if noisy else EXACT)
        if noisy:
            bad |= ~_least_misfit(rows, WRONG_MINIMUM)[:2].all(axis=0)
        if not bad.any():
            return
        index = np.flatnonzero(bad)
        path = Path(directory) / f"{step}_seed{seed}_noise{noise:g}.npz"
        path.parent.mkdir(parents=True, exist_ok=True)
        results = {f"{key}_{i}": getattr(r, key)[index] for i, r in enumerate(rows)
                   for key in ("rotation", "position", "misfit")}
        np.savez(path, seed=seed, noise=noise, index=index, methods=[r.name for r in rows], **results,
                 **{k: np.asarray(v)[index] if np.ndim(v) else v for k, v in arrays.items()})
        notes = "; ".join(f"{r.name}: {r.note}" for r in rows[:2] if r.note)
        print(f"  ! closerange did not solve {step} problems {index[:10].tolist()}"
              f"{' ...' if len(index) > 10 else ''} ({len(index)} in all{'; ' + notes if notes else ''}); "
              f"saved {path}")
    return repro


def verdict(step, rows, count, noisy):
    """Lines of the verdict for one step."""
    lines = []
    cr, peers = rows[0], rows[2:]
    if not noisy:
        rate = {r.name: 100 * np.mean(_error(r) <= EXACT) for r in rows}
        short = [f"{r.name} {rate[r.name]:.1f} %" for r in peers if rate[r.name] < 100]
        status = ("100 %" if rate[cr.name] == rate[rows[1].name] == 100
                  else f"{rate[cr.name]:.1f} % (loop {rate[rows[1].name]:.1f} %)")
        lines.append(f"{step}: closerange {status} within 1e-8" + (
            "; peers short of it: " + ", ".join(short) if short else "; every peer also at 100 %"))
    else:
        found = 100 * np.mean(_error(cr) <= FOUND)
        best_rot = min(peers, key=lambda r: _rms(r.rotation))
        best_pos = min(peers, key=lambda r: _rms(r.position))
        ratio = (_rms(cr.rotation) / _rms(best_rot.rotation), _rms(cr.position) / _rms(best_pos.position))
        lines.append(
            f"{step}: closerange found {found:.1f} %; RMS rotation {1e6 * _rms(cr.rotation):.4g} urad, "
            f"{ratio[0]:.4f} x the best peer's ({best_rot.name}); RMS position {1e6 * _rms(cr.position):.4g} ppm, "
            f"{ratio[1]:.4f} x the best peer's ({best_pos.name}): "
            + ("at least as good" if max(ratio) <= 1 + SAME_ACCURACY else "WORSE than the best peer")
            + f" (equal within {SAME_ACCURACY:g})")
        least, near = _least_misfit(rows), _least_misfit(rows, WRONG_MINIMUM)
        lines.append(f"{step}: closerange's least-squares misfit is the smallest of all methods to "
                     f"{MISFIT_TOLERANCE:g} "
                     f"on {100 * least[0].mean():.1f} % of the problems (best peer "
                     f"{max(100 * least[k].mean() for k in range(2, len(rows))):.1f} %), to {WRONG_MINIMUM:g} on "
                     f"{100 * near[0].mean():.1f} %")
    looped_peers = [r for r in peers if "batched" not in r.name]
    groups = [("fastest peer loop", looped_peers)]
    if not noisy:
        groups.append(("fastest peer loop at 100 %", [r for r in looped_peers if np.all(_error(r) <= EXACT)]))
    groups.append(("batched peer", [r for r in peers if "batched" in r.name]))
    shown = set()
    for label, group in groups:
        if not group:
            if label != "batched peer":
                lines.append(f"{step}: no {label[8:]}")
            continue
        fastest = min(group, key=lambda r: r.seconds)
        if fastest.name in shown:
            continue
        shown.add(fastest.name)
        ratio = fastest.seconds / cr.seconds
        lines.append(f"{step}: closerange batched {1e6 * cr.seconds / count:.1f} us/problem vs {label} "
                     f"({fastest.name}) {1e6 * fastest.seconds / count:.1f} us/problem: "
                     + (f"batched is {ratio:.2f}x faster" if ratio >= 1 else f"batched is {1 / ratio:.2f}x SLOWER"))
    return lines


def versions():
    parts = [f"Python {platform.python_version()}", f"numpy {np.__version__}", f"scipy {scipy.__version__}",
             f"closerange {metadata.version('closerange')}",
             f"opencv {cv2.__version__}",
             f"poselib {getattr(poselib, '__version__', '?')}" if poselib else "poselib not installed",
             f"pycolmap {pycolmap.__version__}" if pycolmap else "pycolmap not installed"]
    return ", ".join(parts)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problems", type=int, default=1000)
    parser.add_argument("--noise", type=float, default=0.0, help="image noise (mm); 0 for noise-free")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--peer-defaults", action="store_true",
                        help=f"the RANSAC peers with their default minimum number of trials (else {LEAN_TRIALS})")
    parser.add_argument("--repro-dir", default="/tmp/closerange-bench-repro",
                        help="where problems closerange does not solve are saved")
    args = parser.parse_args()
    noisy = args.noise > 0
    threshold = 4 * args.noise if noisy else 1e-4  # RANSAC inlier threshold of the peers (mm)
    trials = None if args.peer_defaults else LEAN_TRIALS
    repro = make_repro(args.repro_dir, args.seed, args.noise, noisy)
    print(f"bench_orient: {args.problems} problems per step, seed {args.seed}, "
          + (f"image noise {args.noise} mm" if noisy else "noise-free"))
    print(f"single thread: OMP/OPENBLAS/MKL_NUM_THREADS=1 set before numpy is imported, cv2.setNumThreads(1); "
          f"load average before the run {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores\nversions: {versions()}")
    print(f"peers: RANSAC inlier threshold {threshold:g} mm (f = 50 mm); PoseLib / pycolmap minimum RANSAC trials "
          + ("at their defaults (1000 / 100 absolute, 1000 relative)" if trials is None else
             f"lowered to {trials} (the problems have no outliers; --peer-defaults restores 1000 / 100 / 1000)")
          + "; other options at defaults")
    print("us/problem: wall time of the whole batch or loop / problems (input checks included, unit conversions "
          "to and from the peers' conventions not); /cr-batch, /cr-loop: time ratio to closerange batched / looped")
    if noisy:
        print(f"found % = rotation and position errors <= {FOUND:g}; RMS over every returned solution (urad; ppm of "
              "object size, baseline direction, scale); rot/cr, pos/cr = RMS ratio to closerange batched on the "
              f"problems both found; least misfit % = problems where the method's least-squares misfit is the "
              f"smallest of all methods to {MISFIT_TOLERANCE:g} relative")
    else:
        print("err = max(rotation error (rad), centre error / object size | baseline direction error | "
              "max(scale, translation / object size) error)")
    warm = resection_problems(args.seed, 60)  # closerange's imports and compiled kernel before the clock, as
    resection(warm.image_points, warm.object_points, warm.camera)  # the peers' imports at the top of this file
    t0 = time.perf_counter()
    summary = []
    steps = (("resection", lambda: bench_resection(args.problems, args.noise, args.seed, threshold, trials, repro)),
             ("relative", lambda: bench_relative(args.problems, args.noise, args.seed, threshold, trials, repro)),
             ("absolute", lambda: bench_absolute(args.problems, args.noise, args.seed, repro)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        for step, run in steps:
            title, rows = run()
            print_table(title, rows, args.problems, noisy)
            summary += verdict(step, rows, args.problems, noisy)
        if not noisy:
            summary += print_minimal(bench_minimal(args.problems, args.seed), args.problems)
    print("\nverdict")
    for line in summary:
        print(f"  - {line}")
    print(f"total run time {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
