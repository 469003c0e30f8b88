"""Project files (closerange.io.project): the format, units, validation, round trips, robustness.

Truths: the house simulation (closerange.simulate.house) for the example, values converted by hand
for the pixel units, a Brown correction written out here for the distortion, and file hashes for
"inputs are never modified".
"""
import dataclasses
import hashlib
import math
import pickle
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from closerange import Brown, Camera
from closerange.exceptions import InputError
from closerange.io import files as files_module
from closerange.io.project import (CameraSpec, DatumSpec, ImagePointTable, ImageSpec, ObjectPointTable, Project,
                                   ProjectError, load_project, write_project)
from closerange.simulate.house import house

EXAMPLE = Path(__file__).parents[2] / "examples" / "house"
QUICK = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])

PROJECT_TOML = """\
name = "test"
object_units = "m"

[output]
angles = "omega-phi-kappa"
degrees = true

[datum]
kind = "control"

[adjustment]
max_iterations = 20
loss = "huber"
alpha = 0.01

[[camera]]
name = "metric"
f = 50.0
x0 = 0.01
y0 = -0.02
distortion = {k1 = 1e-5, p2 = 2e-6}
calibrate = ["f", "k1"]
sigma = 0.002
format = [36.0, 24.0]

[[camera]]
name = "phone"
units = "pixels"
pixel_size = 0.004
f = 1000.0
x0 = 500.0
y0 = 400.0
distortion = {k1 = 2e-8, k2 = -1e-14, k3 = 3e-20, p1 = 1e-6, p2 = -2e-6, b1 = 1e-4, b2 = -2e-4}
sigma = 0.5
format = [1000, 800]

[[image]]
name = "A"
camera = "metric"
center = [1.0, 2.0, 3.0]
angles = [10.0, -20.0, 30.0]

[[image]]
name = "B"
camera = "metric"

[[image]]
name = "C"
camera = "phone"
"""

IMAGE_POINTS = """\
image,point,x,y,sx,sy
A,1,-10.5,5.25,,
A,2,3.0,-4.0,0.003,0.004
A,3,7.5,8.0,,
A,4,-2.0,-9.0,,
A,5,12.0,1.0,,
B,1,-8.0,4.0,,
B,2,5.0,-3.5,,
B,3,9.0,7.0,,
B,4,0.5,-8.5,,
B,5,14.0,2.0,,
C,1,120,650,1.0,1.5
C,2,480,390,,
C,3,900,100,,
C,4,300,720,,
C,5,610,205,,
"""

OBJECT_POINTS = """\
point,X,Y,Z,sX,sY,sZ,role
1,0.0,0.0,0.0,,,,control
2,10.0,0.0,0.0,0.01,0.01,0.02,control
3,10.0,10.0,0.0,,,,control
4,0.0,10.0,0.5,,,,check
5,,,,,,,tie
"""

VALID = {"project.toml": PROJECT_TOML, "image_points.csv": IMAGE_POINTS, "object_points.csv": OBJECT_POINTS}


def write_texts(directory, texts):
    directory.mkdir(parents=True, exist_ok=True)
    for name, text in texts.items():
        data = text if isinstance(text, bytes) else text.encode("utf-8")
        (directory / name).write_bytes(data)
    return directory


def problems_of(directory, texts):
    write_texts(directory, texts)
    with pytest.raises(ProjectError) as info:
        load_project(directory)
    return info.value.problems


def edited(**edits):
    """The valid texts with (file key -> [(old, new), ...]) replacements, each of which must apply."""
    names = {"toml": "project.toml", "ip": "image_points.csv", "op": "object_points.csv"}
    texts = dict(VALID)
    for key, pairs in edits.items():
        for old, new in pairs:
            assert old in texts[names[key]], old
            texts[names[key]] = texts[names[key]].replace(old, new, 1)
    return texts


def drop_column(text, index):
    return "".join(",".join(f for i, f in enumerate(line.split(",")) if i != index) + "\n"
                   for line in text.splitlines())


def add_column(text, name):
    header, *rows = text.splitlines()
    return "\n".join([f"{header},{name}"] + [f"{row},x" for row in rows]) + "\n"


def digest(directory):
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(Path(directory).iterdir())}


def assert_projects_close(a, b, rtol=1e-12):
    """Equal to rtol: names, roles and structure exactly, numbers relatively."""
    def close(x, y):
        x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        assert x.shape == y.shape
        assert np.array_equal(np.isnan(x), np.isnan(y))
        assert np.allclose(x, y, rtol=rtol, atol=0, equal_nan=True), (x, y)

    assert (a.name, a.angle_convention, a.degrees, a.object_units, a.datum) == \
        (b.name, b.angle_convention, b.degrees, b.object_units, b.datum)
    assert a.adjustment == b.adjustment
    assert len(a.cameras) == len(b.cameras) and len(a.images) == len(b.images)
    for c, d in zip(a.cameras, b.cameras):
        assert (c.name, c.calibrate, c.units, c.format is None) == (d.name, d.calibrate, d.units, d.format is None)
        close([c.camera.f, c.camera.x0, c.camera.y0, c.sigma, c.pixel_size or 0], [
            d.camera.f, d.camera.x0, d.camera.y0, d.sigma, d.pixel_size or 0])
        close(c.format or (), d.format or ())
        assert (c.camera.distortion is None) == (d.camera.distortion is None)
        if c.camera.distortion is not None:
            names = [f.name for f in dataclasses.fields(c.camera.distortion)]
            close([getattr(c.camera.distortion, n) for n in names], [getattr(d.camera.distortion, n) for n in names])
    for i, j in zip(a.images, b.images):
        assert (i.name, i.camera, i.center is None, i.angles is None) == \
            (j.name, j.camera, j.center is None, j.angles is None)
        close(i.center or (), j.center or ())
        close(i.angles or (), j.angles or ())
    for t, u in ((a.image_points, b.image_points), (a.object_points, b.object_points)):
        for name in vars(t):
            x, y = getattr(t, name), getattr(u, name)
            if name == "line":
                continue
            if x.dtype.kind == "U":
                assert np.array_equal(x, y), name
            else:
                close(x, y)


