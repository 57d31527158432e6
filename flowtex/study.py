"""Error against run time over a grid of settings: what `flowtex study` runs.

A *case* is a callable ``run(settings, device) -> CaseResult`` that simulates one setting and
says how wrong it came out and how long it took. The validation cases of
:mod:`flowtex.validation` measure their error against an analytic solution; :class:`SceneCase`
bakes a mesh and scene, and measures against a reference bake of the exact neighbour solver at
twice the grid's finest particle resolution. :func:`run_study` runs a case at every setting of
a :class:`StudyGrid`, marks the Pareto front of error against wall time, and writes
``study.csv`` and ``study.png``.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import itertools
import json
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
from PIL import Image

from flowtex.errors import FlowtexError
from flowtex.images import write_atomically
from flowtex.mesh_io import MeshData, load_mesh
from flowtex.scene import FIELD_RESOLUTION, SOLVERS, TIME_STEP_FACTOR, Scene, default_scene
from flowtex.scene_file import load_scene
from flowtex.surface import Surface
from flowtex.texels import build_bake_texel_map, texel_surface_area

ProgressCallback = Callable[[int, int], None]
"""Called as ``progress(runs_done, runs_total)`` after each run."""

# The scene reference has half the finest spacing of the grid (four times its particles): far
# enough beyond the grid that the finest runs' errors are not mostly the reference's own.
REFERENCE_PARTICLE_FACTOR = 4
# What a scene study bakes: each fluid's coverage, and the stain of everywhere fluid has been.
SCENE_STUDY_MAPS = ("mask", "stain")
CSV_NAME = "study.csv"
PLOT_NAME = "study.png"


@dataclass(frozen=True)
class Settings:
    """The numerical choices a study sweeps."""

    solver: str = "neighbor"          # "neighbor" | "field"
    particle_count: int = 2000
    field_resolution: int | str = 256  # a size, or "auto": the scene's own choice from the kernel
    time_step_factor: float = 1.0     # scales the stable time step Simulation plans (1 = default)


@dataclass
class CaseResult:
    """What one run of a case measured; ``errors`` lists the headline ``error`` first."""

    case: str
    settings: Settings
    error: float                      # the headline error (relative, dimensionless), what a study plots
    errors: dict[str, float]          # every measure by name (e.g. "velocity_l2", "speed_drift")
    wall_seconds: float               # the simulation's wall time (device synchronised), no setup
    steps: int
    details: dict                     # anything else worth writing to a CSV (particle spacing h, ...)


CaseRunner = Callable[[Settings, str], CaseResult]
SOLVER_COLORS = {"neighbor": "tab:blue", "field": "tab:orange"}


@dataclass(frozen=True)
class StudyGrid:
    """The settings a study runs: every combination of these values.

    The neighbour solver has no field maps, so it runs once per particle count and time-step
    factor, whatever ``field_resolutions`` holds.
    """

    solvers: tuple[str, ...] = ("neighbor", "field")
    particle_counts: tuple[int, ...] = (1000, 2000)
    field_resolutions: tuple[int | str, ...] = (128, 256)
    time_step_factors: tuple[float, ...] = (1.0,)

    def validate(self) -> None:
        """Raises FlowtexError naming the first bad value and what is allowed."""
        for name in ("solvers", "particle_counts", "field_resolutions", "time_step_factors"):
            if not getattr(self, name):
                raise FlowtexError(f"study: {name} is empty; give at least one value")
        for solver in self.solvers:
            if solver not in SOLVERS:
                raise FlowtexError(f"study: unknown solver '{solver}'; choose from {', '.join(SOLVERS)}")
        if min(self.particle_counts) < 1:
            raise FlowtexError("study: particle counts must be positive whole numbers")
        # the scene's own ranges: every run of the study is a scene
        if not all(r == "auto" or (isinstance(r, int) and FIELD_RESOLUTION.low <= r <= FIELD_RESOLUTION.high)
                   for r in self.field_resolutions):
            raise FlowtexError(f"study: field resolutions must be {FIELD_RESOLUTION.range}, or auto")
        if not all(TIME_STEP_FACTOR.contains(f) for f in self.time_step_factors):
            raise FlowtexError(f"study: time-step factors must be {TIME_STEP_FACTOR.range} (a multiple of the stable step)")

    def settings(self) -> list[Settings]:
        runs = []
        for solver, count, factor in itertools.product(self.solvers, self.particle_counts, self.time_step_factors):
            resolutions = self.field_resolutions if solver == "field" else self.field_resolutions[:1]
            runs += [Settings(solver=solver, particle_count=count, field_resolution=resolution,
                              time_step_factor=factor) for resolution in resolutions]
        return list(dict.fromkeys(runs))  # repeated values in a list run once

    def scene_reference(self) -> Settings:
        """The exact neighbour solver at half the grid's finest spacing and its smallest time step."""
        return Settings(solver="neighbor", particle_count=REFERENCE_PARTICLE_FACTOR * max(self.particle_counts),
                        field_resolution=self.field_resolutions[0], time_step_factor=min(self.time_step_factors))


