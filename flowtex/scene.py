"""What to simulate and bake: fluids, where they start, gravity and rotation, obstacles, outputs.

A Scene is plain data. It is built in Python or read from a TOML file with
:func:`flowtex.scene_file.load_scene`,
and validated before any work starts so a typo costs nothing. Physical quantities are SI. Unless
``meters_per_unit`` is given, the mesh is taken to be one metre across its bounding-box diagonal,
whatever units it was modelled in: the same scene looks the same on a mesh in millimetres or in
metres.

Every field declares its type and allowed range once (``_declare``, from :mod:`flowtex.schema`);
both :meth:`Scene.validate` and :func:`~flowtex.scene_file.load_scene` read those declarations, so
a scene built in Python and one read from a file are held to the same rules. ``docs/SCENE.md``
lists them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from flowtex.errors import FlowtexError
from flowtex.schema import (
    _check_fields,
    Choice,
    ChoiceByName,
    _declare,
    ImageFile,
    _Invalid,
    Key,
    Label,
    Maybe,
    Names,
    Numbers,
    Real,
    _require_kind_fields,
    _show,
    Table,
    Tables,
    Whole,
    WholeOrAuto,
)

SOURCE_KINDS = ("top", "sphere", "uv_rect", "mask")
OBSTACLE_KINDS = ("sphere", "box", "mask")
MAP_NAMES = ("color", "stain", "wetness", "mask", "flow", "composite", "thickness", "height", "normal", "roughness")
DEFAULT_MAPS = ("color", "stain", "wetness")
# image file formats; a map's format is the scene's unless map_formats names another
FORMATS = ("png", "exr")
# which way a normal map's green channel points: +V (OpenGL, Blender, USD) or -V (DirectX, Unreal)
NORMAL_CONVENTIONS = ("opengl", "directx")
UDIM_MODES = ("auto", "on", "off")
SOLVERS = ("neighbor", "field")
WALLS = ("none", "slip", "no_slip")

# Texels are numbered in int32 (texels.py), so width * height must stay below 2^31.
MAX_RESOLUTION = 32768
# Each fluid adds a dye channel to every texel; beyond a few dozen the colours no longer tell apart.
MAX_FLUIDS = 64
# The one range of each setting that is also checked outside a scene (the study's grid, the CLI,
# the field solver): field maps of 16 to 8192 texels a side, and time-step factors in (0, 10],
# the scene's ranges, so every scene that was accepted still is.
FIELD_RESOLUTION = Whole(16, 8192)
TIME_STEP_FACTOR = Real(0.0, 10.0, low_open=True)

# Colours handed out to fluids that don't name one: distinct, saturated paint colours (sRGB).
PALETTE = (
    (0.80, 0.08, 0.10),
    (0.10, 0.35, 0.85),
    (0.98, 0.75, 0.10),
    (0.15, 0.65, 0.25),
    (0.55, 0.20, 0.70),
    (0.95, 0.45, 0.10),
    (0.10, 0.70, 0.75),
    (0.90, 0.30, 0.60),
)


# ---------------------------------------------------------------- the scene


@dataclass
class Source:
    """Where a fluid starts.

    Attributes:
        kind: "top": a round patch at the highest part of the mesh with respect to gravity;
            "sphere": the surface inside a 3D sphere; "uv_rect": the surface whose UV lies in a
            rectangle; "mask": the surface whose UV falls on white in a mask image.
        center: Sphere centre [mesh units] (kind "sphere").
        radius: Sphere radius [mesh units] (kind "sphere").
        rect: (u0, v0, u1, v1) in the bake UVs, u0 < u1 and v0 < v1 (kind "uv_rect").
        image: Path of a greyscale mask in the bake UVs (kind "mask"); white is fluid.
    """

    kind: Literal["top", "sphere", "uv_rect", "mask"] = _declare(Choice(SOURCE_KINDS), "top")
    center: tuple[float, float, float] | None = _declare(Maybe(Numbers(3, "[x, y, z]")), None)
    radius: float | None = _declare(Maybe(Real(0.0, low_open=True)), None)
    rect: tuple[float, float, float, float] | None = _declare(Maybe(Numbers(4, "[u0, v0, u1, v1]")), None)
    image: Path | None = _declare(Maybe(ImageFile()), None)

    _NEEDS = {"top": (), "sphere": ("center", "radius"), "uv_rect": ("rect",), "mask": ("image",)}

    def _check_together(self, key: Key) -> None:
        _require_kind_fields(self, key, self._NEEDS, "a source")
        if self.kind == "uv_rect" and not (self.rect[0] < self.rect[2] and self.rect[1] < self.rect[3]):
            raise _Invalid((*key, "rect"), "is not allowed; must be [u0, v0, u1, v1] with u0 < u1 and v0 < v1",
                           self.rect)


@dataclass
class Fluid:
    """One fluid: its colour and physical parameters.

    Attributes:
        name: Shown in reports and used for per-fluid mask file names; distinct per fluid.
        color: sRGB colour, each channel in [0, 1]; None takes the next palette colour.
        viscosity: Kinematic viscosity [m^2/s]; 0 is inviscid (no viscosity pass runs).
        stiffness: Multiplier of the default stiffness k of p = k (rho - rho0); the default makes
            the sound speed six times the fluid's terminal speed, so density stays within a few
            percent of rest. Larger is stiffer and needs smaller time steps.
        rest_density: Rest density rho0 [kg/m^2, areal]; it sets the fluid's mass, which matters
            where fluids of different density meet.
        drag: Friction with the surface underneath [1/s]: a thin film runs down a wall at about
            g / drag. The default, 15/s, runs at about 0.65 m/s.
        adhesion: The largest acceleration the fluid's attachment to the surface supplies
            [m/s^2], times the wettability under it (Scene.wettability). Towards the surface it
            holds the film (flowtex/drips.py): where gravity's pull away from the surface, plus
            the centripetal pull of a path over a sharp convex edge, exceeds it, the fluid drips
            off; 0 drips from every surface that faces down at all, 5 (about g / 2) holds a film
            on an overhang until its normal is within 59 degrees of straight down. Along the
            surface it retains drops (flowtex/adhesion.py): a drop stays put where the slope's
            pull g sin(tilt) is below it and runs, held back by it, on steeper slopes; 5 holds
            drops on slopes below asin(5 / 9.81) = 31 degrees. None, the default, clings always
            and is not held along the surface: nothing drips, and neither pass runs for it.
        surface_tension: The line tension sigma of the film's edge [N = J/m]: the work to lengthen
            the fluid's edge by a metre; a round patch of radius R holds the pressure sigma / R
            [N/m, the film's areal pressure] (measured 1.1 to 2.4 sigma / R: docs/ACCURACY.md).
            It pulls the fluid together into beads and rivulets (flowtex/tension.py). Its capillary length sqrt(sigma / (rest_density g)) is about
            the size of a bead that gravity pulls no longer. 0, the default, builds no tension pass.
        share: Relative share of the particle count.
        film_thickness: Depth of the fluid's film at rest density [m]: each particle carries the
            volume m / rho0 x film_thickness (m / rho0 is the area it covers at rest), so the
            thickness map is film_thickness wherever the fluid lies at rest.
        deposit_rate: Thickness of the film the fluid leaves on the surface it runs over [m]
            (m^3 laid per m^2 run over; Landau-Levich, flowtex/film.py): a drip of volume V and
            width W stops after V / (deposit_rate W). None or 0, the default, leaves none.
        drying_time: Time after the pour at which the fluid has dried [s]: what still runs stops
            and becomes residue, and residue stays wet (darker, in the wetness map) until then.
            None or 0, the default, never dries.
        source: Where the fluid starts.
    """

    name: str = _declare(Label(), "fluid")
    color: tuple[float, float, float] | None = _declare(Maybe(Numbers(3, "[r, g, b]", Real(0.0, 1.0))), None)
    viscosity: float = _declare(Real(0.0, 1.0e4), 0.0)
    stiffness: float = _declare(Real(0.0, 1.0e6, low_open=True), 1.0)
    rest_density: float = _declare(Real(0.0, 1.0e6, low_open=True), 1000.0)
    drag: float = _declare(Real(0.0, 1.0e6), 15.0)
    adhesion: float | None = _declare(Maybe(Real(0.0, 1.0e6)), None)
    surface_tension: float = _declare(Real(0.0, 1.0e6), 0.0)
    share: float = _declare(Real(0.0, 1.0e6, low_open=True), 1.0)
    film_thickness: float = _declare(Real(0.0, 1.0, low_open=True), 1.0e-3)
    deposit_rate: float | None = _declare(Maybe(Real(0.0, 1.0)), None)
    drying_time: float | None = _declare(Maybe(Real(0.0, 1.0e9)), None)
    source: Source = _declare(Table(Source, "[fluids.source]"), factory=Source)


PAINT = {"viscosity": 0.002, "adhesion": 5.0, "surface_tension": 1.0}
"""What the default scene's paint has beyond a Fluid's own defaults (each effect off): a paint that
runs, holds together in rivulets and beads (surface tension), and clings to slopes below 31
degrees and drips off undersides within 59 degrees of straight down (adhesion). The film a run
leaves (``deposit_rate``) and drying stay the scene's choice. The default scene is what ``flowtex bake mesh.obj`` runs
(:func:`default_scene`), a scene file without ``[[fluids]]`` too, and ``--fluids`` makes fluids of
it; a ``[[fluids]]`` block, and ``Fluid()`` in Python, start from Fluid's defaults and name what
they want."""


def paint(name: str = "paint", **keys) -> Fluid:
    """A Fluid with PAINT's keys, ``keys`` over them."""
    return Fluid(name=name, **{**PAINT, **keys})


@dataclass
class Rotation:
    """The model turning in the world at a constant rate, as in the paper's scenes.

    Attributes:
        axis: Rotation axis in world space (normalised on use; not zero).
        degrees_per_second: Angular speed; positive is counter-clockwise about the axis.
        start: Time [s] at which the turning starts.
    """

    axis: tuple[float, float, float] = _declare(Numbers(3, "[x, y, z]"), (0.0, 0.0, 1.0))
    degrees_per_second: float = _declare(Real(-36000.0, 36000.0), 90.0)
    start: float = _declare(Real(0.0), 0.0)

    def _check_together(self, key: Key) -> None:
        if math.hypot(*self.axis) == 0.0:
            raise _Invalid((*key, "axis"), "is not allowed; the axis must not be zero", self.axis)


@dataclass
class Obstacle:
    """A region fluid cannot enter.

    Attributes:
        kind: "sphere" or "box" (3D regions in mesh units), or "mask" (white in a UV image).
        center, radius: Sphere.
        lower, upper: Corners of an axis-aligned box, lower below upper on every axis.
        image: Greyscale mask in the bake UVs; white is solid. ``name.<UDIM>.png`` names a UDIM
            set, each face reading its own tile's image; a tile the set lacks has no obstacle.
    """

    kind: Literal["sphere", "box", "mask"] = _declare(Choice(OBSTACLE_KINDS), "sphere")
    center: tuple[float, float, float] | None = _declare(Maybe(Numbers(3, "[x, y, z]")), None)
    radius: float | None = _declare(Maybe(Real(0.0, low_open=True)), None)
    lower: tuple[float, float, float] | None = _declare(Maybe(Numbers(3, "[x, y, z]")), None)
    upper: tuple[float, float, float] | None = _declare(Maybe(Numbers(3, "[x, y, z]")), None)
    image: Path | None = _declare(Maybe(ImageFile(udim=True)), None)

    _NEEDS = {"sphere": ("center", "radius"), "box": ("lower", "upper"), "mask": ("image",)}

    def _check_together(self, key: Key) -> None:
        _require_kind_fields(self, key, self._NEEDS, "an obstacle")
        if self.kind == "box" and not all(a < b for a, b in zip(self.lower, self.upper)):
            raise _Invalid((*key, "upper"), f"is not allowed; it must lie above lower = {_show(self.lower)} "
                           "on every axis", self.upper)


@dataclass
class Scene:
    """Everything a bake needs besides the mesh.

    Attributes:
        fluids: The fluids, 1 to 64, with distinct names; by default one with every effect off
            (the command line and a scene file without fluids take :func:`paint`).
        gravity: Gravity in world space [m/s^2]; the mesh's own axes are the world's until a
            rotation turns it.
        rotation: The model's rotation over time, or None for a fixed model.
        obstacles: Regions the fluid cannot enter.
        wall: How open borders and obstacle outlines hold the fluid (neighbour solver): "slip"
            (the default) fills the kernel behind them with boundary samples whose push, the
            gradient of the compression their density share stores, holds the fluid off the
            wall without adding energy, and lets it slide along them, as paint runs along a
            frame's edge or masking tape; "no_slip" holds it at the wall, a friction that slows
            a viscous fluid beside the wall; "none" builds no samples, the walk and the obstacle
            guard alone keep particles on the mesh (docs/DESIGN_NOTES.md, "Walls").
        particle_count: Number of particles over all fluids.
        coverage: Fraction of the surface area the "top" patches cover at the start.
        meters_per_unit: Metres per mesh unit; None takes the bounding-box diagonal as 1 m.
        frames: Number of frames written.
        fps: Frames per second of the sequence (and of simulated time).
        resolution: Texture width and height [texels], 8 to 32768.
        maps: Which maps to write, from MAP_NAMES.
        seed: Seed of the particle placement; the same seed gives the same images.
        solver: "neighbor" (exact pairwise sums over hash-grid neighbours) or "field" (the
            paper's field maps in parameter space).
        field_resolution: Side of the field solver's maps [texels], or "auto" (the default):
            chosen from the smoothing length so a kernel spans enough texels for accurate
            forces (docs/FIELD_SOLVER.md, section 6).
        dry_time: Time [s] over which wetness fades once the fluid has gone.
        max_substeps: Substeps per frame beyond which the bake stops and names the cause.
        time_step_factor: Scales the stable time step the simulation plans (1 is the default;
            below 1 is more accurate and slower, for accuracy studies; above 1 may be unstable).
        format: Image format of every map, "png" or "exr", unless ``map_formats`` names another.
        map_formats: Format per map name, overriding ``format``: ``{height = "exr"}``.
        normal_convention: "opengl" (green is +V: Blender, USD, Unity) or "directx" (green is
            -V: Unreal) for the normal map.
        udim: One image per UDIM tile: "auto" when the mesh's UVs lie on tiles beyond 1001,
            "on" also for UVs in [0, 1] (tile 1001), "off" never (such UVs get an atlas).
        base_roughness: Roughness of the dry surface, in [0, 1]; the roughness map goes from it
            to a wet film's (``flowtex.baker.WET_ROUGHNESS``) as the wetness goes from 0 to 1.
        wettability: A greyscale image in the bake UVs, like an obstacle mask: how wettable
            the substrate is at each texel, white 1 (fully) to black 0 (not at all). It scales
            every fluid's adhesion there and draws the fluid towards more wettable texels
            (flowtex/adhesion.py); None is wettable everywhere. ``name.<UDIM>.png`` names a
            UDIM set, each face reading its own tile's image; a tile the set lacks is fully
            wettable. It needs a fluid with an adhesion above 0.
        base_texture: The asset's colour texture, in its own UVs, that the ``composite`` map
            lays the dye over, in place of every material's; ``name.<UDIM>.png`` names a UDIM
            set, each face reading its own tile's image; None takes the materials' own (an OBJ
            without a material file has none).
        absorbency: A greyscale image in the bake UVs, like an obstacle mask: white is porous,
            black sealed; the film soaks in at the value times ``absorption_rate`` (flowtex/film.py).
            ``name.<UDIM>.png`` names a UDIM set, each face reading its own tile's image; a tile
            the set lacks is sealed. None, the default, soaks nothing in and builds no absorption.
        absorption_rate: How fast the film soaks in where ``absorbency`` is white [m/s of film
            thickness]; the default 1e-4 soaks a 1 mm film in within 10 s.
    """

    fluids: list[Fluid] = _declare(Tables(Fluid, "[[fluids]]", min_count=1, max_count=MAX_FLUIDS),
                                   factory=lambda: [Fluid(name="paint")])
    gravity: tuple[float, float, float] = _declare(Numbers(3, "[x, y, z]", Real(-1.0e8, 1.0e8)), (0.0, -9.81, 0.0))
    rotation: Rotation | None = _declare(Maybe(Table(Rotation, "[rotation]")), None)
    obstacles: list[Obstacle] = _declare(Tables(Obstacle, "[[obstacles]]"), factory=list)
    wall: Literal["none", "slip", "no_slip"] = _declare(Choice(WALLS), "slip")
    particle_count: int = _declare(Whole(1, 2**31 - 1), 3000)
    coverage: float = _declare(Real(0.0, 1.0, low_open=True), 0.12)
    meters_per_unit: float | None = _declare(Maybe(Real(0.0, 1.0e6, low_open=True)), None)
    frames: int = _declare(Whole(1, 100_000), 48)
    fps: float = _declare(Real(0.0, 1000.0, low_open=True), 24.0)
    resolution: int = _declare(Whole(8, MAX_RESOLUTION), 1024)
    maps: tuple[str, ...] = _declare(Names(MAP_NAMES), DEFAULT_MAPS)
    seed: int = _declare(Whole(0, 2**63 - 1), 0)
    solver: Literal["neighbor", "field"] = _declare(Choice(SOLVERS), "neighbor")
    field_resolution: int | Literal["auto"] = _declare(WholeOrAuto(FIELD_RESOLUTION.low, FIELD_RESOLUTION.high), "auto")
    dry_time: float = _declare(Real(0.0, 1.0e6, low_open=True), 2.0)
    max_substeps: int = _declare(Whole(1, 1_000_000), 2000)
    time_step_factor: float = _declare(TIME_STEP_FACTOR, 1.0)
    format: Literal["png", "exr"] = _declare(Choice(FORMATS), "png")
    map_formats: dict[str, str] = _declare(ChoiceByName(MAP_NAMES, FORMATS), factory=dict)
    normal_convention: Literal["opengl", "directx"] = _declare(Choice(NORMAL_CONVENTIONS), "opengl")
    base_roughness: float = _declare(Real(0.0, 1.0), 0.5)
    base_texture: Path | None = _declare(Maybe(ImageFile(udim=True)), None)
    wettability: Path | None = _declare(Maybe(ImageFile(udim=True)), None)
    udim: Literal["auto", "on", "off"] = _declare(Choice(UDIM_MODES), "auto")
    absorbency: Path | None = _declare(Maybe(ImageFile(udim=True)), None)
    absorption_rate: float = _declare(Real(0.0, 1.0e3), 1.0e-4)

    def udim_request(self) -> bool | None:
        """``udim`` as :func:`flowtex.mesh_io.load_mesh` takes it: None for automatic."""
        return {"auto": None, "on": True, "off": False}[self.udim]

    def fluid_colors(self) -> list[tuple[float, float, float]]:
        """Each fluid's sRGB colour, taking palette colours for fluids that name none."""
        return [f.color if f.color is not None else PALETTE[i % len(PALETTE)] for i, f in enumerate(self.fluids)]

    def map_format(self, name: str) -> str:
        """The image format of map ``name``: its own in ``map_formats``, else ``format``."""
        return self.map_formats.get(name, self.format)

    def uses_film(self) -> bool:
        """Whether the film pass runs (flowtex.film): a fluid deposits or dries, or the surface soaks in."""
        return self.absorbency is not None or any(f.deposit_rate or f.drying_time for f in self.fluids)

    def validate(self) -> None:
        """Checks every value against its declaration.

        Raises:
            FlowtexError: The first value of the wrong type or out of range, as
                ``scene: fluids[1].viscosity = -1.0 is out of range; must be in [0.0, 100.0]``.
        """
        try:
            _check_fields(self, ())
        except _Invalid as problem:
            raise FlowtexError(f"scene: {problem.message()}") from None

    def _check_together(self, key: Key) -> None:
        seen: dict[str, int] = {}
        for i, fluid in enumerate(self.fluids):
            if fluid.name in seen:
                raise _Invalid(("fluids", i, "name"), f"is already the name of fluids[{seen[fluid.name]}]; "
                               "give each fluid its own name (it names the fluid's mask images)", fluid.name)
            seen[fluid.name] = i
        if self.wettability is not None and not any(fluid.adhesion for fluid in self.fluids):
            raise _Invalid(("wettability",), "steers nothing: no fluid has an adhesion above 0; give the fluids "
                           "an adhesion (e.g. adhesion = 5.0) or leave the map out", self.wettability)


def default_scene(**keys) -> Scene:
    """The scene ``flowtex bake mesh.obj`` runs: Scene's defaults with one :func:`paint`."""
    return Scene(fluids=[paint()], **keys)
