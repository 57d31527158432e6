"""Headless previews of a bake: the mesh rendered wearing its baked textures, with no display needed.

Rendering takes two passes. A Warp kernel casts ``samples`` x ``samples`` jittered rays per pixel from
a pinhole camera that frames the mesh's bounding sphere, and keeps each ray's closest face and
barycentrics (``wp.mesh_query_ray``). Numpy then shades the hits: the baked texture, sampled in the
bake UVs, is laid by its alpha over the mesh's own colour (material colour times base texture, in the
file's UVs), lit by a key light fixed to the camera plus ambient light (Lambert and a small Blinn-Phong
highlight), and the samples of each pixel are averaged in linear light. Faces are seen from both
sides. Given a baked normal map, the light falls on the normal it holds instead of the mesh's own,
decoded in the same MikkTSpace tangent frames the baker encoded it in (flowtex/tangents.py), so the
film's relief catches the light. The ray pass depends only on the camera, so an animation casts
its rays once and shades them again for every frame.

:func:`render_previews` writes into a bake folder:

- ``preview_<k>.png``: the last frame from ``views`` angles around the model, looking down on it and
  up at it by turns, since fluid that ran down under gravity often ends up underneath; lit with the
  bake's normal map where it wrote one as PNG in the OpenGL convention;
- ``preview.gif``: the frames (at most ``ANIMATION_MAX_FRAMES``) from one angle;
- ``contact_sheet.png``: the colour map of the same frames as thumbnails, over a checkerboard where
  there is no fluid.

The model wears the ``composite`` map where the bake wrote one, else the ``color`` map laid over the
mesh's own colours here.

A bake on UDIM tiles previews as one asset: the model wears every tile at once (each face samples
its own tile's image, clamped to that tile, as a renderer reading ``<UDIM>`` does), and each frame of
the contact sheet lays the tiles out as a UV editor shows them, u to the right and v up, tile
1001 at the lower left, each tile labelled with its number (an empty place where a row skips a
tile).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import warp as wp
from PIL import Image, ImageDraw

from flowtex.baker import linear_base_texture, sample_base_texture
from flowtex.errors import FlowtexError
from flowtex.images import image_file_name, linear_to_srgb8, srgb_to_linear, to_8bit, write_atomically, write_png
from flowtex.mesh_io import MeshData, load_mesh
from flowtex.output_folder import record_files
from flowtex.tangents import corner_normals, corner_tangent_frames
from flowtex.udim import tile_origin

FIELD_OF_VIEW_DEG = 35.0
"""Angle the camera sees across the image's shorter side."""

FRAMING_MARGIN = 1.08
"""How far the camera stands beyond the distance at which the bounding sphere just fills the view."""

KEY_LIGHT = (-0.45, 0.6, 0.65)
"""Direction towards the key light in the camera's frame (right, up, back towards the viewer): above
and to the left, so every view is lit alike."""

AMBIENT = 0.25
"""Light reaching every point, as a fraction of a white surface's brightness."""

KEY_STRENGTH = 0.75
"""Key light on a surface facing it, as a fraction of a white surface's brightness."""

SPECULAR = 0.12
SHININESS = 40.0
"""Strength and Blinn-Phong exponent of the key light's highlight."""

CREASE_DEG = 35.0
"""Edges between faces further apart than this stay sharp; smoother ones are shaded smooth."""

DEFAULT_YAW_DEG = 30.0
DEFAULT_PITCH_DEG = 20.0
"""Camera angles of a single view: a little to the right of the front (+Z), looking slightly down."""

BACKGROUND = (0.18, 0.18, 0.2)
"""Neutral dark grey behind the model, sRGB."""

ANIMATION_MAX_FRAMES = 48
ANIMATION_MAX_SIZE = 256
"""Limits that keep the animation and contact sheet quick to make and small: frames shown (evenly
spread over the sequence) and the animation's width and height [pixels]."""

THUMBNAIL_MAX_SIZE = 128
TILED_THUMBNAIL_MAX_SIZE = 512
SHEET_GAP = 4
TILE_GAP = 1
SHEET_BACKGROUND = (40, 40, 44)
CHECKER = ((96, 96, 96), (128, 128, 128))
CHECKER_TILE = 8
"""Contact sheet layout: thumbnail size (one frame's tiles together at most TILED_THUMBNAIL_MAX_SIZE
across, each tile at most THUMBNAIL_MAX_SIZE) and gaps between frames and between tiles [pixels],
backdrop colour, and the checkerboard (two 8-bit sRGB greys, squares of CHECKER_TILE pixels) that
shows through where there is no fluid."""

# 8-bit sRGB to linear light, one lookup per texel instead of the power law.
_LINEAR_OF_SRGB8 = srgb_to_linear(np.arange(256) / 255.0).astype(np.float32)


