"""`closerange adjust` on the real DBAT projects, as a user runs it, against DBAT's published results.

The projects come from ../shared/data (tests/dbat.py converts them as a user would); each run starts
without any approximate value and with data snooping off, as the published runs did. DBAT's own result
files give sigma0 and the redundancy (tests/dbat.PUBLISHED); a poorer orientation shows as a different
sigma0, more bundle iterations, or images not oriented.
"""
import json

import numpy as np
import pytest
from typer.testing import CliRunner

from closerange.cli import EXIT_ERROR, EXIT_OK, app
from closerange.io.project import load_project, write_project

from .. import dbat

OFF = {"snooping": False}
PROJECTS = {
    "camcal": lambda folder: dbat.camcal(folder, adjustment=OFF),
    "prague-fixed": lambda folder: dbat.prague_camcal(folder, adjustment=OFF),
    "prague-weighted": lambda folder: dbat.prague_camcal(folder, weighted=True, adjustment=OFF),
    "sxb": lambda folder: dbat.sxb(folder, adjustment=OFF),
    "sxb-smart": lambda folder: dbat.sxb(folder, smart=True, adjustment=OFF),
}


def run(folder, out):
    result = CliRunner().invoke(app, ["adjust", str(folder), "--out", str(out)])
    figures = json.loads((out / "result.json").read_text()) if (out / "result.json").exists() else None
    return result, figures


@pytest.mark.parametrize("name", sorted(PROJECTS))
def test_published_sigma0_and_redundancy(name, tmp_path):
    result, figures = run(PROJECTS[name](tmp_path / name), tmp_path / "out")
    assert result.exit_code == EXIT_OK, result.output
    published = dbat.PUBLISHED[name]
    run_ = figures["run"]
    assert run_["redundancy"] == published.redundancy, published.source
    assert run_["sigma0"] == pytest.approx(published.sigma0, rel=1e-3), published.source
    # the orientation: every image, by closed forms on the given camera, so close that the bundle needs few steps
    assert len(figures["images"]) == len(load_project(tmp_path / name).images) and not figures["failed_images"]
    assert {m["method"] for m in run_["orientation"]} == {"resection"}
    assert run_["converged"] and run_["iterations"] <= 15  # DBAT: 3 to 9 from the EXIF values


def test_one_ray_weighted_control_point_is_an_observation(tmp_path):
    """sxb's control point 403 is measured in one image; weighted, its ray counts (DBAT: redundancy 64)."""
    _, figures = run(PROJECTS["sxb"](tmp_path / "p"), tmp_path / "out")
    point = {p["point"]: p for p in figures["points"]}["403"]
    assert point["rays"] == 1 and figures["run"]["redundancy"] == 64
    assert not any("403" in w for w in figures["warnings"])


def _mirror(project, how):
    """The project as a user with a mirrored convention writes it: image y down, or X and Y swapped."""
    import dataclasses
    if how == "y down":
        cameras = [dataclasses.replace(c, units="mm", pixel_size=None, format=None,
                                       camera=dataclasses.replace(c.camera, y0=-c.camera.y0)) for c in project.cameras]
        t = project.image_points
        table = type(t)(t.image, t.point, t.xy * [1.0, -1.0], t.sigma)
        return dataclasses.replace(project, cameras=cameras, image_points=table)
    t = project.object_points
    table = type(t)(t.point, t.XYZ[:, [1, 0, 2]], t.sigma[:, [1, 0, 2]], t.role)
    return dataclasses.replace(project, object_points=table)


@pytest.mark.parametrize("how", ["y down", "left-handed control"])
def test_mirrored_network_is_refused(how, tmp_path):
    project = load_project(PROJECTS["sxb-smart"](tmp_path / "p"))
    folder = write_project(_mirror(project, how), tmp_path / "mirrored")
    result, figures = run(folder, tmp_path / "out")
    assert result.exit_code == EXIT_ERROR and figures is None
    assert "mirrored" in result.output and "y must point up" in result.output and "right-handed" in result.output
    assert "Traceback" not in result.output


