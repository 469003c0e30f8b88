"""Where the time of a BAL solve goes: closerange phase by phase, against Ceres' own breakdown, in one run.

    python benchmarks/bench_phases.py [--sizes 20x2000 100x20000 300x60000] [--bal FILE ...] [--repeat 3]
                                      [--no-process]

One thread everywhere (BLAS, numba and Ceres). For each problem (the synthetic
networks of ``_synthetic_bal.py``, seed 0, and the real BAL files; default
the ladybug problem-49-7776) closerange's :func:`closerange.bundle.bal.solve_bal`
runs ``--repeat`` times in this process (after a warm-up, so numba's first call
is not in it) with its phases timed by wrappers around the functions that do
them (:data:`PHASES`; the time of a phase is its own, the phases it calls
excluded):

* setup: the problem's conversion, validation, structure (groups, pairs) and
  the result (``solve_bal``'s own time, :class:`_Problem` and ``run``);
* Jacobian: the model's residuals with their Jacobians;
* normal equations: the blocks ``J^T W J``, ``J^T W v`` per image and point;
* Schur: the elimination of the points, the reduced system assembled;
* factorisation: the reduced system solved (Cholesky, equilibration);
* back substitution: the points' corrections;
* cost: the cost at the trial steps (residuals only);
* covariance: cofactor matrices (BAL: off);
* Python: the rest of the iteration (step tests, the trust region, history).

``kernel="auto"``: the compiled kernels (numba), loaded before the timings;
with ``--numpy-path`` each problem is also solved once with
``kernel="numpy"``, the path of ``closerange bal`` below 25,000 observations
(a new process for one problem, where numba's start would cost more).

Ceres (the ``benchmarks/ceres_bal`` program, DENSE_SCHUR and SPARSE_SCHUR, same
tolerances) reports its own: preprocessor, Jacobian evaluation, residual
evaluation, linear solver (Schur elimination, factorisation and back
substitution together) and the rest of its minimiser. Each figure is the
minimum over the repeats (the machine is shared: minima are the least
disturbed), the total too (so the phases need not add up to it exactly).

Unless ``--no-process``, the fixed costs of a new process are measured too
(bytecode cached, as for an installed package), each the minimum of
``--repeat`` runs: ``python -c pass``; the imports of
``closerange bal`` (the CLI and the BAL solver); numba's share (its import
and the first call of the kernels, from the on-disk cache, and compiling
them without one); and the wall time of the whole ``closerange bal FILE``
process against the ``ceres_bal FILE`` process on the 20-image problem and
ladybug: a first run (numba's cache empty) and a second one.
"""
from __future__ import annotations

import argparse
import functools
import json
import os
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_name] = "1"

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import numpy as np  # noqa: E402

from closerange.bundle import bal, problem, schur, solver  # noqa: E402
from closerange.io.bal import read_bal, write_bal  # noqa: E402

DATA = HERE.parent / ".." / "shared" / "data" / "bal"
SRC = HERE.parent / "src"

#: phase -> the functions (module or class, attribute) whose own time it is
PHASES = {
    "setup": [(bal, "solve_bal"), (problem._Problem, "from_observations"), (solver._Network, "run"),
              (problem._Problem, "_check_structure"), (problem._Problem, "_build_structure"),
              (problem._Problem, "pair_onehot"), (solver._Network, "result")],
    "Jacobian": [],  # bal.SnavelyModel.residuals with jacobians (see _wrap_residuals)
    "normal equations": [(solver, "normal_equations")],
    "Schur": [(schur, "reduce_points"), (schur, "_reduce_compiled"), (schur, "_reduced_matrix"),
              (schur, "_reduced_blocks"), (schur, "_inverse_points")],
    "factorisation": [(schur, "_solve_reduced")],
    "back substitution": [(schur, "back_substitute")],
    "cost": [(solver, "cost_at"), (solver, "residual_system")],
    "covariance": [(solver, "covariance_system")],
    "Python": [(solver._Network, "_iterate")],
}
ORDER = ["setup", "Jacobian", "normal equations", "Schur", "factorisation", "back substitution", "cost",
         "covariance", "Python"]
CERES = [("preprocessor_time_s", "setup"), ("jacobian_evaluation_time_s", "Jacobian"),
         ("linear_solver_time_s", "linear solver"), ("residual_evaluation_time_s", "cost")]


class Clock:
    """Own time per phase: a wrapped function's time less that of the wrapped functions it calls."""

    def __init__(self):
        self.own, self._stack = defaultdict(float), []

    def wrap(self, function, phase):
        @functools.wraps(function)
        def timed(*args, **kwargs):
            name = phase(args, kwargs) if callable(phase) else phase
            start = time.perf_counter()
            self._stack.append(0.0)
            try:
                return function(*args, **kwargs)
            finally:
                elapsed = time.perf_counter() - start
                inner = self._stack.pop()
                self.own[name] += elapsed - inner
                if self._stack:
                    self._stack[-1] += elapsed
        return timed


