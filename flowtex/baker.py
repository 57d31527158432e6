"""Baking particles into UV textures: SPH sums at every texel's point on the surface.

Every texel covered by the UV map stands for a 3D point on the surface. The baker sums the
SPH contributions of the particles within a smoothing length of that point, in 3D, not in UV,
so a particle next to a seam reaches the texels on both sides of it and seams don't show.

Maps, per frame (the ``maps`` option picks which are written):
- color: RGBA, sRGB. RGB is the dye mixed by each fluid's share at the texel, alpha the coverage.
- stain: RGBA; where fluid has ever been, in the colour it left last.
- wetness: greyscale; coverage that fades over ``dry_time`` once the fluid has gone.
- mask: one greyscale image per fluid, that fluid's coverage.
- flow: RGB; the flow direction in UV space in RG (0.5 is still, V up), speed as length.
- composite: RGB; colour laid over the asset's own base texture.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import warp as wp

from flowtex.images import linear_to_srgb8, srgb_to_linear, to_8bit
from flowtex.mesh_io import MeshData
from flowtex.particles import ParticleModel
from flowtex.scene import Scene
from flowtex.solvers.neighbor import FACING_COS
from flowtex.solvers.walk import point_on_face
from flowtex.sph import poly6_constant, w_poly6
from flowtex.state import State
from flowtex.surface import Surface
from flowtex.texels import TexelMap, texel_surface_area

# The texel cells are coarsened beyond this many (64 MiB of cell starts).
MAX_TEXEL_CELLS = 1 << 24
# Flow-map colour of still fluid and of texels with none: zero in both directions.
STILL_FLOW = (128, 128, 0)
# Coverage is the SPH estimate of the fluid fraction (1 inside the fluid, 0 outside); alpha
# rises smoothly between these fractions, so a lone particle leaves a faint mark and a film a
# solid one with a soft edge about one smoothing length wide.
COVERAGE_EDGE = (0.15, 0.6)


@wp.kernel
def eval_texel_points(
    points: wp.array(dtype=wp.vec3),
    faces: wp.array(dtype=wp.vec3i),
    face_normal: wp.array(dtype=wp.vec3),
    covered: wp.array(dtype=wp.int32),
    texel_face: wp.array(dtype=wp.int32),
    texel_bary: wp.array(dtype=wp.vec3),
    texel_x: wp.array(dtype=wp.vec3),
    texel_normal: wp.array(dtype=wp.vec3),
):
    """3D point and normal of every covered texel, from its face and barycentrics."""
    t = wp.tid()
    face = texel_face[covered[t]]
    texel_x[t] = point_on_face(points, faces[face], texel_bary[covered[t]])
    texel_normal[t] = face_normal[face]


@wp.func
def distance_to_segment(x: wp.vec3, a: wp.vec3, b: wp.vec3):
    ab = b - a
    length_sq = wp.dot(ab, ab)
    s = float(0.0)
    if length_sq > 0.0:
        s = wp.clamp(wp.dot(x - a, ab) / length_sq, 0.0, 1.0)
    return wp.length(x - (a + s * ab))


@wp.func
def cell_of(x: wp.vec3, origin: wp.vec3, inv_cell: float, dims: wp.vec3i):
    c = (x - origin) * inv_cell
    return wp.vec3i(wp.clamp(int(wp.floor(c[0])), 0, dims[0] - 1), wp.clamp(int(wp.floor(c[1])), 0, dims[1] - 1),
                    wp.clamp(int(wp.floor(c[2])), 0, dims[2] - 1))


@wp.kernel
def splat_particles_to_texels(
    cell_start: wp.array(dtype=wp.int32),
    cell_dims: wp.vec3i,
    cell_origin: wp.vec3,
    inv_cell: float,
    texel_x: wp.array(dtype=wp.vec3),
    texel_normal: wp.array(dtype=wp.vec3),
    particle_x: wp.array(dtype=wp.vec3),
    previous_x: wp.array(dtype=wp.vec3),
    particle_v: wp.array(dtype=wp.vec3),
    particle_face: wp.array(dtype=wp.int32),
    particle_fluid: wp.array(dtype=wp.int32),
    face_normal: wp.array(dtype=wp.vec3),
    fluid_volume: wp.array(dtype=float),
    radius: float,
    poly6: float,
    per_fluid: int,
    with_velocity: int,
    with_trail: int,
    texel_fraction: wp.array(dtype=float),
    texel_fluid_fraction: wp.array2d(dtype=float),
    texel_velocity: wp.array(dtype=wp.vec3),
    texel_trail: wp.array(dtype=float),
    texel_trail_fluid: wp.array2d(dtype=float),
):
    """Fluid fraction :math:`\\phi(x_t) = \\sum_j (m_j / \\rho_{0,j}) W_{poly6}(|x_t - x_j|)` at each
    texel's point x_t, split by fluid when ``per_fluid``, with the fraction-weighted velocity
    when ``with_velocity``; with ``with_trail`` also the same sum over the distance from x_t to
    each particle's path since the last frame, so stains and wetness have no gaps where a
    particle moved more than h in a frame.

    The sum runs from the particles' side: texel points never move, so they are sorted into a
    dense grid of cells once, and each particle visits the cells of the box around its path
    (tighter than a sphere around it) and adds itself to the texels within reach.
    """
    p = wp.tid()
    x = particle_x[p]
    n = face_normal[particle_face[p]]
    fluid = particle_fluid[p]
    volume = fluid_volume[fluid]
    v = particle_v[p]
    start = x
    if with_trail:
        start = previous_x[p]
    lo = cell_of(wp.min(x, start) - wp.vec3(radius), cell_origin, inv_cell, cell_dims)
    hi = cell_of(wp.max(x, start) + wp.vec3(radius), cell_origin, inv_cell, cell_dims)
    for i in range(lo[0], hi[0] + 1):
        for j in range(lo[1], hi[1] + 1):
            # the cells k = lo..hi of one (i, j) column are consecutive, and so are their texels
            row = (i * cell_dims[1] + j) * cell_dims[2]
            for t in range(cell_start[row + lo[2]], cell_start[row + hi[2] + 1]):
                texel = texel_x[t]
                # the path passes at least as close as its end: out of the path's reach is out of both
                r_path = distance_to_segment(texel, start, x)
                if r_path >= radius or wp.dot(n, texel_normal[t]) < FACING_COS:
                    continue
                r = wp.length(texel - x)
                if r < radius:
                    w = volume * w_poly6(r, radius, poly6)
                    wp.atomic_add(texel_fraction, t, w)
                    if per_fluid:
                        wp.atomic_add(texel_fluid_fraction, t, fluid, w)
                    if with_velocity:
                        wp.atomic_add(texel_velocity, t, w * v)
                if with_trail:
                    w_path = volume * w_poly6(r_path, radius, poly6)
                    wp.atomic_add(texel_trail, t, w_path)
                    if per_fluid:
                        wp.atomic_add(texel_trail_fluid, t, fluid, w_path)


@dataclass(frozen=True, eq=False)
class TexelCells:
    """Covered texels sorted into a dense grid of cells about half a smoothing length wide.

    Attributes:
        covered: Flat image index of each baker texel, in cell order, shape (K,), int64 (host).
        texel_x, texel_normal: 3D point and face normal of each texel, in the same order,
            shape (K,), wp.vec3.
        cell_start: Index of each cell's first texel, and K at the end, shape (cells + 1,), int32.
        dims, origin, inv_cell: The grid: cells per axis, its lower corner, 1 / cell width.
    """

    covered: np.ndarray
    texel_x: wp.array
    texel_normal: wp.array
    cell_start: wp.array
    dims: wp.vec3i
    origin: wp.vec3
    inv_cell: float

    @staticmethod
    def build(surface: Surface, texel_map: TexelMap, radius: float) -> TexelCells:
        device = surface.device
        count = len(texel_map.covered)
        texel_x = wp.zeros(count, dtype=wp.vec3, device=device)
        texel_normal = wp.zeros(count, dtype=wp.vec3, device=device)
        wp.launch(eval_texel_points, dim=count,
                  inputs=[surface.points, surface.faces, surface.face_normal, texel_map.covered,
                          texel_map.texel_face, texel_map.texel_bary],
                  outputs=[texel_x, texel_normal], device=device)
        x = texel_x.numpy().astype(np.float64)
        lower, upper = surface.bounds
        extent = np.maximum(upper - lower, 1e-12 * surface.stats.diagonal)
        cell = max(0.5 * radius, float(np.prod(extent) / MAX_TEXEL_CELLS) ** (1.0 / 3.0))
        dims = np.maximum(1, np.ceil(extent / cell).astype(np.int64) + 1)
        index = np.clip(np.floor((x - lower) / cell).astype(np.int64), 0, dims - 1)
        linear = (index[:, 0] * dims[1] + index[:, 1]) * dims[2] + index[:, 2]
        order = np.argsort(linear, kind="stable")
        cell_start = np.searchsorted(linear[order], np.arange(int(np.prod(dims)) + 1)).astype(np.int32)
        return TexelCells(
            covered=texel_map.covered.numpy()[order].astype(np.int64),
            texel_x=wp.array(x[order], dtype=wp.vec3, device=device),
            texel_normal=wp.array(texel_normal.numpy()[order], dtype=wp.vec3, device=device),
            cell_start=wp.array(cell_start, dtype=wp.int32, device=device),
            dims=wp.vec3i(*dims.tolist()),
            origin=wp.vec3(*lower),
            inv_cell=1.0 / cell,
        )


def smoothstep(edge0: float, edge1: float, x: np.ndarray) -> np.ndarray:
    t = np.clip((x - edge0) / (edge1 - edge0), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


class Baker:
    """Turns particle states into texture maps on one UV layout.

    Args:
        surface: The surface the particles walk on.
        particles: The particles' constants.
        texel_map: Which face and point each texel shows.
        scene: Which maps to make, the fluids' colours and the frame rate.
        mesh: The mesh, for its base textures (map "composite").
    """

    def __init__(self, surface: Surface, particles: ParticleModel, texel_map: TexelMap, scene: Scene,
                 mesh: MeshData):
        self.surface = surface
        self.particles = particles
        self.texel_map = texel_map
        self.maps = tuple(scene.maps)
        self.frame_dt = 1.0 / scene.fps
        self.dry_time = scene.dry_time
        self.fluid_names = [f.name for f in scene.fluids]
        self.fluid_colors = particles.fluid_color_linear.astype(np.float32)
        device = surface.device
        self.texel_count = len(texel_map.covered)
        self.radius = particles.smoothing_length
        self.cells = TexelCells.build(surface, texel_map, self.radius)
        self.texel_x, self.texel_normal = self.cells.texel_x, self.cells.texel_normal
        # the baker's texels are in cell order; each image texel shows the covered texel it pads
        # from, or the zero row K beyond the padding
        self.covered = self.cells.covered
        position = np.full(texel_map.width * texel_map.height, self.texel_count, dtype=np.int64)
        position[self.covered] = np.arange(self.texel_count)
        source = texel_map.pad_source
        self._image_source = np.where(source >= 0, position[np.maximum(source, 0)], self.texel_count)

        self._poly6 = poly6_constant(self.radius)
        self.per_fluid = particles.fluid_count > 1
        self.with_velocity = "flow" in self.maps
        self.fluid_volume = wp.array(particles.host_fluid["mass"] / particles.host_fluid["rest_density"],
                                     dtype=wp.float32, device=device)
        self.texel_fraction = wp.zeros(self.texel_count, dtype=wp.float32, device=device)
        self.texel_fluid_fraction = wp.zeros((self.texel_count, particles.fluid_count) if self.per_fluid else (1, 1),
                                             dtype=wp.float32, device=device)
        self.texel_velocity = wp.zeros(self.texel_count if self.with_velocity else 1, dtype=wp.vec3, device=device)
        self.with_trail = "stain" in self.maps or "wetness" in self.maps
        self.texel_trail = wp.zeros(self.texel_count if self.with_trail else 1, dtype=wp.float32, device=device)
        self.texel_trail_fluid = wp.zeros((self.texel_count, particles.fluid_count) if self.with_trail and self.per_fluid
                                          else (1, 1), dtype=wp.float32, device=device)
        # where each particle was at the last bake; the first bake sees no motion
        self.previous_x = wp.zeros(particles.particle_count if self.with_trail else 1, dtype=wp.vec3, device=device)
        self._first_bake = True
        self.flow_uv_of_velocity = self._flow_frames(texel_map) if self.with_velocity else None
        self.base_color = _base_colors(mesh, texel_map, self.covered) if "composite" in self.maps else None

        self.base_color8 = linear_to_srgb8(self.base_color) if self.base_color is not None else None
        self._buffers: dict[str, np.ndarray] = {}
        # the first fluid's colour with zero alpha: what uncovered colour texels hold
        self._clear_dye = np.append(linear_to_srgb8(self.fluid_colors[0]), np.uint8(0))
        self._last_active = np.zeros(0, dtype=np.int64)
        self.stain = np.zeros((self.texel_count, 4), dtype=np.float32) if "stain" in self.maps else None
        self.wetness = np.zeros(self.texel_count, dtype=np.float32) if "wetness" in self.maps else None
        self.speed_reference = particles.terminal_speed
        # the surface area behind each texel, to integrate each fluid's dye over the surface
        self.texel_area = texel_surface_area(texel_map, mesh.face_uvs, surface.host_face_area)[self.covered]
        self.dye_at_start: np.ndarray | None = None
        self.dye_now: np.ndarray | None = None
        self.passes = ["gather"] + [m for m in self.maps if m != "color"]

    def checkpoint(self) -> dict[str, np.ndarray]:
        """What the next frames' maps depend on (stain, wetness, the 8-bit buffers, the
        particles' last positions), as host arrays."""
        arrays = {f"buffer.{name}": buffer for name, buffer in self._buffers.items()}
        arrays.update(last_active=self._last_active, previous_x=self.previous_x.numpy(),
                      first_bake=np.array(self._first_bake))
        if self.stain is not None:
            arrays["stain"] = self.stain
        if self.wetness is not None:
            arrays["wetness"] = self.wetness
        if self.dye_at_start is not None:
            arrays["dye_at_start"] = self.dye_at_start
        return arrays

    def restore(self, arrays: dict[str, np.ndarray]) -> None:
        self._buffers = {name[len("buffer."):]: value.copy() for name, value in arrays.items()
                         if name.startswith("buffer.")}
        self._last_active = arrays["last_active"]
        self.previous_x.assign(arrays["previous_x"])
        self._first_bake = bool(arrays["first_bake"])
        if self.stain is not None:
            self.stain = arrays["stain"].copy()
        if self.wetness is not None:
            self.wetness = arrays["wetness"].copy()
        if "dye_at_start" in arrays:
            self.dye_at_start = arrays["dye_at_start"].copy()

    def gather(self, state: State) -> None:
        """Sums the particles of ``state`` at every covered texel (on the device)."""
        device = self.surface.device
        for accumulator in (self.texel_fraction, self.texel_fluid_fraction, self.texel_velocity, self.texel_trail,
                            self.texel_trail_fluid):
            accumulator.zero_()
        if self.with_trail and self._first_bake:
            self.previous_x.assign(state.particle_x)
        self._first_bake = False
        wp.launch(
            splat_particles_to_texels,
            dim=self.particles.particle_count,
            inputs=[self.cells.cell_start, self.cells.dims, self.cells.origin, self.cells.inv_cell, self.texel_x,
                    self.texel_normal, state.particle_x, self.previous_x,
                    state.particle_v, state.particle_face, self.particles.particle_fluid, self.surface.face_normal,
                    self.fluid_volume, self.radius, self._poly6, int(self.per_fluid), int(self.with_velocity),
                    int(self.with_trail)],
            outputs=[self.texel_fraction, self.texel_fluid_fraction, self.texel_velocity, self.texel_trail,
                     self.texel_trail_fluid],
            device=device,
        )
        if self.with_trail:
            self.previous_x.assign(state.particle_x)

    def bake(self, state: State) -> dict[str, np.ndarray]:
        """The maps of one frame, as 8-bit images keyed by file stem ("color", "mask_paint", ...).

        Stain and wetness accumulate: call once per frame, in order. Colour work is done only
        on the texels the fluid reaches this frame; the rest keep their 8-bit values.
        """
        self.gather(state)
        fraction = self.texel_fraction.numpy()
        self._measure_dye(fraction)
        active = np.flatnonzero(fraction > COVERAGE_EDGE[0])
        alpha = smoothstep(*COVERAGE_EDGE, fraction[active]).astype(np.float32)
        shares = self.texel_fluid_fraction.numpy()[active] if self.per_fluid else None
        dye = self._dye(shares, len(active))
        maps: dict[str, np.ndarray] = {}
        if "color" in self.maps:
            color = self._frame_buffer("color", 4)
            # where the fluid has gone only alpha drops: its colour stays under it, so filtering
            # and mip-maps blend towards the dye rather than towards black
            color[self._last_active, 3] = 0
            color[active, :3] = linear_to_srgb8(dye)
            color[active, 3] = to_8bit(alpha)
            maps["color"] = self._image(color, self._clear_dye)
        if self.with_trail:
            # stain and wetness follow each particle's whole path since the last frame
            trail_fraction = self.texel_trail.numpy()
            trail = np.flatnonzero(trail_fraction > COVERAGE_EDGE[0])
            trail_alpha = smoothstep(*COVERAGE_EDGE, trail_fraction[trail]).astype(np.float32)
        if self.stain is not None:
            # the stain takes the colour of the fluid passing over it, and keeps its strongest mark
            trail_dye = self._dye(self.texel_trail_fluid.numpy()[trail] if self.per_fluid else None, len(trail))
            blend = trail_alpha[:, None]
            self.stain[trail, :3] = self.stain[trail, :3] * (1.0 - blend) + trail_dye * blend
            self.stain[trail, 3] = np.maximum(self.stain[trail, 3], trail_alpha)
            stain = self._frame_buffer("stain", 4)
            stain[trail, :3] = linear_to_srgb8(self.stain[trail, :3])
            stain[trail, 3] = to_8bit(self.stain[trail, 3])
            maps["stain"] = self._image(stain, self._clear_dye)
        if self.wetness is not None:
            self.wetness *= math.exp(-self.frame_dt / self.dry_time)
            self.wetness[trail] = np.maximum(self.wetness[trail], trail_alpha)
            maps["wetness"] = self._image(to_8bit(self.wetness))
        if "mask" in self.maps:
            for f, name in enumerate(self.fluid_names):
                mask = np.zeros(self.texel_count, dtype=np.uint8)
                mask[active] = to_8bit(smoothstep(*COVERAGE_EDGE, shares[:, f]) if self.per_fluid else alpha)
                maps[f"mask_{name}"] = self._image(mask)
        if self.with_velocity:
            flow = np.empty((self.texel_count, 3), dtype=np.uint8)
            flow[:] = STILL_FLOW
            flow[active] = to_8bit(self._flow_colors(active, fraction[active]))
            maps["flow"] = self._image(flow, np.array(STILL_FLOW, dtype=np.uint8))
        if self.base_color is not None:
            composite = self._frame_buffer("composite", 3)
            composite[self._last_active] = self.base_color8[self._last_active]
            mixed = dye * alpha[:, None] + self.base_color[active] * (1.0 - alpha[:, None])
            composite[active] = linear_to_srgb8(mixed)
            maps["composite"] = self._image(composite)
        self._last_active = active
        return maps

    def _measure_dye(self, fraction: np.ndarray) -> None:
        """Integrates each fluid's fraction over the surface: the dye this frame's textures hold,
        in units of fluid area. Every texel counts, also those too faint to show."""
        per_fluid = self.texel_fluid_fraction.numpy() if self.per_fluid else fraction[:, None]
        self.dye_now = self.texel_area @ per_fluid
        if self.dye_at_start is None:
            self.dye_at_start = self.dye_now

    def dye_conservation(self) -> dict[str, float]:
        """Each fluid's dye in the last frame baked over its dye in the first, by fluid name: 1 when
        the textures still hold all of it; less where fluid has gone where no texel shows it (an
        overlapping or missing UV island) or thinned over an open border; empty before any bake."""
        if self.dye_now is None:
            return {}
        ratio = np.divide(self.dye_now, self.dye_at_start, out=np.zeros_like(self.dye_now),
                          where=self.dye_at_start > 0.0)
        return {name: float(r) for name, r in zip(self.fluid_names, ratio)}

    def _dye(self, shares: np.ndarray | None, count: int) -> np.ndarray:
        """Linear RGB mixed by each fluid's share (rows of ``shares``), or the one fluid's colour."""
        if shares is None:
            return np.broadcast_to(self.fluid_colors[0], (count, 3))
        return (shares / shares.sum(axis=1, keepdims=True)) @ self.fluid_colors

    def _frame_buffer(self, name: str, channels: int) -> np.ndarray:
        """The 8-bit per-texel buffer of a map, kept between frames so unchanged texels cost nothing."""
        if name not in self._buffers:
            buffer = np.zeros((self.texel_count, channels), dtype=np.uint8)
            if name == "composite":
                buffer[:] = self.base_color8
            elif channels == 4:
                buffer[:] = self._clear_dye
            self._buffers[name] = buffer
        return self._buffers[name]

    def _image(self, texel_values: np.ndarray, background: np.ndarray | None = None) -> np.ndarray:
        """Lays 8-bit per-texel values (K,) or (K, C) out as a padded image (H, W) or (H, W, C);
        texels beyond the padding take ``background`` (zero by default)."""
        tm = self.texel_map
        channels = texel_values.shape[1:]
        beyond = np.zeros((1, *channels), dtype=np.uint8) if background is None else background.reshape(1, *channels)
        padded = np.concatenate([texel_values, beyond])
        if channels == (4,):
            # one 32-bit gather per texel instead of four byte gathers
            packed = padded.view(np.uint32)[:, 0]
            return packed[self._image_source].view(np.uint8).reshape(tm.height, tm.width, 4)
        return padded[self._image_source].reshape(tm.height, tm.width, *channels)

    def _flow_frames(self, texel_map: TexelMap) -> np.ndarray:
        """Per covered texel, the 2x3 map J^+ = G^-1 J^T from a 3D velocity to a UV velocity."""
        face = texel_map.texel_face.numpy()[self.covered]
        jacobian = self.surface.face_jacobian.numpy()[face].astype(np.float64)
        metric = np.einsum("nki,nkj->nij", jacobian, jacobian)
        det = np.linalg.det(metric)
        ok = np.abs(det) > 1e-20
        inverse = np.zeros_like(metric)
        inverse[ok] = np.linalg.inv(metric[ok])
        return np.einsum("nij,nkj->nik", inverse, jacobian).astype(np.float32)

    def _flow_colors(self, active: np.ndarray, fraction: np.ndarray) -> np.ndarray:
        """Flow-map colours (RG direction and speed, B zero) of the ``active`` texels, in [0, 1]."""
        velocity = self.texel_velocity.numpy()[active] / fraction[:, None]
        uv_velocity = np.einsum("nik,nk->ni", self.flow_uv_of_velocity[active], velocity)
        uv_speed = np.linalg.norm(uv_velocity, axis=1, keepdims=True)
        speed = np.linalg.norm(velocity, axis=1, keepdims=True)
        strength = np.clip(speed / self.speed_reference, 0.0, 1.0)
        direction = uv_velocity / np.maximum(uv_speed, 1e-20)
        rg = 0.5 + 0.5 * direction * strength
        return np.concatenate([rg, np.zeros((len(rg), 1), dtype=np.float32)], axis=1)


