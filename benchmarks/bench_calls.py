"""What one call costs: the orientation steps per call and batched, against the peers' per-call time.

    python benchmarks/bench_calls.py [--problems 500] [--repeats 3] [--seed S] [--profile]

The incremental orientation of a network calls resection, relative and
absolute orientation once per image and step, so the time of one call (with
its validation, closed-form start, conditioned refinement and statistics) is
what a user pays. On the noise-free problem sets of benchmarks/_problems.py
(the sets of bench_orient.py), one thread, one process, every method timed
``--repeats`` times in turn (the machine may be shared: the range is shown):

* space resection, 25 points, R uniform over SO(3): (a) one
  ``closerange.resection`` call per problem (the array path, the numba
  kernel with ``Options(kernel="numba")``, and the default options, which
  take the kernel wherever numba is installed), (b) one batched call (the
  array path, and the default ``"auto"``: the kernel), (c) OpenCV
  ``solvePnP(SOLVEPNP_SQPNP)`` per problem, (d) PoseLib
  ``estimate_absolute_pose`` per problem (P3P RANSAC with local optimisation and
  refinement: PoseLib has no all-points closed form for the calibrated pose),
  minimum 10 RANSAC trials as bench_orient.py uses them;
* relative orientation, 30 points: closerange per call and batched; OpenCV
  ``findEssentialMat`` (RANSAC) + ``recoverPose``; OpenCV's linear 8-point
  fundamental matrix on every point + ``recoverPose``; PoseLib
  ``estimate_relative_pose`` (10 trials);
* absolute orientation, 4-20 points: closerange per call and batched
  (padded, zero weights); Umeyama's closed form in numpy per call and batched;
  OpenCV ``estimateAffine3D(force_rotation=True)`` (Umeyama).

Each table gives the wall time per problem (min - max over the repeats), the
ratio of the medians to the reference peer, the process CPU time per problem
(the least over the repeats, less disturbed by other work on the machine) and
its ratio, and the worst error against the truth (rotation rad, position
relative), so that speed is compared at equal accuracy. ``--profile`` adds where one resection call spends its time
(cProfile, the closerange functions by cumulative time); ``--compile`` the time a new process takes to compile the
resection kernel (numba's disk cache in a fresh temporary folder) and to load it from that cache.
"""
import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"  # before numpy is imported: one thread everywhere

import argparse  # noqa: E402
import cProfile  # noqa: E402
import pstats  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_orient import (  # noqa: E402
    K_matrix,
    poselib,
    poselib_camera,
    pose_from_cv,
    relative_from_cv,
    umeyama,
    umeyama_batched,
)
from _problems import (  # noqa: E402
    absolute_problems,
    direction_error,
    object_size,
    relative_problems,
    resection_problems,
    rotation_error,
)

from closerange import lsq  # noqa: E402
from closerange.orient.absolute import absolute_orientation  # noqa: E402
from closerange.orient.relative import relative_orientation  # noqa: E402
from closerange.orient.resection import resection  # noqa: E402

cv2.setNumThreads(1)
TRIALS = 10  # minimum RANSAC trials of PoseLib (the problems have no outliers)


def _timed(run, repeats):
    """(wall seconds and process CPU seconds of each repeat, the last result) of ``run()``."""
    seconds, cpu, result = [], [], None
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        result = run()
        seconds.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return seconds, cpu, result


def _table(title, count, methods, repeats, error, reference):
    """Time every method ``repeats`` times in turn, then print us per problem and the errors."""
    times = {name: [] for name, _ in methods}
    cpu = {name: [] for name, _ in methods}
    results = {}
    for _ in range(repeats):  # interleaved, so a busy spell of the machine hits every method
        for name, run in methods:
            seconds, processor, results[name] = _timed(run, 1)
            times[name] += seconds
            cpu[name] += processor
    median = {name: np.median(t) for name, t in times.items()}
    print(f"\n== {title}")
    print(f"  {'method':<46}{'us/problem (min - max)':>24}{'/ ' + reference[:14]:>18}{'CPU us min':>11}"
          f"{'CPU ratio':>10}{'worst err':>11}")
    for name, _ in methods:
        t = np.array(times[name]) * 1e6 / count
        c = np.array(cpu[name]) * 1e6 / count
        print(f"  {name:<46}{t.min():>11.1f} - {t.max():<10.1f}{median[name] / median[reference]:>18.2f}"
              f"{c.min():>11.1f}{min(cpu[name]) / min(cpu[reference]):>10.2f}{error(results[name]):>11.1e}")
    return {name: (np.array(t) * 1e6 / count) for name, t in times.items()}


def _stack(results, convert):
    """Per-problem results as stacked arrays (NaN for a failure)."""
    out = []
    for r in results:
        try:
            out.append(convert(r))
        except Exception:  # noqa: BLE001 - an unusable answer is a failure
            out.append(None)
    first = next(o for o in out if o is not None)
    return [np.stack([np.full(np.shape(f), np.nan) if o is None else o[k] for o in out])
            for k, f in enumerate(first)]