@wp.kernel
def cast_camera_rays(
    mesh: wp.uint64,
    origin: wp.vec3,
    forward: wp.vec3,
    right: wp.vec3,
    up: wp.vec3,
    max_t: float,
    jitter: float,
    sample_face: wp.array2d(dtype=wp.int32),
    sample_bary: wp.array2d(dtype=wp.vec3),
    sample_dir: wp.array2d(dtype=wp.vec3),
):
    """Closest face hit by each sample ray of a pinhole camera, and where on it.

    Sample (i, j) of a (rows, cols) grid looks through the image plane at
    :math:`x = 2 (j + \\xi_x) / cols - 1,\\ y = 1 - 2 (i + \\xi_y) / rows`, with
    :math:`\\xi = 1/2 + jitter\\,(r - 1/2)` for uniform random r in [0, 1), so with jitter 1 each
    sample lies somewhere in its own cell of the pixel. The random numbers have a fixed seed: a view
    renders the same every time. ``right`` and ``up`` span half the image plane at unit distance. The
    barycentrics are the corners' weights, (u, v, 1 - u - v) in Warp's convention; the face is -1
    where the ray misses.
    """
    i, j = wp.tid()
    rows = sample_face.shape[0]
    cols = sample_face.shape[1]
    rng = wp.rand_init(0, i * cols + j)
    x = 2.0 * (float(j) + 0.5 + jitter * (wp.randf(rng) - 0.5)) / float(cols) - 1.0
    y = 1.0 - 2.0 * (float(i) + 0.5 + jitter * (wp.randf(rng) - 0.5)) / float(rows)
    direction = wp.normalize(forward + x * right + y * up)
    sample_dir[i, j] = direction
    query = wp.mesh_query_ray(mesh, origin, direction, max_t)
    if query.result:
        sample_face[i, j] = query.face
        sample_bary[i, j] = wp.vec3(query.u, query.v, 1.0 - query.u - query.v)
    else:
        sample_face[i, j] = -1


@dataclass(frozen=True)
class View:
    """What one camera's sample rays hit, shaded as far as can be without the baked texture.

    Attributes:
        width: Image width [pixels].
        height: Image height [pixels].
        samples: Rays per pixel along each axis.
        hit: Flat index of each sample that hit the mesh into the (height * samples,
            width * samples) sample grid, shape (N,), int64.
        bake_uv: Bake UV at each hit, shape (N, 2), float32; on UDIM tiles within the hit's tile.
        tile: Which of the bake's images each hit reads, shape (N,), int64: the index of its UDIM
            tile in ``mesh.udim.tiles``, 0 without tiles.
        base: The mesh's own colour at each hit, linear RGB, shape (N, 3), float32.
        light: Ambient plus key light reaching each hit, shape (N, 1), float32.
        highlight: Linear radiance of the key light's highlight at each hit, shape (N, 1), float32.
        face, bary: The face hit and the barycentrics of the hit, shapes (N,) int32 and (N, 3).
        direction: Unit direction of each ray, shape (N, 3), float32.
        facing: +1 where the ray meets the face's front, -1 its back, shape (N,), float32.
        to_light: Unit direction towards the key light, shape (3,), float32.
    """

    width: int
    height: int
    samples: int
    hit: np.ndarray
    bake_uv: np.ndarray
    tile: np.ndarray
    base: np.ndarray
    light: np.ndarray
    highlight: np.ndarray
    face: np.ndarray
    bary: np.ndarray
    direction: np.ndarray
    facing: np.ndarray
    to_light: np.ndarray


@dataclass(frozen=True)
class _Camera:
    """A pinhole camera: position, unit viewing axes, and the image plane's half extents at unit distance."""

    origin: np.ndarray
    forward: np.ndarray
    right: np.ndarray
    up: np.ndarray
    half_width: float
    half_height: float
    distance: float

    @classmethod
    def framing(cls, center: np.ndarray, radius: float, width: int, height: int, yaw_deg: float,
                pitch_deg: float) -> _Camera:
        """The camera looking at ``center`` from (yaw, pitch) with the sphere of ``radius`` in view."""
        yaw, pitch = math.radians(yaw_deg), math.radians(pitch_deg)
        back = np.array([math.cos(pitch) * math.sin(yaw), math.sin(pitch), math.cos(pitch) * math.cos(yaw)])
        # horizontal whatever the pitch, so the model stays upright even seen from straight above
        right = np.array([math.cos(yaw), 0.0, -math.sin(yaw)])
        half_angle = math.radians(FIELD_OF_VIEW_DEG) / 2.0
        distance = FRAMING_MARGIN * radius / math.sin(half_angle)
        short_side = min(width, height)
        return cls(
            origin=center + distance * back,
            forward=-back,
            right=right,
            up=np.cross(right, -back),
            half_width=math.tan(half_angle) * width / short_side,
            half_height=math.tan(half_angle) * height / short_side,
            distance=distance,
        )


