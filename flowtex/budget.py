"""Memory a bake will need, estimated before anything large is allocated.

A bake's memory grows with three inputs: the particle count (particle state, neighbour lists, the
seeding's candidate points), the texture resolution (the texel map and the baker's per-texel
buffers and images) and, for the field solver, the field resolution. :func:`estimate_bake_memory`
adds up the bytes per element of every large buffer the bake allocates (read off ``state.py``,
``solvers/neighbor.py``, ``particles.py``, ``texels.py``, ``baker.py`` and ``bake.py``), and
:func:`check_memory` compares the sums with what the device and the host have free, so a bake
that cannot fit stops with a one-line message instead of running out of memory half way.

The estimate is approximate: on the high side, within about 1.5 times the peak resident memory
measured on the CPU (it assumes every texel is covered unless told the UV coverage). Small buffers
(per fluid, per sphere or box obstacle) and Warp's own memory (kernel modules, the CUDA context)
are left out.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from flowtex.errors import FlowtexError
from flowtex.scene import Scene
from flowtex.uv import uv_areas

# Per particle.

PARTICLE_STATE_BYTES = 4 + 12 + 12 + 12 + 4
"""State: particle_face int32, particle_bary, particle_x, particle_v (wp.vec3), particle_rho float32."""

STATE_COPIES = 4
"""The simulation's state and next_state, and on the CPU two snapshots in the frame pipeline."""

PARTICLE_MODEL_BYTES = 4 + 12 + 12 + 12 + 4
"""particle_fluid int32, and the baker's previous_x, trail_start and trail_end (wp.vec3) and
trail_volume (float32)."""

MAX_NEIGHBORS = 48
"""Neighbour list capacity of SolverNeighbor (its ``max_neighbors`` default)."""

SOLVER_FORCE_BYTES = 12 + 4 + 4
"""What both solvers keep per particle: particle_accel (wp.vec3), particle_pressure_term and
particle_kappa (float32: the symmetric pressure's p/(kappa rho^2) and the gradient's moment)."""

NEIGHBOR_LIST_BYTES = SOLVER_FORCE_BYTES + 4 + 4 * MAX_NEIGHBORS + 12
"""SolverNeighbor's arrays per particle with lists (the CPU's search): the force arrays,
neighbor_count and neighbor_index (int32), listed_x (wp.vec3). With cells sorted every step (a
GPU's) it keeps fewer: the force arrays, sorted_rho and sorted_kappa, the sort's keys and order
(twice the length, for the radix sort), the sorted x, v, normal and fluid, and a table of about
SLOTS_PER_PARTICLE (8) slots' starts and ends: 20 + 8 + 16 + 40 + about 64 = about 150 bytes.
``tests/test_budget.py`` sums the ``nbytes`` of the arrays the solver allocates, so these cannot
drift from the code."""

HASH_GRID_POINT_BYTES = 16
"""Warp's HashGrid per point (its own buffers, no wp.arrays of the solver's): point ids and cell
ids, doubled for its radix sort."""

NEIGHBOR_SOLVER_BYTES = NEIGHBOR_LIST_BYTES + HASH_GRID_POINT_BYTES
"""SolverNeighbor per particle, the larger of its two searches (lists)."""

WALL_SOLVER_BYTES = 8 + 4 + 4
"""What walls (``wall = "slip"`` or ``"no_slip"``) add per particle to SolverNeighbor: the moments'
sums (wp.vec2), the viscous weights' sums (no-slip, viscous fluids) and the order of the fluid's sums
(int32 each); the wall samples themselves grow with the borders' length, not the particle count."""

HASH_GRID_BYTES = 2 * 4 * 128**3
"""Cell starts and ends of a hash grid at its largest (128 cells a side, surface.py)."""

SPLAT_BYTES = 4 + 8 + 4
"""One entry of the field solver's splat list: particle (int32), uv (wp.vec2), face (int32)."""

FIELD_SOLVER_BYTES = SOLVER_FORCE_BYTES + (1 + 2) * SPLAT_BYTES
"""SolverField per particle: the force arrays, and its splat list: one entry per particle and room
for FOLDS_PER_PARTICLE (2) folds across seams each (none on a mesh without seams). The list grows
when a step needs more folds."""

HOST_PARTICLE_BYTES = 64
"""Host copies the simulation reads back each frame (speeds, densities, the on-surface check)."""

SEED_CANDIDATES_PER_PARTICLE = 60
"""Seeding samples about six candidates per particle over the area it searches (nine times the
starting patch for "top" sources), at most SEED_CANDIDATE_LIMIT in all (particles.py)."""

