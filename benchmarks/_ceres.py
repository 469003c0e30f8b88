"""Ceres on BAL problems, the peer of closerange's bundle on the same objective.

:func:`solve_with_ceres` solves a :class:`closerange.io.bal.BALProblem` with
Ceres 2.2: pycolmap 4.2's bundle adjuster builds the problem
(``CeresBundleAdjuster.problem``, a ``pyceres.Problem``) and pyceres 2.6
solves it with the options given here. Everything is free (rotation,
translation, f, k1, k2 per camera and the points, no gauge fixed, as in
Ceres' ``bundle_adjuster`` example), no loss function, Ceres' own default
tolerances unless given.

Why this route: pyceres 2.6 ships no Snavely (BAL) cost and no product
manifold (quaternion x translation) usable from Python, and a cost written
in Python is called once per observation, far too slow to time. pycolmap's
C++ ``RADIAL`` camera is Snavely's camera after a change of frame: with
``F = diag(1, -1, -1)``, ``cam_from_world = (F R_bal, F t)`` (COLMAP's camera
looks along +z), the principal point held at 0 and the observation
``(x, -y)``, COLMAP's ``f (1 + k1 r^2 + k2 r^4) (X_c / Z_c, Y_c / Z_c)`` is
BAL's prediction with y negated, so each residual is BAL's up to the sign of
its y and the cost is the same number (checked to 1e-14 on the BAL files).

What differs from Ceres' ``bundle_adjuster`` example, and costs Ceres time:

* the rotation is a unit quaternion on Ceres' EigenQuaternionManifold, not
  BAL's rotation vector (same model, another local parameterisation, so the
  iterations differ slightly);
* each camera is two parameter blocks, the pose (7, tangent 6) and the
  intrinsics (5, tangent 3: f, k1, k2), instead of one block of 9, so Ceres
  eliminates the points with its generic Schur complement (structure
  ``2,3,d``) instead of the template specialised for BAL (``2,3,9``).
  Measured per iteration of Ceres' linear solver, this layout against one
  9-parameter block per camera (the latter with a slow Python cost, which
  only the evaluation time depends on), DENSE_SCHUR / SPARSE_SCHUR, 1 thread,
  on the synthetic networks of ``_synthetic_bal.py``: 20 / 2,000: 27 vs 16 ms,
  57 vs 44 ms; 100 / 20,000: 595 vs 227 ms, 795 vs 258 ms; 300 / 60,000: 3.2
  vs 2.6 s, 5.7 vs 2.2 s; the preprocessor also takes up to 2.5 times longer.
  Read the Ceres times here as up to about 2.5 times those of Ceres' own BAL
  example; the final costs are unaffected.

COLMAP's cost sets the residual of a point behind its camera to zero
(cheirality), Snavely's does not (31 of the 31,843 observations of
problem-49-7776-pre.txt are behind at the start), and COLMAP refuses points
seen only once. Those observations get Snavely's cost written in Python
(:class:`_SnavelyCost`, on the same parameter blocks, a few calls per
iteration), so Ceres minimises exactly :func:`closerange.io.bal.cost`. An
observation that starts in front and is carried behind during the solve
would drop out of COLMAP's cost: ``final_cost_check`` (closerange's cost at
Ceres' solution) shows it.

pycolmap and pyceres each link their own copy of Ceres 2.2.0; the problem
built by one is solved by the other, which is the workflow pycolmap offers
(``CeresBundleAdjuster.problem``) and gives the same numbers as pycolmap's
own solve, but pin both packages together.

Run ``python benchmarks/_ceres.py`` for the checks on the BAL files and
``python benchmarks/_ceres.py --synthetic`` for the synthetic networks.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import pycolmap
import pycolmap.cost_functions
import pyceres

from closerange.io import bal

__all__ = ["solve_with_ceres", "ceres_cost"]

_FLIP = np.array([1.0, -1.0, -1.0])  # BAL camera frame -> COLMAP camera frame


class _SnavelyCost(pyceres.CostFunction):
    """Snavely's residual on COLMAP's blocks (point 3, cam_from_world 7 = qx qy qz qw tx ty tz,
    RADIAL f cx cy k1 k2), evaluated whatever the sign of the depth; analytic Jacobians of the
    same formula as COLMAP's (Eigen's quaternion rotation ``v + w uv + u x uv``, ``uv = 2 u x v``)."""

    def __init__(self, observed):
        super().__init__()
        self.set_num_residuals(2)
        self.set_parameter_block_sizes([3, 7, 5])
        self._observed = np.array(observed, dtype=float)
        # pyceres 2.6 wraps the Jacobian pointers on the first call without checking for null (a
        # residual-only first call would crash): make the first call one with Jacobians
        self.evaluate(np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]),
                      np.array([1.0, 0.0, 0.0, 0.0, 0.0]))

    def Evaluate(self, parameters, residuals, jacobians):  # noqa: N802 (Ceres' name)
        X, pose, camera = (np.asarray(p) for p in parameters)
        u, w = pose[:3], pose[3]
        f, cx, cy, k1, k2 = camera
        uv = 2 * np.cross(u, X)
        P = X + w * uv + np.cross(u, uv) + pose[4:]
        ab = P[:2] / P[2]
        r2 = ab @ ab
        d = 1 + r2 * (k1 + k2 * r2)
        residuals[:] = f * d * ab + (cx, cy) - self._observed
        if jacobians is not None:
            G = f * (d * np.eye(2) + 2 * (k1 + 2 * k2 * r2) * np.outer(ab, ab))
            G = G @ np.array([[1, 0, -ab[0]], [0, 1, -ab[1]]]) / P[2]  # d residual / d P
            U, V = _cross_matrix(u), _cross_matrix(X)
            dP_dX = np.eye(3) + 2 * w * U + 2 * U @ U
            dP_du = -2 * w * V + 2 * ((u @ X) * np.eye(3) + np.outer(u, X) - 2 * np.outer(X, u))
            jacobians[0][:] = (G @ dP_dX).ravel()
            jacobians[1][:] = np.hstack([G @ dP_du, (G @ uv)[:, None], G]).ravel()
            jacobians[2][:] = np.column_stack([d * ab, (1, 0), (0, 1), f * r2 * ab, f * r2 * r2 * ab]).ravel()
        return True


def _cross_matrix(v):
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def _reconstruction(problem, front):
    """pycolmap reconstruction of a BAL problem; observations with ``front`` False stay out of
    the tracks (COLMAP would zero them). Returns it and the point3D id of each point."""
    order = np.argsort(problem.camera_index, kind="stable")
    starts = np.searchsorted(problem.camera_index[order], np.arange(problem.n_cameras + 1))
    slot = np.empty(problem.observations, dtype=np.int64)
    slot[order] = np.arange(problem.observations) - np.repeat(starts[:-1], np.diff(starts))
    R_colmap = _FLIP[:, None] * bal.rotation_from_rotvec(problem.cameras[:, :3])
    t_colmap = _FLIP * problem.cameras[:, 3:6]
    rec = pycolmap.Reconstruction()
    for j in range(problem.n_cameras):
        f, k1, k2 = problem.cameras[j, 6:9]
        rec.add_camera_with_trivial_rig(pycolmap.Camera(model="RADIAL", width=1, height=1,
                                                        params=[f, 0.0, 0.0, k1, k2], camera_id=j + 1))
        keypoints = problem.xy[order[starts[j]:starts[j + 1]]] * [1.0, -1.0]
        rec.add_image_with_trivial_frame(
            pycolmap.Image(name=str(j), keypoints=keypoints, camera_id=j + 1, image_id=j + 1),
            pycolmap.Rigid3d(pycolmap.Rotation3d(R_colmap[j]), t_colmap[j]))
    by_point = np.argsort(problem.point_index, kind="stable")
    bounds = np.searchsorted(problem.point_index[by_point], np.arange(problem.n_points + 1)).tolist()
    image_ids, slots, keep = (problem.camera_index + 1).tolist(), slot.tolist(), front.tolist()
    by_point = by_point.tolist()
    point_ids = [rec.add_point3D(problem.points[i], pycolmap.Track(
        [pycolmap.TrackElement(image_ids[k], slots[k]) for k in by_point[bounds[i]:bounds[i + 1]] if keep[k]]))
        for i in range(problem.n_points)]
    return rec, point_ids


def _blocks(rec, point_ids, problem):
    """Views into the reconstruction: the parameter blocks Ceres works on."""
    points = [rec.points3D[i].xyz for i in point_ids]
    poses = [rec.frame(j + 1).rig_from_world.params for j in range(problem.n_cameras)]
    cameras = [rec.camera(j + 1).params for j in range(problem.n_cameras)]
    return points, poses, cameras


def _solution(problem, points, poses, cameras):
    """The BAL problem at Ceres' parameters."""
    q = np.array(poses)  # (c, 7): qx qy qz qw tx ty tz
    R_colmap = np.array([pycolmap.Rotation3d(qj[:4]).matrix() for qj in q])
    R_bal = _FLIP[:, None] * R_colmap
    k = np.array(cameras)
    params = np.column_stack([bal.rotvec_from_rotation(R_bal), _FLIP * q[:, 4:], k[:, 0], k[:, 3], k[:, 4]])
    return bal.BALProblem(problem.camera_index, problem.point_index, problem.xy, params, np.array(points),
                          name=problem.name)