# --- the format, as read -----------------------------------------------------------------------------------

def test_valid_project_as_read_by_hand(tmp_path):
    p = load_project(write_texts(tmp_path, VALID))
    assert p.name == "test" and p.path == tmp_path and p.warnings == ()
    assert (p.angle_convention, p.degrees, p.object_units) == ("omega-phi-kappa", True, "m")
    assert p.datum == DatumSpec("control", None)
    assert p.adjustment == {"max_iterations": 20, "loss": "huber", "alpha": 0.01}
    metric, phone = p.cameras
    assert metric == CameraSpec("metric", Camera(50.0, 0.01, -0.02, Brown(k1=1e-5, p2=2e-6)), ("f", "k1"), 0.002,
                                "mm", None, (36.0, 24.0))
    # pixels: f, x0 = col0, sigma and format times 0.004; y0 = -row0 * 0.004
    assert phone.units == "pixels" and phone.pixel_size == 0.004 and phone.calibrate == ()
    assert np.allclose([phone.camera.f, phone.camera.x0, phone.camera.y0, phone.sigma],
                       [4.0, 2.0, -1.6, 0.002], rtol=1e-15, atol=0)
    assert np.allclose(phone.format, [4.0, 3.2], rtol=1e-15)
    assert [i.name for i in p.images] == ["A", "B", "C"] and p.image("C").camera == "phone"
    assert p.image("A").center == (1.0, 2.0, 3.0)
    assert np.allclose(p.image("A").angles, [math.pi / 18, -math.pi / 9, math.pi / 6], rtol=1e-15)
    assert p.image("B").center is None and p.image("B").angles is None
    t = p.image_points
    assert t.image.tolist() == list("AAAAABBBBBCCCCC") and t.point.tolist() == list("12345") * 3
    assert t.line.tolist() == list(range(2, 17))
    assert t.xy[0].tolist() == [-10.5, 5.25]
    assert np.allclose(t.xy[10:], 0.004 * np.array([[120, -650], [480, -390], [900, -100], [300, -720],
                                                    [610, -205]]), rtol=1e-15, atol=0)
    assert t.sigma[:2].tolist() == [[0.002, 0.002], [0.003, 0.004]]
    assert np.allclose(t.sigma[10:12], [[0.004, 0.006], [0.002, 0.002]], rtol=1e-15)
    o = p.object_points
    assert o.point.tolist() == ["1", "2", "3", "4", "5"] and o.line.tolist() == [2, 3, 4, 5, 6]
    assert o.role.tolist() == ["control", "control", "control", "check", "tie"]
    assert o.XYZ[1].tolist() == [10.0, 0.0, 0.0] and np.isnan(o.XYZ[4]).all()
    assert np.isnan(o.sigma[0]).all() and o.sigma[1].tolist() == [0.01, 0.01, 0.02]
    assert not t.xy.flags.writeable and not o.XYZ.flags.writeable


def test_toml_file_path_works_like_its_directory(tmp_path):
    write_texts(tmp_path, VALID)
    (tmp_path / "project.toml").rename(tmp_path / "other.toml")
    assert load_project(tmp_path / "other.toml") == load_project(write_texts(tmp_path, VALID))


def test_files_section_and_case_and_spaces(tmp_path):
    texts = {"project.toml": PROJECT_TOML.replace('[datum]', '[files]\nimage_points = "obs/ip.csv"\n'
                                                  'object_points = "pts.csv"\n\n[datum]'),
             "pts.csv": OBJECT_POINTS.replace("1,0.0,0.0,0.0,,,,control", " 1 , 0.0,0.0,0.0,,,, Control")}
    (tmp_path / "obs").mkdir()
    (tmp_path / "obs" / "ip.csv").write_text(IMAGE_POINTS.replace("\n", "\r\n"))
    assert load_project(write_texts(tmp_path, texts)) == load_project(write_texts(tmp_path / "v", VALID))


def test_house_example(tmp_path):
    """examples/house holds the simulation of closerange.simulate.house: noise 0.001 mm, seed 0."""
    p = load_project(EXAMPLE)
    h = house()
    assert p.name == "house" and p.warnings == () and p.datum == DatumSpec("control")
    assert [i.name for i in p.images] == ["IMG_1", "IMG_2", "IMG_3", "IMG_4"]
    (cam,) = p.cameras
    assert cam.camera == h.camera and cam.sigma == 0.001 and cam.calibrate == () and cam.units == "mm"
    assert p.object_points.point.tolist() == [str(i) for i in h.point_ids]
    assert p.object_points.role.tolist() == ["control" if i in h.control_ids else "check" for i in h.point_ids]
    assert np.array_equal(p.object_points.XYZ, h.points) and np.isnan(p.object_points.sigma).all()
    xy = h.image_points(noise_mm=0.001, seed=0)
    assert np.array_equal(p.image_points.xy, xy.reshape(-1, 2))  # exact: repr round trip
    assert p.image_points.image.tolist() == [f"IMG_{i}" for i in h.image_ids for _ in h.point_ids]
    assert np.all(p.image_points.sigma == 0.001)
    assert load_project(write_project(p, tmp_path)) == p  # mm only, no angles: exactly equal
    assert digest(tmp_path) == digest(EXAMPLE)            # and byte for byte the same files


