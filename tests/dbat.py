"""The DBAT projects of the shared data as closerange project folders, with DBAT's published results.

The data are the Damped Bundle Adjustment Toolbox's demo projects (Börlin & Grussenmeyer 2013,
Photogrammetric Record 28(144); 2016, ISPRS Archives XLI-B5, 7-14), copied read-only into
``../shared/data/dbat-*``. Their published results are DBAT's own result files ("dbatreport"), which
ship with the toolbox (github.com/niclasborlin/dbat, release 0.9.2.0, ``data/*/dbatexports``); the
figures we compare with are quoted in :data:`PUBLISHED` with the file they come from.

Conversions (what a user does to bring these files into closerange):

* measurements are pixels, column right and row down from the upper-left corner: cameras get
  ``units = "pixels"`` with the pixel size of the format;
* principal points are given in mm from the upper-left corner with y down (PhotoModeler, DBAT):
  ``x0 = xp / ps`` (column), ``y0 = yp / ps`` (row);
* the distortion coefficients are PhotoModeler's backward Brown model in mm, acting on coordinates
  with y up (x right) from the principal point, as closerange's: unchanged in a mm camera. The sign of
  ``P2`` was decided by computation: with ``-P2`` the published sigma0 of the Prague camcal project
  (1.78095) becomes 1.858, with ``P2`` as given 1.781.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from closerange import Camera
from closerange.camera import Brown
from closerange.io.photomodeler import read_photomodeler
from closerange.io.project import (CameraSpec, DatumSpec, ImagePointTable, ImageSpec, ObjectPointTable, Project,
                                   write_project)

from .helpers import shared_data


@dataclass(frozen=True)
class Published:
    """A published DBAT result: sigma0 (unit weight), redundancy, the report it is quoted from."""

    sigma0: float
    redundancy: int
    source: str


#: DBAT 0.9.2.0 result files (data/.../dbatexports of the toolbox), "Sigma0" and "Redundancy" lines
PUBLISHED = {
    "camcal": Published(1.6148, 3725, "data/dbat/dbatexports/camcal-dbatreport.txt (cc px py as K1 K2 K3 P1 P2)"),
    "prague-fixed": Published(1.78095, 3734, "data/prague2016/cam/dbatexports/fixed-no-orient-dbatreport.txt"),
    "prague-weighted": Published(1.60984, 3734,
                                 "data/prague2016/cam/dbatexports/weighted-no-orient-dbatreport.txt"),
    "sxb": Published(0.984904, 64, "data/prague2016/sxb/dbatexports/w-op0-no-orient-dbatreport.txt"),
    "sxb-smart": Published(1.07447, 1267, "data/prague2016/sxb/dbatexports/wsmart-no-orient-dbatreport.txt"),
    "roma": Published(0.623075, 101806, "data/dbat/dbatexports/roma-dbatreport.txt (no calibration)"),
    "roma-selfcal": Published(0.566548, 101797, "data/dbat/dbatexports/roma-dbatreport-selfcal.txt (cc px py as K1 "
                                                "K2 K3 P1 P2)"),
    "roma-imagevariant": Published(0.502538, 101679, "data/dbat/dbatexports/roma-dbatreport-imagevariant.txt (cc as "
                                                     "K1 K2 K3 P1 P2 per camera, px py per image)"),
}


#: DBAT's published self-calibration of camcal (data/dbat/dbatexports/camcal-dbatreport.txt): value and deviation
#: as printed, in closerange's terms (mm; y0 up: DBAT's py 2.61329 is y down from the corner; b1 = DBAT's aspect "as")
CAMCAL_IO = {"f": ("7.457", "0.00105"), "x0": ("3.61546", "0.00082"), "y0": ("-2.61329", "0.00098"),
             "k1": ("0.00458861", "2.21e-05"), "k2": ("-4.51351e-05", "2.65e-06"), "k3": ("-2.05253e-06", "1.01e-07"),
             "p1": ("-6.12803e-05", "3.52e-06"), "p2": ("-4.41172e-05", "3.94e-06"), "b1": ("0.000389598", "2.08e-05")}


def camcal_format():
    """camcal's image width and height (px) and pixel size (mm: the sensor height over the rows), from DBAT's
    camera file ``c4040z.xml``."""
    xml = shared_data("dbat-camcal") / "c4040z.xml"
    w, h = (int(v) for v in _xml(xml, "image").split(","))
    return w, h, float(_xml(xml, "sensor").split(",")[1]) / h


def camcal_photographs():
    """camcal's photographs: ``{image id (str, as camcal's project names them): file name}``, from
    ``images/images.txt``."""
    return {str(int(i)): Path(path).name for i, path in _rows(shared_data("dbat-camcal", "images", "images.txt"), 2)}


def camcal_marks():
    """PhotoModeler's marks of camcal's photographs: ``{file name: (point ids (k,) str, column and row (k, 2) px,
    corner origin)}``."""
    marks = np.array(_rows(shared_data("dbat-camcal", "measurements", "markpts.txt"), 4), dtype=float)
    return {name: (marks[marks[:, 0] == int(i), 1].astype(int).astype(str), marks[marks[:, 0] == int(i), 2:4])
            for i, name in camcal_photographs().items()}


def match_marks(xy, marks_xy, radius=2.0):
    """Pairs ``(i, j)`` of detections ``xy`` (k, 2) and marks (h, 2), each the other's nearest within ``radius``
    pixels: two index arrays."""
    d = np.linalg.norm(np.asarray(xy, dtype=float)[:, None] - np.asarray(marks_xy, dtype=float)[None], axis=-1)
    if not d.size:
        return np.zeros(0, dtype=int), np.zeros(0, dtype=int)
    j = np.argmin(d, axis=1)
    i = np.flatnonzero((np.argmin(d, axis=0)[j] == np.arange(len(j))) & (d[np.arange(len(j)), j] < radius))
    return i, j[i]


def _rows(path, columns):
    """The comma-separated numeric rows of a DBAT text file (comments '#' skipped), as (k, columns)."""
    text = Path(path).read_text()
    rows = [line.split(",") for line in text.splitlines() if line.strip() and not line.lstrip().startswith("#")]
    return [[c.strip() for c in row[:columns]] for row in rows]


def _xml(path, tag):
    return re.search(f"<{tag}>([^<]*)</{tag}>", Path(path).read_text()).group(1)


def _pixel_camera(name, f, xp, yp, ps, sigma_px, calibrate=(), k=(0.0, 0.0, 0.0), p=(0.0, 0.0), fmt=None,
                  per_image=()):
    """A pixel camera from PhotoModeler/DBAT values in mm (principal point from the upper-left, y down)."""
    distortion = Brown(k1=k[0], k2=k[1], k3=k[2], p1=p[0], p2=p[1])
    camera = Camera(f, xp, -yp, distortion)
    return CameraSpec(name, camera, tuple(calibrate), sigma_px * ps, units="pixels", pixel_size=ps, format=fmt,
                      calibrate_per_image=tuple(per_image))


def _project(name, camera, images, marks, objects, datum="control", adjustment=None):
    """marks: (image, point, col, row[, sigma_col, sigma_row]) rows in pixels; objects: (point, X, Y, Z, sX, sY,
    sZ, role) rows. The residuals are DBAT's (and PhotoModeler's): of the corrected points (``residuals =
    "corrected"``), which closerange's default replaces by the image residuals when b1 or b2 is calibrated."""
    ps = camera.pixel_size
    marks = list(marks)
    img = np.array([str(r[0]) for r in marks])
    pt = np.array([str(r[1]) for r in marks])
    cr = np.array([[float(r[2]), float(r[3])] for r in marks])
    s = np.array([[float(r[4]), float(r[5])] if len(r) > 4 else [camera.sigma / ps] * 2 for r in marks])
    table = ImagePointTable(img, pt, cr * ps * [1.0, -1.0], s * ps)
    objects = list(objects)
    ob = ObjectPointTable([str(o[0]) for o in objects], [o[1:4] for o in objects],
                          [o[4:7] for o in objects], [o[7] for o in objects])
    return Project(name, [camera], [ImageSpec(str(i), camera.name) for i in images], table, ob,
                   DatumSpec(datum), angle_convention="omega-phi-kappa",
                   adjustment={"residuals": "corrected", **(adjustment or {})})