@dataclass
class StudyResult:
    """What a study ran and wrote.

    Attributes:
        case: The case's name.
        results: One result per setting of the grid, in the grid's order.
        pareto: Indices into ``results`` of the Pareto front, by ascending wall time.
        default: The settings a plain run uses (the scene's own, or the case's defaults).
        reference: For a scene study, the reference bake's result (its error is 0 by definition).
        csv_path, plot_path: The files written.
        orders: The convergence orders the runs show (see :func:`observed_orders`).
    """

    case: str
    results: list[CaseResult]
    pareto: list[int]
    default: Settings
    reference: CaseResult | None = None
    csv_path: Path | None = None
    plot_path: Path | None = None
    orders: list[dict] = field(default_factory=list)


def pareto_front(costs: Sequence[float], errors: Sequence[float]) -> list[int]:
    """Indices of the points no other point dominates, by ascending cost.

    A point is dominated when another costs no more and errs no more, and is better in one of
    the two. Points with a non-finite cost or error (failed runs) are never on the front.
    """
    points = [(c, e) for c, e in zip(costs, errors)]
    finite = [i for i, (c, e) in enumerate(points) if math.isfinite(c) and math.isfinite(e)]

    def dominated(i: int) -> bool:
        ci, ei = points[i]
        return any(points[j][0] <= ci and points[j][1] <= ei and points[j] != points[i] for j in finite)

    return sorted((i for i in finite if not dominated(i)), key=lambda i: points[i])


def same_run(a: Settings, b: Settings) -> bool:
    """Whether two settings run the same simulation (the neighbour solver ignores the field resolution)."""
    return (a.solver, a.particle_count, a.time_step_factor) == (b.solver, b.particle_count, b.time_step_factor) \
        and (a.solver != "field" or a.field_resolution == b.field_resolution)


def observed_orders(results: Sequence[CaseResult]) -> list[dict]:
    """Convergence orders the runs show, as least-squares slopes of log error: for each solver
    against log particle spacing (which goes as particle_count^-1/2 on a surface), and for the
    field solver against log field texel size (1 / field_resolution), the other settings fixed.

    Returns:
        One entry per series of at least three runs with positive error: ``solver``, ``varied``,
        ``fixed`` (the settings held), ``order`` and ``runs``.
    """
    usable = [r for r in results if math.isfinite(r.error) and r.error > 0.0]
    series = {
        "particle spacing": (usable, lambda s: s.particle_count ** -0.5,
                             lambda s: {"solver": s.solver, "time_step_factor": s.time_step_factor,
                                        **({"field_resolution": s.field_resolution} if s.solver == "field" else {})}),
        # "auto" follows the particle count, so only explicit sizes make a series in the texel
        "field texel size": ([r for r in usable if r.settings.solver == "field" and r.settings.field_resolution != "auto"],
                             lambda s: 1.0 / s.field_resolution,
                             lambda s: {"solver": s.solver, "particle_count": s.particle_count,
                                        "time_step_factor": s.time_step_factor}),
    }
    orders = []
    for varied, (runs, size_of, fixed_of) in series.items():
        groups: dict[str, list[CaseResult]] = {}
        for r in runs:
            groups.setdefault(json.dumps(fixed_of(r.settings)), []).append(r)
        for key, members in groups.items():
            if len({size_of(r.settings) for r in members}) < 3:
                continue
            slope = np.polyfit(np.log([size_of(r.settings) for r in members]), np.log([r.error for r in members]), 1)[0]
            fixed = json.loads(key)
            orders.append({"solver": fixed.pop("solver"), "varied": varied, "fixed": fixed, "order": float(slope),
                           "runs": len(members)})
    return orders


