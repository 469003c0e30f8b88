"""The metric bundle (`closerange adjust`) against Ceres on the same problem, the same Brown model, in one run.

    python benchmarks/bench_metric.py [--problems roma ring] [--repeat 3] [--solvers DENSE_SCHUR SPARSE_SCHUR]
                                      [--function-tolerance 1e-6 1e-12] [--keep DIR]

For each problem, ``closerange adjust``'s own pipeline (:func:`closerange.pipeline.adjust_project`, data
snooping off) runs once, and the call it makes to :func:`closerange.bundle.metric.metric_bundle` is captured
(a wrapper around that public name): the network, the start from closerange's orientation and the options.
That one problem is then solved ``--repeat`` times from the same start by

* closerange: ``metric_bundle`` with the captured options and ``threads=1`` (numba's kernels run on one
  thread), ``covariance=False`` (Ceres computes none; the time with covariances is the adjust run's), and
* Ceres: ``benchmarks/ceres_metric`` (build it first, see its README), exported by :func:`export`, one thread,
  each linear solver and function tolerance given.

Printed: both costs (Ceres' ``1/2 sum r^2`` against closerange's ``v^T P v / 2``, and closerange's own cost
recomputed at Ceres' solution, which checks that the two residuals are one function), iterations, times
(closerange's ``adjustment.time_s`` and the wall time of the call; Ceres' ``Solve`` wall time and its
breakdown), the ratio closerange / Ceres on the minimum over the repeats, the interior orientation side by
side and the datum-invariant shape (the RMS of the points after a similarity of Ceres' onto closerange's).

Problems: ``roma`` (DBAT's Roma project, 60 images, 26,321 points, f x0 y0 k1 k2 calibrated, inner-7, as
``benchmarks/bench_roma.py``) and ``ring`` (``closerange simulate ring``: 50 images of 400 points, 2 um noise,
seed 0, f x0 y0 k1 k2 calibrated from the nominal camera, inner-7).
"""
from __future__ import annotations

import os

for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_name] = "1"

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import closerange.bundle.metric as metric_module  # noqa: E402
import closerange.pipeline.project as pipeline_project  # noqa: E402
from _ceres_native import run_tagged  # noqa: E402
from bench_phases import ORDER, Clock, instrumented  # noqa: E402
from closerange import absolute_orientation  # noqa: E402
from closerange.bundle.metric import CAMERA_PARAMETERS, MetricModel, camera_vector  # noqa: E402
from closerange.io.project import load_project  # noqa: E402
from closerange.pipeline import adjust_project  # noqa: E402
from closerange.simulate.network import ring_network  # noqa: E402

HERE = Path(__file__).resolve().parent
BUILD = HERE / "ceres_metric" / "build"
BINARY = BUILD / "ceres_metric"
_TAG = "CERES_METRIC_RESULT "


@dataclasses.dataclass
class MetricProblem:
    """One captured metric bundle: the network, the start (R image -> object, centres, points), the options."""

    network: object
    R: np.ndarray
    centers: np.ndarray
    points: np.ndarray
    options: object

    def arrays(self):
        """(image, point, xy (k, 2) mm, sigma (k, 2) mm, cameras (c, 10), free (c, 10))."""
        obs = self.network.observations
        k = len(obs.point)
        sigma = np.ones((k, 2)) if obs.sigma is None else np.broadcast_to(
            np.asarray(obs.sigma, dtype=float).reshape(k, -1), (k, 2))
        cameras = np.stack([camera_vector(c) for c in self.network.cameras])
        return (np.asarray(obs.camera), np.asarray(obs.point), np.asarray(obs.xy, dtype=float), sigma, cameras,
                self.network.free_mask())

    def cost(self, cameras, R, centers, points):
        """closerange's ``v^T P v`` at these values, by :class:`MetricModel`'s own "corrected" residuals."""
        image, point, xy, sigma, _, free = self.arrays()
        image_camera = np.asarray(self.network.image_camera)
        model = MetricModel(image_camera, free, image, xy[None], "corrected")
        images = np.concatenate([centers, R.reshape(-1, 9)], axis=1)[None]
        v = model.residuals((images, cameras[image_camera][None]), points[point][None], jacobians=False)[0]
        return float(np.sum((v / sigma) ** 2))


def capture(project):
    """``adjust_project(project)`` with the bundle's call captured: (MetricProblem, the adjust run's result)."""
    calls = []
    original = pipeline_project.metric_bundle

    def recording(network, R, centers, points, options=None, progress=None):
        calls.append(MetricProblem(network, np.array(R), np.array(centers), np.array(points), options))
        return original(network, R, centers, points, options, progress)

    pipeline_project.metric_bundle = recording
    try:
        result = adjust_project(project)
    finally:
        pipeline_project.metric_bundle = original
    return calls[0], result