def _ceres_problem(problem):
    """Ceres' problem of a BAL problem: pycolmap's adjuster, plus the Python Snavely cost for the
    observations COLMAP cannot hold (behind the camera, or of a point seen fewer than twice in
    front). Returns (problem, blocks, cameras without a COLMAP
    residual, number of Python residual blocks, owners): keep ``owners`` (the reconstruction
    holds the parameters, the adjuster the problem) alive while the problem is used."""
    front = bal.camera_frame_points(problem)[:, 2] < 0  # BAL looks along -z
    # COLMAP takes points seen (in front) at least twice; the rest go to the Python cost
    front &= np.bincount(problem.point_index[front], minlength=problem.n_points)[problem.point_index] >= 2
    rec, point_ids = _reconstruction(problem, front)
    options = pycolmap.BundleAdjustmentOptions(refine_principal_point=False, print_summary=False)
    config = pycolmap.BundleAdjustmentConfig()
    for j in range(problem.n_cameras):
        config.add_image(j + 1)
    config.fix_gauge(pycolmap.BundleAdjustmentGauge.UNSPECIFIED)
    adjuster = pycolmap.create_default_ceres_bundle_adjuster(options, config, rec)
    ceres_problem = adjuster.problem
    blocks = _blocks(rec, point_ids, problem)
    points, poses, cameras = blocks
    bare = [j for j in range(problem.n_cameras) if not ceres_problem.has_parameter_block(poses[j])]
    for k in np.nonzero(~front)[0].tolist():
        i, j = problem.point_index[k], problem.camera_index[k]
        ceres_problem.add_residual_block(_SnavelyCost(problem.xy[k] * [1.0, -1.0]), None,
                                         [points[i], poses[j], cameras[j]])
    if ceres_problem.num_residuals() != 2 * problem.observations:  # pragma: no cover
        raise RuntimeError(f"Ceres has {ceres_problem.num_residuals()} residuals for {problem.observations} "
                           "observations")
    return ceres_problem, blocks, bare, int(np.sum(~front)), (rec, adjuster)