SEED_CANDIDATE_LIMIT = 20_000_000

SEED_CANDIDATE_BYTES = 120
"""Host bytes per candidate while seeding: its face, barycentrics and point, the corners gathered to
make it, and the k-d tree of the Poisson-disk pass (about 100 measured)."""

# Per texel: the image has T = resolution^2 texels, the UV islands cover K of them.

MAX_TEXELS = 2**31 - 1
"""Texels one bake's texel map can number (int32 indices, texels.py); UDIM tiles stack into one map."""

TEXEL_MAP_BYTES = 4 + 12
"""texel_face int32 and texel_bary wp.vec3 per image texel (texels.py), and covered, int32 per covered texel."""

TEXEL_MAP_BUILD_BYTES = 4 + 8 + 8 + 8 + 8 + 4 + 1
"""While the texel map is built, per image texel: texel_key int32 on the device; on the host the
distance transform's float64 distances and int32 rows and columns, the int64 source map, the copied
face ids and the coverage mask."""

BAKER_TEXEL_BYTES = 12 + 12 + 4 + 4
"""Per covered texel on the device: texel_x, texel_normal, texel_fraction, and the cell starts at most."""

BAKER_IMAGE_SOURCE_BYTES = 4
"""Per image texel on the device: the baker texel it shows (image_source, int32)."""

BAKER_HOST_BYTES = 8
"""The baker's covered list per covered texel, int64 (host)."""

CELL_SORT_BYTES = 24 + 24 + 24 + 8 + 8 + 8
"""While the texels are sorted into cells, per covered texel: the unsorted texel_x and texel_normal,
their float64 copy, cell indices, linear cell and order (int64)."""

TRAIL_BYTES = 4 + 4 + 1
"""The trail accumulator, with one fluid the fraction of the particles that held steady (per
fluid with several, counted with the shares) and whether a running particle marked the texel in
the slices being swept, per covered texel on the device, which stain and wetness share; the
slices themselves are counted apart (``trail_slice_bytes``)."""

TRAIL_SLICE_BUFFER_BYTES = 64 << 20
"""The trail's slices are swept as many at a time as their per-texel fractions fit in this many
bytes (flowtex.baker), at least one: each launch walks a particle's piece of path over them once."""

MAP_TEXEL_BYTES = {
    # (device bytes per covered texel, bytes per image texel per frame)
    "color": (4, 4),
    "stain": (TRAIL_BYTES + 16, 4),
    "wetness": (TRAIL_BYTES + 4, 1),
    "mask": (0, 1),
    "flow": (12 + 4, 3),
    "composite": (12 + 4, 3),
    "thickness": (0, 4),
    "height": (0, 4),
    "normal": (12 + 4 + 12, 12),
    "roughness": (TRAIL_BYTES + 4, 4),
}
"""What each map adds: its accumulators, state and static inputs on the device (the dye under the
colour map; stain; wetness; velocity and face id; base colour, linear and as sRGB bytes; nothing
for thickness and height, made from the fluid fractions; the slope, face id and barycentrics of
the normal map; the trail and wetness roughness reads), and its image (float32 for the last four)."""

FRAMES_IN_FLIGHT = 2
"""Frames whose images may wait for the PNG writers at once, on the host; the frame being composed
is on the device (on the CPU, the same memory)."""

# Per face and per field texel.

FACE_BYTES = 128 + 400
"""The surface's arrays on the device (normal, barycentric gradients, adjacency, Jacobian, metric,
area, corners), and the mesh and surface on the host in float64."""

FIELD_CHANNELS = 30
"""float32 channels of the field solver's maps: density and the two moments, the two pressure
fields, the artificial viscosity's tensor and vector, the four viscosity fields with their
vector components, and the map from field texels to faces."""

