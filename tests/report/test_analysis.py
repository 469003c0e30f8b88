"""The design and Monte Carlo reports: hand-built dicts with known values, escaping, self-containment, Chromium."""
import re
import subprocess

import numpy as np
import pytest
from PIL import Image

from closerange.exceptions import InputError
from closerange.report import plots
from closerange.report.analysis import (render_design, render_montecarlo, write_design_report,
                                        write_montecarlo_report)
from tests.report.test_html import chromium, section

ANGLES = {"convention": "phi-omega-kappa", "unit": "deg", "names": ["phi", "omega", "kappa"]}
FRAC = r"$\frac$"  # matplotlib's mathtext would choke on it


def design():
    """Three images, five points (one fixed control, one check), in metres."""
    def image(name, center, points, std):
        return {"image": name, "center": center, "view": [0.0, 0.0, -1.0], "points": points, "std": std}

    def point(name, role, XYZ, std, axes, rays):
        return {"point": name, "role": role, "XYZ": XYZ, "std": std, "axes": axes, "rays": rays}

    return {
        "kind": "design", "project": "wall <A&B>", "object_units": "m", "sigma_mm": 0.002, "time_s": 0.4123,
        "angles": dict(ANGLES, names=list(ANGLES["names"])),
        "run": {"datum": "control points", "observations": 120, "unknowns": 60, "redundancy": 60, "iterations": 1,
                "converged": True, "termination": "converged: max |dx_i| sqrt(N_ii) = 1.8e-11 <= 1e-08"},
        "images": [image("IMG_1", [0.0, -10.0, 2.0], 12, [0.00031, 0.00042, 0.0011, 0.0021, 0.0034, 0.012]),
                   image("IMG_2", [5.0, -10.0, 2.0], 14, [0.0003, 0.0004, 0.001, 0.002, 0.003, 0.01]),
                   image("<i>", [10.0, -10.0, 2.0], 9, [0.0005, 0.0006, 0.002, 0.004, 0.005, 0.02])],
        "points": [point("1", "control", [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], 3),
                   point("7", "tie", [5.12346, 0.2, 3.0], [0.00021, 0.00032, 0.00025], [0.00034, 0.00023, 0.0002], 3),
                   point("P<7>&", "tie", [2.0, 0.1, 4.0], [0.00042, 0.0005, 0.0004], [0.00061, 0.0004, 0.0003], 2),
                   point("21", "check", [8.0, 0.0, 1.0], [0.0002, 0.0002, 0.0002], [0.00021, 0.0002, 0.00019], 3),
                   point(FRAC, "tie", [9.0, 0.3, 6.0], [0.0003, 0.0003, 0.0003], [0.0003, 0.0003, 0.0003], 3)],
        "worst_points": ["P<7>&", "7", FRAC, "21"],
        "problems": [], "warnings": [],
    }


def montecarlo():
    """1000 trials, three points (one check), one image, with gross errors and one failed trial."""
    def point(name, role, predicted, empirical, ratio, mean):
        return {"point": name, "role": role, "predicted_std": predicted, "empirical_std": empirical, "ratio": ratio,
                "mean_error": mean}

    return {
        "kind": "montecarlo", "project": "house <1>", "object_units": "m", "trials": 1000, "seed": 0, "workers": 2,
        "converged": 0.998, "time_s": 61.2, "angles": dict(ANGLES, names=list(ANGLES["names"])),
        "noise": {"image": "the project's sigmas", "gross_errors": 1, "gross_size": 20.0, "control": False},
        "points": [point("21", "check", [0.0004, 0.0001, 0.0003], [0.00041, 0.000098, 0.00035], [1.025, 0.98, 1.1667],
                         [1.2e-5, -3e-6, 0.0]),
                   point("<b>", "tie", [0.0005, 0.0005, 0.0005], [0.0005, 0.00049, 0.00051], [1.0, 0.98, 1.02],
                         [0.0, 0.0, 0.0]),
                   point("22", "check", [0.0004, 0.0004, 0.0004], [0.0004, 0.0004, 0.0004], [1.0, 1.0, 1.0],
                         [0.0, 0.0, 0.0])],
        "images": [{"image": "1", "predicted_std": [0.0021, 0.0011, 0.0031, 0.0012, 0.0023, 0.0034],
                    "empirical_std": [0.0022, 0.0011, 0.003, 0.0012, 0.0023, 0.0034],
                    "ratio": [1.048, 1.0, 0.968, 1.0, 1.0, 0.85]}],
        "ratio_summary": {"check_points": {"min": 0.95, "max": 1.04, "mean": 1.0},
                          "points": {"min": 0.85, "max": 1.1667, "mean": 1.01},
                          "images": {"min": 0.85, "max": 1.048, "mean": 0.98}},
        "snooping": {"gross_errors": 1000, "detected": 0.99, "false_alarms_per_trial": 0.02},
        "failures": [{"trial": 17, "reason": "<no convergence> & 50 iterations"}],
    }


