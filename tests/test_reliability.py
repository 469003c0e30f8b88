"""Reliability (issue 13): every bad input and every fault ends in closerange's own one-sentence error, and a
result folder is never half old.

Property-based tests over the loader and ``adjust_project`` (random bytes, mutations of a valid project, random
degenerate geometry), fault injection at every rename of a result folder (in-process and one real SIGKILL), and
one probe per class of the issue through the command line.
"""
import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from closerange import Brown, Camera, resection
from closerange.cli import app
from closerange.exceptions import CloserangeError, DegenerateGeometryError, InputError
from closerange.io import files
from closerange.io.colmap import ColmapCamera
from closerange.io.project import ProjectError, load_project, write_project
from closerange.report.results import RESULT_FILES, render_files, write_results
from closerange.orient.intersection import intersect
from closerange.pipeline import adjust_project
from closerange.rotation import from_angles, orthonormalize
from closerange.simulate.house import house
from closerange.simulate.network import simulated_project

FAST = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                       HealthCheck.too_slow])
NAMES = ("project.toml", "image_points.csv", "object_points.csv")


@pytest.fixture(scope="module")
def valid(tmp_path_factory):
    """The house (noise 0.1 mm) as the three texts of a project folder."""
    folder = write_project(house().project(noise_mm=0.1, seed=3), tmp_path_factory.mktemp("house"))
    return {name: (folder / name).read_bytes() for name in NAMES}


@pytest.fixture(scope="module")
def two_runs():
    """Figures and rendered files of two different adjustments of the house (seeds 1 and 2)."""
    figures = [adjust_project(house().project(noise_mm=0.1, seed=s)).statistics().to_dict() for s in (1, 2)]
    return figures, [render_files(f) for f in figures]


def _write(folder, texts):
    folder.mkdir(parents=True, exist_ok=True)
    for name, data in texts.items():
        (folder / name).write_bytes(data)
    return folder


def _folder(path):
    return {p.name: p.read_text() for p in Path(path).iterdir()}


def _siblings(path):
    return sorted(p.name for p in Path(path).parent.iterdir() if p.name.startswith(f".{Path(path).name}."))


def _adjusted_or_refused(project, tmp, write=True):
    """adjust_project gives a result (written whole and consistent) or closerange's own error."""
    try:
        result = adjust_project(project)
    except CloserangeError as error:
        assert str(error) and "Traceback" not in str(error)
        return None
    if not write:
        return result
    figures = result.statistics().to_dict()
    out = tmp / "R"
    _write(out, {name: b"an older run\n" for name in RESULT_FILES})
    write_results(figures, out, project.files)
    assert _folder(out) == render_files(figures) and _siblings(out) == []
    return result


# --- the loader and the adjustment under random bytes and mutations ---------------------------------------

CELLS = st.sampled_from(["", " ", "nan", "inf", "-inf", "1e400", "1e-320", "1e-200", "1e200", "-0", "0", "1_0",
                         "1,5", "0x10", "１", "\x00", "ä", "1e", "--1", "9" * 400, "true", '"', "control",
                         "tie", "check", "1", "2", "23"])
TOML_VALUES = st.sampled_from(["nan", "inf", "-1", "0", "1e308", "1e-308", "true", '"x"', "[]", "{}", "1_0",
                               "[1, 2]", "[nan, 0, 0]", '"inner-7"', '"inner-15"', '"minimal"', "3", "1e20"])


@st.composite
def mutated(draw, texts):
    """One to three edits of a valid project: a cell, a TOML value, a line deleted or repeated, bytes."""
    texts = dict(texts)
    for _ in range(draw(st.integers(1, 3))):
        name = draw(st.sampled_from(NAMES))
        lines = texts[name].decode("utf-8", "surrogateescape").split("\n")
        i = draw(st.integers(0, len(lines) - 1))
        kind = draw(st.sampled_from(["cell", "delete", "repeat", "bytes", "truncate"]))
        if kind == "cell" and name != "project.toml":
            cells = lines[i].split(",")
            cells[draw(st.integers(0, len(cells) - 1))] = draw(CELLS)
            lines[i] = ",".join(cells)
        elif kind == "cell" and " = " in lines[i]:
            lines[i] = lines[i].split(" = ")[0] + " = " + draw(TOML_VALUES)
        elif kind == "delete":
            del lines[i]
        elif kind == "repeat":
            lines.insert(i, lines[i])
        data = "\n".join(lines).encode("utf-8", "surrogateescape")
        if kind == "bytes":
            at = draw(st.integers(0, len(data)))
            data = data[:at] + draw(st.binary(min_size=1, max_size=4)) + data[at:]
        elif kind == "truncate":
            data = data[:draw(st.integers(0, len(data)))]
        texts[name] = data
    return texts


