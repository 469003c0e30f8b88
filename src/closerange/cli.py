"""The command line: thin commands, one library call each."""
from __future__ import annotations

import functools
import os
import warnings
from pathlib import Path
from typing import List, Optional

import numpy as np
import typer
from rich.console import Console
from rich.markup import escape

from .apps.calibrate import DEFAULT_PARAMETERS
from .exceptions import CloserangeError, InputError

app = typer.Typer(help="Rigorous analytical photogrammetry with big rotation angles.", no_args_is_help=True,
                  pretty_exceptions_enable=False)
demo = typer.Typer(help="Run a paper's case study on built-in data.", no_args_is_help=True)
app.add_typer(demo, name="demo")
console = Console()
#: ``--debug`` (or the environment variable CLOSERANGE_DEBUG=1): show numpy's warnings and the traceback of an
#: unexpected error instead of one sentence
DEBUG = {"on": os.environ.get("CLOSERANGE_DEBUG", "") not in ("", "0")}


@app.callback()
def _options(debug: bool = typer.Option(False, "--debug", help="Show the traceback of an unexpected error and "
                                                                "numpy's warnings (for a bug report).")):
    """Rigorous analytical photogrammetry with big rotation angles."""
    DEBUG["on"] = DEBUG["on"] or debug


#: exit codes of ``closerange adjust`` (and the other commands): 0 a trustworthy result; 1 an error, nothing
#: written; 3 a usable result with something flagged (images not oriented, check points beyond their precision:
#: the files are written, the summary says what); 4 the bundle did not converge (files written, not usable).
#: (2 is the usage error of the command line itself.)
EXIT_OK, EXIT_ERROR, EXIT_FLAGGED, EXIT_NOT_CONVERGED = 0, 1, 3, 4
EXIT_CODES = {"ok": EXIT_OK, "flagged": EXIT_FLAGGED, "not converged": EXIT_NOT_CONVERGED}


EXIT_INTERRUPTED = 130  # Ctrl-C (128 + SIGINT), as a shell reports it; the result folder is left as it was


def _fail(error):
    console.print(f"[bold red]error:[/] {escape(str(error))}", highlight=False, soft_wrap=True)  # paths unbroken
    raise typer.Exit(EXIT_ERROR)


def _sentence(error):
    """One sentence for any error a command meets: closerange's own as it is, a file-system error with its
    path and reason, anything else named as an internal error (a bug: ``--debug`` shows where)."""
    if isinstance(error, CloserangeError):
        return str(error)
    if isinstance(error, OSError):
        where = f"{error.filename}: " if error.filename else ""
        return f"{where}{error.strerror or error}"
    if isinstance(error, MemoryError):
        return "out of memory"
    return (f"internal error ({type(error).__name__}: {error}); please report it with the output of "
            "closerange --debug ...")


def _guarded(command):
    """Run a command so that every failure ends in one sentence and exit code 1 (never a traceback, unless
    --debug), and numpy's floating-point warnings never reach the console."""
    @functools.wraps(command)
    def run(*args, **kwargs):
        with warnings.catch_warnings():
            if not DEBUG["on"]:
                warnings.simplefilter("ignore", RuntimeWarning)
            try:
                with np.errstate(all="ignore" if not DEBUG["on"] else "warn"):
                    return command(*args, **kwargs)
            except (typer.Exit, typer.Abort, typer.TyperException):  # typer's own exits and usage errors
                raise
            except KeyboardInterrupt:
                console.print("[bold red]interrupted[/] (the result files are those of the last complete run)",
                              highlight=False)
                raise typer.Exit(EXIT_INTERRUPTED) from None
            except Exception as error:
                if DEBUG["on"] and not isinstance(error, CloserangeError):
                    raise
                _fail(_sentence(error))
    return run


def _not_an_input(path, inputs, option):
    """InputError when ``path`` (an output, or an input that an output would overwrite) is one of ``inputs``."""
    if path is not None and any(Path(path).resolve() == Path(i).resolve() for i in inputs):
        raise InputError(f"{option} {path} is a file the project reads or writes: choose another name")