def camcal(folder, calibrate=("f", "x0", "y0", "b1", "k1", "k2", "k3", "p1", "p2"), weighted=False,
           adjustment=None):
    """DBAT's camera calibration project (21 images, 96 targets, 4 control points of a 1 m square) as a user
    starts it: the EXIF focal length 7.5 mm, the principal point at the centre of the format, no distortion."""
    root = shared_data("dbat-camcal")
    w, h, ps = camcal_format()
    camera = _pixel_camera("C4040Z", float(_xml(root / "c4040z.xml", "focal")), w * ps / 2, h * ps / 2, ps, 0.1,
                           calibrate, fmt=(w * ps, h * ps))
    marks = _rows(root / "measurements" / "markpts.txt", 5)
    marks = [(int(i), int(p), x, y, s, s) for i, p, x, y, s in marks]
    ref = _rows(root / "reference" / ("camcal-weighted.txt" if weighted else "camcal-fixed.txt"), 6)
    objects = [(int(r[0]), float(r[2]), float(r[3]), float(r[4]), *([float(r[5])] * 3 if weighted else [np.nan] * 3),
                "control") for r in ref]
    images = sorted({m[0] for m in marks})
    return write_project(_project("dbat-camcal", camera, images, marks, objects, adjustment=adjustment), folder)


