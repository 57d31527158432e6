"""Baking particles into UV textures: gather at every texel's point on the surface.

For each texel covered by the UV map, the baker finds the particles within the smoothing
length of the texel's 3D point (not its UV point, so a particle next to a seam reaches texels
on both sides of it) and sums their SPH contributions. Texels that no particle can reach are
skipped through a coarse 3D occupancy grid, so a bake costs little where there is no fluid.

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

import numpy as np
import warp as wp

from flowtex.images import linear_to_srgb, srgb_to_linear, to_8bit
from flowtex.mesh_io import MeshData
from flowtex.particles import ParticleModel
from flowtex.scene import Scene
from flowtex.solvers.neighbor import FACING_COS
from flowtex.solvers.walk import point_on_face
from flowtex.sph import poly6_constant, w_poly6
from flowtex.state import State
from flowtex.surface import Surface
from flowtex.texels import TexelMap

# Coverage is the SPH estimate of the fluid fraction (1 inside the fluid, 0 outside); alpha
# rises smoothly between these fractions, so a lone particle leaves a faint mark and a film a
# solid one with a soft edge about one smoothing length wide.
COVERAGE_EDGE = (0.15, 0.6)
# The occupancy grid has at most this many cells along its longest side.
MAX_OCCUPANCY_CELLS = 256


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


@wp.kernel
def mark_occupied_cells(
    particle_x: wp.array(dtype=wp.vec3),
    origin: wp.vec3,
    inv_cell: float,
    occupied: wp.array3d(dtype=wp.uint8),
):
    """Marks the occupancy cell of each particle and its 26 neighbours."""
    x = (particle_x[wp.tid()] - origin) * inv_cell
    ci, cj, ck = int(x[0]), int(x[1]), int(x[2])
    for di in range(-1, 2):
        for dj in range(-1, 2):
            for dk in range(-1, 2):
                i = wp.clamp(ci + di, 0, occupied.shape[0] - 1)
                j = wp.clamp(cj + dj, 0, occupied.shape[1] - 1)
                k = wp.clamp(ck + dk, 0, occupied.shape[2] - 1)
                occupied[i, j, k] = wp.uint8(1)


@wp.kernel
def gather_particles_at_texels(
    grid: wp.uint64,
    occupied: wp.array3d(dtype=wp.uint8),
    origin: wp.vec3,
    inv_cell: float,
    texel_x: wp.array(dtype=wp.vec3),
    texel_normal: wp.array(dtype=wp.vec3),
    particle_x: wp.array(dtype=wp.vec3),
    particle_v: wp.array(dtype=wp.vec3),
    particle_face: wp.array(dtype=wp.int32),
    particle_fluid: wp.array(dtype=wp.int32),
    face_normal: wp.array(dtype=wp.vec3),
    fluid_volume: wp.array(dtype=float),
    radius: float,
    poly6: float,
    per_fluid: int,
    with_velocity: int,
    texel_fraction: wp.array(dtype=float),
    texel_fluid_fraction: wp.array2d(dtype=float),
    texel_velocity: wp.array(dtype=wp.vec3),
):
    """Fluid fraction :math:`\\phi(x) = \\sum_j (m_j / \\rho_{0,j}) W_{poly6}(|x - x_j|)` at each
    texel's point, split by fluid when ``per_fluid``, with the fraction-weighted velocity when
    ``with_velocity``."""
    t = wp.tid()
    x = texel_x[t]
    fraction = float(0.0)
    velocity = wp.vec3(0.0)
    if per_fluid:
        for f in range(texel_fluid_fraction.shape[1]):
            texel_fluid_fraction[t, f] = 0.0
    cell = (x - origin) * inv_cell
    i = wp.clamp(int(cell[0]), 0, occupied.shape[0] - 1)
    j = wp.clamp(int(cell[1]), 0, occupied.shape[1] - 1)
    k = wp.clamp(int(cell[2]), 0, occupied.shape[2] - 1)
    if occupied[i, j, k] != wp.uint8(0):
        n = texel_normal[t]
        for p in wp.hash_grid_query(grid, x, radius):
            r = wp.length(x - particle_x[p])
            if r < radius and wp.dot(n, face_normal[particle_face[p]]) >= FACING_COS:
                fluid = particle_fluid[p]
                w = fluid_volume[fluid] * w_poly6(r, radius, poly6)
                fraction += w
                if per_fluid:
                    texel_fluid_fraction[t, fluid] = texel_fluid_fraction[t, fluid] + w
                if with_velocity:
                    velocity += w * particle_v[p]
    texel_fraction[t] = fraction
    if with_velocity:
        texel_velocity[t] = velocity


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
        covered = texel_map.covered
        self.texel_count = len(covered)
        self.texel_x = wp.zeros(self.texel_count, dtype=wp.vec3, device=device)
        self.texel_normal = wp.zeros(self.texel_count, dtype=wp.vec3, device=device)
        wp.launch(eval_texel_points, dim=self.texel_count,
                  inputs=[surface.points, surface.faces, surface.face_normal, covered, texel_map.texel_face,
                          texel_map.texel_bary],
                  outputs=[self.texel_x, self.texel_normal], device=device)
        self.covered = covered.numpy()

        self.radius = particles.smoothing_length
        self._poly6 = poly6_constant(self.radius)
        self.per_fluid = particles.fluid_count > 1
        self.with_velocity = "flow" in self.maps
        self.fluid_volume = wp.array(particles.host_fluid["mass"] / particles.host_fluid["rest_density"],
                                     dtype=wp.float32, device=device)
        lower, upper = surface.bounds
        extent = np.maximum(upper - lower, 1e-9) + 2.0 * self.radius
        cell = max(self.radius, float(extent.max()) / MAX_OCCUPANCY_CELLS)
        self._origin = wp.vec3(*(lower - self.radius))
        self._inv_cell = 1.0 / cell
        self.occupied = wp.zeros(tuple(int(math.ceil(e / cell)) + 1 for e in extent), dtype=wp.uint8, device=device)
        dim = int(min(128, max(8, round(particles.particle_count ** (1.0 / 3.0)))))
        self.grid = wp.HashGrid(dim, dim, dim, device=device)
        self.texel_fraction = wp.zeros(self.texel_count, dtype=wp.float32, device=device)
        self.texel_fluid_fraction = wp.zeros((self.texel_count, particles.fluid_count) if self.per_fluid else (1, 1),
                                             dtype=wp.float32, device=device)
        self.texel_velocity = wp.zeros(self.texel_count if self.with_velocity else 1, dtype=wp.vec3, device=device)
        self.flow_uv_of_velocity = self._flow_frames(texel_map) if self.with_velocity else None
        self.base_color = _base_colors(mesh, texel_map, self.covered) if "composite" in self.maps else None

        self.stain = np.zeros((self.texel_count, 4), dtype=np.float32) if "stain" in self.maps else None
        self.wetness = np.zeros(self.texel_count, dtype=np.float32) if "wetness" in self.maps else None
        self.speed_reference = particles.terminal_speed
        self.passes = ["gather"] + [m for m in self.maps if m != "color"]

    def gather(self, state: State) -> None:
        """Sums the particles of ``state`` at every covered texel (on the device)."""
        device = self.surface.device
        self.occupied.zero_()
        wp.launch(mark_occupied_cells, dim=self.particles.particle_count,
                  inputs=[state.particle_x, self._origin, self._inv_cell], outputs=[self.occupied], device=device)
        self.grid.build(state.particle_x, self.radius)
        wp.launch(
            gather_particles_at_texels,
            dim=self.texel_count,
            inputs=[self.grid.id, self.occupied, self._origin, self._inv_cell, self.texel_x, self.texel_normal,
                    state.particle_x, state.particle_v, state.particle_face, self.particles.particle_fluid,
                    self.surface.face_normal, self.fluid_volume, self.radius, self._poly6, int(self.per_fluid),
                    int(self.with_velocity)],
            outputs=[self.texel_fraction, self.texel_fluid_fraction, self.texel_velocity],
            device=device,
        )

    def bake(self, state: State) -> dict[str, np.ndarray]:
        """The maps of one frame, as 8-bit images keyed by file stem ("color", "mask_paint", ...).

        Stain and wetness accumulate: call once per frame, in order.
        """
        self.gather(state)
        fraction = self.texel_fraction.numpy()
        alpha = smoothstep(*COVERAGE_EDGE, fraction).astype(np.float32)
        if self.per_fluid:
            shares = self.texel_fluid_fraction.numpy()
            total = shares.sum(axis=1, keepdims=True)
            dye = (shares / np.maximum(total, 1e-20)) @ self.fluid_colors
            dye[total[:, 0] <= 0.0] = 0.0
        else:
            dye = np.broadcast_to(self.fluid_colors[0], (self.texel_count, 3))
        maps: dict[str, np.ndarray] = {}
        if "color" in self.maps:
            maps["color"] = self._image(np.concatenate([linear_to_srgb(dye * (alpha[:, None] > 0)), alpha[:, None]], 1))
        if self.stain is not None:
            # the stain takes the colour of the fluid passing over it, and keeps its strongest mark
            blend = alpha[:, None]
            self.stain[:, :3] = self.stain[:, :3] * (1.0 - blend) + dye * blend
            self.stain[:, 3] = np.maximum(self.stain[:, 3], alpha)
            maps["stain"] = self._image(np.concatenate([linear_to_srgb(self.stain[:, :3]), self.stain[:, 3:]], 1))
        if self.wetness is not None:
            self.wetness = np.maximum(alpha, self.wetness * math.exp(-self.frame_dt / self.dry_time))
            maps["wetness"] = self._image(self.wetness)
        if "mask" in self.maps:
            for f, name in enumerate(self.fluid_names):
                share = smoothstep(*COVERAGE_EDGE, shares[:, f]) if self.per_fluid else alpha
                maps[f"mask_{name}"] = self._image(share)
        if self.with_velocity:
            maps["flow"] = self._image(self._flow_colors(fraction))
        if self.base_color is not None:
            mixed = dye * alpha[:, None] + self.base_color * (1.0 - alpha[:, None])
            maps["composite"] = self._image(linear_to_srgb(mixed))
        return maps

    def _image(self, texel_values: np.ndarray) -> np.ndarray:
        """Scatters per-texel values into a padded 8-bit image of shape (H, W) or (H, W, C)."""
        tm = self.texel_map
        channels = texel_values.shape[1:] if texel_values.ndim > 1 else ()
        image = np.zeros((tm.height * tm.width, *channels), dtype=np.float32)
        image[self.covered] = texel_values
        return to_8bit(tm.pad(image.reshape(tm.height, tm.width, *channels)))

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

    def _flow_colors(self, fraction: np.ndarray) -> np.ndarray:
        velocity = self.texel_velocity.numpy() / np.maximum(fraction, 1e-20)[:, None]
        uv_velocity = np.einsum("nik,nk->ni", self.flow_uv_of_velocity, velocity)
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