@FAST
@given(st.sampled_from(NAMES), st.binary(max_size=200))
def test_random_bytes_in_any_file_end_in_a_project_error(valid, name, data):
    with tempfile.TemporaryDirectory() as tmp:
        folder = _write(Path(tmp) / "P", {**valid, name: data})
        with pytest.raises(ProjectError) as caught:
            load_project(folder)
        assert caught.value.problems and all(p and "\n" not in p for p in caught.value.problems)


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                 HealthCheck.too_slow])
@given(st.data())
def test_mutated_projects_load_and_adjust_or_end_in_closerange_errors(valid, data):
    texts = data.draw(mutated(valid))
    with tempfile.TemporaryDirectory() as tmp:
        folder = _write(Path(tmp) / "P", texts)
        try:
            project = load_project(folder)
        except ProjectError as error:
            assert error.problems and all(p and "\n" not in p for p in error.problems)
            return
        _adjusted_or_refused(project, Path(tmp))
        assert {n: (folder / n).read_bytes() for n in NAMES} == texts  # inputs never modified


GEOMETRIES = ("collinear", "coplanar", "duplicated", "mirrored", "copied image", "one centre", "sparse")


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                 HealthCheck.too_slow])
@given(st.sampled_from(GEOMETRIES), st.integers(0, 2**16))
def test_degenerate_geometry_ends_in_a_result_or_a_closerange_error(kind, seed):
    """Noise-free projections of degenerate networks: closerange's own error, or a result whose check points
    reproduce the truth when it says ok."""
    h, rng = house(), np.random.default_rng(seed)
    X, R, C = h.points.copy(), h.R.copy(), h.centers.copy()
    if kind == "collinear":
        X = X[[0]] + np.linspace(-1, 1, len(X))[:, None] * rng.normal(size=3)
    elif kind == "coplanar":
        X[:, 2] = 0.0
    elif kind == "duplicated":
        k = rng.choice(len(X) - 1, size=3, replace=False)
        X[k] = X[k + 1]
    elif kind == "one centre":
        C[1] = C[0]
    xy = h.camera.project(R, C, X)
    if kind == "mirrored":
        xy[rng.integers(len(xy)), :, 1] *= -1
    elif kind == "copied image":
        xy[1] = xy[0]
    elif kind == "sparse":
        xy[rng.random(xy.shape[:2]) < 0.6] = np.nan
    roles = ["control" if p in h.control_ids else "check" for p in h.point_ids]
    project = simulated_project("g", h.camera, h.image_ids, h.point_ids, xy, 0.01, X, roles)
    with tempfile.TemporaryDirectory() as tmp:
        try:
            project = load_project(write_project(project, Path(tmp) / "P"))
        except ProjectError:
            return
        result = _adjusted_or_refused(project, Path(tmp), write=False)
    if result is not None and result.status == "ok":
        f = result.statistics().to_dict()
        assert all(np.abs(c["difference"]).max() < 1e-6 for c in f["check_points"]), kind


# --- result folders: replaced whole, under every interruption ------------------------------------------------

class Killed(BaseException):
    """A kill at a rename (not an Exception: no handler of closerange's catches it)."""


def _interrupting(monkeypatch, at):
    """Make the k-th rename-like call of files.py (rename, replace, exchange, rmtree) raise Killed."""
    calls = []

    def wrap(real):
        def call(*args, **kwargs):
            calls.append(real)
            if len(calls) == at:
                raise Killed
            return real(*args, **kwargs)
        return call

    for name in ("rename", "replace"):
        monkeypatch.setattr(files.os, name, wrap(getattr(os, name)))
    monkeypatch.setattr(files.shutil, "rmtree", wrap(shutil.rmtree))
    monkeypatch.setattr(files, "exchange_folders", wrap(files.exchange_folders))
    return calls