FILM_TEXEL_BYTES = 8 * 5
"""A film scene's residue per texel of every tile: ``State.texel_film``'s five float64 columns
(flowtex.film.FILM_COLUMNS), on the device, and once more on the host in each checkpoint."""
FILM_MAPS_BYTES = 4 + 8 + 4 * 6
"""The baker's view of the film per covered texel (flowtex.film.FilmMaps): the texel's index and
area, and six float32/int32 maps."""
FILM_SLOPE_TEXEL_BYTES = 4 + 4 + 12
"""With a normal map, the residue's slope per covered texel (flowtex.baker's residue blocks): the
texel's block, its area and its slope."""
FILM_SLOPE_BLOCK_BYTES = 4 + 4 + 12 + 4 + 12
"""Per block of the residue's slope: its texel, and its volume and moment, now and as last laid."""
RESIDUE_BLOCK_LENGTH = 1.0 / 6.0
"""The side of the blocks of texels the normal map takes the residue's slope from (flowtex.baker),
in smoothing lengths at most, each a sample of the residue's volume and its first moment: six or
more samples over a kernel's radius. Measured against one-texel blocks on paint_drips (spot,
1024², h 12.2 texels; docs/PERFORMANCE.md, "Paint passes"): blocks of 2 texels (h/6) tilt the
normals by 0.02-0.06 degrees rms (the residue's median tilt is 2.5-2.8 degrees), 1.6 at most,
for a quarter of the terms; 3 texels (h/4) by 0.05-0.14 rms, 2.9 at most."""

STEERING_MAP_TEXEL_BYTES = 4
"""A texel of a map that steers the fluid (an obstacle mask, the wettability, the absorbency) on
the device: flowtex.uv_maps.UvMap's pixels, float32, of each image, every tile's of a UDIM set."""
MASK_GRADIENT_BYTES = 8
"""An obstacle mask's UV gradient beside each of its texels (wp.vec2, flowtex.obstacles)."""
STEERING_MAP_FACE_BYTES = 3 * 8 + 4
"""Per face of each steering map (the obstacle masks share one): its corner UVs within its tile
(three wp.vec2) and its tile (int32)."""

DEVICE_BUFFERS = ("particle_state", "solver_scratch", "texel_map", "texel_map_build", "baker_texels",
                  "cell_sort", "frame_images", "field_maps", "surface", "film_texels", "steering_maps")
"""The buffers on the compute device; the rest are on the host (the same memory on the CPU)."""

CAUSES = {
    "particle_state": "particles", "solver_scratch": "particles", "particle_host": "particles",
    "seeding": "particles", "texel_map": "texels", "texel_map_build": "texels", "baker_texels": "texels",
    "baker_host": "texels", "cell_sort": "texels", "frame_images": "texels", "images": "texels",
    "field_maps": "field", "surface": "mesh", "film_texels": "texels", "film_host": "texels",
    "steering_maps": "maps",
}
"""Which input sets each buffer's size."""

REMEDY = {
    "particles": ("the particles", "lower --particles (particle_count)"),
    "texels": ("the texel maps", "lower --resolution (resolution) or write fewer --maps"),
    "field": ("the field maps", "lower --field-resolution (field_resolution)"),
    "mesh": ("the mesh", "simplify the mesh"),
    "maps": ("the obstacle, wettability and absorbency images", "give those maps smaller images"),
}

TRANSIENT = ("seeding", "texel_map_build", "cell_sort")
"""Scratch of one phase each (seeding, texel map, sorting texels into cells), freed before the next:
only the largest of them adds to the peak."""