def _report(result, json_out):
    """Print a result's summary and write its statistics as JSON (atomically)."""
    from .io.files import write_json_atomic

    console.print(result.summary(), markup=False, highlight=False, soft_wrap=True)
    if json_out is not None:
        write_json_atomic(json_out, result.statistics())
        console.print(f"figures: {json_out}")


@demo.command("house")
@_guarded
def demo_house(
    noise: float = typer.Option(0.1, "--noise", help="Image noise sigma in mm (the paper: 0.1)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the noise."),
    json_out: Optional[Path] = typer.Option(None, "--json", help="Write the figures to this JSON file."),
    plot: Path = typer.Option(Path("house-check-points.png"), "--plot", help="PNG of the check-point errors (Figure 2)."),
):
    """Lu Jue's case study: the house, 4 oblique images, 3 control points."""
    from .report.plots import check_point_errors
    from .apps.house import study
    from .simulate.house import EDGES

    try:
        result = study(noise_mm=noise, seed=seed)
    except CloserangeError as error:
        _fail(error)
    _report(result, json_out)
    h = result.house
    xyz = dict(zip(h.point_ids, h.points))
    check_point_errors([xyz[i] for i in result.check_ids], result.check_differences_mm, result.check_ids, plot,
                       control=[xyz[i] for i in h.control_ids], centers=h.centers,
                       edges=[(xyz[a], xyz[b]) for a, b in EDGES], title=f"House check points, noise {noise:g} mm")
    console.print(f"plot: {plot}")


@demo.command("freenet")
@_guarded
def demo_freenet(
    seeds: int = typer.Option(100, "--seeds", help="Number of noise draws to average over."),
    seed: int = typer.Option(0, "--seed", help="First seed."),
    json_out: Optional[Path] = typer.Option(None, "--json", help="Write the figures to this JSON file."),
):
    """Okamoto's simulation: 3 convergent images, DLT particular solution and the general free network."""
    from .simulate.freenet import study

    try:
        with console.status(f"adjusting {seeds} simulated networks ..."):
            result = study(seeds=seeds, seed=seed)
    except CloserangeError as error:
        _fail(error)
    _report(result, json_out)


@app.command("bal")
@_guarded
def bal(
    path: Path = typer.Argument(..., help="A BAL problem file (plain or .bz2)."),
    threads: int = typer.Option(1, "--threads", help="Threads for the solver."),
    json_out: Optional[Path] = typer.Option(None, "--json", help="Write the figures to this JSON file."),
):
    """Solve a Bundle Adjustment in the Large problem with its own camera model (Snavely's)."""
    from rich.progress import Progress, TextColumn, TimeElapsedColumn

    from .bundle.bal import BAL_OPTIONS, solve_bal
    from .bundle.schur import NUMBA_FROM
    from .io.bal import read_bal

    try:
        problem = read_bal(path)
        # one problem in a new process: the compiled kernels only where they pay for numba's start
        kernel = "auto" if problem.observations >= NUMBA_FROM else "numpy"
        with Progress(*Progress.get_default_columns()[:3], TextColumn("cost {task.fields[cost]:.6e}"),
                      TimeElapsedColumn(), console=console, transient=True) as bar:
            task = bar.add_task(f"{problem.n_cameras} cameras, {problem.n_points} points",
                                total=BAL_OPTIONS.max_iterations, cost=float("nan"))
            result = solve_bal(problem, threads=threads, options={"kernel": kernel},
                               progress=lambda it: bar.update(task, completed=it["iteration"],
                                                          cost=float(np.ravel(it["cost"])[0])))
    except CloserangeError as error:
        _fail(error)
    _report(result, json_out)