class SceneCase:
    """A mesh and scene baked at each setting and compared with a reference bake.

    Errors are distances between baked maps, what an artist would see change: the area-weighted
    L1 distance between a map and the reference's, summed over fluids and divided by the
    reference's total, so 0 is the reference's picture and 1 is as far from it as an empty
    texture. Texels are weighted by the surface area they stand for, so a UV layout that spends
    many texels on a small part of the model does not weigh that part more.

    - ``error`` = ``errors["stain"]``: the stain's alpha in the last frame, everywhere fluid has
      been during the run. It integrates the flow over time and converges as the particles refine.
    - ``errors["coverage"]``: each fluid's coverage (its ``mask`` map) in the last frame. Where a
      film breaks up into drops, the drops' places are chaotic at the particle scale, so this one
      need not converge; it says how different one frame looks.

    Args:
        mesh: A mesh file or a loaded mesh.
        scene: The scene; each run takes its solver, particle count, field resolution (and time-step
            factor, where scenes have one) from the setting, and bakes only the maps compared.
        reference: The reference bake's settings (see :meth:`StudyGrid.scene_reference`).
        name: The case's name in the CSV and the plot.
    """

    def __init__(self, mesh: str | os.PathLike | MeshData, scene: Scene, reference: Settings, *, name: str):
        self.mesh = mesh if isinstance(mesh, MeshData) else load_mesh(mesh)
        # the study reads its maps back as 8-bit PNGs, whatever format the scene writes
        self.scene = dataclasses.replace(scene, maps=SCENE_STUDY_MAPS, format="png", map_formats={})
        self.scene.validate()
        self.reference_settings = reference
        self.name = name
        self._reference: tuple[CaseResult, dict[str, np.ndarray]] | None = None
        # the covered texels (flat indices) and the surface area each stands for, made on first use
        self._covered: np.ndarray | None = None
        self._texel_area: np.ndarray | None = None

    @property
    def default(self) -> Settings:
        """The scene's own settings: what a plain bake of it runs."""
        return Settings(solver=self.scene.solver, particle_count=self.scene.particle_count,
                        field_resolution=self.scene.field_resolution,
                        time_step_factor=self.scene.time_step_factor)

    def reference(self, device: str | None) -> CaseResult:
        """The reference bake's result, baked on first use."""
        return self._reference_maps(device)[0]

    def __call__(self, settings: Settings, device: str | None) -> CaseResult:
        _, reference_maps = self._reference_maps(device)
        result, maps = self._bake(settings, device)
        weight = self._texel_area
        for name in ("coverage", "stain"):
            total = float(weight @ reference_maps[name].sum(axis=1))
            if total <= 0.0:
                raise FlowtexError(f"study: the reference bake has no fluid in its last frame's {name}; "
                                   "bake fewer frames (--frames) so the fluid is still on the model")
            result.errors[name] = float(weight @ np.abs(maps[name] - reference_maps[name]).sum(axis=1)) / total
        result.error = result.errors["stain"]
        return result

    def _reference_maps(self, device: str | None) -> tuple[CaseResult, dict[str, np.ndarray]]:
        if self._reference is None:
            result, maps = self._bake(self.reference_settings, device)
            result.error, result.errors = 0.0, {"coverage": 0.0, "stain": 0.0}
            self._reference = result, maps
        return self._reference

    def scene_for(self, settings: Settings) -> Scene:
        return dataclasses.replace(self.scene, solver=settings.solver, particle_count=settings.particle_count,
                                   field_resolution=settings.field_resolution,
                                   time_step_factor=settings.time_step_factor)

    def _bake(self, settings: Settings, device: str | None) -> tuple[CaseResult, dict[str, np.ndarray]]:
        from flowtex.bake import bake

        scene = self.scene_for(settings)
        with tempfile.TemporaryDirectory(prefix="flowtex-study-") as folder:
            report = bake(self.mesh, scene, out_dir=folder, device=device).report
            maps = self._last_frame_maps(Path(folder), scene, device)
        indicators = report["errors"]
        details = {"spacing": report["particles"]["spacing"], "frames": scene.frames,
                   "resolution": scene.resolution}
        details.update({k: v for k, v in indicators.items() if not isinstance(v, dict)})
        details["dye_conservation_min"] = min(indicators["dye_conservation"].values())
        result = CaseResult(case=self.name, settings=settings, error=math.nan, errors={},
                            wall_seconds=report["timings_s"]["wall"], steps=report["steps"]["steps"], details=details)
        return result, maps

    def _last_frame_maps(self, folder: Path, scene: Scene, device: str | None) -> dict[str, np.ndarray]:
        """Coverage per fluid, shape (K, F), and stain alpha, shape (K, 1), at the covered
        texels, in [0, 1], from the last frame's images."""
        if self._texel_area is None:
            texel_map = build_bake_texel_map(self.mesh, scene.resolution, device=device)
            face_area = Surface.from_mesh(self.mesh, device=device).host_face_area
            area = texel_surface_area(texel_map, self.mesh.face_uvs, face_area)
            self._covered = np.flatnonzero(area > 0.0)
            self._texel_area = area[self._covered]
        frame = f"{scene.frames:04d}"

        def read(name: str, channel: int | None = None) -> np.ndarray:
            image = np.asarray(Image.open(folder / f"{name}.{frame}.png"))
            values = image if channel is None else image[..., channel]
            return values.reshape(-1)[self._covered].astype(np.float64) / 255.0

        coverage = np.stack([read(f"mask_{fluid.name}") for fluid in scene.fluids], axis=1)
        return {"coverage": coverage, "stain": read("stain", channel=3)[:, None]}