def ceres_cost(problem):
    """Ceres' cost ``1/2 sum r^2`` of a BAL problem as built for :func:`solve_with_ceres`, evaluated
    without solving (works for every problem, also those it refuses to solve)."""
    ceres_problem, *_, owners = _ceres_problem(problem)
    r = np.array(ceres_problem.evaluate_residuals())
    return 0.5 * float(r @ r)


def solve_with_ceres(problem, linear_solver="DENSE_SCHUR", threads=1, max_iterations=100, function_tolerance=1e-6,
                     gradient_tolerance=1e-10, parameter_tolerance=1e-8, progress=False):
    """Solve a BAL problem with Ceres (Levenberg-Marquardt, Schur on the points).

    Parameters
    ----------
    problem : closerange.io.bal.BALProblem
        Every camera must see a point that is seen at least twice in front of the cameras
        (pycolmap's adjuster holds the camera's pose on a quaternion manifold only then).
    linear_solver : {"DENSE_SCHUR", "SPARSE_SCHUR", "ITERATIVE_SCHUR", ...}
        Ceres' ``linear_solver_type`` (SPARSE_SCHUR uses SuiteSparse).
    threads : int
    max_iterations, function_tolerance, gradient_tolerance, parameter_tolerance
        Ceres' stopping rules (its defaults, except 100 iterations instead of 50).
    progress : bool
        Ceres' per-iteration log to stdout.

    Returns
    -------
    dict
        ``initial_cost``, ``final_cost`` (Ceres' ``1/2 sum r^2``, squared pixels),
        ``iterations`` (successful + unsuccessful steps), ``time_s`` (wall time of the
        solve), ``ceres_time_s`` (Ceres' own total), ``setup_s`` (building the problem),
        ``termination`` and ``message``, ``final_cost_check`` (closerange's cost at
        the solution), ``python_residuals`` (observations on the Python cost),
        ``solution`` (a BALProblem), ``report`` (Ceres' FullReport).

    Raises
    ------
    ValueError
        A camera that pycolmap's adjuster does not hold (see ``problem``).
    """
    start = time.perf_counter()
    ceres_problem, blocks, bare, python_residuals, owners = _ceres_problem(problem)
    if bare:
        raise ValueError(f"camera {bare[0]} sees no point seen twice in front of the cameras: pycolmap's "
                         "adjuster cannot hold its pose")
    solver = pyceres.SolverOptions()
    solver.linear_solver_type = getattr(pyceres.LinearSolverType, linear_solver)
    solver.num_threads = threads
    solver.max_num_iterations = max_iterations
    solver.function_tolerance = function_tolerance
    solver.gradient_tolerance = gradient_tolerance
    solver.parameter_tolerance = parameter_tolerance
    solver.minimizer_progress_to_stdout = progress
    summary = pyceres.SolverSummary()
    setup = time.perf_counter() - start
    start = time.perf_counter()
    pyceres.solve(solver, ceres_problem, summary)
    elapsed = time.perf_counter() - start
    solution = _solution(problem, *blocks)
    return dict(
        initial_cost=summary.initial_cost, final_cost=summary.final_cost,
        iterations=summary.num_successful_steps + summary.num_unsuccessful_steps, time_s=elapsed,
        ceres_time_s=summary.total_time_in_seconds, setup_s=setup, termination=summary.termination_type.name,
        message=summary.message, final_cost_check=bal.cost(solution), python_residuals=python_residuals,
        solution=solution, report=summary.FullReport())