@app.command("adjust")
@_guarded
def adjust(
    projects: List[Path] = typer.Argument(..., help="Project folders (with project.toml) or their project.toml."),
    out: Path = typer.Option(Path("results"), "--out",
                             help="Folder for the result files and report.html (several projects: a subfolder each)."),
    workers: Optional[int] = typer.Option(None, "--workers", help="Several projects: run them on a local dask "
                                                                  "cluster of N worker processes."),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", help="Several projects: run them on an existing "
                                                                      "dask cluster (its scheduler's address)."),
    snooping: Optional[bool] = typer.Option(None, "--snooping/--no-snooping",
                                            help="Data snooping on or off (default: as [adjustment] snooping says, "
                                                 "on)."),
):
    """Orient every image without approximate values, adjust the bundle, flag outliers, write the results.

    Exit code 0: every image oriented, the bundle converged, nothing flagged; 1: an error (nothing written);
    3: written, but images not oriented or check points beyond their precision; 4: written, the bundle did not
    converge (not usable).
    """
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

    from .io.project import load_project
    from .report.results import check_output_folder, write_results
    from .pipeline import adjust_project, adjust_projects

    if len(projects) > 1:
        names = [p.resolve().name if p.suffix != ".toml" else p.resolve().parent.name for p in projects]
        if len(set(names)) < len(names):
            _fail("the project folders must have different names (each gets its own result folder)")
        loaded, reasons = {}, {}
        for name, path in zip(names, projects):  # a project that cannot be loaded is named; the others run
            try:
                loaded[name] = _snooping(load_project(path), snooping)
                check_output_folder(out / name, loaded[name].files)
            except CloserangeError as error:
                reasons[name] = str(error)
                loaded.pop(name, None)
        runs = []
        if loaded:
            with Progress(TextColumn("projects"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                          console=console, transient=True) as bar:
                task = bar.add_task("", total=len(loaded))
                runs = adjust_projects(list(loaded.values()), workers, scheduler,
                                       progress=lambda done, total: bar.update(task, completed=done))
        codes = []
        for name, (figures, reason) in zip(list(loaded), runs):
            try:
                if figures is None:
                    raise InputError(reason)
                write_results(figures.to_dict(), out / name, loaded[name].files)
            except CloserangeError as error:
                reasons[name] = str(error)
                continue
            codes.append(EXIT_CODES[figures.run.status])
            console.print(f"{escape(name)}: sigma0 {figures.run.sigma0:.4g}, "
                          f"{len(figures.images)} images, {len(figures.failed_images)} not oriented, "
                          f"{figures.run.status}: {out / name}", highlight=False)
        bad = [f"{name}: {reasons[name]}" for name in names if name in reasons]
        if bad:
            _fail(f"{len(bad)} of {len(names)} projects could not be adjusted: " + "; ".join(bad))
        raise typer.Exit(max(codes))
    try:
        loaded = _snooping(load_project(projects[0]), snooping)
        check_output_folder(out, loaded.files)  # before the work, and again before writing
        with Progress(SpinnerColumn(), TextColumn("{task.description}"), TimeElapsedColumn(), console=console,
                      transient=True) as bar:
            task = bar.add_task("loading", total=None)
            result = adjust_project(loaded, progress=lambda step: bar.update(task, description=step))
            bar.update(task, description="writing results")
            paths = write_results(result.statistics().to_dict(), out, loaded.files)
    except CloserangeError as error:
        _fail(error)
    console.print(result.summary(), markup=False, highlight=False, soft_wrap=True)
    console.print(f"results: {', '.join(str(p) for p in paths)}")
    failed = result.statistics().failed_images
    if failed:
        console.print(f"[bold yellow]{len(failed)} image(s) not oriented:[/] "
                      + escape("; ".join(f"{f['image']}: {f['reason']}" for f in failed)), highlight=False)
    if result.status != "ok":
        console.print(f"[bold yellow]status: {result.status}[/] (exit code {EXIT_CODES[result.status]})")
    raise typer.Exit(EXIT_CODES[result.status])


def _snooping(project, snooping):
    """The project with ``[adjustment] snooping`` set from the command line (None: as the project says)."""
    import dataclasses
    if snooping is None:
        return project
    return dataclasses.replace(project, adjustment={**project.adjustment, "snooping": snooping})


@app.command("montecarlo")
@_guarded
def montecarlo_command(
    project: Path = typer.Argument(..., help="A project folder (with project.toml) or its project.toml."),
    trials: int = typer.Option(..., "--trials", help="Number of trials."),
    seed: int = typer.Option(0, "--seed", help="Trial k draws its noise from numpy.random.default_rng((seed, k))."),
    workers: Optional[int] = typer.Option(None, "--workers",
                                          help="Run on a local dask cluster of N worker processes "
                                               "(needs the dask extra of closerange); default: serially."),
    scheduler: Optional[str] = typer.Option(None, "--scheduler",
                                            help="Run on an existing dask cluster: its scheduler's address, "
                                                 "e.g. tcp://10.0.0.5:8786."),
    gross: int = typer.Option(0, "--gross", help="Gross errors (20 sigma) per trial, to measure data snooping."),
    control_noise: bool = typer.Option(False, "--control-noise",
                                       help="Also perturb the control points with their standard deviations."),
    json_out: Optional[Path] = typer.Option(None, "--json", help="Write the figures to this JSON file."),
    out: Optional[Path] = typer.Option(None, "--out", help="Folder for montecarlo.json and montecarlo.html."),
):
    """Simulate the project TRIALS times, solve each trial from scratch, compare empirical and predicted precision."""
    from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn,
                               TimeRemainingColumn)

    import json

    from .io.files import replace_folder
    from .io.project import load_project
    from .report.results import check_output_folder
    from .apps.montecarlo import montecarlo

    try:
        loaded = load_project(project)
        _not_an_input(json_out, loaded.files, "--json")
        if out is not None:
            check_output_folder(out, loaded.files, MONTECARLO_FILES)
        with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                      TimeRemainingColumn(), console=console, transient=True) as bar:
            task = bar.add_task(f"{escape(loaded.name)}: trials", total=trials)
            result = montecarlo(loaded, trials, seed=seed, workers=workers, scheduler=scheduler, gross_errors=gross,
                                control_noise=control_noise,
                                progress=lambda done, total: bar.update(task, completed=done))
    except CloserangeError as error:
        _fail(error)
    _report(result, json_out)
    if out is not None:
        from .report.analysis import render_montecarlo

        figures = result.statistics()
        paths = replace_folder(out, {"montecarlo.json": json.dumps(figures, indent=2) + "\n",
                                     "montecarlo.html": render_montecarlo(figures)})
        console.print(f"results: {', '.join(map(str, paths))}")


