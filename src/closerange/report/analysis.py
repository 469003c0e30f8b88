"""The HTML reports of a network design (pre-analysis) and of a Monte Carlo run.

Each is one self-contained page rendering a dict (the ``design.json`` and
Monte Carlo schemas, ``kind`` ``"design"`` and ``"montecarlo"``), built from
the same pieces as the adjustment report (:mod:`closerange.report._page`):
inline CSS, figures as base64 PNG data URIs, the small script that counts
the figures that loaded, user strings (project, image and point names,
problems, reasons) HTML-escaped. No photogrammetry is computed here: the
values are the dict's, converted for display only (standard deviations of
an object in metres are shown in mm).

Design report: summary (with the plan's problems, if any, highlighted);
Figure 1, the network in 3D with every point coloured by the largest
semi-axis of its error ellipsoid; the worst points; the images' predicted
standard deviations; all points.

Monte Carlo report: summary (trials, converged share, workers, time, the
noise); the ratios empirical / predicted standard deviation summarised
(check points, all points, images; outside 0.9-1.1 in red) and as plots
(Figure 1 per point and axis, check points highlighted; Figure 2 per image
and parameter); data snooping with gross errors; failed trials; the tables
of points and images.
"""
from __future__ import annotations

import math

import numpy as np

from ..exceptions import InputError
from ..io.files import write_text_atomic
from . import plots
from ._page import _check_keys, _decimals, _document, _e, _figure, _fixed, _floats, _keyvalue, _pm_columns, _table

__all__ = ["render_design", "render_montecarlo", "write_design_report", "write_montecarlo_report", "BAND"]

#: where an empirical / predicted ratio is expected (issue 6: 1000 trials, check points within 0.9-1.1)
BAND = (0.9, 1.1)

_DESIGN = {
    None: ("kind", "project", "object_units", "sigma_mm", "time_s", "angles", "images", "points", "worst_points",
           "problems"),
    "angles": ("convention", "unit", "names"),
}
_MONTECARLO = {
    None: ("kind", "project", "object_units", "trials", "seed", "workers", "converged", "time_s", "angles", "noise",
           "points", "images", "ratio_summary", "snooping", "failures"),
    "angles": ("convention", "unit", "names"),
    "noise": ("image", "gross_errors", "gross_size", "control"),
}


def _checked(d, required, kind):
    schema = f"the {kind} schema (closerange.simulate.{'design' if kind == 'design' else 'montecarlo'})"
    _check_keys(d, required, kind, schema)
    if d["kind"] != kind:
        raise InputError(f"{kind} dict has kind {d['kind']!r}, expected {kind!r}")


# --------------------------------------------------------------------------
# numbers
# --------------------------------------------------------------------------
def _length_unit(d):
    """(factor, unit) in which lengths of the object are shown: mm for an object in metres."""
    return (1000.0, "mm") if d["object_units"] == "m" else (1.0, d["object_units"])


def _std(value):
    """A standard deviation to two significant digits; 0 (a fixed value) as 'fixed'."""
    if value is None or not math.isfinite(value):
        return "n/a"
    if value == 0:
        return '<span class="fixed">fixed</span>'
    return _fixed(value, _decimals(value))


def _signed(value):
    """A value (e.g. a mean error) to two significant digits."""
    if value is None or not math.isfinite(value):
        return "n/a"
    return "0" if value == 0 else _fixed(value, _decimals(abs(value)))


def _ratio(value):
    """A ratio to three decimals, red outside :data:`BAND`."""
    if value is None or not math.isfinite(value):
        return "n/a"
    text = f"{value:.3f}"
    return text if BAND[0] <= value <= BAND[1] else f'<span class="bad">{text}</span>'


def _time(seconds):
    return "n/a" if seconds is None else f"{seconds:.3g} s" if seconds < 1000 else f"{seconds:.0f} s"


def _scaled(rows, key, width, scale):
    """``_floats`` of rows[key] with the first columns (lengths) multiplied by ``scale`` (a list per column)."""
    return _floats(rows, key, width) * np.asarray(scale, dtype=float)


def _parameters(d):
    """Headers of the six exterior orientation parameters and their display scale."""
    factor, unit = _length_unit(d)
    angles = d["angles"]
    headers = [f"X0 ({_e(unit)})", f"Y0 ({_e(unit)})", f"Z0 ({_e(unit)})"] + [
        f"{_e(n)} ({_e(angles['unit'])})" for n in angles["names"]]
    return headers, [factor] * 3 + [1.0] * 3