def resection_table(count, seed, repeats):
    p = resection_problems(seed, count)
    xy, XYZ, camera = p.image_points, p.object_points, p.camera
    size = object_size(XYZ)
    K = K_matrix(camera)
    xy_cv = np.ascontiguousarray(xy * [1.0, -1.0])

    def error(result):
        R, C = result
        return np.nanmax(np.maximum(rotation_error(R, p.R), np.linalg.norm(C - p.center, axis=-1) / size))

    def single(kernel):
        options = lsq.Options(kernel=kernel)
        return lambda: _stack([resection(a, b, camera, options=options) for a, b in zip(xy, XYZ)],
                              lambda r: (r.R, r.center))

    def batched(kernel):
        def run():
            eo = resection(xy, XYZ, camera, options=lsq.Options(kernel=kernel))
            return eo.R, eo.center
        return run

    def sqpnp():
        return _stack([cv2.solvePnP(b, a, K, None, flags=cv2.SOLVEPNP_SQPNP) for a, b in zip(xy_cv, XYZ)],
                      lambda r: pose_from_cv(cv2.Rodrigues(r[1])[0], r[2]))

    methods = [("closerange.resection, per problem (array path)", single("numpy")),
               ("closerange.resection, per problem, kernel=numba", single("numba")),
               ("closerange.resection, per problem, default options", single("auto")),
               ("closerange.resection, batched (array path)", batched("numpy")),
               ("closerange.resection, batched (auto: numba)", batched("auto")),
               ("OpenCV solvePnP SQPNP, per problem", sqpnp)]
    if poselib is not None:
        cam, ransac = poselib_camera(camera), {"max_reproj_error": 1e-4, "min_iterations": TRIALS}
        methods.append(("PoseLib estimate_absolute_pose, per problem", lambda: _stack(
            [poselib.estimate_absolute_pose(a, b, cam, ransac, {}) for a, b in zip(xy_cv, XYZ)],
            lambda r: pose_from_cv(r[0].R, r[0].t))))
    times = _table(f"space resection: {count} noise-free problems, 25 points, R uniform over SO(3)", count, methods,
                   repeats, error, "OpenCV solvePnP SQPNP, per problem")
    bare, _, _ = _timed(lambda: [cv2.solvePnP(b, a, K, None, flags=cv2.SOLVEPNP_SQPNP) for a, b in zip(xy_cv, XYZ)],
                        repeats)
    bare = np.array(bare) * 1e6 / count
    batched_time = times["closerange.resection, batched (auto: numba)"]
    print(f"  the SQPNP call alone (its rvec, tvec not converted to R and centre): {bare.min():.1f} - {bare.max():.1f} "
          f"us/problem; batched (auto: numba) / it: {np.median(batched_time) / np.median(bare):.2f} (medians), "
          f"{batched_time.min() / bare.min():.2f} (minima)")
    return times


def relative_table(count, seed, repeats):
    p = relative_problems(seed, count)
    xy1, xy2, camera = p.image_points1, p.image_points2, p.camera
    base = np.linalg.norm(p.baseline, axis=-1)
    K = K_matrix(camera)
    p1, p2 = np.ascontiguousarray(xy1 * [1.0, -1.0]), np.ascontiguousarray(xy2 * [1.0, -1.0])

    def error(result):
        R, B = result
        return np.nanmax(np.maximum(rotation_error(R, p.R), direction_error(B, p.baseline)))

    def ransac(a, b):
        E, mask = cv2.findEssentialMat(a, b, K, method=cv2.RANSAC, prob=0.999, threshold=1e-4)
        return cv2.recoverPose(E[:3], a, b, K, mask=mask)

    def eight_point(a, b):
        fundamental, _ = cv2.findFundamentalMat(a, b, cv2.FM_8POINT)
        return cv2.recoverPose(K.T @ fundamental @ K, a, b, K)

    methods = [
        ("closerange.relative_orientation, per problem", lambda: _stack(
            [relative_orientation(a, b, camera, base=c) for a, b, c in zip(xy1, xy2, base)],
            lambda r: (r.R, r.baseline))),
        ("closerange.relative_orientation, batched", lambda: (lambda r: (r.R, r.baseline))(
            relative_orientation(xy1, xy2, camera, base=base))),
        ("OpenCV findEssentialMat RANSAC + recoverPose", lambda: _stack(
            [ransac(a, b) for a, b in zip(p1, p2)], lambda r: relative_from_cv(r[1], r[2]))),
        ("OpenCV 8-point + recoverPose", lambda: _stack(
            [eight_point(a, b) for a, b in zip(p1, p2)], lambda r: relative_from_cv(r[1], r[2]))),
    ]
    if poselib is not None:
        cam, options = poselib_camera(camera), {"max_epipolar_error": 1e-4, "min_iterations": TRIALS}
        methods.append(("PoseLib estimate_relative_pose", lambda: _stack(
            [poselib.estimate_relative_pose(a, b, cam, cam, options, {}) for a, b in zip(p1, p2)],
            lambda r: relative_from_cv(r[0].R, r[0].t))))
    return _table(f"relative orientation: {count} noise-free pairs, 30 points", count, methods, repeats, error,
                  "OpenCV findEssentialMat RANSAC + recoverPose")