class Renderer:
    """A mesh made ready to render from any angle: its ray-query BVH, shading normals and colours.

    Args:
        mesh: The mesh to render.
        device: Warp device for the ray pass; Warp's default device when None.
    """

    def __init__(self, mesh: MeshData, device: str | None = None):
        self.mesh = mesh
        self.device = wp.get_device(device)
        points = np.asarray(mesh.points, dtype=np.float64)
        lower, upper = points.min(axis=0), points.max(axis=0)
        self.center = 0.5 * (lower + upper)
        # a mesh shrunk to a point still needs a camera distance
        self.radius = max(float(np.linalg.norm(points - self.center, axis=1).max()), 1e-9)
        self.bvh = wp.Mesh(
            points=wp.array(points.astype(np.float32), dtype=wp.vec3, device=self.device),
            indices=wp.array(np.asarray(mesh.faces, dtype=np.int32).reshape(-1), dtype=wp.int32, device=self.device),
        )
        self.face_normal, self.corner_normal = _shading_normals(points, mesh.faces)
        # the frames of normal maps, made on the first one shaded
        self._tangent_frames: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self.base_textures = {
            index: linear_base_texture(material.base_texture)
            for index, material in enumerate(mesh.materials)
            if material.base_texture is not None and mesh.source_face_uvs is not None
        }

    def cast(self, width: int, height: int, yaw_deg: float, pitch_deg: float, samples: int = 2) -> View:
        """Casts the camera's rays (on the device) and shades their hits up to the baked texture.

        Args:
            width: Image width [pixels].
            height: Image height [pixels].
            yaw_deg: Camera angle about the Y axis; 0 looks from +Z towards -Z, 90 from +X.
            pitch_deg: Camera angle above the horizon; positive looks down on the model.
            samples: Rays per pixel along each axis, so samples^2 per pixel.

        Returns:
            The hits, with everything about them that does not depend on the baked texture.
        """
        if width < 1 or height < 1 or samples < 1:
            raise ValueError(f"width, height and samples must be positive, got {width}, {height}, {samples}")
        camera = _Camera.framing(self.center, self.radius, width, height, yaw_deg, pitch_deg)
        shape = (height * samples, width * samples)
        sample_face = wp.empty(shape, dtype=wp.int32, device=self.device)
        sample_bary = wp.empty(shape, dtype=wp.vec3, device=self.device)
        sample_dir = wp.empty(shape, dtype=wp.vec3, device=self.device)
        wp.launch(
            cast_camera_rays,
            dim=shape,
            inputs=[self.bvh.id, wp.vec3(camera.origin), wp.vec3(camera.forward),
                    wp.vec3(camera.half_width * camera.right), wp.vec3(camera.half_height * camera.up),
                    camera.distance + 2.0 * self.radius, 1.0 if samples > 1 else 0.0],
            outputs=[sample_face, sample_bary, sample_dir],
            device=self.device,
        )
        face = sample_face.numpy().reshape(-1)
        hit = np.flatnonzero(face >= 0)
        face = face[hit]
        bary = sample_bary.numpy().reshape(-1, 3)[hit]
        direction = sample_dir.numpy().reshape(-1, 3)[hit]

        # both sides of a face are shaded alike: turn the normal towards the viewer
        towards_viewer = np.where(np.einsum("nc,nc->n", self.face_normal[face], direction) > 0, *np.float32([-1, 1]))
        normal = np.einsum("nk,nkc->nc", bary, self.corner_normal[face]) * towards_viewer[:, None]
        key = np.asarray(KEY_LIGHT) / np.linalg.norm(KEY_LIGHT)
        to_light = (key[0] * camera.right + key[1] * camera.up - key[2] * camera.forward).astype(np.float32)
        light, highlight = _key_light(normal, to_light, direction)

        bake_uv = np.einsum("nk,nkd->nd", bary, self.mesh.face_uvs[face])
        tile = np.zeros(len(face), np.int64)
        if self.mesh.udim is not None:
            tile = self.mesh.udim.face_block[face]
            origins = np.array([tile_origin(number) for number in self.mesh.udim.tiles], np.float64)
            bake_uv = bake_uv - origins[tile]
        return View(
            width=width,
            height=height,
            samples=samples,
            hit=hit,
            bake_uv=bake_uv.astype(np.float32),
            tile=tile,
            base=self._base_colors(face, bary),
            light=light,
            highlight=highlight,
            face=face,
            bary=bary,
            direction=direction,
            facing=towards_viewer,
            to_light=to_light,
        )

    def shade(self, view: View, texture: np.ndarray | list[np.ndarray] | None, background=BACKGROUND,
              normal_map: np.ndarray | list[np.ndarray] | None = None) -> np.ndarray:
        """The image of ``view`` with ``texture`` laid over the mesh's own colours.

        Args:
            view: What the camera's rays hit, from :meth:`cast`.
            texture: An image in the bake UVs, shape (h, w, 3) or (h, w, 4), uint8, sRGB; RGBA is
                laid over the mesh's own colour by its alpha. None shows the mesh's own colour. On
                UDIM tiles a list of images, one per tile in ``mesh.udim.tiles``' order.
            background: sRGB colour, each channel in [0, 1], where no ray hits the mesh.
            normal_map: A baked tangent-space normal map in the bake UVs (OpenGL convention), shape
                (h, w, 3), its values in [0, 1] (0.5 + 0.5 n); the light falls on the normals it
                holds. None lights the mesh's own normals. A list of them on UDIM tiles.

        Returns:
            The render, shape (height, width, 3), uint8, sRGB.
        """
        s = view.samples
        radiance = np.empty((view.height * s * view.width * s, 3), dtype=np.float32)
        radiance[:] = srgb_to_linear(np.asarray(background, dtype=np.float32))
        albedo = view.base
        if texture is not None:
            dye = self._sample(view, [_premultiplied_linear(image) for image in self._per_tile(texture)])
            albedo = dye[:, :3] + view.base * (1.0 - dye[:, 3:])
        light, highlight = view.light, view.highlight
        if normal_map is not None:
            light, highlight = _key_light(self._mapped_normals(view, normal_map), view.to_light, view.direction)
        radiance[view.hit] = albedo * light + highlight
        # summing the s^2 strided slices is several times faster than a mean over two axes
        grid = radiance.reshape(view.height, s, view.width, s, 3)
        pixels = sum(grid[:, i, :, j] for i in range(s) for j in range(s)) / (s * s)
        return linear_to_srgb8(pixels)

    def _mapped_normals(self, view: View, normal_map: np.ndarray) -> np.ndarray:
        """The normal at each hit that ``normal_map`` holds, decoded as MikkTSpace's reference
        pixel shader does: n = x T + y B + z N, T and N interpolated, B = sign N x T."""
        if self._tangent_frames is None:
            normals = corner_normals(self.mesh.points, self.mesh.faces)
            self._tangent_frames = (normals, *corner_tangent_frames(self.mesh.points, self.mesh.faces,
                                                                     self.mesh.face_uvs, normals))
        corner_normal, corner_tangent, sign = self._tangent_frames
        face, bary = view.face, view.bary
        normal = np.einsum("nk,nkc->nc", bary, corner_normal[face])
        tangent = np.einsum("nk,nkc->nc", bary, corner_tangent[face])
        bitangent = sign[face, None] * np.cross(normal, tangent)
        x = 2.0 * self._sample(view, [np.asarray(image, dtype=np.float32) for image in self._per_tile(normal_map)]) - 1.0
        mapped = x[:, :1] * tangent + x[:, 1:2] * bitangent + x[:, 2:3] * normal
        return mapped * view.facing[:, None]

    def _per_tile(self, images: np.ndarray | list[np.ndarray]) -> list[np.ndarray]:
        """``images`` as one image per tile of the mesh (one in all without tiles)."""
        images = [images] if isinstance(images, np.ndarray) else list(images)
        tiles = 1 if self.mesh.udim is None else len(self.mesh.udim.tiles)
        if len(images) != tiles:
            raise ValueError(f"{len(images)} images given for a mesh on {tiles} UDIM tiles; pass one per tile")
        return images

    @staticmethod
    def _sample(view: View, images: list[np.ndarray]) -> np.ndarray:
        """Bilinear samples of each hit's own tile's image, clamped to that tile, shape (N, C)."""
        if len(images) == 1:
            return _sample_bilinear_clamped(images[0], view.bake_uv)
        samples = np.empty((len(view.tile), images[0].shape[-1]), dtype=np.float32)
        for index, image in enumerate(images):
            here = np.flatnonzero(view.tile == index)
            samples[here] = _sample_bilinear_clamped(image, view.bake_uv[here])
        return samples

    def _base_colors(self, face: np.ndarray, bary: np.ndarray) -> np.ndarray:
        """The mesh's own colour at the hits, linear RGB, shape (N, 3), float32: material colour times texture."""
        colors = np.empty((len(face), 3), dtype=np.float32)
        material_of_hit = self.mesh.face_material[face]
        for index, material in enumerate(self.mesh.materials):
            here = np.flatnonzero(material_of_hit == index)
            colors[here] = srgb_to_linear(np.asarray(material.base_color[:3], dtype=np.float32))
            texture = self.base_textures.get(index)
            if texture is not None:
                face_uvs = self.mesh.source_face_uvs[face[here]]
                # faces of parts without UVs of their own keep the plain material colour
                finite = np.isfinite(face_uvs).all(axis=(1, 2))
                colors[here[finite]] *= sample_base_texture(texture, face_uvs[finite], bary[here[finite]])
        return colors