def _roles(points):
    roles = [p.get("role") for p in points]
    return (f"{len(roles)} ({roles.count('control')} control, {roles.count('check')} check, "
            f"{roles.count('tie')} tie)")


def _alert(title, items):
    return (f'<div class="alert"><h3>{title}</h3><ul>' + "".join(f"<li>{_e(i)}</li>" for i in items)
            + "</ul></div>")


# --------------------------------------------------------------------------
# the design report
# --------------------------------------------------------------------------
def _design_summary(d):
    factor, unit = _length_unit(d)
    run = d.get("run") or {}
    pairs = [("project", _e(d["project"])), ("images", str(len(d["images"]))), ("points", _roles(d["points"])),
             ("image sigma", "varying" if d["sigma_mm"] is None else f"{d['sigma_mm']:g} mm"),
             ("precision", "a priori (sigma0 = 1), from the normal equations at the truth; no noise drawn")]
    if run:
        pairs += [("observations / unknowns", f"{_e(run.get('observations'))} / {_e(run.get('unknowns'))}"),
                  ("redundancy", _e(run.get("redundancy"))), ("datum", _e(run.get("datum"))),
                  ("iterations", f"{_e(run.get('iterations'))}: {_e(run.get('termination'))}")]
    axes = _floats(d["points"], "axes", 3)[:, 0] * factor
    free = np.isfinite(axes) & (axes > 0)
    if free.any():
        worst = d["worst_points"][0] if d["worst_points"] else ""
        pairs.append(("largest semi-axis", f"median {_std(float(np.median(axes[free])))}, max "
                                           f"{_std(float(axes[free].max()))} {_e(unit)}"
                                           + (f" (point {_e(worst)})" if worst else "")))
    pairs += [("time", _time(d["time_s"])),
              ("units", f"object {_e(d['object_units'])}, standard deviations {_e(unit)}, image mm, angles "
                        f"{_e(d['angles']['unit'])} ({_e(d['angles']['convention'])})")]
    parts = [_keyvalue(pairs)]
    if d["problems"]:
        parts.append(_alert(f"{len(d['problems'])} problem(s) of the plan (left out of the pre-analysis)",
                            d["problems"]))
    if d.get("warnings"):
        parts.append(f"<h3>Warnings ({len(d['warnings'])})</h3><ul class=\"warn\">"
                     + "".join(f"<li>{_e(w)}</li>" for w in d["warnings"]) + "</ul>")
    return "\n".join(parts)


def _design_network(d, number):
    images, points = d["images"], d["points"]
    if not images and not points:
        return "<p>Nothing to draw: no image and no point.</p>", 0
    factor, unit = _length_unit(d)
    axes = _floats(points, "axes", 3)[:, 0] * factor
    fig = plots.precision_figure(_floats(images, "center", 3), _floats(images, "view", 3),
                                 _floats(points, "XYZ", 3), axes, [i["image"] for i in images],
                                 title=f"{d['project']}: predicted precision", units=d["object_units"],
                                 value_label=f"largest semi-axis, 1 sigma ({unit})")
    caption = (f"The {len(images)} perspective centres (triangles) with their viewing directions (arrows) and the "
               f"{len(points)} object points, coloured by the largest semi-axis of their 1-sigma error ellipsoid "
               f"({_e(unit)}; the colour bar); fixed control points as orange squares.")
    return _figure(fig, number, "3D view of the network, points coloured by their predicted precision", caption), 1


def _point_rows(points, factor):
    std = _floats(points, "std", 3) * factor
    axes = _floats(points, "axes", 3) * factor
    return [[_std(v) for v in s] + [_std(v) for v in a] for s, a in zip(std.tolist(), axes.tolist())]


def _worst_points(d):
    factor, unit = _length_unit(d)
    by_id = {p["point"]: p for p in d["points"]}
    worst = [by_id[p] for p in d["worst_points"] if p in by_id]
    if not worst:
        return "<p>No point with a predicted precision (all are fixed).</p>"
    u = _e(unit)
    rows = [[str(i + 1), _e(p["point"]), _e(p.get("role", "")), _e(p.get("rays", ""))] + cells
            for i, (p, cells) in enumerate(zip(worst, _point_rows(worst, factor)))]
    headers = ["#", "point", "role", "rays", f"σX ({u})", f"σY ({u})", f"σZ ({u})", f"a1 ({u})", f"a2 ({u})",
               f"a3 ({u})"]
    return ("<p>The points with the largest semi-axis a1 of the error ellipsoid (a1 &ge; a2 &ge; a3, 1 sigma).</p>"
            + _table(headers, rows, [1, 0, 0, 1] + [1] * 6))