# --- units -------------------------------------------------------------------------------------------------

def brown_by_hand(c, dx, dy):
    """DESIGN.md's Brown correction, written out for one point: c = dict of k1..b2."""
    ax, ay = (1 + c["b1"]) * dx + c["b2"] * dy, dy
    r2 = ax * ax + ay * ay
    radial = c["k1"] * r2 + c["k2"] * r2 ** 2 + c["k3"] * r2 ** 3
    return (ax + ax * radial + c["p1"] * (r2 + 2 * ax * ax) + 2 * c["p2"] * ax * ay,
            ay + ay * radial + 2 * c["p1"] * ax * ay + c["p2"] * (r2 + 2 * ay * ay))


def test_pixel_distortion_corrects_the_same_point_both_ways(tmp_path):
    """A point corrected in pixels by the file's coefficients (d = (col - col0, row0 - row)), times the
    pixel size, equals the same point corrected in mm by the converted camera."""
    p = load_project(write_texts(tmp_path, VALID))
    phone = p.camera("phone")
    table = tomllib.loads(PROJECT_TOML)["camera"][1]
    c = dict.fromkeys(("k1", "k2", "k3", "p1", "p2", "b1", "b2"), 0.0) | table["distortion"]
    ps, col0, row0 = table["pixel_size"], table["x0"], table["y0"]
    for col, row in [(120.0, 650.0), (999.0, 1.0), (3.0, 790.0)]:
        px = np.array(brown_by_hand(c, col - col0, row0 - row))
        xy_mm = np.array([col * ps, -row * ps])
        mm = phone.camera.distortion.correct(xy_mm - (phone.camera.x0, phone.camera.y0))
        assert np.allclose(mm, px * ps, rtol=1e-13, atol=0)
        # the distortion is not negligible here: the correction moves the point by > 1 pixel
        assert np.abs(px - (col - col0, row0 - row)).max() > 1.0


def test_pixel_project_equals_its_mm_twin(tmp_path):
    """The phone camera written in mm by hand loads to the same cameras and image points."""
    ps = 0.004
    distortion = {"k1": 2e-8 / ps ** 2, "k2": -1e-14 / ps ** 4, "k3": 3e-20 / ps ** 6, "p1": 1e-6 / ps,
                  "p2": -2e-6 / ps, "b1": 1e-4, "b2": -2e-4}
    mm_camera = ('units = "mm"\nf = 4.0\nx0 = 2.0\ny0 = -1.6\ndistortion = {'
                 + ", ".join(f"{k} = {v!r}" for k, v in distortion.items()) + "}\nsigma = 0.002\nformat = [4.0, 3.2]")
    toml = PROJECT_TOML.replace('units = "pixels"\npixel_size = 0.004\nf = 1000.0\nx0 = 500.0\ny0 = 400.0\n'
                                'distortion = {k1 = 2e-8, k2 = -1e-14, k3 = 3e-20, p1 = 1e-6, p2 = -2e-6, '
                                'b1 = 1e-4, b2 = -2e-4}\nsigma = 0.5\nformat = [1000, 800]', mm_camera)
    assert toml != PROJECT_TOML
    rows = [(120, 650, 1.0, 1.5), (480, 390, None, None), (900, 100, None, None), (300, 720, None, None),
            (610, 205, None, None)]
    csv_mm = "".join(f"C,{i},{c * ps!r},{-r * ps!r},{'' if s is None else repr(s * ps)},"
                     f"{'' if t is None else repr(t * ps)}\n" for i, (c, r, s, t) in enumerate(rows, 1))
    image_points = IMAGE_POINTS.split("C,1")[0] + csv_mm
    twin = load_project(write_texts(tmp_path / "mm", {**VALID, "project.toml": toml, "image_points.csv":
                                                      image_points}))
    pixels = load_project(write_texts(tmp_path / "px", VALID))
    assert twin.camera("phone").units == "mm"
    twin_phone = CameraSpec(**{**vars(twin.camera("phone")), "units": "pixels", "pixel_size": ps})
    assert_projects_close(Project(**{**vars(twin), "cameras": (twin.cameras[0], twin_phone)}), pixels, rtol=1e-14)


# --- round trips -------------------------------------------------------------------------------------------

def test_round_trip_of_the_valid_project(tmp_path):
    p = load_project(write_texts(tmp_path / "a", VALID))
    q = load_project(write_project(p, tmp_path / "b" / "new"))
    assert_projects_close(q, p)
    assert q.path == tmp_path / "b" / "new"
    write_project(q, tmp_path / "c")
    assert digest(tmp_path / "b" / "new") == digest(tmp_path / "c")  # written files are a fixed point


@QUICK
@given(seed=st.integers(0, 2**32 - 1), pixels=st.booleans(), degrees=st.booleans(),
       convention=st.sampled_from(["phi-omega-kappa", "omega-phi-kappa"]),
       pixel_size=st.floats(1e-4, 0.1))