@pytest.mark.parametrize("exchange", [True, False], ids=["renameat2-exchange", "two-renames"])
def test_an_interruption_at_every_rename_leaves_the_old_results_or_the_new(tmp_path, monkeypatch, two_runs,
                                                                           exchange):
    """write_results is check_output_folder + replace_folder(render_files): the renderings are made once here."""
    _, (old, new) = two_runs
    out = tmp_path / "R"
    if not exchange:
        monkeypatch.setattr(files, "exchange_folders", lambda x, y: False)
    files.replace_folder(out, old)
    at = 1
    while True:
        with monkeypatch.context() as m:
            calls = _interrupting(m, at)
            try:
                files.replace_folder(out, new)
                done = True
            except Killed:
                done = False
        state = _folder(out) if out.is_dir() else None
        assert state in (old, new) or (not exchange and state is None and not done), (at, sorted(state or ()))
        files.replace_folder(out, old)  # the next run cleans what the interrupted one left
        assert _folder(out) == old and _siblings(out) == []
        if done:
            break
        at += 1
    assert at == len(calls) + 1 >= 2  # every rename-like call was interrupted once


_KILLER = """
import json, os, signal, sys
from closerange.io import files
texts, out, at = json.loads(open(sys.argv[1]).read()), sys.argv[2], int(sys.argv[3])
calls = []
def killing(real):
    def call(*args, **kwargs):
        calls.append(1)
        if len(calls) == at:
            os.kill(os.getpid(), signal.SIGKILL)
        return real(*args, **kwargs)
    return call
files.exchange_folders = killing(files.exchange_folders)
files.shutil.rmtree = killing(files.shutil.rmtree)
files.replace_folder(out, texts)
"""


def test_a_real_kill_at_the_swap_and_after_it_leaves_a_whole_folder(tmp_path, two_runs):
    _, (old, new) = two_runs
    (tmp_path / "new.json").write_text(json.dumps(new))
    out = tmp_path / "R"
    for at in (1, 2):  # killed before the exchange; killed after it, before the old folder is removed
        files.replace_folder(out, old)
        run = subprocess.run([sys.executable, "-c", _KILLER, str(tmp_path / "new.json"), str(out), str(at)],
                             capture_output=True, text=True)
        assert run.returncode == -signal.SIGKILL, run.stderr
        assert _folder(out) == (old if at == 1 else new)
        assert _siblings(out) != []  # the killed run's temporary folder ...
        files.replace_folder(out, new)
        assert _folder(out) == new and _siblings(out) == []  # ... is removed by the next run


def test_a_full_disk_leaves_the_old_folder_and_says_so(tmp_path, monkeypatch, two_runs):
    (a, b), (old, _) = two_runs
    out = tmp_path / "R"
    write_results(a, out)
    real_open, written = open, []

    def full(path, mode="r", *args, **kwargs):
        if "w" in mode and ".R.new-" in str(path):
            written.append(path)
            if len(written) == 3:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
        return real_open(path, mode, *args, **kwargs)

    monkeypatch.setattr(files, "open", full, raising=False)
    with pytest.raises(InputError, match=r"^cannot write the result folder .*R: no space left on the device$"):
        write_results(b, out)
    assert _folder(out) == old and _siblings(out) == []


def test_a_result_folder_never_replaces_a_folder_of_other_files_or_an_input(tmp_path, two_runs):
    (a, _), _ = two_runs
    project = tmp_path / "P"
    write_project(house().project(noise_mm=0.1, seed=1), project)
    before = _folder(project)
    with pytest.raises(InputError, match="holds files that are not closerange results"):
        write_results(a, project)
    # an object-points file called points.csv in an earlier result folder, which the project reads
    out = tmp_path / "R"
    write_results(a, out)
    with pytest.raises(InputError, match=r"holds points\.csv, a file the project reads"):
        write_results(a, out, inputs=[project / "project.toml", out / "points.csv"])
    assert _folder(project) == before


# --- the command line: one sentence, a documented exit code, never a traceback -------------------------------

def _cli(*args):
    result = CliRunner().invoke(app, [str(a) for a in args])
    text = result.output
    assert "Traceback" not in text and "RuntimeWarning" not in text, text
    return result.exit_code, text


def _one_error(text):
    """The error sentence of a failed command (rich wraps it; the project's problem list is one item a line)."""
    start = text.index("error: ")
    return " ".join(text[start:].split())