SIMULATIONS = ("house", "freenet", "ring")
PROJECT_FILES = ("project.toml", "image_points.csv", "object_points.csv")  # what write_project writes
MONTECARLO_FILES = ("montecarlo.json", "montecarlo.html")


@app.command("simulate")
@_guarded
def simulate(
    name: str = typer.Argument(..., help=f"Which simulation: {', '.join(SIMULATIONS)}."),
    directory: Path = typer.Argument(..., help="Folder to write the project into."),
    noise: Optional[float] = typer.Option(None, "--noise", help="Image noise sigma in mm (default: the simulation's)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the noise."),
    images: int = typer.Option(50, "--images", help="ring: number of images."),
):
    """Write a simulated project (the house, Okamoto's network, a ring of images) for closerange adjust."""
    from .io.project import write_project
    from .simulate import freenet, house, network

    makers = {"house": lambda: house.house().project(noise_mm=house.PAPER["noise_mm"] if noise is None else noise,
                                                     seed=seed),
              "freenet": lambda: freenet.freenet().project(noise_um=None if noise is None else 1e3 * noise, seed=seed),
              "ring": lambda: network.ring_network(images=images, seed=seed).project(noise_mm=noise, seed=seed)}
    if name not in makers:
        _fail(f"unknown simulation {name!r}: choose one of {', '.join(SIMULATIONS)}")
    try:
        path = write_project(makers[name](), directory)
    except CloserangeError as error:
        _fail(error)
    console.print(f"project: {path}")