def test_round_trip_random_projects(tmp_path_factory, seed, pixels, degrees, convention, pixel_size):
    rng = np.random.default_rng(seed)
    n_img, n_pt = 3, 6
    coefficients = dict(zip(("k1", "k2", "k3", "p1", "p2", "b1", "b2"),
                            rng.normal(size=7) * [1e-5, 1e-9, 1e-13, 1e-6, 1e-6, 1e-4, 1e-4]))
    camera = Camera(*rng.uniform([10, -1, -1], [100, 1, 1]), distortion=Brown(**coefficients))
    spec = CameraSpec("c", camera, ("f", "k1"), float(rng.uniform(1e-4, 1e-2)), "pixels" if pixels else "mm",
                      pixel_size if pixels else None, tuple(rng.uniform(300, 400, 2)))
    images = [ImageSpec(f"I{i}", "c", tuple(rng.normal(size=3)), tuple(rng.uniform(-3, 3, 3))) for i in range(n_img)]
    names = [f"P {k}" for k in range(n_pt)]
    XYZ = rng.normal(size=(n_pt, 3))
    XYZ[-1] = np.nan
    sigma = np.where(rng.random((n_pt, 3)) < 0.5, np.nan, rng.uniform(0.01, 0.1, (n_pt, 3)))
    p = Project(
        "random", [spec], images,
        ImagePointTable(np.repeat([i.name for i in images], n_pt), np.tile(names, n_img),
                        rng.uniform(-100, 100, (n_img * n_pt, 2)), rng.uniform(1e-4, 1e-2, (n_img * n_pt, 2))),
        ObjectPointTable(names, XYZ, sigma, ["control"] * 3 + ["check", "check", "tie"]),
        DatumSpec(), convention, degrees, "mm", {"alpha": 0.05})
    q = load_project(write_project(p, tmp_path_factory.mktemp("rt")))
    assert_projects_close(q, p)
    if not pixels and not degrees:
        assert q == p  # nothing converted: exactly equal


def test_equality_ignores_provenance(tmp_path):
    p = load_project(write_texts(tmp_path, VALID))
    t = p.image_points
    assert ImagePointTable(t.image, t.point, t.xy, t.sigma) == t  # line 0 in code vs file lines
    assert Project(**{**vars(p), "path": None, "warnings": ("x",)}) == p
    assert ImagePointTable(t.image, t.point, t.xy + 1e-9, t.sigma) != t


def test_tables_are_checked_when_built_in_code():
    with pytest.raises(ValueError, match=r"ImagePointTable xy must have shape \(k, 2\), got \(2, 3\)"):
        ImagePointTable(["a", "b"], ["1", "2"], np.zeros((2, 3)), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="ObjectPointTable fields must all have the same length"):
        ObjectPointTable(["1"], np.zeros((2, 3)), np.zeros((1, 3)), ["tie"])


# --- validation: the catalogue --------------------------------------------------------------------------------