def test_two_ray_blunder_removes_the_point_by_its_id(tmp_path):
    """A gross error (40 px in y) on a tie point seen in two images (the sxb block's tie points are seen in three or
    more: one keeps two of its rays): snooping rejects one of its rays, the point is left with one ray and is
    removed, named by the user's id; the rest is adjusted."""
    import dataclasses
    project = load_project(dbat.sxb(tmp_path / "p", smart=True))
    t = project.image_points
    twice = sorted(set(t.point) - set(project.object_points.point))[0]
    keep = np.ones(len(t.point), bool)
    keep[np.flatnonzero(t.point == twice)[2:]] = False
    row = int(np.flatnonzero(t.point[keep] == twice)[0])
    xy = t.xy[keep].copy()
    xy[row, 1] += 40 * project.cameras[0].pixel_size  # across the base: x parallax would be a height
    t = type(t)(t.image[keep], t.point[keep], xy, t.sigma[keep])
    folder = write_project(dataclasses.replace(project, image_points=t), tmp_path / "blunder")
    result, figures = run(folder, tmp_path / "out")
    assert result.exit_code == EXIT_OK, result.output
    assert any(w.startswith(f"point {twice} is removed") and f"image {t.image[row]}" in w
               for w in figures["warnings"]), figures["warnings"]
    assert twice not in {p["point"] for p in figures["points"] if np.isfinite(p["XYZ"]).all()}
    assert {(f["image"], f["point"]) for f in figures["residuals"]["flagged"]} >= {(t.image[row], twice)}


def test_given_approximations_are_used_and_checked(tmp_path):
    """[[image]] center/angles: used where they fit (the published solution), named and replaced where not."""
    import dataclasses
    folder = PROJECTS["sxb"](tmp_path / "p")
    _, clean = run(folder, tmp_path / "clean")
    project = load_project(folder)
    from closerange.rotation import from_angles, to_angles
    images = []
    for spec, adjusted in zip(project.images, clean["images"]):
        R = from_angles(*np.radians(adjusted["angles"]), project.angle_convention)
        images.append(dataclasses.replace(spec, center=tuple(adjusted["center"]),
                                          angles=tuple(to_angles(R, project.angle_convention))))
    images[2] = dataclasses.replace(images[2], center=(0.0, 0.0, 0.0))  # absurd
    given = write_project(dataclasses.replace(project, images=images), tmp_path / "given")
    result, figures = run(given, tmp_path / "out")
    methods = {m["image"]: m for m in figures["run"]["orientation"]}
    assert [methods[i.name]["method"] for i in images] == ["given approximation"] * 2 + ["resection"] + [
        "given approximation"] * 2
    assert "does not fit" in methods[images[2].name]["detail"]
    assert figures["run"]["sigma0"] == pytest.approx(clean["run"]["sigma0"], rel=1e-9)
    np.testing.assert_allclose([i["center"] for i in figures["images"]], [i["center"] for i in clean["images"]],
                               atol=1e-6)


def test_check_points_beyond_their_precision_are_flagged(tmp_path):
    """sxb with two of its surveyed points as check points: their differences agree with the predicted
    precision (exit 0); one moved by 1 m in X (its sX is about 0.06 m) is flagged, and the exit code
    says so (3), with the files written."""
    import dataclasses

    from closerange.cli import EXIT_FLAGGED
    folder = dbat.sxb(tmp_path / "p", check=("492", "607"), adjustment=OFF)
    result, figures = run(folder, tmp_path / "clean")
    assert result.exit_code == EXIT_OK, result.output
    assert [c["point"] for c in figures["check_points"]] == ["492", "607"]
    assert not any(c["flagged"] for c in figures["check_points"])
    assert max(c["ratio"] for c in figures["check_points"]) < 3
    project = load_project(folder)
    t = project.object_points
    XYZ = t.XYZ.copy()
    XYZ[t.point == "607", 0] += 1.0
    moved = write_project(dataclasses.replace(project, object_points=type(t)(t.point, XYZ, t.sigma, t.role)),
                          tmp_path / "moved")
    result, figures = run(moved, tmp_path / "out")
    assert result.exit_code == EXIT_FLAGGED and figures["run"]["status"] == "flagged"
    flags = {c["point"]: c for c in figures["check_points"]}
    assert flags["607"]["flagged"] and not flags["492"]["flagged"] and flags["607"]["ratio"] > 5
    assert any(w.startswith("check point 607:") for w in figures["warnings"])