def instrumented(clock):
    """Wrap the functions of :data:`PHASES` (those that exist) with ``clock``; returns an undo function."""
    saved = []
    for phase, places in PHASES.items():
        for owner, name in places:
            value = vars(owner).get(name)
            if value is None:
                continue
            saved.append((owner, name, value))
            if isinstance(value, classmethod):
                setattr(owner, name, classmethod(clock.wrap(value.__func__, phase)))
            else:
                setattr(owner, name, clock.wrap(value, phase))
    original = bal.SnavelyModel.residuals
    saved.append((bal.SnavelyModel, "residuals", original))
    bal.SnavelyModel.residuals = clock.wrap(
        original, lambda args, kwargs: "Jacobian" if kwargs.get("jacobians", args[3] if len(args) > 3 else True)
        else "cost")

    def undo():
        for owner, name, value in saved:
            setattr(owner, name, value)
    return undo


def closerange_phases(problem_, repeat, kernel="auto"):
    """Minimum over ``repeat`` solves of each phase's time and of the total; the last result."""
    runs = []
    for _ in range(repeat):
        clock = Clock()
        undo = instrumented(clock)
        try:
            start = time.perf_counter()
            result = bal.solve_bal(problem_, threads=1, options={"kernel": kernel})
            total = time.perf_counter() - start
        finally:
            undo()
        own = dict(clock.own)
        own["Python"] = own.get("Python", 0.0) + total - sum(own.values())  # (the remainder: ~0)
        runs.append((total, own))
    best = {phase: min(run[1].get(phase, 0.0) for run in runs) for phase in ORDER}
    best["total"] = min(run[0] for run in runs)
    return best, result


def ceres_phases(path, kind, repeat):
    from _ceres_native import solve_with_native_ceres

    runs = [solve_with_native_ceres(path, linear_solver=kind, threads=1) for _ in range(repeat)]
    best = {label: min(r[key] for r in runs) for key, label in CERES}
    best["other minimiser"] = min(r["minimizer_time_s"] - r["linear_solver_time_s"] - r["residual_evaluation_time_s"]
                                  - r["jacobian_evaluation_time_s"] for r in runs)
    best["total"] = min(r["time_s"] for r in runs)
    return best, runs[-1]


def _wall(command, env=None, repeat=1, before=None):
    """Minimum wall time (s) of ``repeat`` runs of a command (``before()`` called ahead of each run)."""
    best = np.inf
    for _ in range(repeat):
        if before is not None:
            before()
        start = time.perf_counter()
        run = subprocess.run(command, env=env, capture_output=True, text=True)
        elapsed = time.perf_counter() - start
        if run.returncode != 0:
            raise RuntimeError(f"{' '.join(map(str, command))} failed: {run.stderr.strip()[-500:]}")
        best = min(best, elapsed)
    return best


_NUMBA_PROBE = """
import time, sys
t0 = time.perf_counter()
import numba
t1 = time.perf_counter()
sys.path.insert(0, {here!r})
from _synthetic_bal import synthetic_problem
from closerange.bundle.bal import solve_bal
p = synthetic_problem(5, 50, seed=1)[0]
t2 = time.perf_counter(); solve_bal(p, options={{"kernel": "numba"}}); t3 = time.perf_counter()
solve_bal(p, options={{"kernel": "numba"}}); t4 = time.perf_counter()
print(t1 - t0, (t3 - t2) - (t4 - t3))
"""