CATALOGUE = [
    ("unknown key", edited(toml=[('x0 = 0.01', 'focal = 5\nx0 = 0.01')]),
     r"^project\.toml: \[\[camera\]\] 1 \('metric'\): unknown key 'focal' \(the keys are name, units, "),
    ("unknown top key", edited(toml=[("[output]", "[outputs]\n[output]")]), r"^project\.toml: unknown key 'outputs'"),
    ("unknown distortion key", edited(toml=[("p2 = 2e-6", "k4 = 1.0")]),
     r"^project\.toml: \[\[camera\]\] 1 \('metric'\): distortion: unknown key 'k4'"),
    ("wrong type", edited(toml=[("f = 50.0", 'f = "50"')]),
     r"^project\.toml: \[\[camera\]\] 1 \('metric'\): f must be a number, got '50'$"),
    ("wrong type bool", edited(toml=[("degrees = true", "degrees = 1")]),
     r"^project\.toml: \[output\]: degrees must be true or false, got 1$"),
    ("wrong type list", edited(toml=[("center = [1.0, 2.0, 3.0]", "center = [1.0, 2.0]")]),
     r"^project\.toml: \[\[image\]\] 1 \('A'\): center must be a list of 3 numbers, got \[1\.0, 2\.0\]$"),
    ("nan in toml", edited(toml=[("x0 = 0.01", "x0 = nan")]),
     r"^project\.toml: \[\[camera\]\] 1 \('metric'\): x0 must be a finite number, got nan$"),
    ("missing required key", edited(toml=[('name = "B"\ncamera = "metric"', 'name = "B"')]),
     r"^project\.toml: \[\[image\]\] 2 \('B'\): missing required key 'camera'$"),
    ("missing name", edited(toml=[('name = "test"\n', '')]), r"^project\.toml: missing required key 'name'$"),
    ("no camera", {"project.toml": 'name = "x"\n[datum]\nkind = "inner-7"\n[[image]]\nname = "A"\ncamera = "c"\n',
                   "image_points.csv": "image,point,x,y\n", "object_points.csv": "point,X,Y,Z,role\n"},
     r"^project\.toml: no \[\[camera\]\] table: at least one is needed$"),
    ("unknown angle convention", edited(toml=[('"omega-phi-kappa"', '"kappa-phi-omega"')]),
     r'^project\.toml: \[output\]: angles must be one of "phi-omega-kappa", "omega-phi-kappa", '
     r"got 'kappa-phi-omega'$"),
    ("unknown datum kind", edited(toml=[('kind = "control"', 'kind = "inner-6"')]),
     r'^project\.toml: \[datum\]: kind must be one of "control", "inner-7", "inner-15", "minimal", got'),
    ("unknown camera", edited(toml=[('camera = "phone"', 'camera = "fone"')]),
     r"^project\.toml: \[\[image\]\] 3 \('C'\): camera 'fone' is not the name of a \[\[camera\]\] "
     r"\(the cameras are metric, phone\)$"),
    ("unknown image", edited(ip=[("B,2,", "D,2,"), ("B,3,", "D,3,")]),
     r"^image_points\.csv lines 8 and 9: image 'D' is not an \[\[image\]\] of project\.toml$"),
    ("duplicate camera", edited(toml=[('name = "phone"', 'name = "metric"'),
                                      ('camera = "phone"', 'camera = "metric"')]),
     r"^project\.toml: \[\[camera\]\] 2 \('metric'\): name 'metric' is already used by \[\[camera\]\] 1$"),
    ("duplicate image", {**VALID, "project.toml": PROJECT_TOML + '[[image]]\nname = "B"\ncamera = "phone"\n'},
     r"^project\.toml: \[\[image\]\] 4 \('B'\): name 'B' is already used by \[\[image\]\] 2$"),
    ("duplicate object point", edited(op=[("4,0.0,10.0", "2,0.0,10.0")]),
     r"^object_points\.csv lines 3 and 5: point '2' is listed twice$"),
    ("duplicate measurement", edited(ip=[("A,4,", "A,2,")]),
     r"^image_points\.csv lines 3 and 5: point '2' is measured twice in image 'A'$"),
    ("non-numeric", edited(ip=[("A,3,7.5,", 'A,3,"1,2e",')]),
     r"^image_points\.csv line 4: x is not a number \('1,2e'\)$"),
    ("nan", edited(op=[("10.0,10.0,0.0", "10.0,NaN,0.0")]), r"^object_points\.csv line 4: Y is not finite \('NaN'\)$"),
    ("infinite", edited(ip=[("B,5,14.0", "B,5,-inf")]), r"^image_points\.csv line 11: x is not finite \('-inf'\)$"),
    ("empty coordinate", edited(ip=[("B,5,14.0", "B,5,")]), r"^image_points\.csv line 11: x is empty$"),
    ("control without XYZ", edited(op=[("3,10.0,10.0,0.0", "3,10.0,,")]),
     r"^object_points\.csv line 4: Y, Z empty \(only a tie point may leave X, Y, Z empty\)$"),
    ("missing column", {**VALID, "image_points.csv": drop_column(IMAGE_POINTS, 3)},
     r"^image_points\.csv line 1: column 'y' is missing \(the header is image,point,x,y\[,sx,sy\]\)$"),
    ("half a sigma pair", {**VALID, "image_points.csv": drop_column(IMAGE_POINTS, 5)},
     r"^image_points\.csv line 1: column 'sy' is missing \(sx, sy come together\)$"),
    ("unknown column", {**VALID, "object_points.csv": add_column(OBJECT_POINTS, "note")},
     r"^object_points\.csv line 1: unknown column 'note' \(the header is point,X,Y,Z\[,sX,sY,sZ\],role\)$"),
    ("wrong field count", edited(ip=[("A,5,12.0,1.0,,", "A,5,12.0,1.0,,,")]),
     r"^image_points\.csv line 6: 7 fields, but the header has 6$"),
    ("bad role", edited(op=[("0.5,,,,check", "0.5,,,,checkpoint")]),
     r"^object_points\.csv line 5: role must be control, check or tie, got 'checkpoint'$"),
    ("non-positive camera sigma", edited(toml=[("sigma = 0.002", "sigma = 0")]),
     r"^project\.toml: \[\[camera\]\] 1 \('metric'\): sigma must be positive, got 0$"),
    ("non-positive pixel_size", edited(toml=[("pixel_size = 0.004", "pixel_size = -0.004")]),
     r"^project\.toml: \[\[camera\]\] 2 \('phone'\): pixel_size must be positive, got -0\.004$"),
    ("non-positive f", edited(toml=[("f = 1000.0", "f = 0.0")]),
     r"^project\.toml: \[\[camera\]\] 2 \('phone'\): f must be positive, got 0\.0$"),
    ("non-positive sx", edited(ip=[("3.0,-4.0,0.003", "3.0,-4.0,-0.003")]),
     r"^image_points\.csv line 3: sx must be positive, got '-0\.003'$"),
    ("non-positive sZ", edited(op=[("0.01,0.01,0.02", "0.01,0.01,0")]),
     r"^object_points\.csv line 3: sZ must be positive, got '0'$"),
    ("pixels without pixel_size", edited(toml=[("pixel_size = 0.004\n", "")]),
     r'^project\.toml: \[\[camera\]\] 2 \(\'phone\'\): units = "pixels" needs pixel_size \(mm per pixel\)$'),
    ("unknown calibrate parameter", edited(toml=[('"f", "k1"', '"f", "k4"')]),
     r"^project\.toml: \[\[camera\]\] 1 \('metric'\): calibrate names 'k4', which is not one of f, x0, y0, k1, k2, "
     r"k3, p1, p2, b1, b2$"),
    ("too few control points", edited(op=[("0.0,0.0,0.0,,,,control", "0.0,0.0,0.0,,,,check")]),
     r'^object_points\.csv: 2 control points \(lines 3 and 4\), but datum kind "control" needs at least 3 \(or the '
     r'observed centres, center_sigma, of 3 images\)$'),
    ("datum point not in project", edited(toml=[('kind = "control"', 'kind = "inner-7"\npoints = ["1", "2", 99]')]),
     r"^project\.toml: \[datum\]: point '99' is neither in image_points\.csv nor in object_points\.csv$"),
    ("datum points with control", edited(toml=[('kind = "control"', 'kind = "control"\npoints = ["1"]')]),
     r'^project\.toml: \[datum\]: points are only used by inner constraints \(kind "inner-7" or "inner-15"\), '
     r'not by kind "control"$'),
    ("pixels in an mm camera with a format", edited(ip=[("A,1,-10.5,5.25", "A,1,2816,1843"),
                                                        ("A,3,7.5,8.0", "A,3,2999.01,1500")]),
     r"^image_points\.csv line 4: the image coordinates of camera 'metric' reach 2999 mm from its principal "
     r"point, far outside its 36 x 24 mm format: they look like pixels; if so, declare units = \"pixels\" and "
     r"pixel_size \(mm per pixel\) in its \[\[camera\]\] of project\.toml$"),
    ("pixels in an mm camera without a format", edited(toml=[("format = [36.0, 24.0]\n", "")],
                                                       ip=[("B,4,0.5,-8.5", "B,4,501,-8.5")]),
     r"^image_points\.csv line 10: the image coordinates of camera 'metric' reach 500\.99 mm from its principal "
     r"point, more than 10 f = 500 mm: they look like pixels;"),
    ("toml syntax", edited(toml=[("loss = \"huber\"", "loss = huber")]),
     r"^project\.toml: TOML syntax error: Invalid value \(at line 13, column 8\)$"),
    ("not utf-8", {**VALID, "object_points.csv": OBJECT_POINTS.encode().replace(b"check", b"ch\xe9ck")},
     r"^object_points\.csv line 5: not UTF-8 text \(byte 0xe9\)$"),
    ("empty csv", {**VALID, "object_points.csv": ""},
     r"^object_points\.csv: is empty; its first line must be the header point,X,Y,Z\[,sX,sY,sZ\],role$"),
]