def _pmexport(path):
    """Camera (f, xp, yp, format w, h, K1 K2 K3 P1 P2 in mm), image size (px) and mark points ``(photo (1-based),
    id, x, y, sx, sy)`` of a PhotoModeler text export, read by closerange's own reader."""
    export = read_photomodeler(path)
    marks = [(int(photo) + 1, int(i), *xy, *sd) for photo, i, xy, sd in
             zip(export.mark_photo, export.mark_id, export.marks.tolist(), export.mark_std.tolist())]
    return export.camera.tolist(), export.image_size, marks


def prague_camcal(folder, weighted=False, adjustment=None):
    """The camcal project of the Prague 2016 paper with PhotoModeler's calibrated camera fixed."""
    root = shared_data("dbat-camcal", "prague2016-cam")
    kind = "weighted" if weighted else "fixed"
    (f, xp, yp, fw, fh, *kp), (w, h), marks = _pmexport(root / "pmexports" / f"{kind}-no-orient-pmexport.txt")
    ps = fw / w
    camera = _pixel_camera("C4040Z", f, xp, yp, ps, 1.0, (), kp[:3], kp[3:], fmt=(fw, fh))
    ref = _rows(root / "ref" / f"ctrlpts-{kind}.txt", 8)
    objects = [(int(r[0]), *map(float, r[2:5]), *(map(float, r[5:8]) if weighted else [np.nan] * 3), "control")
               for r in ref]
    images = sorted({m[0] for m in marks})
    return write_project(_project(f"prague2016-cam-{kind}", camera, images, marks, objects, adjustment=adjustment),
                         folder)


def sxb(folder, smart=False, check=(), adjustment=None):
    """The small aerial block of Strasbourg (5 images, 16 surveyed points, weighted control, coordinates near
    1e6 m), with PhotoModeler's camera fixed; ``smart``: with the 1,149 automatic tie points; ``check``: point
    ids held out as check points."""
    root = shared_data("dbat-sxb")
    (f, xp, yp, fw, fh, *kp), (w, h), _ = _pmexport(root / "prague2016-sxb" / "pmexports" /
                                                    "w-op0-no-orient-pmexport.txt")
    ps = fw / w
    camera = _pixel_camera("RMK", f, xp, yp, ps, 1.0, (), kp[:3], kp[3:], fmt=(fw, fh))
    marks = [(int(i), int(p), x, y) for p, i, x, y in _rows(root / "measurements" / "markpts.txt", 4)]
    if smart:
        marks += [(int(i), int(p), x, y) for p, i, x, y in _rows(root / "measurements" / "smartpts.txt", 4)]
    ref = _rows(root / "reference" / "sxb-control.txt", 8)
    objects = [(int(r[0]), *map(float, r[2:5]), *map(float, r[5:8]), "check" if str(int(r[0])) in check else "control")
               for r in ref]
    images = sorted({m[0] for m in marks})
    return write_project(_project("dbat-sxb", camera, images, marks, objects, adjustment=adjustment), folder)


def roma(folder, calibrate=(), adjustment=None, per_image=()):
    """The Roma project (60 images of a building, 26,321 points, no control) in the inner-7 datum, the camera
    as DBAT's camera file gives it; ``per_image``: the parameters calibrated per image."""
    root = shared_data("dbat-roma")
    xml = root / "cameras" / "EOS5DMarkII.xml"
    w, h = (int(v) for v in _xml(xml, "image").split(","))
    ps = float(_xml(xml, "sensor").split(",")[1]) / h
    xp, yp = (float(v) for v in _xml(xml, "pp").split(","))
    k = [float(v) for v in _xml(xml, "K").split(",")]
    p = [float(v) for v in _xml(xml, "P").split(",")]
    camera = _pixel_camera("EOS5D", float(_xml(xml, "cc")), xp, yp, ps, 1.0, calibrate, k, p, fmt=(w * ps, h * ps),
                           per_image=per_image)
    marks = [(int(i), int(p), x, y) for i, p, x, y in _rows(root / "measurements" / "markpts.txt", 4)]
    images = sorted({m[0] for m in marks})
    return write_project(_project("dbat-roma", camera, images, marks, [], datum="inner-7", adjustment=adjustment),
                         folder)