def export(path, problem):
    """Write ``problem`` as ``ceres_metric`` reads it (benchmarks/ceres_metric/README.md), every double with
    ``repr``; the gauge: image 0 and the largest coordinate difference of the farthest centre from it."""
    image, point, xy, sigma, cameras, free = problem.arrays()
    far = int(np.argmax(np.linalg.norm(problem.centers - problem.centers[0], axis=1)))
    axis = int(np.argmax(np.abs(problem.centers[far] - problem.centers[0])))

    def rows(*columns):
        return "\n".join(" ".join(map(repr, row)) for row in zip(*columns))

    lines = ["closerange-metric 1 corrected", f"cameras {len(cameras)}",
             rows(*cameras.T.tolist(), *free.T.astype(int).tolist()),
             f"images {len(problem.R)}",
             rows(list(problem.network.image_camera), *problem.centers.T.tolist(),
                  *problem.R.reshape(-1, 9).T.tolist()),
             f"points {len(problem.points)}", rows(*problem.points.T.tolist()),
             f"observations {len(point)}", rows(image.tolist(), point.tolist(), *xy.T.tolist(), *sigma.T.tolist()),
             f"gauge 0 {far} {axis}", ""]
    Path(path).write_text("\n".join(lines))
    return path


def read_solution(path, c, m):
    """(cameras (c, 10), R (m, 3, 3), centres (m, 3), points (n, 3)) of a ``--solution`` file."""
    lines = Path(path).read_text().splitlines()
    cameras = np.array([line.split() for line in lines[:c]], dtype=float)
    images = np.array([line.split() for line in lines[c:c + m]], dtype=float)
    points = np.array([line.split() for line in lines[c + m:]], dtype=float)
    return cameras, images[:, 3:].reshape(m, 3, 3), images[:, :3], points


def run_ceres(path, linear_solver, function_tolerance, max_iterations, solution=None, binary=BINARY):
    """One run of ``binary`` (one thread) on the exported problem ``path``: its result line as a dict."""
    if not binary.exists():
        raise SystemExit(f"{binary} is not built: see benchmarks/ceres_metric/README.md")
    command = [str(binary), str(path), "--linear-solver", linear_solver, "--threads", "1",
               "--max-iterations", str(max_iterations), "--function-tolerance", repr(function_tolerance)]
    if solution is not None:
        command += ["--solution", str(solution)]
    return run_tagged(command, _TAG)


def run_closerange(problem):
    """One solve, its phases timed as bench_phases.py times the BAL solve's (the model's residuals with
    Jacobians count as "Jacobian", without as "cost"; metric_bundle's own work as "setup"): (result, wall
    time of the call, {phase: own time})."""
    options = dataclasses.replace(problem.options, threads=1, covariance=False)
    clock = Clock()
    undo = instrumented(clock)
    residuals, bundle = MetricModel.residuals, metric_module.metric_bundle
    MetricModel.residuals = clock.wrap(residuals, lambda args, kwargs: "Jacobian" if kwargs.get(
        "jacobians", args[3] if len(args) > 3 else True) else "cost")
    try:
        start = time.perf_counter()
        result = clock.wrap(bundle, "setup")(problem.network, problem.R, problem.centers, problem.points, options)
        wall = time.perf_counter() - start
    finally:
        MetricModel.residuals = residuals
        undo()
    return result, wall, dict(clock.own)


def roma_project(root):
    from tests import dbat
    folder = dbat.roma(Path(root) / "roma", calibrate=("f", "x0", "y0", "k1", "k2"), adjustment={"snooping": False})
    return load_project(folder)


def ring_project(_):
    project = ring_network(images=50, seed=0).project(seed=0, calibrate=("f", "x0", "y0", "k1", "k2"),
                                                      datum="inner-7")
    return dataclasses.replace(project, adjustment={"snooping": False})


PROBLEMS = {"roma": roma_project, "ring": ring_project}


def compare(name, problem, adjusted, args, folder):
    """Both solvers on ``problem`` from the same start; prints the comparison (module docstring)."""
    _, point, _, _, cameras, free = problem.arrays()
    print(f"\n== {name}: {len(problem.R)} images, {len(problem.points)} points, {len(point)} observations, free "
          f"{', '.join(CAMERA_PARAMETERS[i] for i in np.flatnonzero(free.any(axis=0)))}; datum "
          f"{problem.network.datum.value}; load {os.getloadavg()[0]:.2f}")
    bundle = adjusted.bundle
    print(f"   adjust run (covariances on, threads as set): {int(bundle.iterations)} iterations, solver "
          f"{float(bundle.adjustment.time_s):.2f} s, v^T P v / 2 = {float(bundle.adjustment.vtpv) / 2:.12g}, "
          f"{bundle.termination}")
    path = export(Path(folder) / f"{name}.txt", problem)
    initial = problem.cost(cameras, problem.R, problem.centers, problem.points) / 2
    ours = [run_closerange(problem) for _ in range(args.repeat)]
    result = ours[-1][0]
    times = [float(r.adjustment.time_s) for r, _, _ in ours]
    walls = [w for _, w, _ in ours]
    accepted = int(np.sum(result.adjustment.history["accepted"]))
    print(f"   closerange: initial {initial:.12g}, final {float(result.adjustment.vtpv) / 2:.12g}, "
          f"{int(result.iterations)} iterations ({accepted} accepted), solver {min(times):.3f}-{max(times):.3f} s, "
          f"call {min(walls):.3f}-{max(walls):.3f} s; {result.termination}")
    phases = {phase: min(own.get(phase, 0.0) for _, _, own in ours) for phase in ORDER}
    print("      closerange's phases (minima over the runs, own times): " + ", ".join(
        f"{phase} {phases[phase]:.3f}" for phase in ORDER if phases[phase] > 0) + " s")
    first = None
    for binary in args.binaries:
        for solver in args.solvers:
            for tol in args.function_tolerance:
                solution = ceres_runs(problem, path, Path(folder) / f"{name}-{binary}-{solver}-{tol}.txt", binary,
                                      solver, tol, args.repeat, initial, result, min(times), min(walls))
                if first is None and tol == min(args.function_tolerance):
                    first = (f"{binary} {solver} ftol {tol:g}", solution)
    invariants(problem, result, *first)