def render_view(
    mesh: MeshData,
    texture: np.ndarray | None,
    *,
    width: int = 512,
    height: int = 512,
    yaw_deg: float = DEFAULT_YAW_DEG,
    pitch_deg: float = DEFAULT_PITCH_DEG,
    samples: int = 2,
    background=BACKGROUND,
    device: str | None = None,
    normal_map: np.ndarray | None = None,
) -> np.ndarray:
    """Renders the mesh wearing a baked texture, seen from one angle.

    The camera looks at the centre of the mesh's bounding box from far enough away that the mesh's
    bounding sphere fits the view; Y is up.

    Args:
        mesh: The mesh, with the bake UVs the texture was baked into.
        texture: An image in the bake UVs, shape (h, w, 3) or (h, w, 4), uint8, sRGB; RGBA is laid
            over the mesh's own colour (material colour and base texture) by its alpha. None shows
            the mesh's own colour.
        width: Image width [pixels].
        height: Image height [pixels].
        yaw_deg: Camera angle about the Y axis; 0 looks from +Z towards -Z, 90 from +X.
        pitch_deg: Camera angle above the horizon; positive looks down on the model.
        samples: Rays per pixel along each axis (samples^2 jittered rays, one per cell of the pixel).
        background: sRGB colour, each channel in [0, 1], where no ray hits the mesh.
        device: Warp device for the ray pass; Warp's default device when None.
        normal_map: A baked normal map to light the surface with (see :meth:`Renderer.shade`).

    Returns:
        The render, shape (height, width, 3), uint8, sRGB.
    """
    renderer = Renderer(mesh, device=device)
    return renderer.shade(renderer.cast(width, height, yaw_deg, pitch_deg, samples), texture, background,
                          normal_map)


