"""A COLMAP reconstruction georeferenced with control points, from the command line."""
import subprocess
import sys

import numpy as np
from scipy.spatial.transform import Rotation

from closerange.io.colmap import pose_to_closerange, read_colmap, write_colmap
from fileio.test_colmap import simulated_colmap


def _run(*args, cwd):
    return subprocess.run([sys.executable, "-m", "closerange", *args], cwd=cwd, capture_output=True, text=True)


def test_import_adjust_export_puts_the_colmap_model_into_the_object_frame(tmp_path):
    model, R_cw, centers, X = simulated_colmap(n_points=30)
    write_colmap(model, tmp_path / "sparse")
    scale, turn, shift = 2.5, Rotation.from_euler("zyx", [70, -20, 130], degrees=True).as_matrix(), [100, 200, 30]
    XYZ = shift + scale * X @ turn.T
    rows = [f"{100 + k},{XYZ[k, 0]:.17g},{XYZ[k, 1]:.17g},{XYZ[k, 2]:.17g},{role}"
            for k, role in ((0, "control"), (3, "control"), (7, "control"), (12, "control"), (20, "check"))]
    (tmp_path / "control.csv").write_text("point,X,Y,Z,role\n" + "\n".join(rows) + "\n")
    for args in (("colmap", "import", "sparse", "P", "--control", "control.csv", "--sigma", "0.5"),
                 ("adjust", "P", "--out", "R"), ("colmap", "export", "sparse", "P", "R", "geo")):
        out = _run(*args, cwd=tmp_path)
        assert out.returncode == 0, out.stdout + out.stderr
    geo = read_colmap(tmp_path / "geo")
    R, C = pose_to_closerange(np.array([im.qvec for im in geo.images]), np.array([im.tvec for im in geo.images]))
    np.testing.assert_allclose(C, shift + scale * centers @ turn.T, rtol=0, atol=1e-6)
    index = [list(geo.point3D_ids).index(100 + k) for k in range(30)]
    np.testing.assert_allclose(geo.xyz[index], XYZ, rtol=0, atol=1e-7)
    assert geo.error.max() < 1e-3  # noise-free: pixels


def test_export_names_the_images_without_a_pose(tmp_path):
    model, *_ = simulated_colmap(n_points=30)
    write_colmap(model, tmp_path / "sparse")
    assert _run("colmap", "import", "sparse", "P", cwd=tmp_path).returncode == 0
    (tmp_path / "R").mkdir()
    (tmp_path / "R" / "result.json").write_text('{"images": [], "failed_images": [{"image": "v3.jpg", '
                                                '"reason": "too few points"}], "angles": {}}')
    out = _run("colmap", "export", "sparse", "P", "R", "geo", cwd=tmp_path)
    assert out.returncode == 1 and "v3.jpg: too few points" in out.stdout and "Traceback" not in out.stdout
    assert not (tmp_path / "geo").exists()