@pytest.mark.parametrize("texts, pattern", [c[1:] for c in CATALOGUE], ids=[c[0] for c in CATALOGUE])
def test_catalogue(tmp_path, texts, pattern):
    problems = problems_of(tmp_path, texts)
    # only "no camera" has a knock-on: its image names a camera that does not exist
    assert len(problems) == (2 if "no [[camera]]" in problems[0] else 1), problems
    assert re.search(pattern, problems[0]), problems[0]


def test_catalogue_messages_are_distinct():
    assert len({c[2] for c in CATALOGUE}) == len(CATALOGUE)


@pytest.mark.parametrize("missing", ["project.toml", "image_points.csv", "object_points.csv"])
def test_missing_file(tmp_path, missing):
    texts = {k: v for k, v in VALID.items() if k != missing}
    problems = problems_of(tmp_path, texts)
    assert problems == (f"{missing}: cannot be read (No such file or directory: {tmp_path / missing})",)


def test_unreadable_file(tmp_path):
    write_texts(tmp_path, VALID)
    (tmp_path / "image_points.csv").unlink()
    (tmp_path / "image_points.csv").mkdir()
    with pytest.raises(ProjectError, match=r"^image_points\.csv: cannot be read \(Is a directory: "):
        load_project(tmp_path)


def test_every_problem_is_reported(tmp_path):
    """Several mistakes in all three files: one sentence each, all of them, in file order."""
    texts = edited(toml=[("x0 = 0.01", "focal = 5\nx0 = 0.01"), ("sigma = 0.5", "sigma = -1"),
                         ('camera = "phone"', 'camera = "fone"')],
                   ip=[("A,3,7.5,", "A,3,1;5,"), ("B,2,", "D,2,"), ("A,4,", "A,2,"), ("C,2,480,", "C,2,NaN,")],
                   op=[("4,0.0,10.0", "2,0.0,10.0"), ("tie", "ties")])
    problems = problems_of(tmp_path, texts)
    expected = [
        r"^project\.toml: \[\[camera\]\] 1 \('metric'\): unknown key 'focal'",
        r"^project\.toml: \[\[camera\]\] 2 \('phone'\): sigma must be positive, got -1$",
        r"^project\.toml: \[\[image\]\] 3 \('C'\): camera 'fone' is not the name of a \[\[camera\]\]",
        r"^image_points\.csv line 4: x is not a number \('1;5'\)$",
        r"^image_points\.csv line 13: x is not finite \('NaN'\)$",
        r"^image_points\.csv line 8: image 'D' is not an \[\[image\]\] of project\.toml$",
        r"^image_points\.csv lines 3 and 5: point '2' is measured twice in image 'A'$",
        r"^object_points\.csv line 6: role must be control, check or tie, got 'ties'$",
        r"^object_points\.csv lines 3 and 5: point '2' is listed twice$",
    ]
    assert len(problems) == len(expected), problems
    for pattern, problem in zip(expected, problems):
        assert re.search(pattern, problem), (pattern, problem)