def estimate_bake_memory(scene: Scene, face_count: int, *, covered_fraction: float = 1.0,
                         tiles: int = 1) -> dict[str, int]:
    """Bytes of each group of buffers alive at a bake's peak, approximately.

    The peak holds every buffer that lives to the end of the bake plus the largest of the
    phases' scratch (``TRANSIENT``); the others are left out of the result.

    Args:
        scene: The scene to bake (its particle count, resolution, maps, fluids and solver).
        face_count: Triangles of the mesh.
        covered_fraction: Fraction of the image the UV islands cover (see :func:`uv_covered_fraction`);
            1, the default, gives an upper bound; of all tiles together on UDIM tiles.
        tiles: UDIM tiles, each an image of ``resolution`` squared (one without tiles).

    Returns:
        Bytes per buffer group: ``particle_state``, ``solver_scratch``, ``particle_host``,
        ``texel_map``, ``baker_texels``, ``baker_host``, ``frame_images``, ``images``, ``field_maps``,
        ``surface``, with a film ``film_texels`` and ``film_host``, with an obstacle mask, a
        wettability or an absorbency map ``steering_maps``, and one of ``seeding``,
        ``texel_map_build``, ``cell_sort``.
        ``DEVICE_BUFFERS`` names those on the compute device; the rest are on the host.
    """
    particles = int(scene.particle_count)
    texels = int(scene.resolution) ** 2 * int(tiles)
    covered = int(math.ceil(min(max(covered_fraction, 0.0), 1.0) * texels))
    fluids = len(scene.fluids)
    maps = set(scene.maps)
    # dye shares per fluid, for the current frame and (with stain or wetness) of the particles
    # that held steady along the trail, and with a stain the most each fluid covered in the
    # passage under way
    shares = fluids if fluids > 1 else 0
    trail = bool({"stain", "wetness", "roughness"} & maps)
    device_per_covered = BAKER_TEXEL_BYTES + 4 * shares * (1 + trail + ("stain" in maps))
    if shares and trail:
        device_per_covered -= 4  # TRAIL_BYTES' steady fraction is per fluid, in the shares
    image_bytes = 0
    for name in maps:
        device_bytes, image = MAP_TEXEL_BYTES[name]
        if name == "wetness" and "stain" in maps:
            device_bytes -= TRAIL_BYTES
        if name == "roughness" and {"stain", "wetness"} & maps:
            # wetness's state and the trail are shared
            device_bytes -= TRAIL_BYTES + (4 if "wetness" in maps else 0)
        device_per_covered += device_bytes
        image_bytes += image * (fluids if name == "mask" else 1)
    if scene.solver == "neighbor":
        walls = WALL_SOLVER_BYTES if scene.wall != "none" else 0
        solver_scratch = particles * (NEIGHBOR_SOLVER_BYTES + walls) + HASH_GRID_BYTES
    else:
        solver_scratch = particles * FIELD_SOLVER_BYTES
    lasting = {
        "particle_state": particles * (PARTICLE_STATE_BYTES * STATE_COPIES + PARTICLE_MODEL_BYTES),
        "solver_scratch": solver_scratch,
        "particle_host": particles * HOST_PARTICLE_BYTES,
        "texel_map": texels * TEXEL_MAP_BYTES + 4 * covered,
        "baker_texels": covered * device_per_covered + texels * BAKER_IMAGE_SOURCE_BYTES
        + (trail_slice_bytes(covered, fluids) if trail else 0),
        "baker_host": covered * BAKER_HOST_BYTES,
        "frame_images": texels * image_bytes,
        "images": texels * image_bytes * FRAMES_IN_FLIGHT,
        "field_maps": field_resolution(scene, covered_fraction) ** 2 * FIELD_CHANNELS * 4 if scene.solver == "field" else 0,
        "surface": int(face_count) * FACE_BYTES,
    }
    if scene.uses_film():
        lasting["film_texels"] = texels * FILM_TEXEL_BYTES + covered * FILM_MAPS_BYTES
        if "normal" in maps:
            lasting["film_texels"] += covered * FILM_SLOPE_TEXEL_BYTES + residue_blocks(scene, covered) * FILM_SLOPE_BLOCK_BYTES
        lasting["film_host"] = texels * FILM_TEXEL_BYTES
    maps_bytes = steering_map_bytes(scene, face_count)
    if maps_bytes:
        lasting["steering_maps"] = maps_bytes
    scratch = {
        "seeding": min(SEED_CANDIDATES_PER_PARTICLE * particles, SEED_CANDIDATE_LIMIT) * SEED_CANDIDATE_BYTES,
        "texel_map_build": texels * TEXEL_MAP_BUILD_BYTES,
        "cell_sort": covered * CELL_SORT_BYTES,
    }
    largest = max(scratch, key=scratch.get)
    return {**lasting, largest: scratch[largest]}