def _base_colors(mesh: MeshData, texel_map: TexelMap, covered: np.ndarray) -> np.ndarray:
    """The asset's own colour (linear RGB) at every covered texel: material colour times texture."""
    face = texel_map.texel_face.numpy()[covered]
    bary = texel_map.texel_bary.numpy()[covered]
    colors = np.ones((len(covered), 3), dtype=np.float32)
    material = mesh.face_material[face]
    for index, mat in enumerate(mesh.materials):
        here = material == index
        if not np.any(here):
            continue
        color = srgb_to_linear(np.asarray(mat.base_color[:3], dtype=np.float32))
        colors[here] = color
        if mat.base_texture is not None and mesh.source_face_uvs is not None:
            uv = np.einsum("nk,nkd->nd", bary[here], mesh.source_face_uvs[face[here]])
            texture = srgb_to_linear(np.asarray(mat.base_texture.convert("RGB"), dtype=np.float32) / 255.0)
            colors[here] = color * sample_bilinear_wrapped(texture, np.nan_to_num(uv))
    return colors


def sample_bilinear_wrapped(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear samples of ``image`` (H, W, C) at ``uv`` (N, 2), repeating outside [0, 1] (glTF's default)."""
    height, width = image.shape[:2]
    x = uv[:, 0] * width - 0.5
    y = (1.0 - uv[:, 1]) * height - 0.5
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    x0, y0 = x0.astype(np.int64), y0.astype(np.int64)
    x1, y1 = (x0 + 1) % width, (y0 + 1) % height
    x0, y0 = x0 % width, y0 % height
    top = image[y0, x0] * (1 - fx) + image[y0, x1] * fx
    bottom = image[y1, x0] * (1 - fx) + image[y1, x1] * fx
    return top * (1 - fy) + bottom * fy