def validation_case(name: str) -> CaseRunner:
    """The validation case called ``name``.

    Raises:
        FlowtexError: There is no such case; the message lists those there are.
    """
    # validation imports this module (Settings, CaseResult), so its cases are imported on use
    from flowtex.validation import CASES

    if name not in CASES:
        known = ", ".join(sorted(CASES)) or "none in this build"
        raise FlowtexError(f"study: '{name}' is neither a validation case ({known}) nor a mesh file; "
                           "give one of those cases, or a mesh (with --scene FILE)")
    return CASES[name]


def run_study(
    case: str | os.PathLike | MeshData | CaseRunner,
    grid: StudyGrid | None = None,
    *,
    scene: Scene | str | os.PathLike | None = None,
    name: str | None = None,
    out_dir: str | os.PathLike = "study",
    device: str | None = None,
    progress: ProgressCallback | None = None,
) -> StudyResult:
    """Runs ``case`` at every setting of ``grid`` and writes ``study.csv`` and ``study.png``.

    Args:
        case: A validation case's name, a mesh (file or loaded) to bake ``scene`` on, or any
            callable ``run(settings, device) -> CaseResult``.
        grid: The settings to run; :class:`StudyGrid`'s defaults when None.
        scene: For a mesh: the scene (or its TOML file); the default scene when None.
        name: The case's name in the CSV and the plot; by default the validation case's, the
            callable's, or ``<mesh>:<scene file>`` for a mesh.
        out_dir: Folder for the CSV and the plot, created if needed.
        device: Warp device for every run.
        progress: Called once the input is checked, and after each run (and after the reference
            bake of a scene study).

    Raises:
        FlowtexError: An unknown case, a bad grid, a mesh or scene that cannot be read, an
            output folder that cannot be written, or a reference bake that fails.
    """
    grid = grid if grid is not None else StudyGrid()
    grid.validate()
    out_dir = Path(out_dir)
    settings = grid.settings()
    runner: CaseRunner
    scene_case: SceneCase | None = None
    if callable(case):
        runner, default = case, Settings()
        name = name or getattr(case, "__name__", "case")
    elif isinstance(case, MeshData) or Path(case).is_file():
        if name is None:
            mesh_name = Path(case.source if isinstance(case, MeshData) else case).stem.strip("<>")
            name = f"{mesh_name}:{Path(scene).stem if isinstance(scene, (str, os.PathLike)) else 'scene'}"
        if not isinstance(scene, Scene):
            scene = load_scene(scene) if scene is not None else default_scene()
        scene_case = SceneCase(case, scene, grid.scene_reference(), name=name)
        runner, default = scene_case, scene_case.default
    else:
        runner = validation_case(str(case))
        if scene is not None:
            raise FlowtexError(f"study: '{case}' is a validation case, which sets its own scene; "
                               "leave out --scene, --frames and --resolution")
        name, default = name or str(case), Settings()
    _prepare_folder(out_dir)

    total = len(settings) + (1 if scene_case is not None else 0)
    done = 0
    if progress:
        progress(done, total)
    reference = None
    if scene_case is not None:
        try:
            reference = scene_case.reference(device)
        except FlowtexError as error:
            raise FlowtexError(f"study: the reference bake ({_describe(scene_case.reference_settings)}) failed: "
                               f"{error}") from None
        done += 1
        if progress:
            progress(done, total)
    results = []
    for run in settings:
        results.append(_run_one(runner, name, run, device))
        done += 1
        if progress:
            progress(done, total)
    front = pareto_front([r.wall_seconds for r in results], [r.error for r in results])
    study = StudyResult(case=name, results=results, pareto=front, default=default, reference=reference,
                        orders=observed_orders(results))
    study.csv_path = write_csv(study, out_dir / CSV_NAME)
    study.plot_path = plot_study(study, out_dir / PLOT_NAME)
    return study