@app.command("design")
@_guarded
def design(
    out: Path = typer.Option(..., "--out", help="Folder for the project, design.json and design.html."),
    kind: str = typer.Option("ring", "--kind", help="ring | pairs (convergent pairs) | strip (a facade strip)."),
    images: Optional[int] = typer.Option(None, "--images", help="Images in all (default: ring 50, pairs 16, "
                                                                "strip 12)."),
    rings: Optional[int] = typer.Option(None, "--rings", help="Rings at several heights (ring, pairs; default 2), "
                                                              "rows (strip; default 1)."),
    points: Optional[int] = typer.Option(None, "--points", help="Random points on the box or the facade (default: "
                                                                "400, strip 300); not with a points file."),
    f: float = typer.Option(24.0, "--f", help="Principal distance, mm."),
    camera_format: str = typer.Option("36x24", "--format", help="Image format WxH, mm."),
    sigma: float = typer.Option(0.002, "--sigma", help="Image-measurement standard deviation, mm."),
    survey_object: Optional[str] = typer.Option(
        None, "--object", help="A box WxDxH in m (default 10x6x4; strip: a facade 20x0.5x8, width x relief x "
                               "height) or a CSV file of points (columns X,Y,Z; optional point, role, nX,nY,nZ)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the random points, roles and rolls."),
    keep_going: bool = typer.Option(False, "--keep-going", help="Leave the plan's problems (points seen once, "
                                                                "weak images) out and write the design anyway."),
):
    """Plan a camera network and predict its precision from the normal equations (no noise drawn)."""
    from .apps.design import format_from_option, object_from_option, plan_network, preanalysis, write_design

    try:
        network = plan_network(kind, images=images, rings=rings, points=points, f=f,
                               camera_format=format_from_option(camera_format), sigma_mm=sigma,
                               survey_object=None if survey_object is None else object_from_option(survey_object),
                               seed=seed)
        with console.status(f"pre-analysis of {len(network.image_ids)} images, {len(network.points)} points ..."):
            analysis = preanalysis(network, strict=not keep_going)
        paths = write_design(network, analysis, out)
    except CloserangeError as error:
        _fail(error)
    console.print(analysis.summary(), markup=False, highlight=False, soft_wrap=True)
    figures = analysis.statistics()
    factor, unit = (1000.0, "mm") if figures["object_units"] == "m" else (1.0, figures["object_units"])
    axes = {p["point"]: p["axes"][0] * factor for p in figures["points"]}
    console.print("worst points (largest semi-axis, 1 sigma): " + escape(", ".join(
        f"{p} {axes[p]:.2g} {unit}" for p in figures["worst_points"])), highlight=False)
    if figures["problems"]:
        console.print(f"[bold yellow]{len(figures['problems'])} problem(s) left out:[/] "
                      + escape("; ".join(figures["problems"])), highlight=False)
    console.print(f"design: {', '.join(str(p) for p in paths)}")


colmap = typer.Typer(help="Exchange with COLMAP text models (cameras.txt, images.txt, points3D.txt).",
                     no_args_is_help=True)
app.add_typer(colmap, name="colmap")


@colmap.command("import")
@_guarded
def colmap_import(
    model: Path = typer.Argument(..., help="Folder of a COLMAP text model."),
    project: Path = typer.Argument(..., help="Folder to write the closerange project into."),
    control: Optional[Path] = typer.Option(None, "--control", help="CSV point,X,Y,Z[,sX,sY,sZ],role of control "
                                           "and check points named by POINT3D_ID, in the object frame."),
    sigma: float = typer.Option(1.0, "--sigma", help="Image-measurement standard deviation, pixels."),
    pixel_size: float = typer.Option(1.0, "--pixel-size", help="mm per pixel (1: image units are pixels)."),
):
    """A project from a COLMAP model: georeferenced by control points, or a free network (inner-7)."""
    from .io.colmap import colmap_to_project, read_colmap
    from .io.project import read_object_points, write_project

    try:
        _not_an_input(control, [project / name for name in PROJECT_FILES], "--control")
        points = None if control is None else read_object_points(control)
        read = read_colmap(model)
        if not read.images or not any((im.point3D_ids >= 0).any() for im in read.images):
            raise InputError(f"the COLMAP model {model} has no images" if not read.images else
                             f"the {len(read.images)} images of the COLMAP model {model} observe no 3-D point (every "
                             "POINT3D_ID in images.txt is -1): there is nothing to import")
        made = colmap_to_project(read, points, sigma_px=sigma, pixel_size=pixel_size, name=model.resolve().name)
        console.print(f"project: {write_project(made, project)}")
    except CloserangeError as error:
        _fail(error)
    for warning in made.warnings:
        console.print(f"[yellow]warning:[/] {escape(warning)}", highlight=False)


