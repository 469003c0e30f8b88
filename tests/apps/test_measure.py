"""closerange measure: detections on rendered photographs against the exact projections of the truth."""
import numpy as np
import pytest

from closerange.apps.measure import measure, parse_target, write_measurement
from closerange.bundle.metric import camera_vector
from closerange.exceptions import InputError
from closerange.io.project import load_project
from closerange.bundle.metric import brown_inverse

from .conftest import PIXEL_SIZE, TARGET, cv2


def exact_pixels(rendered, k, XYZ):
    """Column, row (corner origin) of board points in view k: collinearity, then the inverse Brown correction."""
    cam = camera_vector(rendered.camera)
    u = (XYZ - rendered.centers[k]) @ rendered.R[k]
    xy = cam[1:3] + brown_inverse(-cam[0] * u[:, :2] / u[:, 2:], cam)
    return xy / (PIXEL_SIZE, -PIXEL_SIZE)


def test_charuco_corners_match_the_truth(rendered):
    m = measure(rendered.paths, TARGET, pixel_size=PIXEL_SIZE, focal=4.0)
    assert not m.failed and len(m.found) == len(rendered.paths)
    ids, XYZ = m.target.object_points()
    position = {p: i for i, p in enumerate(ids)}
    errors = []
    for k, d in enumerate(m.detections):
        assert len(d.ids) >= 12  # views may cut the board
        errors.append(d.xy - exact_pixels(rendered, k, XYZ[[position[p] for p in d.ids]]))
    e = np.concatenate(errors)
    # sub-pixel: the blur (0.6 px) and noise (1.5 grey levels) of the rendering leave a few hundredths of a pixel
    assert np.sqrt(np.mean(e ** 2)) < 0.04
    assert np.abs(np.mean(e, axis=0)).max() < 0.01  # no shift: OpenCV's pixel centres are converted
    assert np.median(np.abs(e)) < 0.025


def test_measure_writes_a_project_and_names_images_without_targets(rendered, tmp_path):
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((480, 640), 128, np.uint8))
    m = measure(rendered.paths[:3] + [blank], TARGET, pixel_size=PIXEL_SIZE, focal=4.0)
    assert m.failed == (("blank.png", "no ArUco marker of the board found"),)
    folder = write_measurement(m, tmp_path / "P")
    project = load_project(folder)
    assert [i.name for i in project.images] == [p.name for p in rendered.paths[:3]]
    spec = project.cameras[0]
    assert spec.units == "pixels" and spec.pixel_size == PIXEL_SIZE and spec.camera.f == pytest.approx(4.0)
    assert set(project.object_points.role) == {"control"}
    d = m.detections[0]
    rows = project.image_points.image == d.image
    np.testing.assert_allclose(project.image_points.xy[rows], d.xy * (PIXEL_SIZE, -PIXEL_SIZE), rtol=1e-12)
    np.testing.assert_allclose(project.image_points.sigma[rows], d.sigma * PIXEL_SIZE, rtol=1e-12)
    assert "blank.png,0,no ArUco marker" in (folder / "detections.csv").read_text()


def test_bad_targets_and_missing_camera_are_one_sentence(rendered):
    for text, words in (("chess:9x7:20", "charuco, aruco, chessboard, circles or pmgrid"), ("charuco:9x7:20:15", "must read"),
                        ("charuco:9x7:20:25:4X4_50", "markers smaller"), ("charuco:9x7:20:15:4X4_9", "dictionary"),
                        ("charuco:20x20:20:15:4X4_50", "more than dictionary"), ("pmgrid:3x10:1", "at least 4 x 4"),
                        ("pmgrid:10x10:1/0", "must be numbers"), ("pmgrid:10x10:-1", "positive")):
        with pytest.raises(InputError, match=words):
            parse_target(text)
    with pytest.raises(InputError, match="give --focal and --pixel-size"):
        measure(rendered.paths[:1], TARGET)
    with pytest.raises(InputError, match="not both"):
        measure(rendered.paths[:1], TARGET, pixel_size=0.005, focal=4.0, sensor_width=3.2)
    assert measure(rendered.paths[:1], TARGET, focal=4.0, sensor_width=3.2).pixel_size == pytest.approx(PIXEL_SIZE)
    # a ChArUco board is no PhotoModeler grid: the image is named with why
    m = measure(rendered.paths[:1], "pmgrid:10x10:1/7", pixel_size=PIXEL_SIZE, focal=4.0)
    assert m.failed and "ring segment(s) not found" in m.failed[0][1]