def test_a_project_without_measurements_is_one_sentence_and_a_batch_still_writes_the_good_one(tmp_path, valid):
    for name in ("E1", "E2"):
        _write(tmp_path / name, valid)
    (tmp_path / "E2" / "image_points.csv").write_text("image,point,x,y\n")
    code, text = _cli("adjust", tmp_path / "E2", "--out", tmp_path / "R0")
    assert code == 1 and "image_points.csv: holds no measurement (only its header)" in _one_error(text)
    assert not (tmp_path / "R0").exists()
    code, text = _cli("adjust", tmp_path / "E1", tmp_path / "E2", "--out", tmp_path / "R")
    assert code == 1 and "1 of 2 projects could not be adjusted: E2: image_points.csv: holds no measurement" \
        in _one_error(text)
    assert sorted(p.name for p in (tmp_path / "R" / "E1").iterdir()) == sorted(RESULT_FILES)
    assert not (tmp_path / "R" / "E2").exists()
    # every point in one image: each left out, then the same sentence
    rows = [r for r in valid["image_points.csv"].decode().splitlines() if r.split(",")[0] in ("image", "1")]
    (tmp_path / "E2" / "image_points.csv").write_text("\n".join(rows) + "\n")
    code, text = _cli("adjust", tmp_path / "E2", "--out", tmp_path / "R0")
    assert code == 1 and "no point of its 25 measurements is measured in two images" in _one_error(text)


def test_write_failures_are_one_sentence(tmp_path, valid):
    _write(tmp_path / "P", valid)
    (tmp_path / "afile").write_text("x")
    for out, reason in ((tmp_path / "afile", f"{tmp_path / 'afile'} is a file, not a folder"),
                        (tmp_path / "afile" / "R", f"{tmp_path / 'afile'} is a file, not a folder"),
                        (tmp_path / "P", "holds project.toml, a file the project reads")):
        code, text = _cli("adjust", tmp_path / "P", "--out", out)
        assert code == 1 and reason in _one_error(text), text
    assert {n: (tmp_path / "P" / n).read_bytes() for n in NAMES} == valid
    code, text = _cli("simulate", "house", tmp_path / "afile" / "H")
    assert code == 1 and f"cannot create the project folder {tmp_path / 'afile' / 'H'}: {tmp_path / 'afile'} is a " \
        "file, not a folder" in _one_error(text)
    code, text = _cli("montecarlo", tmp_path / "P", "--trials", "2", "--json", tmp_path / "P" / "project.toml")
    assert code == 1 and "project.toml is a file the project reads or writes" in _one_error(text)
    assert {n: (tmp_path / "P" / n).read_bytes() for n in NAMES} == valid


def test_an_unexpected_error_is_one_sentence_and_numpy_warnings_stay_silent(tmp_path, valid, monkeypatch):
    import closerange.cli as cli
    import closerange.pipeline as pipeline

    def broken(project, progress=None):
        np.log(-np.ones(3))  # RuntimeWarning: invalid value
        raise ValueError("a bug")

    monkeypatch.setattr(pipeline, "adjust_project", broken)
    _write(tmp_path / "P", valid)
    code, text = _cli("adjust", tmp_path / "P", "--out", tmp_path / "R")
    assert code == 1 and _one_error(text).startswith("error: internal error (ValueError: a bug)")
    monkeypatch.setitem(cli.DEBUG, "on", False)  # restored after the --debug run below
    with pytest.warns(RuntimeWarning, match="invalid value encountered in log"):  # --debug shows numpy's warnings
        result = CliRunner().invoke(app, ["--debug", "adjust", str(tmp_path / "P"), "--out", str(tmp_path / "R")])
    assert isinstance(result.exception, ValueError)  # and lets the traceback through


def _first_x(text, edit):
    """``text`` of image_points.csv with the x of its first measurement edited."""
    lines = text.split("\n")
    cells = lines[1].split(",")
    cells[2] = edit(cells[2])
    return "\n".join([lines[0], ",".join(cells)] + lines[2:])


