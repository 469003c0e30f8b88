"""closerange measure and calibrate on DBAT's real camcal photographs, against PhotoModeler's marks and DBAT's IO.

    python benchmarks/bench_dbat_photos.py [FOLDER]

FOLDER holds some or all of camcal's 21 photographs ``P8250021.JPG ... P8250041.JPG`` (Olympus C4040Z,
2272 x 1704 px; the DBAT toolbox's ``data/dbat/images/cam``; default: the 8 in
``tests/data/dbat-camcal-photos``). They show PhotoModeler's calibration grid: 10 x 10 dots 1/7 m apart, four
of them ringed control marks (``pmgrid:10x10:1/7``). Printed:

1. ``closerange measure``'s dots against PhotoModeler's marks of the same photographs (../shared/data/dbat-camcal,
   the measurements DBAT adjusted; same pixel frame, matched by position within 2 px): per image the marks
   found; that one closerange id matches one PhotoModeler id in every image; the differences (mean, RMS per
   axis, largest), and what is left of them after one affine map of all images' marks (6 parameters, a scale
   of the coordinates about the image centre in particular);
2. the self-calibration from closerange's own measurements, the nine parameters of DBAT's camcal run (f x0 y0
   b1 k1 k2 k3 p1 p2), (a) as DBAT adjusted its marks (the corrected points' residuals, no data snooping, the
   four control points fixed), (b) as ``closerange calibrate`` does (image residuals, Pope's data snooping)
   and (c) as (a) with closerange's measurements carried into PhotoModeler's frame by the affine map of 1,
   each against DBAT's published IO (tests/dbat.CAMCAL_IO): the difference in DBAT's standard deviations and in
   the difference's (both sd combined), and sigma0 in pixels (DBAT: 0.1615 px).
"""
import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from closerange.apps.calibrate import calibrate_project  # noqa: E402
from closerange.apps.measure import measure  # noqa: E402
from closerange.io.project import ImagePointTable  # noqa: E402
from tests import dbat  # noqa: E402

TARGET = "pmgrid:10x10:1/7"
PARAMETERS = ("f", "x0", "y0", "b1", "k1", "k2", "k3", "p1", "p2")


def compare(measurement, marks):
    """Per image the matched (closerange id, PhotoModeler id, difference px, PhotoModeler's mark px)."""
    rows = []
    for d in measurement.found:
        ids, xy = marks[d.image]
        i, j = dbat.match_marks(d.xy, xy)
        rows.append((d.image, len(ids), d.ids[i], ids[j], d.xy[i] - xy[j], xy[j]))
    return rows


def affine(marks_xy, difference, centre):
    """The affine map (6 parameters) of the marks (n, 2) that fits the differences (n, 2) best: ``difference =
    t + A (mark - centre)``; returns ``(t, A, residual (n, 2))``."""
    p = marks_xy - centre
    M = np.c_[np.ones(len(p)), p]
    coefficients = np.linalg.lstsq(M, difference, rcond=None)[0]
    return coefficients[0], coefficients[1:].T, difference - M @ coefficients


def published_comparison(camera):
    io = {k: (float(v), float(s)) for k, (v, s) in dbat.CAMCAL_IO.items()}
    return ("in DBAT's sd: " + " ".join(f"{k} {(camera[k] - v) / s:+.2f}" for k, (v, s) in io.items()) +
            "\n      in the difference's sd: " + " ".join(
                f"{k} {(camera[k] - v) / np.hypot(s, camera['std'][k]):+.2f}" for k, (v, s) in io.items()))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", nargs="?", type=Path,
                        default=Path(__file__).resolve().parents[1] / "tests" / "data" / "dbat-camcal-photos")
    args = parser.parse_args()
    paths = sorted(args.folder.glob("P82500*.JPG"))
    width, height, ps = dbat.camcal_format()
    t0 = time.perf_counter()
    m = measure(paths, TARGET, pixel_size=ps)
    print(f"{m.summary()}\n")
    marks = dbat.camcal_marks()
    rows = compare(m, marks)
    pairs = {}
    for image, n, ours, theirs, difference, _ in rows:
        print(f"  {image}: {len(ours)} of PhotoModeler's {n} marks found, difference mean {difference.mean(axis=0)} "
              f"RMS {np.sqrt(np.mean(difference ** 2, axis=0))} px")
        for a, b in zip(ours, theirs):
            pairs.setdefault(b, set()).add(a)
    print(f"one closerange id for each PhotoModeler id in every image: {all(len(v) == 1 for v in pairs.values())} "
          f"({len(pairs)} ids; the marks: " + ", ".join(f"{k} -> {sorted(pairs[k])[0]}" for k in
                                                          ("1001", "1002", "1003", "1004") if k in pairs) + ")")
    difference = np.concatenate([r[4] for r in rows])
    mark_xy = np.concatenate([r[5] for r in rows])
    length = np.linalg.norm(difference, axis=1)
    print(f"closerange - PhotoModeler over {len(difference)} marks: mean {difference.mean(axis=0).round(4)} px, RMS "
          f"{np.sqrt(np.mean(difference ** 2, axis=0)).round(4)} px per axis, length RMS "
          f"{np.sqrt(np.mean(length ** 2)):.4f} px, 50/90/99/100 %: {np.percentile(length, [50, 90, 99, 100]).round(3)}")
    t, A, residual = affine(mark_xy, difference, np.array([width, height]) / 2)
    print(f"after the affine map t {t.round(4)} px, A {A.round(6).tolist()} (per px): RMS "
          f"{np.sqrt(np.mean(residual ** 2, axis=0)).round(4)} px per axis, largest length "
          f"{np.linalg.norm(residual, axis=1).max():.3f} px")
    base = m.project(PARAMETERS, weights="equal")
    variants = {"(a) DBAT's adjustment": {"snooping": False, "residuals": "corrected"},
                "(b) closerange calibrate": {}}
    for name, adjustment in variants.items():
        cal = calibrate_project(dataclasses.replace(base, adjustment={**base.adjustment, **adjustment}), PARAMETERS)
        c = cal.camera
        print(f"\n{name}: {len(cal.result.images)} images, sigma0 {c['sigma0']:.4f} ({c['sigma0'] * base.cameras[0].sigma / ps:.4f} px), "
              f"{c['rejected']} rejected, RMS {c['rms_px']:.4f} px\n      {published_comparison(c)}")
    # (c): closerange's centres carried into PhotoModeler's frame by the affine map: x_pm = x - t - A (x - centre)
    t_img = base.image_points
    col_row = t_img.xy / (ps, -ps)
    mapped = col_row - t - (col_row - np.array([width, height]) / 2) @ A.T
    project = dataclasses.replace(base, image_points=ImagePointTable(t_img.image, t_img.point, mapped * (ps, -ps),
                                                                     t_img.sigma),
                                  adjustment={**base.adjustment, **variants["(a) DBAT's adjustment"]})
    c = calibrate_project(project, PARAMETERS).camera
    print(f"\n(c) as (a), closerange's centres in PhotoModeler's frame: sigma0 {c['sigma0']:.4f}\n      "
          f"{published_comparison(c)}")
    print(f"\ntime {time.perf_counter() - t0:.1f} s ({len(paths)} photographs)")


if __name__ == "__main__":
    main()