def test_circle_grid_centres_by_ellipse_fit(tmp_path):
    """An asymmetric circle grid, rendered through the known camera: ellipse centres near the truth (the
    perspective shifts an ellipse's centre off the projected circle centre by a fraction of a pixel at most)."""
    from closerange.simulate.photographs import look_at, render_plane

    from .conftest import TRUTH

    target = parse_target("circles:4x11:10:asymmetric")
    ids, XYZ = target.object_points()
    texel = 0.1
    texture = np.full((1300, 1100), 255, np.uint8)  # X -20 .. 90, Y 20 .. -110 mm
    for X, Y, _ in XYZ:  # cv2.circle's centre in OpenCV's pixel frame (texel centres at integers), 1/16 texel
        centre = (int(round(16 * ((X + 20) / texel - 0.5))), int(round(16 * ((20 - Y) / texel - 0.5))))
        cv2.circle(texture, centre, int(16 * 3.0 / texel), 0, -1, lineType=cv2.LINE_AA, shift=4)
    middle = XYZ.mean(axis=0)
    C = middle + np.array([50.0, -40.0, 250.0])
    R = look_at(C, middle, 0.3)
    image = render_plane(texture, np.array([-20.0, 20.0]), texel, TRUTH, R, C, (640, 480), PIXEL_SIZE, supersample=2)
    path = tmp_path / "circles.png"
    cv2.imwrite(str(path), image)
    d = measure([path], target, pixel_size=PIXEL_SIZE, focal=4.0).detections[0]
    assert not d.reason and len(d.ids) == 44
    rendered = type("R", (), {"camera": TRUTH, "R": R[None], "centers": C[None]})
    e = d.xy - exact_pixels(rendered, 0, XYZ[d.ids.astype(int)])
    # the ellipse fitted to sub-pixel edge points (closerange.apps.circles): measured RMS 0.020 px, largest 0.042 px
    # (the outline of an Otsu threshold, before: 0.18 px RMS)
    assert np.abs(e).max() < 0.08 and np.sqrt(np.mean(e ** 2)) < 0.03
    assert (d.sigma > 0).all() and (d.sigma < 0.1).all()


def test_aruco_grid_corners(tmp_path):
    """An ArUco grid board's marker corners against the truth, in views tilted up to 45 degrees: L-shaped corners,
    which the blur rounds, so that cornerSubPix's point moves into the marker (why ChArUco boards are better)."""
    from closerange.simulate.photographs import board_views, write_board_photographs

    from .conftest import SIZE, TRUTH

    target = parse_target("aruco:5x4:30:6:5X5_100")
    R, C = board_views(3, (81.0, -66.0, 0.0), (260.0, 300.0), (10.0, 45.0), seed=2)
    paths = write_board_photographs(tmp_path, target.board(), TRUTH, R, C, SIZE, PIXEL_SIZE, supersample=2,
                                    blur=0.6, noise=1.5)
    m = measure(paths, target, pixel_size=PIXEL_SIZE, focal=4.0)
    ids, XYZ = m.target.object_points()
    position = {p: i for i, p in enumerate(ids)}
    rendered = type("R", (), {"camera": TRUTH, "R": R, "centers": C})
    e = np.concatenate([d.xy - exact_pixels(rendered, k, XYZ[[position[p] for p in d.ids]])
                        for k, d in enumerate(m.detections)])
    # from each corner towards its marker's centre (image of the mean of the marker's four board corners)
    centre = {p: XYZ[[position[f"{p.split('.')[0]}.{c}"] for c in range(4)]].mean(axis=0) for p in ids}
    inward = np.concatenate([exact_pixels(rendered, k, np.array([centre[p] for p in d.ids])) - d.xy
                             for k, d in enumerate(m.detections)])
    inward /= np.linalg.norm(inward, axis=1, keepdims=True)
    along = np.einsum("ki,ki->k", e, inward)
    across = np.linalg.norm(e - along[:, None] * inward, axis=1)
    assert not m.failed and len(e) >= 3 * 40
    # measured: 0.17 px RMS per corner (ChArUco's saddle corners: 0.02 px), 0.11 px of it a mean shift into the
    # marker; the rest across it (perspective makes the corner's bisector differ from the marker centre's direction)
    assert np.sqrt(np.mean(np.sum(e ** 2, axis=1))) < 0.25 and 0.05 < along.mean() < 0.2
    assert np.sqrt(np.mean(across ** 2)) < 0.2