@pytest.mark.parametrize("edit, sentence", [
    (lambda t: t.replace(",", ";"), "image_points.csv line 1: the columns are separated by semicolons"),
    (lambda t: t.replace("image,point,x,y", "Image,Point,X,Y"),
     "unknown column 'Image': column names are case-sensitive, did you mean 'image'?"),
    (lambda t: _first_x(t, lambda x: x[:2] + "_" + x[2:]), "underscores are not allowed in numbers"),
    (lambda t: "\n".join(r if i != 1 else '1,1,"-24,7","-12,9"' for i, r in enumerate(t.split("\n"))),
     "x is not a number ('-24,7'): closerange reads decimal points (1.5), not decimal commas (1,5)"),
    (lambda t: "\n".join(r if i != 1 else "1,1,-24,7,-12,9" for i, r in enumerate(t.split("\n"))),
     "line 2: 6 fields, but the header has 4 (decimal commas?"),
    (lambda t: _first_x(t, lambda x: x + "e-201"), "e-201 is outside the range closerange computes with"),
])
def test_csv_dialects_and_odd_numbers_get_their_reason(tmp_path, valid, edit, sentence):
    texts = {**valid, "image_points.csv": edit(valid["image_points.csv"].decode()).encode()}
    with pytest.raises(ProjectError) as caught:
        load_project(_write(tmp_path, texts))
    assert any(sentence in p for p in caught.value.problems), caught.value.problems


@pytest.mark.parametrize("old, new, sentence", [
    ("f = 50.0", "f = 1e308", "f must be a finite number of magnitude 1e-100 to 1e+100 (or 0), got 1e+308"),
    ("sigma = 0.1", "sigma = 1e300", "sigma must be a finite number of magnitude"),
    ("sigma = 0.1", "sigma = 60", "sigma (60) must be smaller than f (50)"),
    ("calibrate = []", "distortion = {k1 = nan}\ncalibrate = []", "distortion: k1 must be a finite number"),
    ('kind = "control"', 'kind = "inner-7"\npoints = ["1", "2"]',
     'kind "inner-7" needs at least 3 different datum points, points lists 2'),
])
def test_numbers_out_of_range_are_refused_where_they_enter(tmp_path, valid, old, new, sentence):
    toml = valid["project.toml"].decode()
    assert old in toml
    with pytest.raises(ProjectError) as caught:
        load_project(_write(tmp_path, {**valid, "project.toml": toml.replace(old, new, 1).encode()}))
    assert any(sentence in p for p in caught.value.problems), caught.value.problems


def test_an_f_that_makes_every_ray_parallel_is_named_with_the_farthest_measurement(tmp_path, valid):
    rows = [r.split(",") for r in valid["image_points.csv"].decode().splitlines()[1:]]
    reach = max(max(abs(float(r[2])), abs(float(r[3]))) for r in rows)  # principal point (0, 0)
    toml = valid["project.toml"].decode().replace("f = 50.0", "f = 1e20")
    with pytest.raises(ProjectError) as caught:
        load_project(_write(tmp_path, {**valid, "project.toml": toml.encode()}))
    assert caught.value.problems == (
        f"image_points.csv: the image coordinates of camera 'camera' reach at most {reach:g} mm from its principal "
        f"point, {reach / 1e20:.2g} f (f = 1e+20 mm in project.toml): the rays would be parallel; is f in the unit "
        "of the coordinates?",)


def test_a_duplicated_image_is_named(tmp_path, valid):
    rows = valid["image_points.csv"].decode().splitlines()
    copy = [r.replace("1,", "5,", 1) for r in rows[1:] if r.startswith("1,")]
    toml = valid["project.toml"].decode() + '\n[[image]]\nname = "5"\ncamera = "camera"\n'
    project = load_project(_write(tmp_path, {**valid, "project.toml": toml.encode(),
                                             "image_points.csv": "\n".join(rows + copy).encode()}))
    assert "image_points.csv: images '1' and '5' have the same 25 measurements (a duplicated image?)" \
        in project.warnings


def test_inner_7_with_one_or_two_control_points_adjusts_and_compares_nothing(tmp_path, valid):
    toml = valid["project.toml"].decode().replace('kind = "control"', 'kind = "inner-7"')
    points = valid["object_points.csv"].decode().replace("23,10.0,5.0,0.0,control", "23,10.0,5.0,0.0,check")
    for control in (2, 1):
        project = load_project(_write(tmp_path / str(control), {**valid, "project.toml": toml.encode(),
                                                                "object_points.csv": points.encode()}))
        assert (project.object_points.role == "control").sum() == control
        result = adjust_project(project)
        f = result.statistics().to_dict()
        assert result.status == "ok" and f["check_points"] == [] and f["run"]["converged"]
        assert any("are not compared" in w for w in f["warnings"])
        points = points.replace("24,5.0,10.0,0.0,control", "24,5.0,10.0,0.0,check")