@colmap.command("export")
@_guarded
def colmap_export(
    model: Path = typer.Argument(..., help="The COLMAP model the project was imported from."),
    project: Path = typer.Argument(..., help="The project (for its pixel size)."),
    results: Path = typer.Argument(..., help="The result folder of closerange adjust (its result.json)."),
    out: Path = typer.Argument(..., help="Folder for the updated COLMAP model."),
):
    """Write the adjusted poses, points and cameras back into the COLMAP model."""
    import json

    from .exceptions import InputError
    from .io.colmap import read_colmap, results_to_colmap, write_colmap
    from .io.project import load_project

    try:
        if out.resolve() == model.resolve():
            raise InputError(f"the output folder {out} is the COLMAP model {model} the project was imported from: "
                             "write the updated model into another folder")
        loaded = load_project(project)
        try:
            figures = json.loads((results / "result.json").read_text())
        except (OSError, ValueError) as error:
            raise InputError(f"{results / 'result.json'}: cannot be read ({error})") from None
        scale = loaded.cameras[0].pixel_size or 1.0
        console.print(f"COLMAP model: {write_colmap(results_to_colmap(read_colmap(model), figures, scale), out)}")
    except CloserangeError as error:
        _fail(error)


def main():
    app()


importer = typer.Typer(help="Bring other software's projects into closerange.", no_args_is_help=True)
app.add_typer(importer, name="import")


def _parameters(text):
    return tuple(p.strip() for p in text.split(",") if p.strip())


@importer.command("photomodeler")
@_guarded
def import_photomodeler(
    export: Path = typer.Argument(..., help="PhotoModeler's text export (the format DBAT reads)."),
    project: Path = typer.Argument(..., help="Folder to write the closerange project into."),
    control: Optional[Path] = typer.Option(None, "--control", help="Prior control 'id, name, X, Y, Z[, sX, sY, "
                                           "sZ]' (the export holds PhotoModeler's adjusted control); default: the "
                                           "export's control points, fixed."),
    calibrate: str = typer.Option("", "--calibrate", help="Camera parameters to calibrate, e.g. f,x0,y0,k1,k2 "
                                                          "(default: PhotoModeler's camera fixed)."),
    sigma: float = typer.Option(1.0, "--sigma", help="Image sigma of smart points (sx = sy = 0), pixels."),
):
    """A project from a PhotoModeler text export: camera, photos with their EO as approximations, control,
    object points, mark points."""
    from .io.photomodeler import photomodeler_project, read_control_table, read_photomodeler
    from .io.project import write_project

    try:
        written = [project / name for name in PROJECT_FILES]
        _not_an_input(export, written, "the export")
        _not_an_input(control, written, "--control")
        exported = read_photomodeler(export)
        made = photomodeler_project(exported, None if control is None else read_control_table(control),
                                    calibrate=_parameters(calibrate), name=export.stem, sigma_px=sigma)
        folder = write_project(made, project)
    except CloserangeError as error:
        _fail(error)
    roles = list(made.object_points.role)
    console.print(f"project: {folder} ({len(made.images)} photos, {len(made.image_points.point)} mark points, "
                  f"{roles.count('control')} control points "
                  f"{'weighted' if control is not None and not np.isnan(made.object_points.sigma).all() else 'fixed'}"
                  f", {roles.count('tie')} tie points); next: closerange adjust {folder}", highlight=False)