def test_camera_from_the_exif(rendered, tmp_path):
    """A JPEG whose EXIF gives the focal length and the focal-plane resolution (pixels per cm): the camera's
    focal length and pixel size come from it."""
    Image = pytest.importorskip("PIL.Image")
    path = tmp_path / "exif.jpg"
    exif = Image.Exif()
    exif.get_ifd(0x8769).update({0x920A: 4.2, 0xA20E: 2000.0, 0xA210: 3})  # 2000 pixels per cm: 0.005 mm
    Image.open(rendered.paths[0]).save(path, quality=95, exif=exif)
    m = measure([path], TARGET)
    assert m.camera_source == "EXIF" and m.focal == pytest.approx(4.2) and m.pixel_size == pytest.approx(0.005)
    assert not m.failed


def test_chessboard_corners(tmp_path):
    """A plain 9 x 6 chessboard (inner corners; 25 mm squares, OpenCV's sample board) rendered through the known
    camera in tilted views: its corners against the truth, numbered as OpenCV orders them."""
    from closerange.simulate.photographs import board_views, render_plane

    from .conftest import SIZE, TRUTH

    target = parse_target("chessboard:9x6:25")
    ids, XYZ = target.object_points()
    texel = 0.25
    # 10 x 7 squares from X = -25, Y = 25 mm (inner corner 0 at the origin) in a 12.5 mm margin: the texture's
    # corner at (-37.5, 37.5) mm, its texel centres at ((j + 0.5) texel - 12.5) mm from the first square's edge
    rows, cols = np.mgrid[0:int(200 / texel), 0:int(275 / texel)]
    square = lambda i: ((i + 0.5) * texel - 12.5) // 25  # noqa: E731
    texture = np.where((square(cols) + square(rows)) % 2 == 0, 30, 225).astype(np.uint8)
    texture[:int(12.5 / texel)] = texture[-int(12.5 / texel):] = 255  # a white margin all round
    texture[:, :int(12.5 / texel)] = texture[:, -int(12.5 / texel):] = 255
    R, C = board_views(3, (100.0, -62.5, 0.0), (420.0, 460.0), (10.0, 40.0), seed=4, spread=0.02)
    paths = []
    for k in range(3):
        image = render_plane(texture, np.array([-37.5, 37.5]), texel, TRUTH, R[k], C[k], SIZE, PIXEL_SIZE,
                             supersample=2, seed=k)
        paths.append(tmp_path / f"chess{k}.png")
        cv2.imwrite(str(paths[-1]), image)
    m = measure(paths, target, pixel_size=PIXEL_SIZE, focal=4.0)
    assert not m.failed
    rendered = type("R", (), {"camera": TRUTH, "R": R, "centers": C})
    e = np.concatenate([d.xy - exact_pixels(rendered, k, XYZ[d.ids.astype(int)]) for k, d in enumerate(m.detections)])
    # measured: 161 corners (one whose window leaves the image is dropped), 0.038 px RMS
    assert len(e) >= 3 * 54 - 3 and np.sqrt(np.mean(np.sum(e ** 2, axis=1))) < 0.05


def test_cli_measure_writes_the_project_and_exits_3_for_an_image_without_targets(rendered, tmp_path):
    from typer.testing import CliRunner

    from closerange.cli import app

    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((480, 640), 255, np.uint8))
    result = CliRunner().invoke(app, ["measure", *map(str, rendered.paths[:3]), str(blank), str(tmp_path / "P"),
                                      "--target", TARGET, "--pixel-size", "0.005", "--focal", "4",
                                      "--calibrate", "f,x0,y0,k1"])
    assert result.exit_code == 3, result.output
    assert "nothing found in blank.png: no ArUco marker of the board found" in result.output
    project = load_project(tmp_path / "P")
    assert project.cameras[0].calibrate == ("f", "x0", "y0", "k1") and len(project.images) == 3