def _design_images(d):
    images = d["images"]
    if not images:
        return "<p>No image.</p>"
    headers, scale = _parameters(d)
    std = _scaled(images, "std", 6, scale)
    rows = [[_e(i["image"]), _e(i.get("points", ""))] + [_std(v) for v in s] for i, s in zip(images, std.tolist())]
    return ("<p>Predicted standard deviations of the perspective centres and the angles "
            f"({_e(d['angles']['convention'])}).</p>"
            + _table(["image", "points"] + [f"σ{h}" for h in headers], rows, [0, 1] + [1] * 6))


def _design_points(d):
    points = d["points"]
    if not points:
        return "<p>No points.</p>"
    factor, unit = _length_unit(d)
    units, u = _e(d["object_units"]), _e(unit)
    xyz = _pm_columns(_floats(points, "XYZ", 3), _floats(points, "std", 3))
    axes = (_floats(points, "axes", 3) * factor).tolist()
    rows = [[_e(p["point"]), _e(p.get("role", ""))] + c + [_std(v) for v in a] + [_e(p.get("rays", ""))]
            for p, c, a in zip(points, xyz, axes)]
    return _table(["point", "role", f"X ({units})", f"Y ({units})", f"Z ({units})", f"a1 ({u})", f"a2 ({u})",
                   f"a3 ({u})", "rays"], rows, [0, 0] + [1] * 7)


def render_design(d):
    """Render a design dict (:meth:`closerange.apps.design.Preanalysis.statistics`) as one HTML page.

    Parameters
    ----------
    d : dict, the design schema: ``kind`` ``"design"``, ``project``,
        ``object_units``, ``sigma_mm``, ``time_s``, ``angles``, ``images``
        (``image``, ``center``, ``view``, ``points``, ``std`` of the centre
        and the angles), ``points`` (``point``, ``role``, ``XYZ``, ``std``,
        ``axes``, ``rays``), ``worst_points``, ``problems``; optional ``run``
        and ``warnings``.

    Returns
    -------
    str, the HTML page; ``<body data-figures="N">`` (1 with an image or a point, else 0).

    Raises
    ------
    InputError
        If ``d`` is not a dict, lacks a key of the schema or is not of kind ``"design"``.

    Examples
    --------
    >>> d = {"kind": "design", "project": "<wall>", "object_units": "m", "sigma_mm": 0.002, "time_s": 0.4,
    ...      "angles": {"convention": "phi-omega-kappa", "unit": "deg", "names": ["phi", "omega", "kappa"]},
    ...      "images": [], "points": [], "worst_points": [], "problems": ["point 7 is seen in no image"]}
    >>> page = render_design(d)
    >>> "&lt;wall&gt;" in page, "<li>point 7 is seen in no image</li>" in page, 'data-figures="0"' in page
    (True, True, True)
    """
    _checked(d, _DESIGN, "design")
    network, figures = _design_network(d, 1)
    sections = [
        ("summary", "Design summary", _design_summary(d)),
        ("network", "Network and predicted precision", network),
        ("worst-points", "Worst points", _worst_points(d)),
        ("images", "Images (predicted exterior orientation precision)", _design_images(d)),
        ("points", "Points", _design_points(d)),
    ]
    project = _e(d["project"])
    return _document(f"closerange design: {project}",
                     f"pre-analysis of {len(d['images'])} images and {len(d['points'])} points", sections, figures)


# --------------------------------------------------------------------------
# the Monte Carlo report
# --------------------------------------------------------------------------
def _montecarlo_summary(d):
    noise = d["noise"]
    trials, converged = d["trials"], d["converged"]
    share = "n/a" if converged is None else (
        f"{100 * converged:.1f} % ({round(converged * trials)} of {trials})")
    if converged is not None and converged < 1:
        share = f'<span class="bad">{share}</span>'
    gross = noise["gross_errors"]
    return _keyvalue([
        ("project", _e(d["project"])),
        ("trials", _e(trials)),
        ("converged", share),
        ("seed", f"{_e(d['seed'])} (trial k draws from numpy.random.default_rng((seed, k)))"),
        ("workers", _e(d["workers"])),
        ("time", _time(d["time_s"])),
        ("image noise", _e(noise["image"])),
        ("gross errors", f"{_e(gross)} per trial of {noise['gross_size']:g} sigma" if gross else "none"),
        ("control-point noise", "yes" if noise["control"] else "no"),
        ("units", f"object {_e(d['object_units'])}, standard deviations {_e(_length_unit(d)[1])}, angles "
                  f"{_e(d['angles']['unit'])} ({_e(d['angles']['convention'])})"),
    ])