@app.command("compare")
@_guarded
def compare(
    project: Path = typer.Argument(..., help="A project folder (e.g. from closerange import photomodeler)."),
    export: Path = typer.Argument(..., help="The PhotoModeler text export with PhotoModeler's solution."),
    out: Optional[Path] = typer.Option(None, "--out", help="Also write closerange's result files here."),
):
    """Adjust a project and list its EO, IO and points against PhotoModeler's solution in the export
    (differences in units of PhotoModeler's standard deviations)."""
    from .apps.photomodeler import compare_with_photomodeler
    from .io.photomodeler import read_photomodeler
    from .io.project import load_project
    from .report.results import check_output_folder, write_results
    from .pipeline import adjust_project

    try:
        exported = read_photomodeler(export)
        loaded = load_project(project)
        if out is not None:
            check_output_folder(out, loaded.files + (export,))
        with console.status("adjusting ..."):
            result = adjust_project(loaded)
        comparison = compare_with_photomodeler(result, exported)
        if out is not None:
            write_results(result.statistics().to_dict(), out, loaded.files + (export,))
    except CloserangeError as error:
        _fail(error)
    run = result.statistics().run
    console.print(f"closerange: sigma0 {run.sigma0:.6g}, redundancy {run.redundancy}, {run.status}",
                  highlight=False)
    console.print(comparison.summary(), markup=False, highlight=False, soft_wrap=True)


# --- from photographs: closerange measure and calibrate (closerange.apps.measure, .calibrate) ---------------------
_TARGET_HELP = ("charuco:COLSxROWS:SQUARE:MARKER:DICT (e.g. charuco:9x7:20:15:4X4_50), "
                "aruco:COLSxROWS:MARKER:SEPARATION:DICT, chessboard:COLSxROWS:SQUARE, "
                "circles:COLSxROWS:SPACING[:asymmetric] or pmgrid:COLSxROWS:SPACING (PhotoModeler's calibration "
                "grid, e.g. pmgrid:10x10:1/7)")
_PIXEL_SIZE = typer.Option(None, "--pixel-size", help="mm per pixel (default: the EXIF).")
_FOCAL = typer.Option(None, "--focal", help="Nominal focal length, mm (default: the EXIF).")
_SENSOR_WIDTH = typer.Option(None, "--sensor-width", help="Sensor width, mm, instead of --pixel-size.")


