"""A film left behind, soaking in and drying: volume moves from the particles to the surface.

Each particle is a parcel of fluid: it keeps its SPH mass (so the density and force passes of
both solvers are unchanged) and carries a volume ``State.particle_volume`` [m^3], at first
V_j = A_j d_f with A_j = m_j / rho_0 its area at rest and d_f the fluid's ``film_thickness``.
The volume it loses goes to per-texel accumulators of the bake image (``State.texel_film``):

Deposit (Landau & Levich 1942, Derjaguin 1943). A meniscus receding over a wetting surface
leaves a film of thickness t = 0.94 l_c Ca^(2/3) (l_c the capillary length, Ca = mu U / sigma);
over the speeds a run spans t changes little, so flowtex takes it as the fluid's constant
``deposit_rate`` t [m, i.e. m^3 of film per m^2 of surface run over]. A parcel of swept width
w_j = 2 sqrt(A_j / pi) (the diameter of its area at rest) moving ds over fresh surface lays
dV = t w_j ds, so a drip of volume V and width W that leaves the film over its own width runs

    L = V / (t W)

before its volume is spent. Only the front of a drip meets fresh surface: parcels running over a
film another parcel laid top it up to t, dV = w_j ds max(t - t_here, 0), t_here the residue's
thickness at the parcel's texel. Each texel remembers the parcel whose meniscus laid it (the
``owner`` column: the last parcel that met it with less than t / 2 of film), and a parcel
ignores its own film, which its footprint still covers as it moves on, so a lone parcel lays
t w_j ds every step and stops after exactly L_j = V_j / (t w_j).

Absorption. Where the scene's ``absorbency`` map (in the bake UVs, like an obstacle mask: one
image, or one a UDIM tile, flowtex.uv_maps; a tile without an image is sealed) has value
a in [0, 1] (white = porous), the film soaks in at the linear rate a r [m/s of film thickness],
r the scene's ``absorption_rate``: dV = a r A_j dt. (Washburn's law, depth ~ sqrt(t), slows
with time; a constant rate is its mean over a short contact and is documented as such.) The
fluid that soaked in fills the substrate's pores and stays there: the stain shows it darker and
deeper than residue on top, wet or dry (``FILM_REFRACTIVE_INDEX`` below).

Drying. A fluid with a ``drying_time`` T [s] has dried T after the pour: the parcels still
moving then stop where they are and their volume becomes residue (drying ends motion; the
solvent's loss is not modelled, the balance counts the paint's volume). Residue laid while the
fluid runs is wet until T, which the baker's wetness and stain maps show (flowtex.baker): wet
residue is darker in the stain and keeps the wetness up; once every fluid that left residue on a
texel has dried, the texel's wetness is gone (only fluid passing it again wets it).

A parcel whose volume is spent, or that dried, settles: phase SETTLED in
``State.particle_airborne`` (allocated here when the scene has no drips), at rest, out of the
neighbour lists as particles in flight are, and no longer baked as fluid.

The deposit is laid every step over a square of the parcel's width w_j centred on its exact UV
position, each texel taking the share of the square's area that falls in it (the square's
overlap with the texel's row and column, so the shares sum to 1 and a trail has no aliasing
steps); a parcel narrower than a texel lays a texel-wide square, which is bilinear splatting. A
step moves a parcel less than its width (the Courant limit, flowtex.simulation), so a run
leaves a continuous mark, and parcels at rest spacing (sqrt(A_j) apart, less than w_j) that
dry leave a closed film rather than dots. Every amount a particle loses is the
amount the texels gain, in float64, so

    residue + absorbed + carried (on the surface, in flight, lost) = poured

to round-off (:meth:`Film.volume_balance`, the report's ``volume_balance``).
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from flowtex.baker import coverage, srgba8, unit_to_8bit
from flowtex.particles import ParticleModel
from flowtex.scene import Scene
from flowtex.state import Control, State
from flowtex.surface import Surface
from flowtex.uv_maps import map_nearest, SEALED, uv_map, UvMap

ON_SURFACE = wp.constant(0)
SETTLED = wp.constant(3)
# The square a parcel lays its film over spans at least one texel (bilinear splatting: no gaps
# between texels) and at most this many: a parcel wider than 9 texels lays its film over 9 x 9,
# which keeps the kernel's loop short (a coarse parcel on a fine map still leaves a continuous mark).
MAX_STAMP_TEXELS = wp.constant(9.0)
# texel_film's columns: volumes [m^3], the time the residue dries [s], the parcel whose meniscus
# laid it, and the fluid that last laid or soaked volume there (its dye where no trail was recorded)
RESIDUE, ABSORBED, WET_UNTIL, OWNER, FLUID = 0, 1, 2, 3, 4
FILM_COLUMNS = 5
# the time until which residue of a fluid that never dries is wet
NEVER = 1.0e300

# nothing differentiates the film, so no backward pass is compiled
wp.set_module_options({"enable_backward": False})


@wp.struct
class FilmArrays:
    """What the film kernel reads: see :class:`Film`."""

    # the faces' UVs in the bake image's square (UDIM tiles stacked) and each face's tile's first row
    face_texel_uv: wp.array2d(dtype=wp.vec2)
    face_first_row: wp.array(dtype=wp.int32)
    tile_rows: int
    face_texels_per_length: wp.array(dtype=float)
    face_texel_area: wp.array(dtype=wp.float64)
    width: int
    height: int
    meters_per_unit: wp.float64
    fluid_deposit: wp.array(dtype=wp.float64)
    fluid_width: wp.array(dtype=wp.float64)
    fluid_area: wp.array(dtype=wp.float64)
    fluid_drying_time: wp.array(dtype=wp.float64)
    # 1 where the film keeps the phases itself (no drip pass writes the step's phases first)
    owns_phases: int
    absorbency: UvMap
    absorption_rate: wp.float64


@wp.func
def uv_texel(uv: wp.vec2, width: int, height: int):
    """(row, column) of the image texel at ``uv`` (rows run down, V up), clamped into the image."""
    col = wp.clamp(int(uv[0] * float(width)), 0, width - 1)
    row = wp.clamp(int((1.0 - uv[1]) * float(height)), 0, height - 1)
    return wp.vec2i(row, col)


@wp.func
def overlap(low: wp.float64, high: wp.float64, cell: int):
    """The length of [low, high] that lies in [cell, cell + 1] (float64: the shares a parcel's
    volume is split into sum to 1 to the balance's round-off)."""
    return wp.max(wp.min(high, wp.float64(cell + 1)) - wp.max(low, wp.float64(cell)), wp.float64(0.0))


@wp.kernel
def settle_film(
    film: FilmArrays,
    particle_fluid: wp.array(dtype=wp.int32),
    step_dt: wp.array(dtype=float),
    clock: wp.array(dtype=wp.float64),
    face_in: wp.array(dtype=wp.int32),
    bary_in: wp.array(dtype=wp.vec3),
    x_in: wp.array(dtype=wp.vec3),
    phase_in: wp.array(dtype=wp.int32),
    volume_in: wp.array(dtype=wp.float64),
    face_out: wp.array(dtype=wp.int32),
    bary_out: wp.array(dtype=wp.vec3),
    x_out: wp.array(dtype=wp.vec3),
    v_out: wp.array(dtype=wp.vec3),
    phase_out: wp.array(dtype=wp.int32),
    volume_out: wp.array(dtype=wp.float64),
    texel_film: wp.array2d(dtype=wp.float64),
):
    """After the solver's (and the drips') step: each parcel on the surface lays its film, soaks
    in and dries (the module's docstring), its volume moving into ``texel_film``; one that is
    spent or dry settles. Settled parcels stay as they were; parcels in flight or lost keep
    their volume."""
    i = wp.tid()
    volume = volume_in[i]
    if phase_in[i] == SETTLED:
        face_out[i] = face_in[i]
        bary_out[i] = bary_in[i]
        x_out[i] = x_in[i]
        v_out[i] = wp.vec3(0.0)
        phase_out[i] = SETTLED
        volume_out[i] = volume
        return
    volume_out[i] = volume
    if film.owns_phases:
        # the other state's phases are a step old (or, after a restore, older): this one is on the surface
        phase_out[i] = ON_SURFACE
    if phase_out[i] != ON_SURFACE:
        return
    dt = wp.float64(step_dt[0])
    fluid = particle_fluid[i]
    face = face_out[i]
    bary = bary_out[i]
    # the film's texel position, where the step ended
    at = (bary[0] * film.face_texel_uv[face, 0] + bary[1] * film.face_texel_uv[face, 1]
          + bary[2] * film.face_texel_uv[face, 2])
    texel = uv_texel(at, film.width, film.height)
    # the parcel's texels are its own tile's rows (a UDIM corner may lie a little past its tile's edge)
    first_row = film.face_first_row[face]
    last_row = first_row + film.tile_rows - 1
    centre = wp.clamp(texel[0], first_row, last_row) * film.width + texel[1]
    left = volume
    deposit = wp.float64(0.0)
    claims = int(0)
    t = film.fluid_deposit[fluid]
    if t > wp.float64(0.0) and phase_in[i] == ON_SURFACE:
        ds = wp.float64(wp.length(x_out[i] - x_in[i])) * film.meters_per_unit
        gap = t
        if texel_film[centre, OWNER] != wp.float64(i):
            gap = wp.max(t - texel_film[centre, RESIDUE] / film.face_texel_area[face], wp.float64(0.0))
        # the parcel's meniscus lays this texel's film when it meets less than half of it there
        if gap > wp.float64(0.5) * t:
            claims = 1
        laid = gap * film.fluid_width[fluid] * ds
        deposit = wp.min(laid, left)
        left = left - deposit
        if deposit < laid and face == face_in[i]:
            # spent part of the way: it stops where its volume ran out (within a face the point
            # is linear in the barycentrics; over an edge it stops at the step's end)
            part = float(deposit / laid)
            bary = bary_in[i] + part * (bary - bary_in[i])
            bary_out[i] = bary
            x_out[i] = x_in[i] + part * (x_out[i] - x_in[i])
    soak = wp.float64(0.0)
    if film.absorbency.present:
        porous = map_nearest(film.absorbency, face, bary)
        soak = wp.min(wp.float64(porous) * film.absorption_rate * film.fluid_area[fluid] * dt, left)
        left = left - soak
    now = clock[0] + dt
    drying = film.fluid_drying_time[fluid]
    if now >= drying:
        deposit = deposit + left
        left = wp.float64(0.0)
    if left <= wp.float64(0.0):
        phase_out[i] = SETTLED
        v_out[i] = wp.vec3(0.0)
        left = wp.float64(0.0)
    volume_out[i] = left
    if deposit == wp.float64(0.0) and soak == wp.float64(0.0):
        return
    # the parcel's square in texel coordinates (x along columns, y down the rows), about its UV
    span = wp.float64(wp.clamp(float(film.fluid_width[fluid] / film.meters_per_unit) * film.face_texels_per_length[face],
                               1.0, MAX_STAMP_TEXELS))
    x = wp.float64(at[0]) * wp.float64(film.width)
    y = (wp.float64(1.0) - wp.float64(at[1])) * wp.float64(film.height)
    half = wp.float64(0.5) * span
    x0, x1 = x - half, x + half
    y0, y1 = y - half, y + half
    for r in range(int(wp.floor(y0)), int(wp.floor(y1)) + 1):
        row_share = overlap(y0, y1, r) / span
        for c in range(int(wp.floor(x0)), int(wp.floor(x1)) + 1):
            share = row_share * overlap(x0, x1, c) / span
            if share <= wp.float64(0.0):
                continue
            # the square's part past its tile's edge lands on the edge texels, so no volume is lost
            k = wp.clamp(r, first_row, last_row) * film.width + wp.clamp(c, 0, film.width - 1)
            if deposit > wp.float64(0.0):
                wp.atomic_add(texel_film, k, RESIDUE, deposit * share)
                # residue laid as the fluid dries is dry at once (the maps clear its wetness)
                wp.atomic_max(texel_film, k, WET_UNTIL, drying)
                if claims:
                    texel_film[k, OWNER] = wp.float64(i)
            if soak > wp.float64(0.0):
                wp.atomic_add(texel_film, k, ABSORBED, soak * share)
            texel_film[k, FLUID] = wp.float64(fluid)


@wp.kernel
def advance_clock(step_dt: wp.array(dtype=float), clock: wp.array(dtype=wp.float64)):
    clock[0] = clock[0] + wp.float64(step_dt[0])


def parcel_areas(particles: ParticleModel) -> np.ndarray:
    """Each fluid's parcel area at rest, A_f = m_f / rho_0,f [m^2]."""
    fluid = particles.host_fluid
    return fluid.mass / fluid.rest_density * particles.meters_per_simulation_unit**2


def parcel_volumes(particles: ParticleModel, scene: Scene) -> np.ndarray:
    """Each fluid's parcel volume at the pour, V_f = A_f d_f [m^3]."""
    return parcel_areas(particles) * np.array([f.film_thickness for f in scene.fluids], dtype=np.float64)


class Film:
    """The film pass (module docstring): built by :meth:`build` only for a scene that deposits,
    dries or soaks in.

    Attributes:
        width, height: The bake image's size the residue is kept at [texels]: ``resolution``
            square, or on UDIM tiles (``surface.udim``) one such square a tile, stacked as the
            baker stacks them (flowtex.udim), so the baker's texels index the residue directly.
        parcel_volume: Each fluid's parcel volume at the pour, V_f = A_f d_f [m^3], float64 (host).
        arrays: The kernel's inputs (:class:`FilmArrays`).
    """

    def __init__(self, surface: Surface, particles: ParticleModel, scene: Scene):
        device = surface.device
        self.surface, self.particles = surface, particles
        mpu = particles.meters_per_simulation_unit
        layout = surface.udim
        tiles = 1 if layout is None else len(layout.tiles)
        self.width, self.height = scene.resolution, scene.resolution * tiles
        uvs = surface.host_face_uvs
        area = parcel_areas(particles)
        self.parcel_volume = parcel_volumes(particles, scene)
        # the area each face's texels cover: 3D area over UV area, per texel of a tile (one unit
        # of UV area in resolution^2 texels)
        uv_edges = uvs[:, 1:] - uvs[:, :1]
        uv_area = 0.5 * np.abs(uv_edges[:, 0, 0] * uv_edges[:, 1, 1] - uv_edges[:, 0, 1] * uv_edges[:, 1, 0])
        per_uv = np.divide(surface.host_face_area, uv_area, out=np.zeros_like(uv_area), where=uv_area > 0.0)
        texel_area = per_uv * mpu**2 / scene.resolution**2
        data = FilmArrays()
        # the residue is kept in the bake image's texels: the UV square of an atlas (a face that
        # spills over its edge, as Spot's do, is clamped to it as the masks are), or each UDIM
        # tile's block of the stacked image, faces clamped to their own tile's rows
        texel_uvs = uvs if layout is None else layout.stacked_uvs(uvs)
        data.face_texel_uv = wp.array(texel_uvs.astype(np.float32), dtype=wp.vec2, device=device)
        face_block = np.zeros(len(uvs), dtype=np.int32) if layout is None else layout.face_block.astype(np.int32)
        data.face_first_row = wp.array(face_block * scene.resolution, dtype=wp.int32, device=device)
        data.tile_rows = scene.resolution
        # texels per simulation unit across a face: the image side over the length one UV unit spans
        data.face_texels_per_length = wp.array(
            np.divide(self.width, np.sqrt(per_uv), out=np.zeros_like(per_uv), where=per_uv > 0.0).astype(np.float32),
            dtype=float, device=device)
        data.face_texel_area = wp.array(np.maximum(texel_area, 1e-300), dtype=wp.float64, device=device)
        data.width, data.height = self.width, self.height
        data.meters_per_unit = mpu
        data.fluid_deposit = wp.array([f.deposit_rate or 0.0 for f in scene.fluids], dtype=wp.float64, device=device)
        data.fluid_width = wp.array(2.0 * np.sqrt(area / math.pi), dtype=wp.float64, device=device)
        data.fluid_area = wp.array(area, dtype=wp.float64, device=device)
        data.fluid_drying_time = wp.array([f.drying_time or NEVER for f in scene.fluids], dtype=wp.float64,
                                          device=device)
        data.owns_phases = 0
        data.absorbency = uv_map(scene.absorbency, surface, SEALED)
        data.absorption_rate = scene.absorption_rate
        self.arrays = data

    @staticmethod
    def build(surface: Surface, particles: ParticleModel, scene: Scene) -> Film | None:
        """The pass, or None when no fluid deposits or dries and nothing soaks in."""
        return Film(surface, particles, scene) if scene.uses_film() else None

    def attach(self, state: State) -> None:
        """Gives ``state`` the parcels' volumes, the texels' accumulators, the clock and (where
        the scene cannot drip) the phases."""
        device = self.surface.device
        fluid = self.particles.particle_fluid.numpy()
        state.particle_volume = wp.array(self.parcel_volume[fluid], dtype=wp.float64, device=device)
        texels = np.zeros((self.width * self.height, FILM_COLUMNS), dtype=np.float64)
        texels[:, OWNER] = -1.0
        texels[:, FLUID] = -1.0
        state.texel_film = wp.array(texels, dtype=wp.float64, device=device)
        state.film_clock = wp.zeros(1, dtype=wp.float64, device=device)
        self.arrays.owns_phases = int(state.particle_airborne is None)
        if state.particle_airborne is None:
            state.particle_airborne = wp.zeros(state.particle_count, dtype=wp.int32, device=device)

    @staticmethod
    def share(state: State, other: State) -> None:
        """Makes ``other`` (the simulation's second state) add to ``state``'s texels and clock."""
        other.texel_film, other.film_clock = state.texel_film, state.film_clock

    def step(self, state_in: State, state_out: State, control: Control) -> None:
        """Moves volume from the particles of ``state_out`` (just stepped from ``state_in``) to
        the texels and settles the spent and the dry; only launches, so it can be captured."""
        wp.launch(settle_film, dim=self.particles.particle_count,
                  inputs=[self.arrays, self.particles.particle_fluid, control.dt, state_in.film_clock,
                          state_in.particle_face, state_in.particle_bary, state_in.particle_x,
                          state_in.particle_airborne, state_in.particle_volume],
                  outputs=[state_out.particle_face, state_out.particle_bary, state_out.particle_x,
                           state_out.particle_v, state_out.particle_airborne, state_out.particle_volume,
                           state_out.texel_film],
                  device=self.surface.device)
        wp.launch(advance_clock, dim=1, inputs=[control.dt], outputs=[state_out.film_clock], device=self.surface.device)

    def volume_balance(self, state: State) -> dict:
        """Where the poured volume is [m^3]: residue, absorbed, and carried by parcels on the
        surface, in flight and lost; ``relative_error`` is |sum - poured| / poured."""
        fluid = self.particles.particle_fluid.numpy()
        poured = float(self.parcel_volume[fluid].sum())
        carried = state.particle_volume.numpy()
        phase = state.particle_airborne.numpy()
        texels = state.texel_film.numpy()
        parts = {"residue": float(texels[:, RESIDUE].sum()), "absorbed": float(texels[:, ABSORBED].sum()),
                 "moving": float(carried[phase == 0].sum()), "in_flight": float(carried[phase == 1].sum()),
                 "lost": float(carried[phase == 2].sum())}
        total = math.fsum(parts.values())
        return {"poured_m3": poured, **{f"{name}_m3": value for name, value in parts.items()},
                "settled_particles": int((phase == 3).sum()),
                "relative_error": abs(total - poured) / poured if poured > 0.0 else 0.0}


# ---------------------------------------------------------------- what the maps show of the film

# Wet paint is darker (Angstrom 1925; Lekner & Dorf 1988, "Why some things are darker when wet",
# Applied Optics 27, 1278). Light enters the film (a fraction 1 - r_e passes the air-film
# interface), the substrate under it scatters a fraction A (its dry diffuse albedo) back, and of
# that diffuse light only 1 - r_i leaves the film: the rest is reflected back down, much of it by
# total internal reflection, to be scattered (and absorbed) again. Summing the bounces,
#     A_wet = (1 - r_e)(1 - r_i) A / (1 - r_i A),
# with r_e the interface's reflectance for diffuse light from outside (Fresnel averaged over the
# hemisphere) and r_i = 1 - (1 - r_e) / n^2 from inside (Stokes reciprocity; the escape cone
# holds 1 / n^2 of the diffuse light). For a water-borne paint, n = 1.33: r_e = 0.066 and r_i =
# 0.47, so a mid colour (A = 0.5) darkens to 0.65 of itself, a dark one (A = 0.1) to 0.52 and a
# white one (A = 1) to 0.93: colours look deeper as well as darker. The stain map applies it,
# per linear channel, to residue that is still wet, and for good to fluid that soaked in: Lekner
# & Dorf's case is a porous surface whose interstices the liquid fills (wet sand), and the fluid
# that soaks in here stays in the pores (the balance keeps its volume there; no solvent
# evaporates in this model), so the porous patches keep the deeper colour after the surface
# residue has dried: a stain soaked in looks deeper than the film that ran on over sealed parts.
FILM_REFRACTIVE_INDEX = 1.33


def diffuse_reflectance(n: float) -> tuple[float, float]:
    """(r_e, r_i): an interface's reflectance for diffuse (Lambertian) light from the outside and
    from the inside of a medium of index ``n``, unpolarised Fresnel averaged over the hemisphere."""
    theta = np.linspace(0.0, 0.5 * math.pi, 20001)
    cos_i = np.cos(theta)
    cos_t = np.sqrt(np.maximum(1.0 - (np.sin(theta) / n) ** 2, 0.0))
    r_s = ((cos_i - n * cos_t) / (cos_i + n * cos_t)) ** 2
    r_p = ((cos_t - n * cos_i) / (cos_t + n * cos_i)) ** 2
    integrand = 0.5 * (r_s + r_p) * np.sin(2.0 * theta)
    outside = float(np.sum(0.5 * (integrand[1:] + integrand[:-1]) * np.diff(theta)))
    return outside, 1.0 - (1.0 - outside) / n**2


R_OUTSIDE, R_INSIDE = diffuse_reflectance(FILM_REFRACTIVE_INDEX)
WET_GAIN = wp.constant((1.0 - R_OUTSIDE) * (1.0 - R_INSIDE))
WET_TRAP = wp.constant(R_INSIDE)


@wp.func
def wet_albedo(albedo: float):
    """The diffuse albedo of a surface of dry albedo ``albedo`` under a wet film (Lekner & Dorf)."""
    return WET_GAIN * albedo / (1.0 - WET_TRAP * albedo)


@wp.kernel
def gather_film(
    texel_film: wp.array2d(dtype=wp.float64),
    film_clock: wp.array(dtype=wp.float64),
    covered: wp.array(dtype=wp.int32),
    texel_area: wp.array(dtype=wp.float64),
    hiding: wp.float64,
    residue_thickness: wp.array(dtype=float),
    stain_opacity: wp.array(dtype=float),
    residue_wet: wp.array(dtype=float),
    soaked: wp.array(dtype=float),
    residue_dried: wp.array(dtype=wp.int32),
    residue_fluid: wp.array(dtype=wp.int32),
):
    """Per baker texel: the residue's thickness [m]; the stain's opacity, a pigment layer's
    1 - exp(-(residue + absorbed) / hiding) (Beer-Lambert: one film of ``hiding`` thickness hides
    63% of what is under it); while the residue is wet, the residue's own opacity (else 0); the
    opacity of the fluid that soaked in, 1 - exp(-absorbed / hiding), as far as its pores darken
    the stain (see FILM_REFRACTIVE_INDEX); whether every fluid that left residue there has dried;
    and the fluid that last left volume there (0 where none did)."""
    k = wp.tid()
    t = covered[k]
    residue = texel_film[t, RESIDUE] / texel_area[k]
    absorbed = texel_film[t, ABSORBED] / texel_area[k]
    residue_thickness[k] = float(residue)
    stain_opacity[k] = float(wp.float64(1.0) - wp.exp(-(residue + absorbed) / hiding))
    wet = float(0.0)
    dried = int(0)
    if film_clock[0] < texel_film[t, WET_UNTIL]:
        wet = float(wp.float64(1.0) - wp.exp(-residue / hiding))
    elif texel_film[t, WET_UNTIL] > wp.float64(0.0):
        dried = 1
    residue_wet[k] = wet
    soaked[k] = float(wp.float64(1.0) - wp.exp(-absorbed / hiding))
    residue_dried[k] = dried
    residue_fluid[k] = wp.max(int(texel_film[t, FLUID]), 0)


@wp.kernel
def dry_over_residue(residue_dried: wp.array(dtype=wp.int32), wetness: wp.array(dtype=float)):
    """Where the fluids that left residue have dried, the wetness they left is gone (the fluid
    that passes this frame wets the texel again)."""
    k = wp.tid()
    if residue_dried[k]:
        wetness[k] = 0.0


@wp.kernel
def wet_under_residue(residue_wet: wp.array(dtype=float), texel_fraction: wp.array(dtype=float),
                      wetness: wp.array(dtype=float)):
    """What the film's stain shows wet is wet: the wetness is at least the coverage of the fluid
    standing on the texel and the wet residue's opacity, the two the stain's alpha is the larger
    of (a maximum, not a sum: the wetness carries over to the next frame, and adding the residue
    again each frame would creep towards 1); the film stays wet until it dries."""
    k = wp.tid()
    wetness[k] = wp.max(wp.max(wetness[k], residue_wet[k]), coverage(texel_fraction[k]))


@wp.kernel
def compose_film_stain_image(
    image_source: wp.array(dtype=wp.int32),
    stain: wp.array(dtype=wp.vec4),
    stain_opacity: wp.array(dtype=float),
    residue_wet: wp.array(dtype=float),
    soaked: wp.array(dtype=float),
    residue_fluid: wp.array(dtype=wp.int32),
    texel_fraction: wp.array(dtype=float),
    clear: wp.uint32,
    fluid_color: wp.array(dtype=wp.vec3),
    srgb8_of_linear12: wp.array(dtype=wp.uint8),
    image: wp.array(dtype=wp.uint32),
):
    """Stain map of a scene with a film, RGBA in sRGB: what lies on the surface now, the fluid
    standing there this frame (its coverage, the colour map's alpha) or the residue and the
    absorbed fluid (their opacity), alpha the larger of the two: the paint where it stands and
    how much it left where it ran, not only where fluid was. RGB is the dye that
    passed (the baker's stain colour; where the fluid's path left none, as at the rim of the
    residue a parcel lays over its width, the colour of the fluid that left the residue),
    darkened by :func:`wet_albedo` as far as fluid wets the texel: the largest of the standing
    fluid's coverage, the wet residue's opacity and, wet or dry, the opacity of the fluid that
    soaked in (which fills the substrate's pores for good)."""
    i = wp.tid()
    s = image_source[i]
    value = clear
    if s >= 0:
        standing = coverage(texel_fraction[s])
        opacity = wp.max(standing, stain_opacity[s])
        if opacity > 0.0:
            texel = stain[s]
            rgb = fluid_color[residue_fluid[s]]
            if texel[3] > 0.0:
                rgb = wp.vec3(texel[0], texel[1], texel[2])
            # darkened as far as the wet film covers (its own opacity): fully under a wet film that
            # hides what is below, hardly at all under a trace, and not once it dried; and as far
            # as fluid soaked in, whose pores stay filled
            wet = wp.max(wp.max(standing, residue_wet[s]), soaked[s])
            rgb = rgb + wet * (wp.vec3(wet_albedo(rgb[0]), wet_albedo(rgb[1]), wet_albedo(rgb[2])) - rgb)
            value = srgba8(srgb8_of_linear12, rgb, unit_to_8bit(opacity))
    image[i] = value


class FilmMaps:
    """The baker's view of the film: each gather reads ``State.texel_film`` at the baker's texels.

    Args:
        particles, scene: The parcels' volumes and the fluids' films.
        covered: The baker's texels (flat image index, in the baker's order), shape (K,).
        texel_area: The surface area behind each of them [m^2], shape (K,).

    Attributes (device, shape (K,)): residue_thickness [m], stain_opacity, residue_wet, soaked
    (float32) and residue_dried, residue_fluid (int32), see :func:`gather_film`;
    fluid_parcel_volume, shape (fluids,), float64 [m^3].
    """

    def __init__(self, particles: ParticleModel, scene: Scene, covered: np.ndarray, texel_area: np.ndarray):
        device = particles.particle_fluid.device
        self.device = device
        self.fluid_parcel_volume = wp.array(parcel_volumes(particles, scene), dtype=wp.float64, device=device)
        self.covered = wp.array(covered.astype(np.int32), dtype=wp.int32, device=device)
        self.texel_area = wp.array(np.maximum(texel_area, 1e-300), dtype=wp.float64, device=device)
        deposits = [f.deposit_rate for f in scene.fluids if f.deposit_rate]
        # the stain is as opaque as the thinnest film a fluid lays (or, with none, its film at rest)
        self.hiding = min(deposits) if deposits else min(f.film_thickness for f in scene.fluids)
        count = len(covered)
        self.residue_thickness = wp.zeros(count, dtype=float, device=device)
        self.stain_opacity = wp.zeros(count, dtype=float, device=device)
        self.residue_wet = wp.zeros(count, dtype=float, device=device)
        self.soaked = wp.zeros(count, dtype=float, device=device)
        self.residue_dried = wp.zeros(count, dtype=wp.int32, device=device)
        self.residue_fluid = wp.zeros(count, dtype=wp.int32, device=device)

    def gather(self, state: State) -> None:
        wp.launch(gather_film, dim=len(self.covered),
                  inputs=[state.texel_film, state.film_clock, self.covered, self.texel_area, self.hiding],
                  outputs=[self.residue_thickness, self.stain_opacity, self.residue_wet, self.soaked,
                           self.residue_dried, self.residue_fluid],
                  device=self.device)

    def dry_residue(self, wetness: wp.array) -> None:
        """Clears ``wetness`` (the baker's, before this frame's trail wets it) where the residue
        has dried: a stain that dried is no longer wet."""
        wp.launch(dry_over_residue, dim=len(self.covered), inputs=[self.residue_dried], outputs=[wetness],
                  device=self.device)

    def wet_residue(self, wetness: wp.array, texel_fraction: wp.array) -> None:
        """Keeps ``wetness`` (the baker's, advanced for this frame) wet under wet residue and
        standing fluid (``texel_fraction``, the baker's per texel)."""
        wp.launch(wet_under_residue, dim=len(self.covered), inputs=[self.residue_wet, texel_fraction],
                  outputs=[wetness], device=self.device)

    def stain_launch(self, source, stain, texel_fraction, clear, fluid_color, srgb8_of_linear12):
        """The baker's (kernel, dim, inputs) for the stain image."""
        return (compose_film_stain_image, source.shape[0],
                [source, stain, self.stain_opacity, self.residue_wet, self.soaked, self.residue_fluid,
                 texel_fraction, clear, fluid_color, srgb8_of_linear12])