def _run_one(runner: CaseRunner, name: str, settings: Settings, device: str | None) -> CaseResult:
    """One run; a setting that cannot run (too many substeps, say) is a failed row, not the end."""
    try:
        return runner(settings, device)
    except FlowtexError as error:
        return CaseResult(case=name, settings=settings, error=math.nan, errors={}, wall_seconds=math.nan, steps=0,
                          details={"failure": str(error)})


def _prepare_folder(out_dir: Path) -> None:
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise FlowtexError(f"{out_dir}: cannot make the study's folder ({error.strerror}); choose another with --out") \
            from None


def _describe(settings: Settings) -> str:
    text = f"{settings.solver}, {settings.particle_count} particles"
    if settings.solver == "field":
        text += f", {settings.field_resolution}^2 fields"
    if settings.time_step_factor != 1.0:
        text += f", time step x{settings.time_step_factor:g}"
    return text


def result_rows(results: Sequence[CaseResult], *, pareto: Sequence[int] = (), default: Settings | None = None,
                reference: CaseResult | None = None) -> tuple[list[str], list[dict]]:
    """Columns and one row per run: every setting, the error and each named error, wall time,
    steps, whether on the front (``pareto``: indices into ``results``) / the default / the
    reference, and every detail; "" where a run has no number."""
    entries = [(r, i in pareto, False) for i, r in enumerate(results)]
    if reference is not None:
        entries.append((reference, False, True))
    error_names = sorted({k for r, _, _ in entries for k in r.errors})
    detail_names = sorted({k for r, _, _ in entries for k in r.details})
    columns = (["case", "solver", "particle_count", "field_resolution", "time_step_factor", "error"]
               + [f"error.{k}" for k in error_names] + ["wall_seconds", "steps", "pareto", "default", "reference"]
               + [f"details.{k}" for k in detail_names])
    rows = []
    for result, on_front, is_reference in entries:
        s = result.settings
        row = {"case": result.case, "solver": s.solver, "particle_count": s.particle_count,
               # the neighbour solver has no field maps
               "field_resolution": s.field_resolution if s.solver == "field" else "",
               "time_step_factor": s.time_step_factor, "error": _number(result.error),
               "wall_seconds": _number(result.wall_seconds), "steps": result.steps,
               "pareto": int(on_front), "default": int(default is not None and same_run(s, default)),
               "reference": int(is_reference)}
        row.update({f"error.{k}": _number(v) for k, v in result.errors.items()})
        row.update({f"details.{k}": v if isinstance(v, (int, float, str, bool)) or v is None
                    else json.dumps(v, default=str) for k, v in result.details.items()})
        rows.append(row)
    return columns, rows


def _number(value: float) -> float | str:
    return value if math.isfinite(value) else ""


def write_csv(study: StudyResult, path: Path) -> Path:
    """One row per run (and one for a scene study's reference), written atomically."""
    columns, rows = result_rows(study.results, pareto=study.pareto, default=study.default, reference=study.reference)
    return write_rows(columns, rows, path)


def write_rows(columns: list[str], rows: list[dict], path: Path) -> Path:
    """``rows`` (from :func:`result_rows`) as a CSV file, written atomically."""
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=columns, restval="", lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    text = buffer.getvalue()
    write_atomically(path, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))
    return path