def _measured(images, target, pixel_size, focal, sensor_width):
    """Measure with a progress bar over the images; prints what was found and where nothing was."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from .apps.measure import measure

    with Progress(TextColumn("measuring"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), console=console,
                  transient=True) as bar:
        task = bar.add_task("", total=len(images))
        measurement = measure(images, target, pixel_size, focal, sensor_width=sensor_width,
                              progress=lambda done, total: bar.update(task, completed=done))
    console.print(measurement.summary(), markup=False, highlight=False, soft_wrap=True)
    return measurement


@app.command("measure")
@_guarded
def measure_command(
    images: List[Path] = typer.Argument(..., help="The photographs (any format OpenCV reads)."),
    project: Path = typer.Argument(..., help="Folder to write the project into."),
    target: List[str] = typer.Option(..., "--target", help=_TARGET_HELP + "; more than once: several ChArUco or "
                                     "ArUco boards with markers of different sizes in one scene, each point id "
                                     "prefixed by its board's number (1:0, 2:17; with --free-network)"),
    pixel_size: Optional[float] = _PIXEL_SIZE,
    focal: Optional[float] = _FOCAL,
    sensor_width: Optional[float] = _SENSOR_WIDTH,
    calibrate: str = typer.Option("", "--calibrate", help="Camera parameters the project calibrates, e.g. "
                                                          "f,x0,y0,k1,k2,p1,p2 (default: none)."),
    free_network: bool = typer.Option(False, "--free-network", "--free", help="A free network: the board's points "
                                      "as tie points without coordinates, datum inner-7, the board's two diagonals "
                                      "as scale bars (distances.csv), instead of the board as fixed control."),
    bar_sigma: Optional[float] = typer.Option(None, "--bar-sigma", help="With --free-network: each scale bar's "
                                              "standard deviation in the target's unit, 0: fixed (default: 2e-4 of "
                                              "its length, 0.05 mm over 250 mm)."),
):
    """Detect the targets in photographs, refine them to sub-pixel and write a project (image points in pixels
    with the detector's standard deviations, the board's points as control, or with --free-network as tie points
    scaled by bars)."""
    from .apps.measure import write_measurement

    try:
        if bar_sigma is not None and not free_network:
            raise InputError("--bar-sigma is the standard deviation of the scale bars of --free-network: give both")
        measurement = _measured(images, target, pixel_size, focal, sensor_width)
        folder = write_measurement(measurement, project, _parameters(calibrate), free_network, bar_sigma)
        if free_network:
            bars = measurement.scale_bars(bar_sigma)
            console.print("free network, datum inner-7, scale bars (distances.csv): " + ", ".join(
                f"{a}-{b} {d:.6g}" + (f" +- {s:.2g}" if np.isfinite(s) else " fixed")
                for a, b, d, s in zip(bars.point1, bars.point2, bars.distance, bars.sigma)), markup=False,
                highlight=False, soft_wrap=True)
    except CloserangeError as error:
        _fail(error)
    console.print(f"project: {folder}; next: closerange adjust {folder}", markup=False, highlight=False)
    raise typer.Exit(EXIT_FLAGGED if measurement.failed else EXIT_OK)


@app.command("calibrate")
@_guarded
def calibrate_command(
    images: List[Path] = typer.Argument(..., help="Photographs of the board, tilted in different directions."),
    target: str = typer.Option(..., "--target", help=_TARGET_HELP),
    out: Path = typer.Option(Path("calibration"), "--out", help="Folder for camera.json, opencv.json, colmap/, the "
                                                                "result files and the measured project."),
    pixel_size: Optional[float] = _PIXEL_SIZE,
    focal: Optional[float] = _FOCAL,
    sensor_width: Optional[float] = _SENSOR_WIDTH,
    parameters: str = typer.Option(",".join(DEFAULT_PARAMETERS), "--parameters", help="The camera parameters to "
                                   "calibrate, of f x0 y0 k1 k2 k3 p1 p2 b1 b2 (the default: as many as OpenCV's "
                                   "default model, fx fy cx cy k1 k2 p1 p2 k3; each distortion parameter's "
                                   "significance is reported)."),
    weights: str = typer.Option("equal", "--weights", help="The points' standard deviations: equal (the median of "
                                                           "the detector's) or detector (each its own)."),
    snooping: bool = typer.Option(True, "--snooping/--no-snooping", help="Data snooping of the detections."),
):
    """Measure the board in the photographs, self-calibrate the camera with data snooping and write it with its
    standard deviations and correlations (camera.json), as an OpenCV camera matrix and as a COLMAP camera.

    Exit code 0: converged, nothing flagged; 1: an error; 3: written, with images without targets or not
    oriented; 4: written, the adjustment did not converge (not usable).
    """
    from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

    from .apps.calibrate import calibrate_project, check_calibration_folder, write_calibration

    try:
        check_calibration_folder(out, images)  # before the work, and again before writing
        measurement = _measured(images, target, pixel_size, focal, sensor_width)
        project = measurement.project(_parameters(parameters), name="calibration", weights=weights)
        if not snooping:
            project = _snooping(project, False)
        with Progress(SpinnerColumn(), TextColumn("{task.description}"), TimeElapsedColumn(), console=console,
                      transient=True) as bar:
            task = bar.add_task("adjusting", total=None)
            calibration = calibrate_project(project, _parameters(parameters), measurement=measurement,
                                            progress=lambda step: bar.update(task, description=step))
            paths = write_calibration(calibration, out)
    except CloserangeError as error:
        _fail(error)
    console.print(calibration.summary()[len(measurement.summary()) + 2:], markup=False, highlight=False,
                  soft_wrap=True)
    console.print(f"written: {', '.join(str(p) for p in paths)}", markup=False, highlight=False)
    status = calibration.status
    code = EXIT_CODES[status] if status != "ok" else EXIT_FLAGGED if measurement.failed else EXIT_OK
    if code != EXIT_OK:
        console.print(f"[bold yellow]status: {status}{', images without targets' if measurement.failed else ''}[/] "
                      f"(exit code {code})")
    raise typer.Exit(code)
