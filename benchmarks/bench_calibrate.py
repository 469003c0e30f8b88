"""closerange calibrate against cv2.calibrateCamera on rendered ChArUco photographs, and a Monte Carlo of its precision.

    python benchmarks/bench_calibrate.py [--sets 40] [--images 10] [--tilt 15 55] [--weights equal]
                                         [--parameters f,x0,y0,k1,k2,k3,p1,p2,b1 ...] [--seed 0]

Every set renders ``images`` photographs (640 x 480 px, 0.005 mm pixels) of a
9 x 7 ChArUco board (20 mm squares, 15 mm markers) through a known camera with
closerange's backward Brown distortion (:mod:`closerange.simulate.photographs`:
f 4.2 mm, principal point 2 px off the centre, k1 k2 p1 p2, k3 = b1 = b2 = 0,
about 4.4 px of distortion at the image corners), from random poses ``tilt``
degrees off the board's normal, any roll, with blur (0.6 px) and grey-value
noise (1.5); the noise and poses are new in every set. Each set is measured
once (:func:`closerange.apps.measure.measure`) and calibrated by closerange
(:func:`closerange.apps.calibrate.calibrate_project`, data snooping) with each
``--parameters`` set (default: the old default seven, the default nine, Fraser's
ten), and by ``cv2.calibrateCamera`` on the same detections with its default
model (fx fy cx cy k1 k2 p1 p2 k3) and with one focal length, k1 k2 p1 p2
(``CALIB_FIX_ASPECT_RATIO | CALIB_FIX_K3``). ``--distortion`` replaces the truth's
distortion (e.g. ``-1.5e-2 3e-4 0 2e-4 -1e-4``: about 23 px at the corners).

Printed: per set the reprojection RMS of OpenCV's default and, per parameter
set, closerange's RMS over the detections data snooping kept divided by OpenCV's
default on those same detections; then per parameter set the distribution of
that ratio (min, 5 %, median, 95 %, max, the share of sets <= 1) beside the
ratio the parameter count predicts for noise alone, ``sqrt((n - u) / (n - u_cv))``
(n image coordinates, u unknowns), and OpenCV's same-model RMS over its default;
the RMS of closerange's error against the truth per parameter, its mean predicted
standard deviation and their ratio (1 when the predicted precision is honest),
the share within 3 predicted sd, the mean error in sd; the share of the sets
whose parameters pass DBAT's significance test (k3, b1, b2: truth 0); OpenCV's default's RMS error of fy, cx, cy
(as closerange's f, x0, y0: its distortion is another model); times.
"""
import argparse
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

import closerange as cr
from closerange.apps.calibrate import DEFAULT_PARAMETERS, calibrate_project
from closerange.apps.measure import measure
from closerange.bundle.metric import CAMERA_PARAMETERS, camera_vector
from closerange.simulate.photographs import board_views, write_board_photographs

PS, SIZE = 0.005, (640, 480)
TRUTH = cr.Camera(4.2, 322 * PS, -236 * PS, cr.Brown(k1=-3e-3, k2=6e-5, p1=2e-4, p2=-1e-4))
TARGET = "charuco:9x7:20:15:4X4_50"
SETS = ("f,x0,y0,k1,k2,p1,p2", ",".join(DEFAULT_PARAMETERS), "f,x0,y0,k1,k2,k3,p1,p2,b1,b2")
OPENCV_UNKNOWNS = 9  # fx fy cx cy k1 k2 p1 p2 k3, and 6 per image


def opencv(measurement, flags=0, kept=None, full=False):
    """cv2.calibrateCamera's RMS (and its camera matrix when ``full``)."""
    result = cv2.calibrateCamera(*measurement.opencv_points(kept), SIZE, None, None, flags=flags)
    return result[:2] if full else result[0]