def rows(html):
    return re.findall(r"<tr>.*?</tr>", html)


def cells(*values):
    return "".join(f'<td class="n">{v}</td>' for v in values)


def self_contained(page):
    assert "http://" not in page and "https://" not in page
    assert not re.search(r"""(src|href)\s*=\s*["']?\s*([a-z]+:)?//""", page, re.I)
    assert not re.search(r"<link|@import|url\(|<iframe|<object|<embed", page, re.I)
    sources = re.findall(r'<img src="([^"]*)"', page)
    assert all(src.startswith("data:image/png;base64,") for src in sources)
    assert len(sources) == int(re.search(r'data-figures="(\d+)"', page).group(1))


# --------------------------------------------------------------------------
# the design report
# --------------------------------------------------------------------------
@pytest.fixture(scope="module")
def design_page():
    return render_design(design())


def test_design_summary_shows_the_plan_in_mm(design_page):
    s = section(design_page, "summary")
    for label, value in [("project", "wall &lt;A&amp;B&gt;"), ("images", "3"),
                         ("points", "5 (1 control, 1 check, 3 tie)"), ("image sigma", "0.002 mm"),
                         ("observations / unknowns", "120 / 60"), ("redundancy", "60"),
                         ("iterations", "1: converged: max |dx_i| sqrt(N_ii) = 1.8e-11 &lt;= 1e-08"),
                         ("largest semi-axis", "median 0.32, max 0.61 mm (point P&lt;7&gt;&amp;)"),  # of 4 free points
                         ("time", "0.412 s")]:
        assert f"<tr><th>{label}</th><td>{value}</td></tr>" in s, label
    assert 'class="alert"' not in s and "Warnings" not in s


def test_worst_points_in_their_order_with_std_and_semi_axes(design_page):
    s = section(design_page, "worst-points")
    assert "<th>σX (mm)</th><th>σY (mm)</th><th>σZ (mm)</th><th>a1 (mm)</th>" in s
    body = rows(s)[1:]
    assert body[0] == ('<tr><td class="n">1</td><td>P&lt;7&gt;&amp;</td><td>tie</td>'
                       + cells(2, "0.42", "0.50", "0.40", "0.61", "0.40", "0.30") + "</tr>")
    second = cells(3, "0.21", "0.32", "0.25", "0.34", "0.23", "0.20")
    assert body[1] == '<tr><td class="n">2</td><td>7</td><td>tie</td>' + second + "</tr>"
    assert [re.search(r"</td><td>(.*?)</td>", r).group(1) for r in body] == ["P&lt;7&gt;&amp;", "7", FRAC, "21"]


def test_design_images_show_the_predicted_exterior_orientation_std(design_page):
    s = section(design_page, "images")
    assert "<th>σX0 (mm)</th><th>σY0 (mm)</th><th>σZ0 (mm)</th><th>σphi (deg)</th>" in s
    assert "<tr><td>IMG_1</td>" + cells(12, "0.31", "0.42", "1.1", "0.0021", "0.0034", "0.012") + "</tr>" in s
    assert "<tr><td>&lt;i&gt;</td>" in s and "<i>" not in design_page


def test_design_points_show_coordinates_with_std_and_fixed_control(design_page):
    s = section(design_page, "points")
    assert ('<tr><td>7</td><td>tie</td><td class="n">5.12346 ± 0.00021</td><td class="n">0.20000 ± 0.00032</td>'
            '<td class="n">3.00000 ± 0.00025</td>' + cells("0.34", "0.23", "0.20", 3) + "</tr>") in s
    fixed = '<span class="fixed">fixed</span>'
    assert (f'<tr><td>1</td><td>control</td><td class="n">0 {fixed}</td><td class="n">0 {fixed}</td>'
            f'<td class="n">0 {fixed}</td>' + cells(fixed, fixed, fixed, 3) + "</tr>") in s


def test_design_problems_and_warnings_are_highlighted_and_escaped():
    d = design()
    d["problems"] = ["point <x> is seen in 1 image (IMG_1): a point needs 2 images to be intersected"]
    d["warnings"] = ["image(s) <i> are within 1 degree of the gimbal lock"]
    s = section(render_design(d), "summary")
    assert ('<div class="alert"><h3>1 problem(s) of the plan (left out of the pre-analysis)</h3><ul><li>point '
            "&lt;x&gt; is seen in 1 image (IMG_1): a point needs 2 images to be intersected</li></ul></div>") in s
    assert "<li>image(s) &lt;i&gt; are within 1 degree of the gimbal lock</li>" in s


