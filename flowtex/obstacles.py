"""Regions the fluid cannot enter: 3D spheres and boxes, or white areas of a UV mask.

A particle whose step would end inside a solid stays where it was and loses the part of its
velocity that points into the solid, so it slides along the obstacle's outline (the paper's
"SPH" letters). The pass runs only for scenes that have obstacles.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp
from PIL import Image

from flowtex.scene import Obstacle
from flowtex.state import State
from flowtex.surface import Surface, point_on_face
from flowtex.uv_maps import device_map, map_texel, NO_OBSTACLE, tile_images, UvMap

# The mask is blurred over this many texels before its gradient gives the outline's normal.
MASK_NORMAL_BLUR = 2


@wp.struct
class ObstacleSet:
    sphere_center: wp.array(dtype=wp.vec3)
    sphere_radius: wp.array(dtype=float)
    box_lower: wp.array(dtype=wp.vec3)
    box_upper: wp.array(dtype=wp.vec3)
    # the mask obstacles together, one image a UDIM tile, and its UV gradient per texel
    mask: UvMap
    mask_gradient: wp.array(dtype=wp.vec2)


@wp.func
def solid_outward_normal(
    obstacles: ObstacleSet,
    face_jacobian: wp.array(dtype=Surface.mat32),
    x: wp.vec3,
    face: int,
    bary: wp.vec3,
):
    """Zero when x is in free space; else the unit direction out of the solid that holds x."""
    for s in range(obstacles.sphere_radius.shape[0]):
        offset = x - obstacles.sphere_center[s]
        if wp.length(offset) < obstacles.sphere_radius[s]:
            return wp.normalize(offset)
    for b in range(obstacles.box_lower.shape[0]):
        lo = obstacles.box_lower[b]
        hi = obstacles.box_upper[b]
        if x[0] > lo[0] and x[0] < hi[0] and x[1] > lo[1] and x[1] < hi[1] and x[2] > lo[2] and x[2] < hi[2]:
            # leave through the nearest side
            best = float(1.0e30)
            normal = wp.vec3(0.0)
            for axis in range(3):
                if x[axis] - lo[axis] < best:
                    best = x[axis] - lo[axis]
                    normal = wp.vec3(0.0)
                    normal[axis] = -1.0
                if hi[axis] - x[axis] < best:
                    best = hi[axis] - x[axis]
                    normal = wp.vec3(0.0)
                    normal[axis] = 1.0
            return normal
    texel = map_texel(obstacles.mask, face, bary)
    if texel >= 0:
        if obstacles.mask.pixels[texel] >= 0.5:
            # a UV-space gradient becomes a surface gradient through J G^-1 (a tile's UVs are
            # the face's own, moved: the same Jacobian)
            j = face_jacobian[face]
            g = wp.transpose(j) * j
            grad = j * (wp.inverse(g) * obstacles.mask_gradient[texel])
            if wp.length(grad) > 0.0:
                return -wp.normalize(grad)
            return wp.vec3(0.0, 0.0, 1.0e-6)
    return wp.vec3(0.0)


@wp.kernel
def enforce_obstacles(
    obstacles: ObstacleSet,
    points: wp.array(dtype=wp.vec3),
    faces: wp.array(dtype=wp.vec3i),
    face_normal: wp.array(dtype=wp.vec3),
    face_jacobian: wp.array(dtype=Surface.mat32),
    face_before: wp.array(dtype=wp.int32),
    bary_before: wp.array(dtype=wp.vec3),
    v_before: wp.array(dtype=wp.vec3),
    particle_face: wp.array(dtype=wp.int32),
    particle_bary: wp.array(dtype=wp.vec3),
    particle_x: wp.array(dtype=wp.vec3),
    particle_v: wp.array(dtype=wp.vec3),
):
    """Sends a particle that stepped into a solid back to where it was, without the velocity
    that took it in."""
    i = wp.tid()
    after = particle_x[i]
    outward = solid_outward_normal(obstacles, face_jacobian, after, particle_face[i], particle_bary[i])
    if wp.length(outward) == 0.0:
        return
    face = face_before[i]
    before = point_on_face(points, faces[face], bary_before[i])
    if wp.length(solid_outward_normal(obstacles, face_jacobian, before, face, bary_before[i])) > 0.0:
        return  # it was inside already (the obstacle covers its start): let it walk out
    n = face_normal[face]
    outward = outward - wp.dot(outward, n) * n
    if wp.length(outward) > 0.0:
        outward = wp.normalize(outward)
    v = particle_v[i]
    v = v - wp.dot(v, n) * n
    # slide along the outline: only the part into the solid goes
    v = v - wp.min(wp.dot(v, outward), 0.0) * outward
    # Near a box's corner the side nearest to where the step ended need not be the side the step
    # went in through: the step then runs parallel to that side or out of it, the line above
    # takes nothing, and the velocity that carried the particle in would grow under gravity
    # step after step while the particle stays put. Then the velocity along the rejected step
    # goes too.
    rejected = after - before
    rejected = rejected - wp.dot(rejected, n) * n
    if wp.dot(rejected, outward) >= 0.0 and wp.length(rejected) > 0.0:
        along = wp.normalize(rejected)
        v = v - wp.max(wp.dot(v, along), 0.0) * along
    # The particle stays where it was, so the step's acceleration did no work: it keeps at most
    # the speed it had. Otherwise one pressed into a solid's side every step stays put while
    # gravity along the side raises its speed without end (docs/DESIGN_NOTES.md, "Walls").
    speed = wp.length(v)
    speed_before = wp.length(v_before[i])
    if speed > speed_before:
        v = v * (speed_before / speed)
    particle_face[i] = face
    particle_bary[i] = bary_before[i]
    particle_x[i] = before
    particle_v[i] = v


@wp.kernel
def eval_solid_normals(
    obstacles: ObstacleSet,
    face_jacobian: wp.array(dtype=Surface.mat32),
    x: wp.array(dtype=wp.vec3),
    face: wp.array(dtype=wp.int32),
    bary: wp.array(dtype=wp.vec3),
    normal: wp.array(dtype=wp.vec3),
):
    """:func:`solid_outward_normal` at each point: zero in free space."""
    i = wp.tid()
    normal[i] = solid_outward_normal(obstacles, face_jacobian, x[i], face[i], bary[i])


@dataclass(eq=False)
class Obstacles:
    """The scene's obstacles on the device."""

    surface: Surface
    data: ObstacleSet

    @staticmethod
    def build(surface: Surface, obstacles: list[Obstacle]) -> Obstacles:
        device = surface.device
        spheres = [o for o in obstacles if o.kind == "sphere"]
        boxes = [o for o in obstacles if o.kind == "box"]
        masks = [o for o in obstacles if o.kind == "mask"]
        data = ObstacleSet()

        def points(values) -> wp.array:
            # the scene gives obstacles in mesh units; the surface is in simulation units
            return wp.array(surface.simulation_lengths(values).reshape(-1, 3), dtype=wp.vec3, device=device)

        data.sphere_center = points([o.center for o in spheres])
        data.sphere_radius = wp.array(surface.simulation_lengths([o.radius for o in spheres]), dtype=float, device=device)
        data.box_lower = points([o.lower for o in boxes])
        data.box_upper = points([o.upper for o in boxes])
        solid = _solid_per_tile([tile_images(o.image, surface.udim) for o in masks]) if masks else None
        data.mask = device_map(solid, surface, NO_OBSTACLE)
        gradient = np.zeros((1, 2), np.float32) if solid is None else np.concatenate(
            [_uv_gradient(image).reshape(-1, 2) for image in solid if image is not None])
        data.mask_gradient = wp.array(gradient, dtype=wp.vec2, device=device)
        return Obstacles(surface=surface, data=data)

    def enforce(self, state_before: State, state_after: State) -> None:
        s = self.surface
        wp.launch(enforce_obstacles, dim=state_after.particle_count,
                  inputs=[self.data, s.points, s.faces, s.face_normal, s.face_jacobian, state_before.particle_face,
                          state_before.particle_bary, state_before.particle_v],
                  outputs=[state_after.particle_face, state_after.particle_bary, state_after.particle_x,
                           state_after.particle_v],
                  device=s.device)

    def inside(self, face: np.ndarray, bary: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Whether each point (face (N,), bary (N, 3), points (N, 3)) lies in a solid."""
        return np.linalg.norm(self._solid_normals(face, bary, points), axis=1) > 0.0

    def outward_normal(self, face: np.ndarray, bary: np.ndarray, points: np.ndarray) -> np.ndarray:
        """The unit direction out of the solid, in the face's plane, at each point inside one
        (face (N,), bary (N, 3), points (N, 3)); zero at points in free space."""
        normal = self._solid_normals(face, bary, points)
        plane = self.surface.host_face_normal[face]
        normal -= np.einsum("nd,nd->n", normal, plane)[:, None] * plane
        length = np.linalg.norm(normal, axis=1, keepdims=True)
        return np.divide(normal, length, out=np.zeros_like(normal), where=length > 0.0)

    def _solid_normals(self, face: np.ndarray, bary: np.ndarray, points: np.ndarray) -> np.ndarray:
        device = self.surface.device
        normal = wp.zeros(len(face), dtype=wp.vec3, device=device)
        wp.launch(eval_solid_normals, dim=len(face),
                  inputs=[self.data, self.surface.face_jacobian, wp.array(points, dtype=wp.vec3, device=device),
                          wp.array(face.astype(np.int32), dtype=wp.int32, device=device),
                          wp.array(bary, dtype=wp.vec3, device=device)],
                  outputs=[normal], device=device)
        return normal.numpy().astype(np.float64)


def _solid_per_tile(masks: list[list[np.ndarray | None]]) -> list[np.ndarray | None]:
    """Each tile's solid: the largest value of the masks' images there (each mask's
    :func:`flowtex.uv_maps.tile_images`), at the largest of their sizes; None where no mask has
    an image on the tile."""
    solid = []
    for images in zip(*masks):
        present = [image for image in images if image is not None]
        if not present:
            solid.append(None)
            continue
        shape = tuple(max(image.shape[axis] for image in present) for axis in (0, 1))
        solid.append(np.maximum.reduce([image if image.shape == shape else np.asarray(
            Image.fromarray(image).resize(shape[::-1]), dtype=np.float32) for image in present]))
    return solid


def _uv_gradient(mask: np.ndarray) -> np.ndarray:
    """d(mask)/d(u, v) of a blurred copy, per texel, shape (H, W, 2); rows run down, v up. An
    image one texel across (a single image's edge on another tile) is constant across it."""
    from scipy.ndimage import gaussian_filter

    smooth = gaussian_filter(mask, MASK_NORMAL_BLUR)
    height, width = mask.shape
    d_row = np.gradient(smooth, axis=0) if height > 1 else np.zeros_like(smooth)
    d_col = np.gradient(smooth, axis=1) if width > 1 else np.zeros_like(smooth)
    return np.stack([d_col * width, -d_row * height], axis=-1).astype(np.float32)