def test_error_text_and_pickle(tmp_path):
    write_texts(tmp_path, edited(ip=[("B,2,", "D,2,")], op=[("tie", "ties")]))
    with pytest.raises(ProjectError) as info:
        load_project(tmp_path)
    assert str(info.value) == (f"project {tmp_path} has 2 problems:\n"
                               "  - image_points.csv line 8: image 'D' is not an [[image]] of project.toml\n"
                               "  - object_points.csv line 6: role must be control, check or tie, got 'ties'")
    again = pickle.loads(pickle.dumps(info.value))
    assert again.problems == info.value.problems and str(again) == str(info.value)
    single = ProjectError(["only this"], tmp_path)
    assert str(single) == "only this" and isinstance(single, ValueError)
    many = ProjectError([f"p{i}" for i in range(250)], "x")
    assert str(many).splitlines()[-1] == "  - ... and 150 more (see .problems)" and len(many.problems) == 250


def test_many_lines_are_summarised(tmp_path):
    rows = "".join(f"Z,{i},1.0,2.0,,\n" for i in range(40))
    problems = problems_of(tmp_path, {**VALID, "image_points.csv": IMAGE_POINTS + rows})
    assert problems == ("image_points.csv lines 17, 18, 19, 20, 21 and 35 more: image 'Z' is not an [[image]] of "
                        "project.toml",)


# --- non-fatal findings -----------------------------------------------------------------------------------------

def test_warnings_leave_rows_out(tmp_path):
    ip = IMAGE_POINTS + "A,6,1.0,1.0,,\nB,7,1.0,1.0,,\nC,7,1.0,1.0,,\n"
    ip = ip.replace("B,4,0.5,-8.5,,\n", "").replace("C,4,300,720,,\n", "")  # check point 4: image A only
    op = OBJECT_POINTS + "8,1.0,2.0,3.0,,,,tie\n9,1,1,1,,,,check\n"
    p = load_project(write_texts(tmp_path, {**VALID, "image_points.csv": ip, "object_points.csv": op}))
    assert p.warnings == (
        "check point '4' is measured in 1 image (image_points.csv line 5): left out",
        "point '6' is measured in 1 image (image_points.csv line 15): left out",
        "object_points.csv line 7: point '8' is never measured: left out",
        "object_points.csv line 8: check point '9' is never measured: left out",
    )
    assert "4" not in p.image_points.point and "6" not in p.image_points.point
    assert p.object_points.point.tolist() == ["1", "2", "3", "5"]
    assert p.image_points.point.tolist().count("7") == 2  # an unlisted tie point in 2 images stays
    assert p.image_points.line.tolist()[-2:] == [16, 17]


def test_images_with_few_points_are_kept(tmp_path):
    ip = IMAGE_POINTS + "C,6,1.0,1.0,,\n"
    toml = PROJECT_TOML + '\n[[image]]\nname = "D"\ncamera = "metric"\n\n[[image]]\nname = "E"\ncamera = "metric"\n'
    p = load_project(write_texts(tmp_path, {**VALID, "project.toml": toml,
                                            "image_points.csv": ip + "D,6,1.0,2.0,,\n"}))
    assert [i.name for i in p.images] == ["A", "B", "C", "D", "E"] and p.warnings == ()
    assert p.image_points.image.tolist().count("D") == 1


# --- inputs never modified, atomic writes -----------------------------------------------------------------------

def test_inputs_are_never_modified(tmp_path):
    write_texts(tmp_path, VALID)
    before = digest(tmp_path)
    load_project(tmp_path)
    assert digest(tmp_path) == before
    write_texts(tmp_path, edited(ip=[("B,2,", "D,2,")]))
    before = digest(tmp_path)
    with pytest.raises(ProjectError):
        load_project(tmp_path)
    assert digest(tmp_path) == before


def test_write_refuses_a_project_that_would_not_load(tmp_path):
    p = load_project(write_texts(tmp_path / "in", VALID))
    bad = Project(**{**vars(p), "images": p.images[:2]})  # image C is measured but gone
    with pytest.raises(ProjectError, match=r"image_points\.csv lines 12, 13, 14, 15 and 16: image 'C' is not"):
        write_project(bad, tmp_path / "out")
    assert not (tmp_path / "out").exists()
    spaced = Project(**{**vars(p), "image_points": ImagePointTable(
        [" A"], ["1"], [[0.0, 0.0]], [[1.0, 1.0]])})
    with pytest.raises(ValueError, match=r"write_project: image name ' A' has leading or trailing spaces"):
        write_project(spaced, tmp_path / "out")


