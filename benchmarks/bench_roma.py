"""`closerange adjust` on DBAT's Roma project (60 images, 26,321 points, 181,122 observations), phase by phase.

The project is converted from ../shared/data/dbat-roma as tests/dbat.py does (inner-7 datum, the camera of
DBAT's camera file, f x0 y0 k1 k2 calibrated, data snooping off), then run as `closerange adjust` runs it:
load, orientation without approximate values, bundle, figures, result files. Prints each phase's time and the
whole run against the bundle's own time (issue 10: at most 3 times).

    python benchmarks/bench_roma.py [--calibrate f,x0,y0,k1,k2] [--keep DIR]
"""
import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from closerange.io.project import load_project  # noqa: E402
from closerange.report.results import write_results  # noqa: E402
from closerange.pipeline import adjust_project  # noqa: E402
from tests import dbat  # noqa: E402


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calibrate", default="f,x0,y0,k1,k2")
    parser.add_argument("--keep", type=Path, help="write the project and results here")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = args.keep or Path(tmp)
        folder = dbat.roma(root / "roma", calibrate=tuple(p for p in args.calibrate.split(",") if p),
                           adjustment={"snooping": False})
        marks = {}
        t0 = time.perf_counter()
        project = load_project(folder)
        marks["load"] = time.perf_counter()
        result = adjust_project(project, progress=lambda step: marks.setdefault(step.split(":")[0],
                                                                                 time.perf_counter()))
        marks["figures"] = time.perf_counter()
        write_results(result.statistics().to_dict(), root / "results")
        t1 = time.perf_counter()
    bundle = float(result.bundle.adjustment.time_s)
    order = ["load", "orientation", "bundle adjustment", "data snooping", "figures"]
    stamps = [t0] + [marks[k] for k in order] + [t1]
    names = ["load project", "index", "orientation", "bundle (with setup)", "statistics and figures",
             "write result files"]
    print(f"roma, calibrate {args.calibrate or 'nothing'}: sigma0 {result.bundle.sigma0:.6g}, redundancy "
          f"{int(result.bundle.redundancy)}, {int(result.bundle.adjustment.iterations)} iterations")
    for name, a, b in zip(names, stamps[:-1], stamps[1:]):
        print(f"  {name:24s} {b - a:7.2f} s")
    with_setup = stamps[4] - stamps[3]
    print(f"  {'whole run':24s} {t1 - t0:7.2f} s = {(t1 - t0) / bundle:.2f} x the solver's own {bundle:.2f} s, "
          f"{(t1 - t0) / with_setup:.2f} x the bundle with its setup and covariances ({with_setup:.2f} s)")


if __name__ == "__main__":
    main()