def _check_cost_function():
    """The Python Snavely cost against pycolmap's C++ RADIAL cost at a point in front: same numbers."""
    rng = np.random.default_rng(1)
    q = rng.normal(size=4)
    pose = np.concatenate([q / np.linalg.norm(q), [0.1, -0.2, 5.0]])
    camera = np.array([800.0, 0.0, 0.0, -0.05, 0.01])
    X, observed = rng.normal(size=3), np.array([3.0, -4.0])
    ours = _SnavelyCost(observed).evaluate(X, pose, camera)
    theirs = pycolmap.cost_functions.ReprojErrorCost(pycolmap.CameraModelId.RADIAL, observed).evaluate(X, pose, camera)
    return max(np.abs(np.asarray(a) - np.asarray(b)).max() / max(np.abs(np.asarray(b)).max(), 1e-300)
               for a, b in zip([ours[0], *ours[1]], [theirs[0], *theirs[1]]))


def _line(label, r):
    return (f"  {label:24s} final {r['final_cost']:.10e} (closerange's cost there {r['final_cost_check']:.10e}), "
            f"{r['iterations']:3d} iterations, {r['time_s']:7.3f} s, {r['termination']}, "
            f"{r['python_residuals']} observations on the Python cost")


def main(argv):
    """``python benchmarks/_ceres.py [FILE ...]``: the checks on the BAL files of shared/data/bal;
    ``--synthetic``: Ceres on the synthetic networks 20/2,000, 100/20,000 and 300/60,000."""
    print(f"Python Snavely cost vs pycolmap RADIAL (residuals, Jacobians): max relative difference "
          f"{_check_cost_function():.1e}")
    if argv == ["--synthetic"]:
        from _synthetic_bal import synthetic_problem

        for c, n in ((20, 2000), (100, 20000), (300, 60000)):
            start, truth = synthetic_problem(c, n)
            print(f"synthetic {c} cameras / {n} points / {start.observations} observations: initial cost "
                  f"{bal.cost(start):.6e}, at the truth {bal.cost(truth):.6e}")
            for solver in ("DENSE_SCHUR", "SPARSE_SCHUR"):
                print(_line(f"{solver} 1 thread", solve_with_ceres(start, solver, 1)), flush=True)
        return
    data = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "bal"
    for name in argv or ["dubrovnik-1-1-pre.txt", "dubrovnik-3-7-18-pre.txt", "dubrovnik-3-7-pre.txt",
                         "problem-49-7776-pre.txt"]:
        problem = bal.read_bal(data / name)
        ours, theirs = bal.cost(problem), ceres_cost(problem)
        print(f"{name}: Ceres' initial cost {theirs:.12e}, closerange {ours:.12e}, relative difference "
              f"{abs(theirs - ours) / ours:.1e}")
        for solver, threads in (("DENSE_SCHUR", 1), ("SPARSE_SCHUR", 1), ("DENSE_SCHUR", 2), ("SPARSE_SCHUR", 2)):
            try:
                r = solve_with_ceres(problem, solver, threads)
            except ValueError as error:
                print(f"  not solved: {error}")
                break
            print(_line(f"{solver} {threads} thread(s)", r), flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