def render_previews(
    out_dir: str | Path,
    mesh: MeshData | str | Path | None = None,
    *,
    views: int = 4,
    size: int = 512,
    device: str | None = None,
) -> list[Path]:
    """Writes preview renders, an animation and a contact sheet of a finished (or stopped) bake.

    Args:
        out_dir: The bake's output folder, with its ``report.json`` and frames.
        mesh: The mesh the bake was made on, or its file; None loads the file the report names. A
            generated mesh (such as ``uv_sphere()``) has no file and must be passed. A file is read
            with UDIM tiles where the bake had them.
        views: Number of still previews, at angles evenly spaced around the model, looking down
            on it (pitch ``DEFAULT_PITCH_DEG``) and up at it by turns.
        size: Width and height of the still previews [pixels]; the animation is at most
            ``ANIMATION_MAX_SIZE`` across.
        device: Warp device for the ray pass; Warp's default device when None.

    Returns:
        The files written: ``preview_<k>.png`` for k < views, ``preview.gif``, ``contact_sheet.png``.

    Raises:
        FlowtexError: The folder has no report or no colour frames, or the mesh can't be found or
            isn't the one baked (its faces or its UDIM tiles differ).
    """
    out_dir = Path(out_dir)
    report = _read_report(out_dir)
    baked_tiles = report.get("mesh", {}).get("udim_tiles")
    if mesh is None:
        mesh = _load_baked_mesh(report, out_dir)
    elif not isinstance(mesh, MeshData):
        mesh = load_mesh(mesh, udim=bool(baked_tiles))
    baked_face_count = report.get("mesh", {}).get("face_count")
    if baked_face_count is not None and baked_face_count != len(mesh.faces):
        raise FlowtexError(
            f"{out_dir}: was baked on a mesh with {baked_face_count} faces, but the mesh given has "
            f"{len(mesh.faces)}; pass the mesh the bake was made on"
        )
    tiles = list(mesh.udim.tiles) if mesh.udim is not None else None
    if (baked_tiles or None) != tiles:
        raise FlowtexError(
            f"{out_dir}: was baked on {_tiles_phrase(baked_tiles)}, but the mesh given lies on "
            f"{_tiles_phrase(tiles)}; pass the mesh as the bake read it (load_mesh(..., udim={bool(baked_tiles)}))"
        )
    scene = report.get("scene", {})
    frames = {name: _frames_on_disk(out_dir, name, scene.get("frames", 0), tiles) for name in ("composite", "color")}
    model_map = "composite" if frames["composite"] else "color"
    sheet_map = "color" if frames["color"] else "composite"
    if not frames[model_map]:
        raise FlowtexError(f"{out_dir}: has no color or composite frames to preview; bake with the color map")

    renderer = Renderer(mesh, device=device)
    written = []
    last_frame = _read_frame(out_dir, model_map, frames[model_map][-1], tiles)
    normal_map = _read_normal_map(out_dir, report, frames[model_map][-1], tiles)
    for k in range(views):
        pitch = DEFAULT_PITCH_DEG if k % 2 == 0 else -DEFAULT_PITCH_DEG
        view = renderer.cast(size, size, DEFAULT_YAW_DEG + 360.0 * k / views, pitch)
        path = out_dir / f"preview_{k}.png"
        write_png(path, renderer.shade(view, last_frame, normal_map=normal_map))
        written.append(path)

    shown = _spread(frames[model_map], ANIMATION_MAX_FRAMES)
    animation_size = min(size, ANIMATION_MAX_SIZE)
    view = renderer.cast(animation_size, animation_size, DEFAULT_YAW_DEG, DEFAULT_PITCH_DEG)
    renders = [renderer.shade(view, _read_frame(out_dir, model_map, frame, tiles)) for frame in shown]
    # the shown frames span the sequence, so together they last as long as it does
    frame_ms = 1000.0 / scene.get("fps", 24.0) * (shown[-1] - shown[0] + 1) / len(shown)
    path = out_dir / "preview.gif"
    _write_gif(path, renders, frame_ms)
    written.append(path)

    sheet_frames = _spread(frames[sheet_map], ANIMATION_MAX_FRAMES)
    path = out_dir / "contact_sheet.png"
    write_png(path, _contact_sheet([_read_frame(out_dir, sheet_map, f, tiles) for f in sheet_frames], sheet_frames,
                                   tiles))
    written.append(path)
    # listed with the bake's files, so a bake that replaces this one removes them too
    record_files(out_dir, written)
    return written


