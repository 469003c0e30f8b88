"""The result files of ``closerange adjust``: renderings of its figure set (``result.json``).

Files written into the output folder (decided here, documented in README):

* ``result.json``: the whole figure set (:meth:`closerange.pipeline.ProjectResult.statistics`);
* ``images.csv``: ``image,camera,X,Y,Z,sX,sY,sZ`` and the three angles with
  their standard deviations (names and unit from the project's output
  convention), the number of points and the RMS image residuals (mm); with
  image-variant interior orientation also each such parameter and its
  standard deviation (``x0,sx0`` in mm, and ``x0_px,sx0_px`` in a pixel
  project), empty for the images of other cameras;
* ``points.csv``: ``point,role,X,Y,Z,sX,sY,sZ,rays`` and, for check points,
  ``dX,dY,dZ`` (adjusted - given);
* ``residuals.csv``: ``image,point,x,y,vx,vy,wx,wy`` for every observation
  of the final adjustment, then the rejected ones with ``rejected = 1``
  (``v`` computed - observed, mm; ``w`` Baarda's statistic);
* ``report.html``: the self-contained report (:mod:`closerange.report.html`).

Nothing is written until every file is rendered; the folder is then
replaced as a whole (:func:`closerange.io.files.replace_folder`): an
interrupted run leaves the old results or the new ones, never a mix, and
the temporary folders of interrupted runs are removed by the next one.
Because the folder is replaced, it may hold nothing but result files: a
folder with other files (a project folder, say), or one holding a file the
project reads, is refused before anything is written.
"""
from __future__ import annotations

import json
from pathlib import Path

from ..exceptions import InputError
from ..io.files import csv_text, replace_folder

__all__ = ["write_results", "check_output_folder", "RESULT_FILES"]

RESULT_FILES = ("result.json", "images.csv", "points.csv", "residuals.csv", "report.html")


def _num(value):
    return "" if value is None else repr(float(value))


def _json(figures):
    """The figures as JSON, one top-level key a line: each value compact, so that json's C encoder writes it (an
    indented dump is pure Python, 10 s for the 181,122 observations of a 60-image project)."""
    return "{\n" + ",\n".join(f"{json.dumps(k)}: {json.dumps(v)}" for k, v in figures.items()) + "\n}\n"


def render_files(figures):
    """``{file name: text}`` of every result file (see the module docstring)."""
    from .html import render_html

    names = figures["angles"]["names"]
    observations = figures["observations"]
    variant = [(key, p) for key in ("interior_orientation", "interior_orientation_px")
               for p in dict.fromkeys(p for i in figures["images"] for p in i.get(key, {}))]
    images = csv_text(
        ["image", "camera", "X", "Y", "Z", "sX", "sY", "sZ"] + names + [f"s{a}" for a in names]
        + ["points", "rms_x", "rms_y"]
        + [c for key, p in variant for c in ((p, f"s{p}") if key == "interior_orientation" else
                                               (f"{p}_px", f"s{p}_px"))],
        [[i["image"], i["camera"], *map(_num, i["center"]), *map(_num, i["center_std"]), *map(_num, i["angles"]),
          *map(_num, i["angles_std"]), i["points"], *map(_num, i["rms_residual"])]
         + [_num(i.get(key, {}).get(p, {}).get(v)) for key, p in variant for v in ("value", "std")]
         for i in figures["images"]])
    check = {c["point"]: c["difference"] for c in figures["check_points"]}
    points = csv_text(
        ["point", "role", "X", "Y", "Z", "sX", "sY", "sZ", "rays", "dX", "dY", "dZ"],
        [[p["point"], p["role"], *map(_num, p["XYZ"]), *map(_num, p["std"]), p["rays"],
          *(map(_num, check[p["point"]]) if p["point"] in check else ("", "", ""))] for p in figures["points"]])
    residuals = csv_text(
        ["image", "point", "x", "y", "vx", "vy", "wx", "wy", "rejected"],
        list(zip(*(observations[c] if c in ("image", "point") else map(repr, observations[c])
                   for c in ("image", "point", "x", "y", "vx", "vy", "wx", "wy")), [0] * len(observations["x"])))
        + [[f["image"], f["point"], "", "", *map(_num, f["v"]), _num(f["w"]), "", 1]
           for f in figures["residuals"]["flagged"]])
    return {"result.json": _json(figures), "images.csv": images, "points.csv": points,
            "residuals.csv": residuals, "report.html": render_html(figures)}


def check_output_folder(directory, inputs=(), names=RESULT_FILES):
    """InputError unless ``directory`` may be replaced by a result folder: it does not exist, or holds only
    result files ``names`` (and the temporary files of older runs), and none of ``inputs`` (the files a project reads)
    lies in it."""
    directory = Path(directory)
    target = directory.resolve()
    for path in inputs:
        path = Path(path).resolve()
        if path == target or target in path.parents:
            raise InputError(f"the output folder {directory} {'is' if path == target else 'holds'} {path.name}, a "
                             "file the project reads: closerange replaces its output folder as a whole, so choose "
                             "another one")
    if not directory.is_dir():
        return
    others = sorted(p.name for p in directory.iterdir()
                    if p.name not in names and not p.name.startswith(tuple(f".{n}." for n in names)))
    if others:
        shown = ", ".join(others[:5]) + (f" and {len(others) - 5} more" if len(others) > 5 else "")
        raise InputError(f"the output folder {directory} holds files that are not closerange results ({shown}): "
                         "it is replaced as a whole, so choose a new or empty folder")


def write_results(figures, directory, inputs=()):
    """Replace the folder ``directory`` by the result files of ``figures``; returns their paths.

    ``inputs``: the files the project reads, never to be overwritten (see :func:`check_output_folder`).
    """
    check_output_folder(directory, inputs)
    return replace_folder(directory, render_files(figures))