# --- the API ---------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("make, sentence", [
    (lambda: Camera(True), "camera f must be a real number, got True"),
    (lambda: Camera(50 + 1j), "camera f must be a real number"),
    (lambda: Camera(1e308), r"camera f = 1e\+308 is outside the range"),
    (lambda: Camera(50.0, distortion=Brown(k1=float("nan"))), "distortion k1 must be a finite number"),
    (lambda: orthonormalize(np.zeros((3, 3))), "M has rank 0"),
    (lambda: orthonormalize(np.full((3, 3), np.nan)), "M contains NaN"),
    (lambda: orthonormalize(0), r"M must have shape \(..., 3, 3\), got \(\)"),
    (lambda: orthonormalize(np.eye(3) * 1j), "M must be an array of real numbers"),
    (lambda: from_angles(1j, 0, 0), "a1 must be an array of real numbers"),
    (lambda: load_project(None), "load_project needs the path of a project folder"),
    (lambda: resection(np.ones((6, 2)) * 1j, np.ones((6, 3)), Camera(50.0)),
     r"xy must be an array of numbers with shape \(..., n, 2\), got complex numbers"),
    (lambda: ColmapCamera(1, "SIMPLE_PINHOLE", 100, 100, (0.0, 50.0, 50.0)), "focal length f must be positive"),
])
def test_api_arguments_are_checked_where_they_enter(make, sentence):
    with pytest.raises(InputError, match=sentence):
        make()


def test_rays_from_one_centre_are_named_as_such():
    cam = Camera(50.0)
    R = from_angles([-30, 0], [0, -30], [0, 0], degrees=True)
    centers = np.array([[18.0, 5.0, 12.0]] * 2)
    xy = cam.project(R, centers, [[5.0, 5.0, 11.0]])[:, 0]
    with pytest.raises(DegenerateGeometryError, match="all start from one perspective centre"):
        intersect(xy, R, centers, cam)


def test_colmap_zero_focal_length_and_empty_models_are_named(tmp_path):
    model = tmp_path / "m"
    model.mkdir()
    (model / "cameras.txt").write_text("1 SIMPLE_PINHOLE 100 100 0 50 50\n")
    (model / "images.txt").write_text("")
    (model / "points3D.txt").write_text("")
    code, text = _cli("colmap", "import", model, tmp_path / "P")
    assert code == 1 and "cameras.txt, line 1: camera 1 (SIMPLE_PINHOLE) focal length f must be positive, got 0" \
        in _one_error(text)
    (model / "cameras.txt").write_text("1 SIMPLE_PINHOLE 100 100 100 50 50\n")
    code, text = _cli("colmap", "import", model, tmp_path / "P")
    assert code == 1 and f"the COLMAP model {model} has no images" in _one_error(text)
    assert not (tmp_path / "P").exists()
    (tmp_path / "P").mkdir()
    (tmp_path / "P" / "object_points.csv").write_text("point,X,Y,Z,role\n")
    code, text = _cli("colmap", "import", model, tmp_path / "P", "--control", tmp_path / "P" / "object_points.csv")
    assert code == 1 and "object_points.csv is a file the project reads or writes" in _one_error(text)
    code, text = _cli("colmap", "export", model, tmp_path / "P", tmp_path / "R", model)
    assert code == 1 and "is the COLMAP model" in _one_error(text)


def test_exchange_folders_swaps_two_folders_or_changes_nothing(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir(), b.mkdir()
    (a / "x.txt").write_text("of a")
    (b / "y.txt").write_text("of b")
    swapped = files.exchange_folders(a, b)
    names = sorted(p.name for p in a.iterdir()), sorted(p.name for p in b.iterdir())
    assert names == ((["y.txt"], ["x.txt"]) if swapped else (["x.txt"], ["y.txt"]))
    if swapped:  # where the system can swap, a missing folder is an error, not "cannot"
        with pytest.raises(OSError):
            files.exchange_folders(a, tmp_path / "missing")