def _key_light(normal: np.ndarray, to_light: np.ndarray, direction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ambient plus Lambert light, and the Blinn-Phong highlight, of the key light on surfaces of
    ``normal`` (N, 3, any length) seen along ``direction`` (N, 3): two (N, 1) float32 arrays."""
    normal = normal / np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    lambert = np.maximum(normal @ to_light, 0.0)
    halfway = to_light - direction
    halfway /= np.maximum(np.linalg.norm(halfway, axis=1, keepdims=True), 1e-12)
    highlight = SPECULAR * np.maximum(np.einsum("nc,nc->n", normal, halfway), 0.0) ** SHININESS
    highlight[lambert <= 0.0] = 0.0
    return ((AMBIENT + KEY_STRENGTH * lambert)[:, None].astype(np.float32),
            highlight[:, None].astype(np.float32))


def _shading_normals(points: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit face normals, shape (F, 3), and the normal to shade each face corner with, shape (F, 3, 3).

    A corner takes its point's area-weighted normal where that lies within ``CREASE_DEG`` of the
    face's own, so a sphere shades smooth while a box's edges stay sharp; elsewhere it takes the face
    normal. Both float32.
    """
    corners = points[faces]
    area_normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    face_normal = area_normal / np.maximum(np.linalg.norm(area_normal, axis=1, keepdims=True), 1e-30)
    point_normal = np.stack(
        [np.bincount(faces.reshape(-1), np.repeat(area_normal[:, c], 3), minlength=len(points)) for c in range(3)],
        axis=1,
    )
    point_normal /= np.maximum(np.linalg.norm(point_normal, axis=1, keepdims=True), 1e-30)
    corner_normal = point_normal[faces]
    smooth = np.einsum("fkc,fc->fk", corner_normal, face_normal) > math.cos(math.radians(CREASE_DEG))
    corner_normal = np.where(smooth[:, :, None], corner_normal, face_normal[:, None, :])
    return face_normal.astype(np.float32), corner_normal.astype(np.float32)


def _premultiplied_linear(texture: np.ndarray) -> np.ndarray:
    """An 8-bit sRGB RGB or RGBA image as linear RGB premultiplied by alpha, and alpha: (h, w, 4), float32.

    Premultiplied, the empty texels round a fluid's edge (RGB 0, alpha 0) fade it out under bilinear
    filtering instead of darkening it.
    """
    texture = np.asarray(texture)
    if texture.ndim != 3 or texture.shape[2] not in (3, 4) or texture.dtype != np.uint8:
        raise ValueError(f"texture must be an (h, w, 3) or (h, w, 4) uint8 image, got {texture.shape} {texture.dtype}")
    result = np.ones((*texture.shape[:2], 4), dtype=np.float32)
    result[..., :3] = _LINEAR_OF_SRGB8[texture[..., :3]]
    if texture.shape[2] == 4:
        result[..., 3] = texture[..., 3] / np.float32(255.0)
        result[..., :3] *= result[..., 3:]
    return result


def _sample_bilinear_clamped(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear samples of ``image`` (H, W, C) at ``uv`` (N, 2), edge texels extending outside [0, 1].

    Texel (x, y) has its centre at u = (x + 1/2) / W, v = 1 - (y + 1/2) / H, as in the bake. Bake
    UVs do not tile, so unlike the asset's own textures these clamp rather than wrap.
    """
    height, width = image.shape[:2]
    texels = image.reshape(height * width, -1)
    x = np.clip(uv[:, 0] * np.float32(width) - np.float32(0.5), 0, width - 1)
    y = np.clip((1 - uv[:, 1]) * np.float32(height) - np.float32(0.5), 0, height - 1)
    x0, y0 = x.astype(np.int64), y.astype(np.int64)  # x, y >= 0, so truncation is the floor
    fx, fy = (x - x0).astype(np.float32)[:, None], (y - y0).astype(np.float32)[:, None]
    dx = (x0 < width - 1).astype(np.int64)
    dy = np.where(y0 < height - 1, width, 0)
    top_left = y0 * width + x0
    top = np.take(texels, top_left, axis=0)
    top += (np.take(texels, top_left + dx, axis=0) - top) * fx
    bottom = np.take(texels, top_left + dy, axis=0)
    bottom += (np.take(texels, top_left + dy + dx, axis=0) - bottom) * fx
    return top + (bottom - top) * fy


def _read_report(out_dir: Path) -> dict:
    path = out_dir / "report.json"
    if not out_dir.exists():
        raise FlowtexError(f"{out_dir}: no such folder; pass the output folder of a flowtex bake")
    if not path.is_file():
        raise FlowtexError(f"{out_dir}: has no report.json; pass the output folder of a flowtex bake")
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as error:
        raise FlowtexError(f"{path}: cannot be read ({error}); bake again to rewrite it") from None


def _load_baked_mesh(report: dict, out_dir: Path) -> MeshData:
    source = report.get("mesh", {}).get("source")
    if source is None or not Path(source).is_file():
        raise FlowtexError(
            f"{out_dir}: the bake's mesh '{source}' is not a file (a generated mesh, or moved); "
            "pass the mesh the bake was made on"
        )
    # as the bake read it: on its tiles, or (--no-udim, or no tiles) not
    return load_mesh(source, udim=bool(report.get("mesh", {}).get("udim_tiles")))


def _tiles_phrase(tiles: list[int] | None) -> str:
    return f"UDIM tiles {', '.join(map(str, tiles))}" if tiles else "no UDIM tiles"


def _frame_paths(out_dir: Path, name: str, frame: int, tiles: list[int] | None) -> list[Path] | None:
    """The files of one frame of map ``name``, PNG or EXR: one, or one per UDIM tile in ``tiles``;
    None unless every one is there (a stopped bake may have written some of a frame's tiles)."""
    paths = []
    for tile in tiles or [None]:
        found = (out_dir / image_file_name(name, frame, extension, tile) for extension in ("png", "exr"))
        path = next((path for path in found if path.is_file()), None)
        if path is None:
            return None
        paths.append(path)
    return paths


def _frames_on_disk(out_dir: Path, name: str, frame_count: int, tiles: list[int] | None) -> list[int]:
    """The frame numbers of map ``name`` in the folder, in order; a stopped bake has fewer than asked."""
    return [frame for frame in range(1, frame_count + 1) if _frame_paths(out_dir, name, frame, tiles) is not None]


def _read_frame(out_dir: Path, name: str, frame: int, tiles: list[int] | None) -> list[np.ndarray]:
    """A colour map's frame as 8-bit sRGB images (RGB or RGBA), one per tile (one without tiles)."""
    return [_read_color_image(path) for path in _frame_paths(out_dir, name, frame, tiles)]


def _read_color_image(path: Path) -> np.ndarray:
    """A colour map's image as 8-bit sRGB (RGB or RGBA); an EXR's linear values are encoded to it."""
    if path.suffix == ".exr":
        import OpenEXR

        with OpenEXR.File(str(path)) as file:
            pixels = next(iter(file.channels().values())).pixels.astype(np.float32)
        image = linear_to_srgb8(pixels)
        if pixels.shape[-1] == 4:
            image[..., 3] = to_8bit(pixels[..., 3])
        return image
    with Image.open(path) as image:
        return np.asarray(image.convert("RGBA" if image.mode in ("RGBA", "LA", "P") else "RGB"))


def _read_normal_map(out_dir: Path, report: dict, frame: int, tiles: list[int] | None) -> list[np.ndarray] | None:
    """A frame's normal map in [0, 1], one image per tile, when the bake wrote one as OpenGL-convention
    PNGs; Pillow reads a 16-bit colour PNG's high bytes, 8 bits of the normal, plenty to light a preview."""
    described = report.get("maps", {}).get("normal")
    paths = _frame_paths(out_dir, "normal", frame, tiles)
    if not described or described.get("normal_convention") != "opengl" or not paths or paths[0].suffix != ".png":
        return None
    images = []
    for path in paths:
        with Image.open(path) as image:
            images.append(np.asarray(image.convert("RGB"), dtype=np.float32) / np.float32(255.0))
    return images


def _spread(frames: list[int], count: int) -> list[int]:
    """At most ``count`` of ``frames``, evenly spread and always with the first and last."""
    picks = np.unique(np.round(np.linspace(0, len(frames) - 1, min(count, len(frames)))).astype(int))
    return [frames[i] for i in picks]


def _write_gif(path: Path, renders: list[np.ndarray], frame_ms: float) -> None:
    """Writes an endlessly looping GIF of 8-bit RGB images, atomically."""
    # One palette for every frame, taken from a few of them, keeps colours from flickering.
    step = max(1, len(renders) // 8)
    palette = Image.fromarray(np.concatenate(renders[::step])).quantize(256, method=Image.Quantize.MEDIANCUT)
    frames = [Image.fromarray(render).quantize(palette=palette, dither=Image.Dither.FLOYDSTEINBERG)
              for render in renders]
    write_atomically(
        path,
        lambda tmp: frames[0].save(tmp, format="GIF", save_all=True, append_images=frames[1:],
                                   duration=round(frame_ms), loop=0),
    )


def _contact_sheet(images: list[list[np.ndarray]], frames: list[int], tiles: list[int] | None = None) -> np.ndarray:
    """Thumbnails of texture frames in a grid, numbered, over a checkerboard where they are transparent.

    Args:
        images: Texture frames, each a list of images (h, w, 3) or (h, w, 4), uint8: one, or one
            per UDIM tile in ``tiles``.
        frames: The frame number of each.
        tiles: The UDIM tiles' numbers; each frame's thumbnail then lays its tiles out as in UV
            space (u to the right, v up), TILE_GAP pixels apart, each labelled with its number.

    Returns:
        The sheet, shape (rows * (t + gap) + gap, columns * (t + gap) + gap, 3), uint8, for
        thumbnails t pixels across; the columns keep the sheet about square.
    """
    height, width = images[0][0].shape[:2]
    places = [(0, 0)] if tiles is None else [tile_origin(tile) for tile in tiles]
    low = np.min(places, axis=0)
    places = [(u - low[0], v - low[1]) for u, v in places]
    across, up = (max(place[i] for place in places) + 1 for i in (0, 1))
    scale = min(1.0, THUMBNAIL_MAX_SIZE / max(width, height),
                (TILED_THUMBNAIL_MAX_SIZE - (max(across, up) - 1) * TILE_GAP) / (max(across, up) * max(width, height)))
    tile_w, tile_h = max(1, round(width * scale)), max(1, round(height * scale))
    thumb_w, thumb_h = across * (tile_w + TILE_GAP) - TILE_GAP, up * (tile_h + TILE_GAP) - TILE_GAP
    columns = max(1, math.ceil(math.sqrt(len(images) * thumb_h / thumb_w)))
    rows = math.ceil(len(images) / columns)
    sheet = Image.new("RGB", (columns * (thumb_w + SHEET_GAP) + SHEET_GAP, rows * (thumb_h + SHEET_GAP) + SHEET_GAP),
                      SHEET_BACKGROUND)
    y, x = np.mgrid[0:tile_h, 0:tile_w]
    checker = np.where((((x // CHECKER_TILE) + (y // CHECKER_TILE)) % 2 == 0)[..., None], *CHECKER).astype(np.uint8)
    checker = Image.fromarray(checker).convert("RGBA")
    draw = ImageDraw.Draw(sheet)
    for k, (frame_images, frame) in enumerate(zip(images, frames)):
        left = SHEET_GAP + (k % columns) * (thumb_w + SHEET_GAP)
        top = SHEET_GAP + (k // columns) * (thumb_h + SHEET_GAP)
        for index, (image, (u, v)) in enumerate(zip(frame_images, places)):
            thumbnail = Image.fromarray(image).convert("RGBA").resize((tile_w, tile_h), Image.Resampling.BOX)
            tile_left, tile_top = left + u * (tile_w + TILE_GAP), top + (up - 1 - v) * (tile_h + TILE_GAP)
            sheet.paste(Image.alpha_composite(checker, thumbnail).convert("RGB"), (tile_left, tile_top))
            if tiles is not None:
                draw.text((tile_left + 2, tile_top + tile_h - 11), str(tiles[index]), fill=(255, 255, 160))
        draw.text((left + 2, top + 1), str(frame), fill=(255, 255, 255))
    return np.asarray(sheet)