def percentiles(values):
    return " ".join(f"{v:.5f}" for v in np.percentile(values, [0, 5, 50, 95, 100]))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sets", type=int, default=40)
    parser.add_argument("--images", type=int, default=10)
    parser.add_argument("--tilt", type=float, nargs=2, default=(15.0, 55.0))
    parser.add_argument("--weights", default="equal", choices=("equal", "detector"))
    parser.add_argument("--parameters", nargs="+", default=SETS, help="closerange's calibrated parameter sets")
    parser.add_argument("--distortion", type=float, nargs=5, metavar=("K1", "K2", "K3", "P1", "P2"),
                        help="the truth's distortion instead of the default's (mm)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    camera = TRUTH if args.distortion is None else cr.Camera(TRUTH.f, TRUTH.x0, TRUTH.y0, cr.Brown(
        **dict(zip(("k1", "k2", "k3", "p1", "p2"), args.distortion))))
    models = [tuple(p.split(",")) for p in args.parameters]
    board = cv2.aruco.CharucoBoard((9, 7), 20.0, 15.0, cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))
    truth = dict(zip(CAMERA_PARAMETERS, camera_vector(camera)))
    errors, stds, ratios, predicted, significant = ([[] for _ in models] for _ in range(5))
    same_ratio, cv_errors, times = [], [], {"render": 0.0, "measure": 0.0, "closerange": 0.0, "opencv": 0.0}
    print(f"{args.sets} sets of {args.images} views, tilt {args.tilt[0]:g}-{args.tilt[1]:g} deg, weights "
          f"{args.weights}, distortion {camera.distortion}; parameter sets: " + "; ".join(f"[{q}] {' '.join(p)}" for q, p in enumerate(models)))
    print("  set  points  OpenCV default RMS px   closerange / OpenCV default on the same detections (rejected)")
    with tempfile.TemporaryDirectory() as tmp:
        for s in range(args.sets):
            t0 = time.perf_counter()
            R, C = board_views(args.images, (90.0, -70.0, 0.0), (220.0, 300.0), args.tilt, seed=(args.seed, s))
            paths = write_board_photographs(Path(tmp) / f"set{s}", board, camera, R, C, SIZE, PS, seed=(args.seed, s),
                                            supersample=2, blur=0.6, noise=1.5)
            t1 = time.perf_counter()
            m = measure(paths, TARGET, pixel_size=PS, focal=4.0)
            times["render"] += t1 - t0
            times["measure"] += time.perf_counter() - t1
            t2 = time.perf_counter()
            default, K = opencv(m, full=True)
            cv_errors.append([K[1, 1] * PS - truth["f"], (K[0, 2] + 0.5) * PS - truth["x0"],
                              -(K[1, 2] + 0.5) * PS - truth["y0"]])
            same_ratio.append(opencv(m, cv2.CALIB_FIX_ASPECT_RATIO | cv2.CALIB_FIX_K3) / default)
            times["opencv"] += time.perf_counter() - t2
            line = []
            for q, parameters in enumerate(models):
                t3 = time.perf_counter()
                cal = calibrate_project(m.project(parameters, weights=args.weights), parameters, measurement=m)
                times["closerange"] += time.perf_counter() - t3
                c = cal.camera
                observations = cal.result.statistics().to_dict()["observations"]
                kept = opencv(m, 0, set(zip(observations["image"], observations["point"]))) if c["rejected"] \
                    else default
                ratios[q].append(cal.rms_px / kept)
                n, images = 2 * int(cal.kept.sum()), len(cal.result.images)
                predicted[q].append(np.sqrt((n - len(parameters) - 6 * images) / (n - OPENCV_UNKNOWNS - 6 * images)))
                errors[q].append([c[p] - truth[p] for p in parameters])
                stds[q].append([c["std"][p] for p in parameters])
                significant[q].append([c["significance"].get(p, {}).get("significant", True) for p in parameters])
                line.append(f"{ratios[q][-1]:.5f} ({c['rejected']})")
            print(f"  {s:3d}  {len(cal.kept):6d}  {default:.5f}                " + "  ".join(line), flush=True)
    print(f"\nreprojection RMS, closerange / OpenCV default on the same detections; OpenCV one focal length k1 k2 p1 "
          f"p2 / OpenCV default: min 5 % median 95 % max {percentiles(same_ratio)}")
    for q, parameters in enumerate(models):
        e, sd, ok = np.array(errors[q]), np.array(stds[q]), np.array(significant[q])
        print(f"\n[{q}] {' '.join(parameters)}: RMS ratio min 5 % median 95 % max {percentiles(ratios[q])}, "
              f"<= 1 in {100 * np.mean(np.array(ratios[q]) <= 1):.0f} % of the sets; predicted by the parameter "
              f"count {np.mean(predicted[q]):.5f}")
        rmse, mean_sd = np.sqrt(np.mean(e ** 2, axis=0)), np.sqrt(np.mean(sd ** 2, axis=0))
        print("  parameter  truth        RMS error   predicted sd  ratio  within 3 sd  mean error / sd  significant")
        for k, p in enumerate(parameters):
            print(f"  {p:3s}       {truth[p]: .4e}  {rmse[k]:.3e}   {mean_sd[k]:.3e}    {rmse[k] / mean_sd[k]:.3f}  "
                  f"{100 * np.mean(np.abs(e[:, k]) < 3 * sd[:, k]):5.1f} %      {np.mean(e[:, k] / sd[:, k]):+.2f}"
                  f"            {100 * np.mean(ok[:, k]):5.1f} %")
    cv = np.sqrt(np.mean(np.array(cv_errors) ** 2, axis=0))
    print(f"\nOpenCV default's RMS error against the truth (fy, cx, cy as closerange's f, x0, y0): f {cv[0]:.3e} x0 "
          f"{cv[1]:.3e} y0 {cv[2]:.3e} mm")
    print("\ntimes per set: " + ", ".join(f"{k} {v / args.sets:.2f} s" for k, v in times.items()))


if __name__ == "__main__":
    main()
