"""Ceres' own BAL bundle adjustment, the faithful peer of closerange's bundle.

:func:`solve_with_native_ceres` runs the C++ program ``benchmarks/ceres_bal``
(build it first, see ``benchmarks/ceres_bal/README.md``): Ceres with one
parameter block of 9 per camera (angle-axis rotation, translation, f, k1, k2)
and one of 3 per point, the autodiff ``SnavelyReprojectionError`` of Ceres'
``examples/bundle_adjuster``, no loss, nothing fixed, Levenberg-Marquardt,
Ceres' default (automatic) ordering, which eliminates the points first, so
DENSE_SCHUR and SPARSE_SCHUR run Ceres' Schur code specialised for BAL
(``2,3,9``). Its cost is exactly :func:`closerange.io.bal.cost` (Snavely's
residual, whatever the sign of the depth).

Unlike ``_ceres.py`` (pycolmap + pyceres), this is the problem as Ceres' BAL
example sets it up; use it for the timings.

Run ``python benchmarks/_ceres_native.py [PROBLEM.txt ...]`` for a check of
the initial and final costs against closerange's on BAL files.
"""
from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from closerange.io.bal import BALProblem, cost, read_bal, write_bal

__all__ = ["BINARY", "run_tagged", "solve_with_native_ceres"]

HERE = Path(__file__).resolve().parent
BINARY = HERE / "ceres_bal" / "build" / "ceres_bal"
_TAG = "CERES_BAL_RESULT "


def solve_with_native_ceres(problem_or_path, linear_solver="DENSE_SCHUR", threads=1, max_iterations=100,
                            function_tolerance=1e-6, gradient_tolerance=1e-10, parameter_tolerance=1e-8,
                            return_solution=False):
    """Solve a BAL problem with Ceres' own BAL setup (the ``ceres_bal`` program).

    Parameters
    ----------
    problem_or_path : closerange.io.bal.BALProblem or str or Path
        A problem (written to a temporary file with :func:`closerange.io.bal.write_bal`,
        which round-trips every double) or a BAL file (``.bz2`` is decompressed by
        :func:`closerange.io.bal.read_bal` and written out as text first).
    linear_solver : {"DENSE_SCHUR", "SPARSE_SCHUR", "ITERATIVE_SCHUR", ...}
        Ceres' ``linear_solver_type`` (SPARSE_SCHUR uses SuiteSparse).
    threads : int
        Ceres' ``num_threads``.
    max_iterations, function_tolerance, gradient_tolerance, parameter_tolerance
        Ceres' stopping rules (its defaults, except 100 iterations instead of 50).
    return_solution : bool
        Also return the solved problem as ``solution`` (a BALProblem).

    Returns
    -------
    dict
        ``initial_cost``, ``final_cost`` (Ceres' ``1/2 sum r^2``, squared pixels),
        ``iterations`` (successful + unsuccessful steps), ``time_s`` (wall time of
        ``ceres::Solve``), ``ceres_time_s`` (the Summary's total time), ``termination``
        and ``message``, plus the other figures of the program's JSON line
        (``preprocessor_time_s``, ``linear_solver_time_s``, ``ceres_version`` ...),
        ``process_s`` (wall time of the whole program: reading and building included)
        and, with ``return_solution``, ``solution``.

    Raises
    ------
    FileNotFoundError
        The program is not built (the message says how to build it).
    RuntimeError
        The program failed or printed no result.
    """
    if not BINARY.exists():
        raise FileNotFoundError(
            f"{BINARY} is not built: run `apt-get update && apt-get install -y libceres-dev cmake g++`, then "
            f"`cmake -S {BINARY.parent.parent} -B {BINARY.parent} -DCMAKE_BUILD_TYPE=Release && "
            f"cmake --build {BINARY.parent}` (see benchmarks/ceres_bal/README.md)")
    with tempfile.TemporaryDirectory(prefix="ceres_bal_") as folder:
        if not isinstance(problem_or_path, BALProblem) and str(problem_or_path).endswith(".bz2"):
            problem_or_path = read_bal(problem_or_path)  # the program reads plain text only
        if isinstance(problem_or_path, BALProblem):
            problem, path = problem_or_path, write_bal(Path(folder) / "problem.txt", problem_or_path)
        else:
            problem, path = None, Path(problem_or_path)
        out = Path(folder) / "solution.txt"
        command = [str(BINARY), str(path), "--linear-solver", linear_solver, "--threads", str(threads),
                   "--max-iterations", str(max_iterations), "--function-tolerance", repr(function_tolerance),
                   "--gradient-tolerance", repr(gradient_tolerance),
                   "--parameter-tolerance", repr(parameter_tolerance)]
        if return_solution:
            command += ["--solution", str(out)]
        result = run_tagged(command, _TAG)
        if return_solution:
            problem = read_bal(path) if problem is None else problem
            values = np.array(out.read_text().split(), dtype=float)
            c = 9 * problem.n_cameras
            result["solution"] = BALProblem(problem.camera_index, problem.point_index, problem.xy,
                                            values[:c].reshape(-1, 9), values[c:].reshape(-1, 3),
                                            name=problem.name)
    return result


def run_tagged(command, tag):
    """Run a Ceres program of ``benchmarks/`` (``ceres_bal``, ``ceres_metric``): its result line (the JSON after
    ``tag``) as a dict, with ``process_s``, the wall time of the whole process.

    Raises
    ------
    RuntimeError
        The program failed or printed no result (its message).
    """
    start = time.perf_counter()
    run = subprocess.run(command, capture_output=True, text=True)
    process_s = time.perf_counter() - start
    lines = [line for line in run.stdout.splitlines() if line.startswith(tag)]
    if not lines:
        raise RuntimeError(f"{Path(command[0]).name} failed (exit {run.returncode}): "
                           f"{run.stderr.strip() or run.stdout.strip()}")
    result = json.loads(lines[-1][len(tag):])
    result["process_s"] = process_s
    return result


def main(paths):
    for path in paths:
        problem = read_bal(path)
        initial = cost(problem)
        print(f"{Path(path).name}: {problem.n_cameras} cameras, {problem.n_points} points, "
              f"{problem.observations} observations; closerange's initial cost {initial!r}")
        for kind in ("DENSE_SCHUR", "SPARSE_SCHUR"):
            r = solve_with_native_ceres(path, linear_solver=kind, return_solution=True)
            check = cost(r["solution"])
            print(f"  {kind:<12} initial {r['initial_cost']!r} (rel. diff {r['initial_cost'] / initial - 1:+.1e}), "
                  f"final {r['final_cost']!r} (closerange's cost there: rel. diff {check / r['final_cost'] - 1:+.1e}), "
                  f"{r['iterations']} iterations, {r['time_s']:.3f} s (Ceres' total {r['ceres_time_s']:.3f} s), "
                  f"{r['termination']}")


if __name__ == "__main__":
    main(sys.argv[1:] or [str(HERE.parent / ".." / "shared" / "data" / "bal" / "problem-49-7776-pre.txt")])