def test_design_report_other_units_are_not_converted():
    d = design()
    d["object_units"] = "ft"
    s = section(render_design(d), "worst-points")
    assert "<th>σX (ft)</th>" in s and cells("0.00042", "0.00050", "0.00040", "0.00061") in s


def test_design_report_is_self_contained_and_counts_its_figure(design_page):
    self_contained(design_page)
    assert 'data-figures="1"' in design_page
    empty = design()
    empty.update(images=[], points=[], worst_points=[])
    page = render_design(empty)
    self_contained(page)
    assert 'data-figures="0"' in page and "<p>No point with a predicted precision (all are fixed).</p>" in page


def test_design_report_refuses_an_incomplete_or_foreign_dict(tmp_path):
    d = design()
    del d["worst_points"], d["angles"]["unit"]
    with pytest.raises(InputError, match=r"design lacks the key\(s\) worst_points, angles.unit of the design schema"):
        render_design(d)
    with pytest.raises(InputError, match="design dict has kind 'montecarlo', expected 'design'"):
        render_design(dict(design(), kind="montecarlo"))
    with pytest.raises(InputError, match="design must be a dict"):
        render_design([])
    with pytest.raises(InputError):
        write_design_report(d, tmp_path / "design.html")
    assert list(tmp_path.iterdir()) == []
    path = write_design_report(design(), tmp_path / "design.html")
    assert path.read_text(encoding="utf-8") == render_design(design())


# --------------------------------------------------------------------------
# the Monte Carlo report
# --------------------------------------------------------------------------
@pytest.fixture(scope="module")
def montecarlo_page():
    return render_montecarlo(montecarlo())


def test_montecarlo_summary(montecarlo_page):
    s = section(montecarlo_page, "summary")
    for label, value in [("project", "house &lt;1&gt;"), ("trials", "1000"),
                         ("converged", '<span class="bad">99.8 % (998 of 1000)</span>'), ("workers", "2"),
                         ("time", "61.2 s"), ("image noise", "the project&#x27;s sigmas"),
                         ("gross errors", "1 per trial of 20 sigma"), ("control-point noise", "no")]:
        assert f"<tr><th>{label}</th><td>{value}</td></tr>" in s, label
    d = montecarlo()
    d.update(converged=1.0, noise=dict(d["noise"], gross_errors=0, control=True))
    s = section(render_montecarlo(d), "summary")
    assert "<tr><th>converged</th><td>100.0 % (1000 of 1000)</td></tr>" in s
    assert "<tr><th>gross errors</th><td>none</td></tr>" in s and "<td>yes</td>" in s


def test_montecarlo_ratio_summary_marks_ratios_outside_the_band(montecarlo_page):
    s = section(montecarlo_page, "ratios")
    assert "<tr><td>check points</td>" + cells("0.950", "1.040", "1.000") + "</tr>" in s
    assert ("<tr><td>all points</td>" + cells('<span class="bad">0.850</span>', '<span class="bad">1.167</span>',
                                              "1.010") + "</tr>") in s
    assert s.count("<figure>") == 2


def test_montecarlo_points_and_images_tables(montecarlo_page):
    s = section(montecarlo_page, "points")
    values = cells("0.40", "0.10", "0.30", "0.41", "0.098", "0.35", "1.025", "0.980", '<span class="bad">1.167</span>',
                   "0.012", "-0.0030", "0")
    assert "<tr><td>21</td><td>check</td>" + values + "</tr>" in s
    assert "<tr><td>&lt;b&gt;</td><td>tie</td>" in s and "<td><b></td>" not in montecarlo_page
    s = section(montecarlo_page, "images")
    assert "<th>predicted σX0 (mm)</th>" in s and "<th>ratio kappa</th>" in s
    assert ("<tr><td>1</td>" + cells("2.1", "1.1", "3.1", "0.0012", "0.0023", "0.0034", "2.2", "1.1", "3.0", "0.0012",
                                     "0.0023", "0.0034", "1.048", "1.000", "0.968", "1.000", "1.000",
                                     '<span class="bad">0.850</span>') + "</tr>") in s