def _ratio_summary(d):
    labels = {"check_points": "check points", "points": "all points", "images": "images"}
    rows = []
    for key, label in labels.items():
        s = d["ratio_summary"].get(key) or {}
        rows.append([label] + [_ratio(s.get(k)) for k in ("min", "max", "mean")])
    table = _table(["ratios of", "min", "max", "mean"], rows, [0, 1, 1, 1])
    return (f"<p>Empirical / predicted standard deviation over the converged trials; expected within "
            f"{BAND[0]:g}-{BAND[1]:g} (red: outside).</p>" + table)


def _ratio_figures(d, number):
    parts, figures = [], 0
    points, images = d["points"], d["images"]
    if points:
        check = np.array([p.get("role") == "check" for p in points])
        fig = plots.ratio_figure([p["point"] for p in points], _floats(points, "ratio", 3), ("X", "Y", "Z"),
                                 highlight=check, band=BAND, title=f"{d['project']}: points", what="point")
        parts.append(_figure(fig, number, "ratios empirical / predicted std of the points",
                             f"Empirical / predicted standard deviation of X, Y, Z of the {len(points)} points "
                             f"({int(check.sum())} check points highlighted in red); shaded: {BAND[0]:g}-"
                             f"{BAND[1]:g}."))
        figures += 1
    if images:
        names = ["X0", "Y0", "Z0"] + list(d["angles"]["names"])
        fig = plots.ratio_figure([i["image"] for i in images], _floats(images, "ratio", 6), names, band=BAND,
                                 title=f"{d['project']}: images", what="image")
        parts.append(_figure(fig, number + figures, "ratios empirical / predicted std of the images",
                             f"Empirical / predicted standard deviation of the {len(images)} images' centres and "
                             f"angles; shaded: {BAND[0]:g}-{BAND[1]:g}."))
        figures += 1
    return "\n".join(parts) or "<p>No points and no images.</p>", figures


def _snooping(d):
    s = d["snooping"]
    if s is None:
        return "<p>No gross errors were added.</p>"
    return _keyvalue([("gross errors added", _e(s.get("gross_errors"))),
                      ("detected by data snooping", "n/a" if s.get("detected") is None else
                       f"{100 * s['detected']:.1f} %"),
                      ("false alarms per trial", "n/a" if s.get("false_alarms_per_trial") is None else
                       f"{s['false_alarms_per_trial']:.3g}")])


def _failures(d):
    failures = d["failures"]
    if not failures:
        return "<p>No trial failed.</p>"
    return (f'<div class="alert"><h3>{len(failures)} trial(s) failed</h3>'
            + _table(["trial", "reason"], [[_e(f["trial"]), _e(f["reason"])] for f in failures], [1, 0]) + "</div>")


def _montecarlo_points(d):
    points = d["points"]
    if not points:
        return "<p>No points.</p>"
    factor, unit = _length_unit(d)
    u = _e(unit)
    predicted, empirical, mean = (_floats(points, key, 3) * factor
                                  for key in ("predicted_std", "empirical_std", "mean_error"))
    ratio = _floats(points, "ratio", 3)
    rows = [[_e(p["point"]), _e(p.get("role", ""))] + [_std(v) for v in a] + [_std(v) for v in b]
            + [_ratio(v) for v in r] + [_signed(v) for v in m]
            for p, a, b, r, m in zip(points, predicted.tolist(), empirical.tolist(), ratio.tolist(), mean.tolist())]
    headers = (["point", "role"] + [f"predicted σ{n} ({u})" for n in "XYZ"] + [f"empirical σ{n} ({u})" for n in "XYZ"]
               + [f"ratio {n}" for n in "XYZ"] + [f"mean error {n} ({u})" for n in "XYZ"])
    return _table(headers, rows, [0, 0] + [1] * 12)