def process_costs(files, repeat):
    """The fixed costs of a new process and the wall time of ``closerange bal`` against ``ceres_bal``."""
    from _ceres_native import BINARY

    env = dict(os.environ, PYTHONPATH=str(SRC) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("PYTHONDONTWRITEBYTECODE", None)  # bytecode cached, as for an installed package
    python = sys.executable
    out = {"python -c pass": _wall([python, "-c", "pass"], env, repeat),
           "imports of closerange bal": _wall([python, "-c", "import closerange.cli, closerange.bundle.bal"],
                                              env, repeat)}
    with tempfile.TemporaryDirectory(prefix="numba_cache_") as cache:
        cached = dict(env, NUMBA_CACHE_DIR=cache)
        probe = [python, "-c", _NUMBA_PROBE.format(here=str(HERE))]
        first = subprocess.run(probe, env=cached, capture_output=True, text=True, check=True).stdout.split()
        warm = [subprocess.run(probe, env=cached, capture_output=True, text=True, check=True).stdout.split()
                for _ in range(repeat)]
    out["numba import"] = min(float(w[0]) for w in warm)
    out["numba first call, from the cache"] = min(float(w[1]) for w in warm)
    out["numba first call, compiling"] = float(first[1])
    walls = {}
    closerange = [python, "-m", "closerange", "bal"]
    for path in files:
        with tempfile.TemporaryDirectory(prefix="numba_cache_") as cache:
            cached = dict(env, NUMBA_CACHE_DIR=cache)
            walls[Path(path).name] = {
                "closerange bal, first run": _wall(closerange + [str(path)], cached),
                "closerange bal, second run": _wall(closerange + [str(path)], cached, repeat),
                "ceres_bal DENSE_SCHUR": _wall([str(BINARY), str(path), "--linear-solver", "DENSE_SCHUR"], env,
                                               repeat),
                "ceres_bal SPARSE_SCHUR": _wall([str(BINARY), str(path), "--linear-solver", "SPARSE_SCHUR"], env,
                                                repeat)}
    return out, walls


def problems(sizes, files, folder):
    """(name, problem, path of its text file) for the synthetic sizes and the BAL files."""
    from _synthetic_bal import synthetic_problem

    for size in sizes:
        c, n = (int(v) for v in size.lower().split("x"))
        start = synthetic_problem(c, n, seed=0)[0]
        path = write_bal(Path(folder) / f"synthetic-{c}-{n}.txt", start)
        yield f"synthetic {c} / {n}", start, path
    for f in files:
        yield Path(f).name, read_bal(f), Path(f)


def _table(name, problem_, ours, theirs, result, ceres_runs):
    print(f"\n== {name}: {problem_.n_cameras} cameras, {problem_.n_points} points, {problem_.observations} "
          f"observations; closerange {result.iterations} iterations, final cost {result.final_cost:.10e}")
    for kind, (_, run) in ceres_runs.items():
        print(f"   Ceres {kind}: {run['iterations']} iterations, final cost {run['final_cost']:.10e}")
    print(f"  {'closerange phase':<20} {'s':>8} {'share':>6}   {'Ceres phase':<16} "
          + " ".join(f"{k:>13}" for k in ceres_runs))
    left = ORDER + ["total"]
    right = [label for _, label in CERES] + ["other minimiser"]
    right += [""] * (len(left) - 1 - len(right)) + ["total"]  # the totals on one line
    for phase, label in zip(left, right):
        text = f"  {phase:<20} {ours[phase]:8.3f} {ours[phase] / ours['total']:6.1%}"
        if label:
            text += f"   {label:<16} " + " ".join(f"{theirs[k][label]:13.3f}" for k in theirs)
        print(text)
    best = min(t["total"] for t in theirs.values())
    print(f"  closerange / fastest Ceres: {ours['total'] / best:.2f} (per iteration: closerange "
          f"{ours['total'] / result.iterations * 1e3:.0f} ms)")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", nargs="*", default=["20x2000", "100x20000", "300x60000"])
    parser.add_argument("--bal", nargs="*", default=[str(DATA / "problem-49-7776-pre.txt")])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--no-process", action="store_true", help="Skip the fixed costs of a new process.")
    parser.add_argument("--numpy-path", action="store_true", help="Also solve each problem once with kernel='numpy'.")
    args = parser.parse_args()
    print(f"bench_phases: 1 thread; numpy {np.__version__}; load average {os.getloadavg()[0]:.2f} on "
          f"{os.cpu_count()} cores; {time.strftime('%Y-%m-%d %H:%M')}; minima of {args.repeat} runs")
    from _synthetic_bal import synthetic_problem

    # numba's first call (the kernels loaded from their cache, or compiled) outside the timings
    bal.solve_bal(synthetic_problem(5, 50, seed=1)[0], threads=1, options={"kernel": "numba"})
    summary = {}
    with tempfile.TemporaryDirectory(prefix="bench_phases_") as folder:
        walls_for = []
        for name, problem_, path in problems(args.sizes, args.bal, folder):
            ours, result = closerange_phases(problem_, args.repeat)
            runs = {kind: ceres_phases(path, kind + "_SCHUR", args.repeat) for kind in ("DENSE", "SPARSE")}
            theirs = {kind: r[0] for kind, r in runs.items()}
            _table(name, problem_, ours, theirs, result, runs)
            summary[name] = {"closerange": ours, "ceres": theirs, "iterations": result.iterations}
            if args.numpy_path:
                plain, other = closerange_phases(problem_, 1, kernel="numpy")
                print(f"  closerange, numpy path (kernel='numpy'): {plain['total']:.3f} s, {other.iterations} "
                      f"iterations, final cost {other.final_cost:.10e}")
                summary[name]["numpy path"] = plain["total"]
            if name.startswith("synthetic 20 /") or "49-7776" in name:
                walls_for.append(path)
        if not args.no_process:
            fixed, walls = process_costs(walls_for, args.repeat)
            print("\n== a new process (s)")
            for key, value in fixed.items():
                print(f"  {key:<36} {value:8.3f}")
            for name, figures in walls.items():
                print(f"  {name}:")
                for key, value in figures.items():
                    print(f"    {key:<34} {value:8.3f}")
                best = min(figures["ceres_bal DENSE_SCHUR"], figures["ceres_bal SPARSE_SCHUR"])
                print(f"    closerange / fastest ceres_bal: first run "
                      f"{figures['closerange bal, first run'] / best:.2f}, second "
                      f"{figures['closerange bal, second run'] / best:.2f}")
            summary["process"] = {"fixed": fixed, "walls": walls}
    print("\nBENCH_PHASES " + json.dumps(summary))


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