def trail_slices_at_once(covered: int, fluids: int) -> int:
    """How many of the trail's slices the baker sweeps at a time: as many as fit in
    TRAIL_SLICE_BUFFER_BYTES at a float32 fraction per covered texel and fluid, from one to
    the most a frame has (flowtex.baker.TRAIL_SLICES_MAX)."""
    from flowtex.baker import TRAIL_SLICES_MAX

    return max(1, min(TRAIL_SLICES_MAX, TRAIL_SLICE_BUFFER_BYTES // (4 * max(covered, 1) * max(fluids, 1))))


def trail_slice_bytes(covered: int, fluids: int) -> int:
    """The device bytes of the trail's slices swept at a time (``trail_slices_at_once``)."""
    return 4 * covered * max(fluids, 1) * trail_slices_at_once(covered, fluids)


def steering_map_bytes(scene: Scene, face_count: int) -> int:
    """Device bytes of the maps that steer the fluid (flowtex.uv_maps.UvMap): each image's texels,
    a UDIM set's every file (at least what the mesh's tiles hold of it), with an obstacle mask's
    gradient beside them (the masks of several obstacles at most the sum of theirs), and each map's
    UVs and tile per face; 0 for a scene without such maps. A single image's edges that the mesh's
    other UDIM tiles read (a row or a column of it each, flowtex.uv_maps.edge_view) are left out."""
    masks = [o.image for o in scene.obstacles if o.kind == "mask"]
    others = [path for path in (scene.wettability, scene.absorbency) if path is not None]
    return (sum(map(_image_texels, masks)) * (STEERING_MAP_TEXEL_BYTES + MASK_GRADIENT_BYTES)
            + sum(map(_image_texels, others)) * STEERING_MAP_TEXEL_BYTES
            + (bool(masks) + len(others)) * int(face_count) * STEERING_MAP_FACE_BYTES)


def _image_texels(path) -> int:
    """Texels of the image at ``path``, or of every file of the UDIM set it names (read from the
    files' headers)."""
    from PIL import Image

    from flowtex.udim import TILE_TOKEN, tile_files

    path = Path(path)
    texels = 0
    for file in tile_files(path).values() if TILE_TOKEN in path.name else [path]:
        with Image.open(file) as image:
            texels += image.width * image.height
    return texels


def residue_blocks(scene: Scene, covered: int) -> int:
    """About how many blocks the normal map's residue slope keeps: squares RESIDUE_BLOCK_LENGTH
    smoothing lengths across, a whole number of texels (at least one), over the covered texels;
    a smoothing length spans SMOOTHING_PER_SPACING sqrt(coverage K / N) of K texels covering
    the surface (N particles at rest on the coverage's share of it)."""
    from flowtex.particles import SMOOTHING_PER_SPACING

    smoothing_texels = SMOOTHING_PER_SPACING * math.sqrt(scene.coverage * covered / max(int(scene.particle_count), 1))
    side = max(1, int(RESIDUE_BLOCK_LENGTH * smoothing_texels))
    return math.ceil(covered / side**2)


def field_resolution(scene: Scene, covered_fraction: float) -> int:
    """The field solver's resolution, an estimate for "auto": the smoothing length is two
    spacings, sqrt(coverage A / N) on a surface of area A, and with the surface's UV charts
    covering ``covered_fraction`` of the UV square a kernel spans about R h sqrt(covered / A)
    texels; R follows for the texels the scene's forces need (``kernel_texels_needed``), capped
    as the solver caps it."""
    if scene.field_resolution != "auto":
        return int(scene.field_resolution)
    from flowtex.solvers.field_grid import AUTO_RESOLUTION_MAX, kernel_texels_needed

    texels = kernel_texels_needed(any(fluid.viscosity > 0.0 for fluid in scene.fluids))
    kernel_uv = 2.0 * math.sqrt(scene.coverage * max(covered_fraction, 1e-6) / int(scene.particle_count))
    return int(min(math.ceil(texels / kernel_uv), AUTO_RESOLUTION_MAX))


def uv_covered_fraction(face_uvs: np.ndarray) -> float:
    """The fraction of [0, 1]^2 the UV triangles cover, at most 1 (overlaps count twice), shape (F, 3, 2)."""
    uv = np.nan_to_num(np.clip(np.asarray(face_uvs, np.float64), 0.0, 1.0))
    area = np.abs(uv_areas(uv)).sum()
    # conservative rasterisation also covers the texels along every island border
    return float(min(1.0, 1.1 * area + 0.02))


def available_memory(device) -> int | None:
    """Bytes free for new allocations on a Warp device; None where it cannot be told.

    CUDA devices report their free memory through Warp. For the host this reads Linux's
    MemAvailable (free memory plus caches it can drop), capped by a cgroup memory limit when
    the process runs in one, and falls back to the free physical pages.
    """
    if getattr(device, "is_cuda", False):
        return int(device.free_memory)
    return host_available_memory()


def host_available_memory() -> int | None:
    """Bytes of host memory available to this process; None where it cannot be told."""
    available = None
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                available = int(line.split()[1]) * 1024
                break
    except (OSError, ValueError, IndexError):
        pass
    if available is None:
        try:
            available = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        except (ValueError, OSError, AttributeError):
            return None
    limit = _cgroup_room()
    return available if limit is None else min(available, limit)


def _cgroup_room() -> int | None:
    """What a cgroup v2 memory limit leaves of it, if this process runs under one."""
    root = Path("/sys/fs/cgroup")
    try:
        limit = (root / "memory.max").read_text().strip()
        if limit == "max":
            return None
        return max(0, int(limit) - int((root / "memory.current").read_text().strip()))
    except (OSError, ValueError):
        return None


def check_memory(scene: Scene, face_count: int, device=None, *, covered_fraction: float = 1.0,
                 tiles: int = 1) -> dict[str, int]:
    """Stops a bake that would not fit in memory, before it allocates anything large.

    Args:
        scene: The scene to bake.
        face_count: Triangles of the mesh.
        device: The Warp device (or its name) the bake runs on; CUDA when present by default.
        covered_fraction: Fraction of the image the UV islands cover (see :func:`uv_covered_fraction`).
        tiles: UDIM tiles, each an image of ``resolution`` squared (one without tiles).

    Returns:
        The estimate, as :func:`estimate_bake_memory` gives it.

    Raises:
        FlowtexError: The texels of all tiles together are more than int32 numbers, or the
            device's or the host's share of the estimate exceeds what it has free,
            naming the largest part and what to lower, e.g. ``resolution 32768 needs about 222 GiB
            for the texel maps (222 GiB in all) but the cpu has 23 GiB free; lower --resolution ...``.
    """
    device = resolve_device(device)
    texels = int(scene.resolution) ** 2 * int(tiles)
    if texels > MAX_TEXELS:
        # the tiles stack into one texel map, numbered in int32 (texels.py): the scene's resolution
        # limit keeps one tile below it, not many
        largest = 2 ** int(math.log2(math.isqrt(MAX_TEXELS // int(tiles))))
        raise FlowtexError(f"resolution {scene.resolution} on {tiles} UDIM tiles is {texels:.3g} texels, more than "
                           f"the {MAX_TEXELS + 1:.3g} one bake can number; lower --resolution to {largest} or "
                           "bake the tiles in groups (a mesh each)")
    estimate = estimate_bake_memory(scene, face_count, covered_fraction=covered_fraction, tiles=tiles)
    if device.is_cpu:
        pools = [(f"the {device.alias}", estimate, host_available_memory())]
    else:
        on_device = {k: v for k, v in estimate.items() if k in DEVICE_BUFFERS}
        on_host = {k: v for k, v in estimate.items() if k not in DEVICE_BUFFERS}
        pools = [(f"{device.alias} ({device.name})", on_device, available_memory(device)),
                 ("the host", on_host, host_available_memory())]
    for place, buffers, free in pools:
        needed = sum(buffers.values())
        if free is None or needed <= free:
            continue
        by_cause: dict[str, int] = {}
        for name, size in buffers.items():
            by_cause[CAUSES[name]] = by_cause.get(CAUSES[name], 0) + size
        cause = max(by_cause, key=by_cause.get)
        subject = {
            "particles": f"{scene.particle_count} particles need",
            "texels": f"resolution {scene.resolution}{f' on {tiles} UDIM tiles' if tiles > 1 else ''} needs",
            "field": f"field resolution {field_resolution(scene, covered_fraction)} needs",
            "mesh": f"{face_count} faces need",
            "maps": "the steering maps need",
        }[cause]
        what, remedy = REMEDY[cause]
        raise FlowtexError(
            f"{subject} about {_gib(by_cause[cause])} for {what} ({_gib(needed)} in all) but {place} has "
            f"{_gib(free)} free; {remedy}"
        )
    return estimate


def resolve_device(device=None):
    """The Warp device a bake runs on: ``device`` itself, the one it names, or CUDA when present.

    Raises:
        FlowtexError: ``device`` names no device of this machine (``--device gpu``, or ``cuda`` where
            there is no CUDA driver), listing those there are.
    """
    import warp as wp

    if device is not None and not isinstance(device, str):
        return device
    wp.init()
    if device is None:
        device = "cuda" if wp.is_cuda_available() else "cpu"
    names = ", ".join(d.alias for d in wp.get_devices())
    if device.startswith("cuda") and not wp.is_cuda_available():
        # asked for a CUDA device anyway, Warp's native code prints driver errors of its own
        raise FlowtexError(f"device '{device}': this machine has no CUDA GPU or driver, only {names}; "
                           "pass --device cpu") from None
    try:
        return wp.get_device(device)
    except (ValueError, RuntimeError):
        raise FlowtexError(
            f"unknown device '{device}'; this machine has {names}; pass one of them to --device"
        ) from None


def _gib(size: int) -> str:
    gib = size / 2**30
    return f"{gib:.0f} GiB" if gib >= 10 else (f"{gib:.1f} GiB" if gib >= 0.1 else f"{size / 2**20:.0f} MiB")