def _montecarlo_images(d):
    images = d["images"]
    if not images:
        return "<p>No images.</p>"
    headers, scale = _parameters(d)
    predicted, empirical = (_scaled(images, key, 6, scale) for key in ("predicted_std", "empirical_std"))
    ratio = _floats(images, "ratio", 6)
    rows = [[_e(i["image"])] + [_std(v) for v in a] + [_std(v) for v in b] + [_ratio(v) for v in r]
            for i, a, b, r in zip(images, predicted.tolist(), empirical.tolist(), ratio.tolist())]
    names = [h.split(" (")[0] for h in headers]
    return ("<p>Predicted and empirical standard deviations of the perspective centres and angles, and their "
            "ratios.</p>" + _table(["image"] + [f"predicted σ{h}" for h in headers]
                                   + [f"empirical σ{h}" for h in headers] + [f"ratio {n}" for n in names], rows,
                                   [0] + [1] * 18))


def render_montecarlo(d):
    """Render a Monte Carlo dict (:meth:`closerange.apps.montecarlo.MonteCarlo.statistics`) as one HTML page.

    Parameters
    ----------
    d : dict, the Monte Carlo schema: ``kind`` ``"montecarlo"``, ``project``,
        ``object_units``, ``trials``, ``seed``, ``workers``, ``converged``
        (share), ``time_s``, ``angles``, ``noise`` (``image``,
        ``gross_errors``, ``gross_size``, ``control``), ``points``
        (``point``, ``role``, ``predicted_std``, ``empirical_std``,
        ``ratio``, ``mean_error``), ``images`` (``image``,
        ``predicted_std``, ``empirical_std``, ``ratio``, six each),
        ``ratio_summary`` (``check_points``, ``points``, ``images``: ``min``,
        ``max``, ``mean``), ``snooping`` (None or ``gross_errors``,
        ``detected``, ``false_alarms_per_trial``), ``failures`` (``trial``,
        ``reason``).

    Returns
    -------
    str, the HTML page; ``<body data-figures="N">``: the points' and the images' ratio plots (when there are any).

    Raises
    ------
    InputError
        If ``d`` is not a dict, lacks a key of the schema or is not of kind ``"montecarlo"``.

    Examples
    --------
    >>> d = {"kind": "montecarlo", "project": "house", "object_units": "m", "trials": 10, "seed": 0,
    ...      "workers": 1, "converged": 0.9, "time_s": 2.5,
    ...      "angles": {"convention": "phi-omega-kappa", "unit": "deg", "names": ["phi", "omega", "kappa"]},
    ...      "noise": {"image": "0.1 mm", "gross_errors": 0, "gross_size": 20.0, "control": False},
    ...      "points": [], "images": [], "ratio_summary": {"check_points": None, "points": None, "images": None},
    ...      "snooping": None, "failures": [{"trial": 3, "reason": "<no convergence>"}]}
    >>> page = render_montecarlo(d)
    >>> '<span class="bad">90.0 % (9 of 10)</span>' in page, "&lt;no convergence&gt;" in page
    (True, True)
    """
    _checked(d, _MONTECARLO, "montecarlo")
    ratios, figures = _ratio_figures(d, 1)
    sections = [
        ("summary", "Monte Carlo summary", _montecarlo_summary(d)),
        ("ratios", "Empirical / predicted", _ratio_summary(d) + "\n" + ratios),
        ("snooping", "Data snooping", _snooping(d)),
        ("failures", "Failed trials", _failures(d)),
        ("points", "Points", _montecarlo_points(d)),
        ("images", "Images", _montecarlo_images(d)),
    ]
    project = _e(d["project"])
    return _document(f"closerange Monte Carlo: {project}",
                     f"{_e(d['trials'])} trials, seed {_e(d['seed'])}, {_e(d['workers'])} worker(s)", sections,
                     figures)


def write_design_report(d, path):
    """Write :func:`render_design` of ``d`` to ``path`` (a temporary file in the same folder, then renamed).

    Returns
    -------
    Path, the file written

    Raises
    ------
    InputError
        As :func:`render_design` (nothing is written then).
    """
    return write_text_atomic(path, render_design(d))


def write_montecarlo_report(d, path):
    """Write :func:`render_montecarlo` of ``d`` to ``path`` (atomically, as :func:`write_design_report`)."""
    return write_text_atomic(path, render_montecarlo(d))