def test_roma_free_network_with_self_calibration_without_approximations(tmp_path):
    """Roma (60 images, 26,321 points, 181,122 observations, no control): inner-7, the 9 IO parameters of
    DBAT's self-calibration run (its aspect is closerange's b1) calibrated from the camera file's values, no
    approximate values: every image oriented (a relative orientation, then resections), every point started,
    and DBAT's published sigma0 and redundancy. (DBAT's run without calibration, 0.623075, used a format of
    36.036 mm for the 5616 pixels, i.e. non-square pixels, where the camera file in the shared data gives
    24 mm for 3744: square pixels; so it is not compared here.)"""
    folder = dbat.roma(tmp_path / "roma", calibrate=("f", "x0", "y0", "b1", "k1", "k2", "k3", "p1", "p2"),
                       adjustment=OFF)
    result, figures = run(folder, tmp_path / "out")
    assert result.exit_code == EXIT_OK, result.output
    published = dbat.PUBLISHED["roma-selfcal"]
    run_ = figures["run"]
    assert run_["redundancy"] == published.redundancy
    assert run_["sigma0"] == pytest.approx(published.sigma0, rel=1e-3)
    methods = [m["method"] for m in run_["orientation"]]
    assert methods.count("relative orientation") == 2 and methods.count("resection") == 58
    assert len(figures["points"]) == 26321 and not figures["left_out_points"]
    assert run_["converged"] and run_["iterations"] <= 15


def test_an_unconverged_bundle_is_reported_unusable_and_not_snooped(tmp_path):
    """max_iterations = 1 on camcal (self-calibration from the EXIF focal length needs about 10): exit code
    4, no data snooping on the unconverged solution, and the summary says the results are not usable."""
    from closerange.cli import EXIT_NOT_CONVERGED
    result, figures = run(dbat.camcal(tmp_path / "p", adjustment={"max_iterations": 1}), tmp_path / "out")
    assert result.exit_code == EXIT_NOT_CONVERGED, result.output
    assert figures["run"]["status"] == "not converged" and not figures["run"]["converged"]
    assert "data snooping: not run: the bundle did not converge" in result.output
    assert figures["residuals"]["flagged"] == []
    assert "NOT converged: the results are not usable" in result.output


def test_camcal_interior_orientation_and_its_correlations_equal_dbats(tmp_path):
    """The self-calibration of camcal against DBAT's published values and deviations (camcal-dbatreport.txt:
    c 7.457 +- 0.00105 mm, px 3.61546 +- 0.00082, py 2.61329 +- 0.00098 (y down from the corner), K1 0.00458861
    +- 2.21e-05, K2 -4.51351e-05 +- 2.65e-06, K3 -2.05253e-06 +- 1.01e-07, P1 -6.12803e-05 +- 3.52e-06, P2
    -4.41172e-05 +- 3.94e-06, aspect 0.000389598 +- 2.08e-05 (closerange's b1); K2-K3 correlated at -97.9 %),
    and the same camera in pixels (pixel size 5.43764 / 1704 mm)."""
    _, figures = run(PROJECTS["camcal"](tmp_path / "p"), tmp_path / "out")
    camera = figures["cameras"][0]
    p = {k: (v["value"], v["std"]) for k, v in camera["parameters"].items()}
    published = dbat.CAMCAL_IO

    def unit(text):  # the unit of the last printed digit
        mantissa, _, exponent = text.lstrip("-").partition("e")
        decimals = len(mantissa.partition(".")[2])
        return 10.0 ** (int(exponent or 0) - decimals)

    for name, (value, std) in published.items():
        # to half a unit of the last printed digit, plus what both solvers' convergence leaves (1e-3 sd)
        tol = unit(value) / 2 + 1e-3 * float(std)
        assert abs(p[name][0] - float(value)) <= tol, (name, p[name][0], value)
        assert abs(p[name][1] - float(std)) <= unit(std) / 2 + 1e-3 * float(std), (name, p[name][1], std)
    c = camera["correlations"]
    r = np.array(c["matrix"])[c["names"].index("k2"), c["names"].index("k3")]
    assert round(100 * r, 1) == -97.9
    ps = dbat.camcal_format()[2]
    px = camera["pixels"]["parameters"]
    assert px["f"]["value"] == pytest.approx(p["f"][0] / ps, rel=1e-12)
    assert px["y0"]["value"] == pytest.approx(-p["y0"][0] / ps, rel=1e-12)  # the row, y down
    assert px["fx"]["value"] == pytest.approx(p["f"][0] / (1 + p["b1"][0]) / ps, rel=1e-12)
    assert px["k1"]["value"] == pytest.approx(p["k1"][0] * ps ** 2, rel=1e-12)
    assert px["f"]["std"] == pytest.approx(p["f"][1] / ps, rel=1e-12)