def absolute_table(count, seed, repeats):
    p = absolute_problems(seed, count)
    model, obj, n = p.model_points, p.object_points, p.n
    used = (np.arange(model.shape[1]) < n[:, None]).astype(float)
    inputs = [(m[:k], o[:k]) for m, o, k in zip(model, obj, n)]

    def error(result):
        s, R, t = result
        position = np.maximum(np.abs(s / p.scale - 1), np.linalg.norm(t - p.translation, axis=-1) / p.size)
        return np.nanmax(np.maximum(rotation_error(R, p.R), position))

    fields = lambda r: (r.scale, r.R, r.translation)  # noqa: E731
    methods = [
        ("closerange.absolute_orientation, per problem", lambda: _stack(
            [absolute_orientation(a, b) for a, b in inputs], fields)),
        ("closerange.absolute_orientation, batched (padded)", lambda: fields(absolute_orientation(model, obj, used))),
        ("Umeyama closed form (numpy), per problem", lambda: _stack([umeyama(a, b) for a, b in inputs],
                                                                     lambda r: r)),
        ("Umeyama closed form (numpy), batched", lambda: umeyama_batched(model, obj, used)),
        ("OpenCV estimateAffine3D (Umeyama), per problem", lambda: _stack(
            [cv2.estimateAffine3D(a, b, force_rotation=True) for a, b in inputs],
            lambda r: (r[1], r[0][:, :3], r[0][:, 3]))),
    ]
    return _table(f"absolute orientation: {count} noise-free problems, 4-20 points", count, methods, repeats, error,
                  "OpenCV estimateAffine3D (Umeyama), per problem")


def profile_resection(count, seed, kernel):
    """Where one resection call spends its time: the closerange functions by cumulative time."""
    p = resection_problems(seed, count)
    xy, XYZ, camera = p.image_points, p.object_points, p.camera
    options = lsq.Options(kernel=kernel)
    resection(xy[0], XYZ[0], camera, options=options)
    profiler = cProfile.Profile()
    profiler.enable()
    for a, b in zip(xy, XYZ):
        resection(a, b, camera, options=options)
    profiler.disable()
    stats = pstats.Stats(profiler)
    rows = [(value[3], value[0], f"{Path(key[0]).name}:{key[2]}") for key, value in stats.stats.items()
            if "closerange" in key[0]]
    total = max(r[0] for r in rows)
    print(f"\n== one resection call (kernel={kernel}), {count} calls under cProfile (which inflates Python "
          "overhead): closerange functions by cumulative time")
    for cumulative, calls, name in sorted(rows, reverse=True)[:20]:
        print(f"  {name:<48}{1e6 * cumulative / count:>9.0f} us/call{100 * cumulative / total:>7.1f} %"
              f"{calls / count:>7.1f} calls/call")


_FIRST_CALL = """
import time
t = time.perf_counter()
import numpy as np
from closerange import Camera, lsq
from closerange.orient.resection import resection
camera = Camera(50.0)
XYZ = np.random.default_rng(0).uniform(-10, 10, (2, 8, 3)) + [0, 0, -50.0]  # in front of a camera at 0
t0 = time.perf_counter()
resection(camera.project(np.eye(3), np.zeros(3), XYZ), XYZ, camera, options=lsq.Options(kernel="numba"))
print(time.perf_counter() - t0, t0 - t)
"""


def compile_time():
    """Seconds of the first kernel call in a new process: compiling (an empty disk cache), then loading."""
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        for what in ("compile (empty numba cache)", "load from the disk cache"):
            t = time.perf_counter()
            first, imports = map(float, subprocess.run([sys.executable, "-c", _FIRST_CALL], env=env, check=True,
                                                       capture_output=True, text=True).stdout.split())
            print(f"  resection kernel, {what:<30}{first:7.2f} s (the process {time.perf_counter() - t:.2f} s, "
                  f"imports {imports:.2f} s)")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problems", type=int, default=500)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--profile", action="store_true", help="profile one resection call")
    parser.add_argument("--steps", default="resection,relative,absolute")
    parser.add_argument("--compile", action="store_true", help="time the kernel's first compilation and loading")
    args = parser.parse_args()
    print(f"bench_calls: {args.problems} problems, {args.repeats} repeats, seed {args.seed}; one thread; "
          f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    warm = resection_problems(args.seed, 2)
    for kernel in ("numpy", "numba"):  # imports and caches (the kernel's compilation) before the clock
        resection(warm.image_points, warm.object_points, warm.camera, options=lsq.Options(kernel=kernel))
    tables = {"resection": resection_table, "relative": relative_table, "absolute": absolute_table}
    for step in args.steps.split(","):
        tables[step](args.problems, args.seed, args.repeats)
    if args.compile:
        print("\n== the first call of a new process")
        compile_time()
    if args.profile:
        for kernel in ("numpy", "numba"):
            profile_resection(min(args.problems, 200), args.seed, kernel)


if __name__ == "__main__":
    main()