def ceres_runs(problem, path, out, binary, solver, tol, repeat, initial, result, ours, call):
    """``repeat`` runs of one Ceres setting, printed against closerange's; Ceres' solution."""
    final = float(result.adjustment.vtpv) / 2
    runs = [run_ceres(path, solver, tol, problem.options.max_iterations, solution=out,
                      binary=BUILD / binary) for _ in range(repeat)]
    r = runs[-1]
    solution = read_solution(out, len(problem.network.cameras), len(problem.R))
    at_ceres = problem.cost(*solution) / 2
    t = [x["time_s"] for x in runs]
    print(f"   {binary} {solver} ftol {tol:g}: initial {r['initial_cost']:.12g} (rel. "
          f"{r['initial_cost'] / initial - 1:+.1e}), final {r['final_cost']:.12g} (rel. to closerange "
          f"{r['final_cost'] / final - 1:+.2e}; closerange's cost there rel. {at_ceres / r['final_cost'] - 1:+.1e}), "
          f"{r['iterations']} iterations ({r['successful_steps']} successful), Solve {min(t):.3f}-{max(t):.3f} s, "
          f"process {min(x['process_s'] for x in runs):.3f} s; {r['termination']}: {r['message']}")
    fastest = min(runs, key=lambda x: x["time_s"])
    print(f"      Ceres' breakdown (fastest run): preprocessor {fastest['preprocessor_time_s']:.3f}, residuals "
          f"{fastest['residual_evaluation_time_s']:.3f}, Jacobians {fastest['jacobian_evaluation_time_s']:.3f}, "
          f"linear solver {fastest['linear_solver_time_s']:.3f}, minimizer {fastest['minimizer_time_s']:.3f}, "
          f"total {fastest['ceres_time_s']:.3f} s; Schur structure {fastest['schur_structure']}")
    print(f"      ratio closerange / Ceres (minima): solver {ours / min(t):.2f}, call {call / min(t):.2f}")
    return solution


def invariants(problem, result, label, solution):
    """The datum-invariant figures side by side: the interior orientation and the shape of the points."""
    ceres_cameras, _, _, X = solution
    free = problem.network.free_mask()
    print(f"   interior orientation (closerange | {label}):")
    for i in np.flatnonzero(free.any(axis=0)):
        ours_value, theirs = float(result.cameras[0, i]), float(ceres_cameras[0, i])
        print(f"      {CAMERA_PARAMETERS[i]:3s} {ours_value: .12g} | {theirs: .12g}  (diff {theirs - ours_value:+.2e})")
    fit = absolute_orientation(X, result.points)
    rms = float(np.sqrt(np.mean(np.sum((fit.transform(X) - result.points) ** 2, axis=1))))
    print(f"   shape: Ceres' points onto closerange's by a similarity (scale {float(fit.scale):.9f}): RMS {rms:.2e} "
          f"(object units; the points' extent {float(np.ptp(result.points, axis=0).max()):.3g})")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problems", nargs="+", default=["roma", "ring"], choices=sorted(PROBLEMS))
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--solvers", nargs="+", default=["DENSE_SCHUR", "SPARSE_SCHUR"])
    parser.add_argument("--function-tolerance", type=float, nargs="+", default=[1e-6, 1e-12])
    parser.add_argument("--binaries", nargs="+", default=[BINARY.name] + (["ceres_metric_native"] if (
        BUILD / "ceres_metric_native").exists() else []), help="programs in benchmarks/ceres_metric/build")
    parser.add_argument("--keep", type=Path, help="keep the exported problems and solutions here")
    args = parser.parse_args()
    print(f"one thread everywhere; each timing the range over {args.repeat} runs; load {os.getloadavg()}")
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.keep or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        for name in args.problems:
            problem, adjusted = capture(PROBLEMS[name](folder))
            compare(name, problem, adjusted, args, folder)


if __name__ == "__main__":
    main()