def test_a_datum_defect_names_the_users_images(tmp_path):
    """sxb's five images with every control point made a tie point and datum "control" impossible... instead:
    datum inner-7 with f calibrated over a flat, near-vertical block: f and the heights are not separable; the
    message names the project's images and camera, not indices."""
    import dataclasses
    project = load_project(dbat.sxb(tmp_path / "p", adjustment=OFF))
    t = project.object_points
    ties = type(t)(t.point, t.XYZ, np.full(t.sigma.shape, np.nan), np.full(len(t.point), "tie"))
    camera = dataclasses.replace(project.cameras[0], calibrate=("f",))
    folder = write_project(dataclasses.replace(project, object_points=ties, cameras=[camera],
                                               datum=dataclasses.replace(project.datum, kind="inner-7")),
                           tmp_path / "free")
    result, _ = run(folder, tmp_path / "out")
    assert result.exit_code == EXIT_ERROR and "Traceback" not in result.output
    assert "f[RMK]" in result.output and "Zs[" in result.output, result.output
    assert "f[0]" not in result.output


def test_the_summary_prints_square_brackets_as_written(tmp_path):
    """camcal's sigma0 (1.6 with its a priori 0.1 px) brings the note that names '[adjustment] test = "tau"'
    (data snooping on, at a family-wise alpha of 1e-12, so few rejections): the console prints the
    brackets as written (no markup)."""
    result, figures = run(dbat.camcal(tmp_path / "p", adjustment={"alpha": 1e-12}), tmp_path / "out")
    assert figures["notes"]
    assert '[adjustment] test = "tau"' in " ".join(result.output.split())


def test_roma_image_variant_principal_points_reproduce_dbat(tmp_path):
    """Roma with the principal point calibrated per image (``calibrate_per_image = ["x0", "y0"]``) and f, the
    aspect b1 and K1-K3, P1, P2 per camera, as DBAT's romabundledemo_imagevariant (127 IO parameters): DBAT's
    published sigma0 and redundancy (roma-dbatreport-imagevariant.txt), and each image's principal point with
    its deviation as DBAT prints them (its "Camera1" ... are images 1 ..., px and py in mm from the upper-left
    corner, y down: closerange's y0 with the opposite sign)."""
    folder = dbat.roma(tmp_path / "roma", calibrate=("f", "b1", "k1", "k2", "k3", "p1", "p2"),
                       per_image=("x0", "y0"), adjustment=OFF)
    result, figures = run(folder, tmp_path / "out")
    assert result.exit_code == EXIT_OK, result.output
    published = dbat.PUBLISHED["roma-imagevariant"]
    assert figures["run"]["redundancy"] == published.redundancy
    assert figures["run"]["sigma0"] == pytest.approx(published.sigma0, rel=1e-3)
    dbat_px_py = {"1": (18.0226, 0.0078, 12.1203, 0.0105), "2": (18.0061, 0.0112, 11.9786, 0.01),
                  "3": (18.0823, 0.0112, 12.0908, 0.00969), "4": (18.0194, 0.0124, 11.9878, 0.0112)}
    images = {i["image"]: i["interior_orientation"] for i in figures["images"]}
    for image, (px, s_px, py, s_py) in dbat_px_py.items():
        io = images[image]
        assert io["x0"]["value"] == pytest.approx(px, abs=5e-5) and io["x0"]["std"] == pytest.approx(s_px, rel=5e-3)
        assert -io["y0"]["value"] == pytest.approx(py, abs=5e-5) and io["y0"]["std"] == pytest.approx(s_py, rel=5e-3)
    header = (tmp_path / "out" / "images.csv").read_text().splitlines()[0].split(",")
    assert header[-8:] == ["x0", "sx0", "y0", "sy0", "x0_px", "sx0_px", "y0_px", "sy0_px"]