def plot_study(study: StudyResult, path: Path) -> Path:
    """Log-log plot of error against wall time: points coloured by solver, the default setting
    ringed, the Pareto front drawn as a labelled line. Written atomically as PNG."""
    try:
        from matplotlib.figure import Figure
    except ImportError:
        raise FlowtexError("the study's plot needs matplotlib: pip install 'flowtex[study]'") from None

    figure = Figure(figsize=(8, 5.5), dpi=110, layout="constrained")
    axes = figure.add_subplot()
    shown = [r for r in study.results if math.isfinite(r.error) and r.error > 0.0 and math.isfinite(r.wall_seconds)]
    for solver in dict.fromkeys(r.settings.solver for r in shown):
        mine = [r for r in shown if r.settings.solver == solver]
        axes.scatter([r.wall_seconds for r in mine], [r.error for r in mine], s=36, zorder=3,
                     color=SOLVER_COLORS.get(solver), label=f"{solver} solver")
    defaults = [r for r in shown if same_run(r.settings, study.default)]
    if defaults:
        axes.scatter([r.wall_seconds for r in defaults], [r.error for r in defaults], s=180, facecolors="none",
                     edgecolors="black", linewidths=1.5, zorder=4, label="default settings")
    front = [study.results[i] for i in study.pareto if study.results[i] in shown]
    if front:
        axes.plot([r.wall_seconds for r in front], [r.error for r in front], color="black", linewidth=1.2,
                  zorder=2, label="Pareto front")
        for r in front:
            axes.annotate(_short_label(r.settings), (r.wall_seconds, r.error), textcoords="offset points",
                          xytext=(6, 4), fontsize=7)
    axes.set_xscale("log")
    axes.set_yscale("log")
    axes.set_xlabel("wall time per run [s]")
    axes.set_ylabel("error")
    title = f"{study.case}: error against run time"
    if study.reference is not None:
        title += f"\n(error against the reference: {_describe(study.reference.settings)}, " \
                 f"{study.reference.wall_seconds:.0f} s)"
    axes.set_title(title, fontsize=10)
    axes.grid(True, which="both", alpha=0.3)
    if shown:
        axes.legend(fontsize=8)
    write_atomically(path, lambda tmp: figure.savefig(tmp, format="png"))
    return path


def _short_label(settings: Settings) -> str:
    label = f"N={settings.particle_count}"
    if settings.solver == "field":
        label += f" F={settings.field_resolution}"
    if settings.time_step_factor != 1.0:
        label += f" dt x{settings.time_step_factor:g}"
    return label


def format_table(study: StudyResult) -> str:
    """The runs as a text table, fastest first; ``*`` marks the Pareto front."""
    header = f"  {'solver':<9}{'particles':>10}{'field':>7}{'dt x':>6}{'error':>11}{'wall s':>9}{'steps':>8}"
    lines = [header]
    order = sorted(range(len(study.results)), key=lambda i: (not math.isfinite(study.results[i].wall_seconds),
                                                             study.results[i].wall_seconds))
    for i in order:
        lines.append(_table_line(study.results[i], "*" if i in study.pareto else " ",
                                 "default" if same_run(study.results[i].settings, study.default) else ""))
    if study.reference is not None:
        lines.append(_table_line(study.reference, " ", "reference"))
    lines.append("* on the Pareto front: no other run is both faster and more accurate")
    for order_fit in study.orders:
        fixed = ", ".join(f"{k} {v}" for k, v in order_fit["fixed"].items() if k != "solver")
        lines.append(f"observed order of {order_fit['solver']} in {order_fit['varied']} ({fixed}): "
                     f"{order_fit['order']:.2f} over {order_fit['runs']} runs")
    return "\n".join(lines)


def _table_line(result: CaseResult, mark: str, note: str) -> str:
    s = result.settings
    field_text = str(s.field_resolution) if s.solver == "field" else "-"
    error = f"{result.error:.3e}" if math.isfinite(result.error) else "failed"
    wall = f"{result.wall_seconds:.2f}" if math.isfinite(result.wall_seconds) else "-"
    line = f"{mark} {s.solver:<9}{s.particle_count:>10}{field_text:>7}{s.time_step_factor:>6g}{error:>11}{wall:>9}" \
           f"{result.steps:>8}"
    return f"{line}  {note}".rstrip()