def test_montecarlo_snooping_and_failures(montecarlo_page):
    s = section(montecarlo_page, "snooping")
    for row in ["<tr><th>gross errors added</th><td>1000</td></tr>",
                "<tr><th>detected by data snooping</th><td>99.0 %</td></tr>",
                "<tr><th>false alarms per trial</th><td>0.02</td></tr>"]:
        assert row in s
    s = section(montecarlo_page, "failures")
    assert "1 trial(s) failed" in s
    assert '<tr><td class="n">17</td><td>&lt;no convergence&gt; &amp; 50 iterations</td></tr>' in s
    d = montecarlo()
    d.update(snooping=None, failures=[], points=[], images=[],
             ratio_summary={"check_points": None, "points": None, "images": None})
    page = render_montecarlo(d)
    self_contained(page)
    assert "<p>No gross errors were added.</p>" in page and "<p>No trial failed.</p>" in page
    assert 'data-figures="0"' in page
    assert "<tr><td>check points</td>" + cells("n/a", "n/a", "n/a") + "</tr>" in page


def test_montecarlo_report_is_self_contained_and_checked(montecarlo_page, tmp_path):
    self_contained(montecarlo_page)
    assert 'data-figures="2"' in montecarlo_page
    d = montecarlo()
    del d["noise"]["control"]
    with pytest.raises(InputError, match=r"montecarlo lacks the key\(s\) noise.control of the montecarlo schema"):
        render_montecarlo(d)
    with pytest.raises(InputError):
        write_montecarlo_report(d, tmp_path / "mc.html")
    assert list(tmp_path.iterdir()) == []
    assert write_montecarlo_report(montecarlo(), tmp_path / "mc.html").read_text(encoding="utf-8") == montecarlo_page


# --------------------------------------------------------------------------
# the figures
# --------------------------------------------------------------------------
def test_precision_figure_colours_the_free_points_and_squares_the_fixed():
    points = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [np.nan, 0, 0]], float)
    values = np.array([0.0, 0.3, 0.1, 0.7, 0.2])
    fig = plots.precision_figure([[0, 0, 5], [5, 0, 5]], [[0, 0, -1], [-1, 0, 0]], points, values, ["a", "b"],
                                 value_label="a1 (mm)")
    ax, bar = fig.axes
    fixed, coloured = ax.collections[2], ax.collections[3]  # after the centres and the arrows
    assert len(fixed.get_offsets()) == 1 and fixed.get_label() == "fixed (control) points"
    np.testing.assert_allclose(coloured.get_array(), [0.3, 0.1, 0.7])
    np.testing.assert_allclose(bar.get_ylim(), (0.1, 0.7))
    assert bar.get_ylabel() == "a1 (mm)"
    assert plots.png_bytes(fig)[1:4] == b"PNG"


def test_ratio_figure_counts_ratios_outside_the_band_and_highlights_check_points():
    ratios = [[1.0, 0.95, 1.2], [1.01, np.nan, 0.99], [0.8, 1.0, 1.05]]
    fig = plots.ratio_figure(["1", FRAC, "3"], ratios, highlight=[True, False, True], band=(0.9, 1.1))
    ax = fig.axes[0]
    assert ax.get_title() == ("Empirical / predicted standard deviation (3 points; 2 of 9 ratios outside 0.9-1.1; "
                              "1 not finite)")
    band = ax.patches[0]
    assert (band.get_y(), band.get_y() + band.get_height()) == pytest.approx((0.9, 1.1))
    check = [c for c in ax.collections if c.get_label() == "check points"]
    assert len(check) == 1 and len(check[0].get_offsets()) == 2
    assert [t.get_text() for t in ax.get_xticklabels()] == ["1", FRAC, "3"]
    assert ax.get_ylim()[0] < 0.8 and ax.get_ylim()[1] > 1.2
    assert plots.png_bytes(fig)[1:4] == b"PNG"


# --------------------------------------------------------------------------
# headless Chromium
# --------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["design", "montecarlo"])
def test_chromium_loads_the_pages_with_their_figures(tmp_path, kind):
    write = {"design": lambda p: write_design_report(design(), p),
             "montecarlo": lambda p: write_montecarlo_report(montecarlo(), p)}[kind]
    path = write(tmp_path / f"{kind}.html")
    shot = tmp_path / f"{kind}.png"
    command = [chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
               f"--user-data-dir={tmp_path / 'profile'}", "--dump-dom", f"--screenshot={shot}",
               "--window-size=1280,3000", path.resolve().as_uri()]
    out = subprocess.run(command, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    body = re.search(r"<body[^>]*>", out.stdout).group(0)
    figures = {"design": 1, "montecarlo": 2}[kind]
    assert f'data-figures="{figures}"' in body and f'data-figures-loaded="{figures}"' in body, body
    literal = {"design": "<td>&lt;i&gt;</td>", "montecarlo": "<td>&lt;b&gt;</td>"}[kind]
    assert literal in out.stdout  # shown as text, not as markup
    with Image.open(shot) as png:
        assert png.size == (1280, 3000)
        assert np.asarray(png.convert("L"), dtype=float).std() > 20