def test_write_reports_what_a_project_built_in_code_lacks(tmp_path):
    p = load_project(write_texts(tmp_path / "in", VALID))
    phone = CameraSpec(**{**vars(p.camera("phone")), "pixel_size": None})
    with pytest.raises(ProjectError, match=r'^project\.toml: \[\[camera\]\] 2 \(\'phone\'\): units = "pixels" needs '
                                           r"pixel_size \(mm per pixel\)$"):
        write_project(Project(**{**vars(p), "cameras": (p.cameras[0], phone)}), tmp_path / "out")
    with pytest.raises(ValueError, match=r"^write_project: cannot write None in project\.toml$"):
        write_project(Project(**{**vars(p), "object_units": None}), tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_calibration_parameters_are_the_bundles():
    from closerange.bundle.metric import CAMERA_PARAMETERS
    from closerange.io import project
    assert project.CAMERA_PARAMETERS == CAMERA_PARAMETERS


def test_interrupted_write_leaves_whole_files(tmp_path, monkeypatch):
    """A failure while writing the second file: each file is the old one or the new one, no temporary left."""
    old = load_project(write_texts(tmp_path, VALID))
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    new = Project(**{**vars(old), "name": "renamed"})
    calls = []
    real_replace = files_module.os.replace

    def failing_replace(src, dst):
        calls.append(dst)
        if len(calls) == 2:
            raise OSError("disk full")
        real_replace(src, dst)

    monkeypatch.setattr(files_module.os, "replace", failing_replace)
    with pytest.raises(InputError, match="image_points.csv: disk full"):
        write_project(new, tmp_path)
    monkeypatch.undo()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(before)
    written = tmp_path / "project.toml"
    assert written.read_bytes() != before["project.toml"] and 'name = "renamed"' in written.read_text()
    for name in ("image_points.csv", "object_points.csv"):
        assert (tmp_path / name).read_bytes() == before[name]
    assert load_project(tmp_path).name == "renamed"


# --- robustness: random and truncated files only raise ProjectError ---------------------------------------------

def loads_or_project_error(directory):
    try:
        return load_project(directory)
    except ProjectError as error:
        assert error.problems and all(isinstance(p, str) and p for p in error.problems)
        return None


@pytest.mark.parametrize("name", sorted(VALID))
def test_every_truncation_of_each_valid_file(tmp_path, name):
    texts = edited(toml=[('name = "B"', 'name = "Bé"')], ip=[("\nB,1,", "\nBé,1,"), ("\nB,5,", "\nBé,5,")])
    texts = {k: v.replace("metric", "métrique").replace("\nB,", "\nBé,") for k, v in texts.items()}
    texts["object_points.csv"] = texts["object_points.csv"].replace("4,0.0", "4ø,0.0")
    assert load_project(write_texts(tmp_path, texts)).warnings == ("object_points.csv line 5: check point '4ø' is "
                                                                   "never measured: left out",)
    data = texts[name].encode("utf-8")  # with multi-byte characters to cut through
    loaded = 0
    for n in range(len(data) + 1):
        (tmp_path / name).write_bytes(data[:n])
        loaded += loads_or_project_error(tmp_path) is not None
    assert loaded >= 1  # at least the whole file loads


@QUICK
@given(data=st.binary(max_size=400), name=st.sampled_from(sorted(VALID)))
def test_random_bytes(tmp_path, data, name):
    write_texts(tmp_path, {**VALID, name: data})
    loads_or_project_error(tmp_path)


@QUICK
@given(text=st.text(max_size=300), name=st.sampled_from(sorted(VALID)))
def test_random_text(tmp_path, text, name):
    write_texts(tmp_path, {**VALID, name: text})
    loads_or_project_error(tmp_path)


@QUICK
@given(cut=st.integers(0, 10**6), name=st.sampled_from(["image_points.csv", "object_points.csv"]))
def test_random_truncations_of_the_house(tmp_path, cut, name):
    texts = {n: (EXAMPLE / n).read_bytes() for n in VALID}
    texts[name] = texts[name][:cut % (len(texts[name]) + 1)]
    write_texts(tmp_path, texts)
    loads_or_project_error(tmp_path)


def toml_value(value):
    """A TOML literal for a Python value (test side: independent of the module's writer)."""
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return '"' + "".join("\\" + c if c in '"\\' else f"\\u{ord(c):04x}" if ord(c) < 32 or ord(c) == 127 else c
                             for c in value) + '"'
    if isinstance(value, dict):
        return "{" + ", ".join(f"{toml_value(k)} = {toml_value(v)}" for k, v in value.items()) + "}"
    return "[" + ", ".join(toml_value(v) for v in value) + "]"


def toml_document(config):
    lines = [f"{toml_value(k)} = {toml_value(v)}" for k, v in config.items()]
    return "\n".join(lines) + "\n"


values = st.recursive(
    st.booleans() | st.integers(-2**63, 2**63 - 1) | st.floats(allow_nan=False) | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=4), inner, max_size=3),
    max_leaves=6)


@QUICK
@given(data=st.data())
def test_random_values_for_the_keys(tmp_path, data):
    """Any value in place of any key of a valid project.toml (types, tables, lists): only ProjectError."""
    config = tomllib.loads(PROJECT_TOML)
    paths = [(k,) for k in config] + [(k, j) for k in ("output", "datum", "adjustment") for j in config[k]] + [
        (k, i, j) for k in ("camera", "image") for i, t in enumerate(config[k]) for j in t]
    path = data.draw(st.sampled_from(paths + [("new",), ("camera", 0, "new"), ("camera", 1, "distortion", "k1")]))
    target = config
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = data.draw(values)
    document = toml_document(config)
    assert tomllib.loads(document) == config  # the generated document says what we meant
    write_texts(tmp_path, {**VALID, "project.toml": document})
    loads_or_project_error(tmp_path)


cells = st.sampled_from(["", " ", "A", "B", "C", "Z", "1", "2", "5", "-3.5", "0", "1e400", "nan", "-inf", "1_0",
                         "control", "check", "tie", "x", '"', "a,b", "\n", "é"])


@QUICK
@given(rows=st.lists(st.lists(cells, min_size=4, max_size=9), max_size=12), name=st.sampled_from(
    ["image_points.csv", "object_points.csv"]))
def test_random_rows_under_a_valid_header(tmp_path, rows, name):
    """Random cells (names, numbers, non-finite values, roles, quotes) under the valid header."""
    header = VALID[name].splitlines()[0]
    text = header + "\n" + "".join(",".join(row) + "\n" for row in rows)
    write_texts(tmp_path, {**VALID, name: text})
    loads_or_project_error(tmp_path)
