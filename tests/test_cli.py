"""The real command in a subprocess: the demo's acceptance figures."""
import json
import subprocess
import sys

import numpy as np
import pytest


def _run(*args, cwd):
    return subprocess.run([sys.executable, "-m", "closerange", *args], cwd=cwd, capture_output=True, text=True)


def test_demo_house_noise_free_reproduces_the_truth(tmp_path):
    out = _run("demo", "house", "--noise", "0", "--json", "f.json", "--plot", "fig.png", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    figures = json.loads((tmp_path / "f.json").read_text())
    assert figures["noise_mm"] == 0.0
    assert len(figures["check_points"]) == 22
    for p in figures["check_points"]:
        assert max(abs(p["dX_mm"]), abs(p["dY_mm"]), abs(p["dZ_mm"])) < 1e-5
    for e in figures["eo_differences"]:
        assert max(abs(e[k]) for k in ("dXs_mm", "dYs_mm", "dZs_mm")) < 1e-5
        assert max(abs(e[k]) for k in ("dphi_arcsec", "domega_arcsec", "dkappa_arcsec")) < 1e-4
    assert (tmp_path / "fig.png").stat().st_size > 10_000
    assert "paper" in out.stdout


def test_demo_house_with_noise_reports_consistent_figures(tmp_path):
    out = _run("demo", "house", "--noise", "0.1", "--seed", "5", "--json", "f.json", "--plot", "fig.png", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    f = json.loads((tmp_path / "f.json").read_text())
    d = np.array([[p["dX_mm"], p["dY_mm"], p["dZ_mm"]] for p in f["check_points"]])
    np.testing.assert_allclose(f["check_rmse_mm"], np.sqrt(np.mean(d**2, axis=0)), rtol=1e-12)
    # one draw of 22 points: the RMS lies within a factor 2 of the prediction
    ratio = np.array(f["check_rmse_mm"]) / np.array(f["predicted_check_std_mm"])
    assert np.all((ratio > 0.5) & (ratio < 2.0)), ratio
    assert set(f) >= {"noise_mm", "seed", "check_points", "check_rmse_mm", "check_max_mm",
                      "predicted_check_std_mm", "eo_differences"}
    assert f["seed"] == 5


def test_demo_rejects_negative_noise(tmp_path):
    out = _run("demo", "house", "--noise", "-1", cwd=tmp_path)
    assert out.returncode == 1
    assert "noise must be a non-negative number" in out.stdout
    assert "Traceback" not in out.stdout + out.stderr


def test_demo_freenet_writes_the_issue_json(tmp_path):
    out = _run("demo", "freenet", "--seeds", "4", "--json", "f.json", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    f = json.loads((tmp_path / "f.json").read_text())
    assert f["seeds"] == 4 and f["rank_defect_general"] == 15 and f["rank_defect_metric"] == 7
    for case in ("A", "B"):
        for solution in ("particular", "free_network"):
            figures = f["cases"][case][solution]
            assert set(figures) >= {"sigma0_um", "internal_cm", "external_cm", "iterations"}
            # 5 micrometres of simulated noise; four draws scatter by some 10 %
            assert 3.5 < figures["sigma0_um"] < 6.5
        # the paper's finding: the free network's internal error is smaller
        assert f["cases"][case]["free_network"]["internal_cm"] < f["cases"][case]["particular"]["internal_cm"]
    assert "paper" in out.stdout


def test_bal_command_solves_a_real_file_and_writes_the_figures(tmp_path):
    from closerange.io.bal import cost, read_bal
    from helpers import shared_data

    path = shared_data("bal", "dubrovnik-3-7-pre.txt")
    out = _run("bal", str(path), "--json", "b.json", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    f = json.loads((tmp_path / "b.json").read_text())
    assert (f["cameras"], f["points"], f["observations"]) == (3, 7, 19)
    # the initial cost is Ceres' convention on the file as read; the 19 observations fit exactly at the end
    assert f["initial_cost"] == pytest.approx(cost(read_bal(path)), rel=1e-12)
    assert f["final_cost"] < 1e-12 * f["initial_cost"] and f["iterations"] >= 1 and f["time_s"] > 0
    bad = tmp_path / "bad.txt"
    bad.write_text("1 1 1\n0 0 1.0\n")
    out = _run("bal", str(bad), cwd=tmp_path)
    assert out.returncode == 1 and "bad.txt" in out.stdout and "Traceback" not in out.stdout + out.stderr


def test_design_writes_a_project_that_adjust_solves_with_the_predicted_precision(tmp_path):
    out = _run("design", "--out", "D", "--images", "16", "--points", "120", cwd=tmp_path)
    assert out.returncode == 0, out.stdout + out.stderr
    assert {"project.toml", "design.json", "design.html"} <= {p.name for p in (tmp_path / "D").iterdir()}
    design = json.loads((tmp_path / "D" / "design.json").read_text())
    out = _run("adjust", "D", "--out", "R", cwd=tmp_path)
    assert out.returncode == 0, out.stdout + out.stderr
    result = json.loads((tmp_path / "R" / "result.json").read_text())
    predicted = {p["point"]: np.array(p["std"]) for p in design["points"]}
    # the adjustment's a posteriori std = sigma0 x the a priori std the design predicted
    sigma0 = result["run"]["sigma0"]
    for p in result["points"]:
        if p["role"] != "control":
            np.testing.assert_allclose(p["std"], sigma0 * predicted[p["point"]], rtol=0.05)


def test_montecarlo_writes_its_figures_and_report_and_names_a_bad_project(tmp_path):
    assert _run("simulate", "house", "H", cwd=tmp_path).returncode == 0
    out = _run("montecarlo", "H", "--trials", "12", "--out", "MC", cwd=tmp_path)
    assert out.returncode == 0, out.stdout + out.stderr
    f = json.loads((tmp_path / "MC" / "montecarlo.json").read_text())
    assert f["kind"] == "montecarlo" and f["trials"] == 12 and f["converged"] == 1.0
    assert len(f["points"]) == 25 and len(f["images"]) == 4
    assert (tmp_path / "MC" / "montecarlo.html").stat().st_size > 10_000
    out = _run("montecarlo", "nowhere", "--trials", "3", cwd=tmp_path)
    assert out.returncode == 1 and "nowhere" in out.stdout and "Traceback" not in out.stdout + out.stderr
