"""The memory budget's bytes per particle are the solvers' own: the arrays each solver allocates,
summed, grow by exactly what flowtex/budget.py counts per particle."""

from dataclasses import replace

import numpy as np
import pytest
import warp as wp

from flowtex import budget
from flowtex.errors import FlowtexError
from flowtex.particles import seed_particles
from flowtex.primitives import plane, uv_sphere
from flowtex.scene import Fluid, Scene
from flowtex.solvers.cells import SortedCells
from flowtex.solvers.field import SolverField
from flowtex.solvers.field_grid import AUTO_KERNEL_TEXELS, AUTO_VISCOUS_KERNEL_TEXELS
from flowtex.solvers.neighbor import SolverNeighbor
from flowtex.surface import Surface
from flowtex.walls import Walls


def _array_bytes(solver) -> int:
    """nbytes of every distinct wp.array the solver holds: its attributes, the fields of its Warp
    structs and of its sorted cells (views counted once). The surface's, the particles' and the
    walls' samples are not the solver's, and do not grow with the particle count."""
    arrays: dict[int, int] = {}

    def collect(value):
        if isinstance(value, wp.array):
            # a view shares its base's memory: the largest array at each address counts
            key = value.ptr if value.ptr else id(value)
            arrays[key] = max(arrays.get(key, 0), value.size * wp.types.type_size_in_bytes(value.dtype))
        elif hasattr(value, "_cls"):  # a Warp struct
            for name in value._cls.__annotations__:
                collect(getattr(value, name))
        elif isinstance(value, SortedCells):
            for item in vars(value).values():
                collect(item)

    for value in ([solver] if isinstance(solver, wp.array) else list(solver) if isinstance(solver, tuple)
                  else vars(solver).values()):
        collect(value)
    return sum(arrays.values())


def _bytes_per_particle(make_solver, surface: Surface, scene: Scene, counts=(300, 600)) -> float:
    """How the solver's arrays grow per particle, from two particle counts (above the field
    solver's CHECK_SAMPLE, so its density check's sample is the same size in both)."""
    sizes = []
    for count in counts:
        particles, _ = seed_particles(surface, Scene(**{**scene.__dict__, "particle_count": count}))
        sizes.append((particles.particle_count, _array_bytes(make_solver(particles))))
    (n1, b1), (n2, b2) = sizes
    return (b2 - b1) / (n2 - n1)


@pytest.fixture(scope="module")
def sphere():
    return Surface.from_mesh(uv_sphere(), device="cpu")


def test_neighbor_solver_lists_allocate_what_the_budget_counts(sphere):
    scene = Scene(fluids=[Fluid(viscosity=0.001)])
    per_particle = _bytes_per_particle(lambda p: SolverNeighbor(sphere, p, search="lists"), sphere, scene)
    assert per_particle == budget.NEIGHBOR_LIST_BYTES
    assert budget.NEIGHBOR_SOLVER_BYTES == budget.NEIGHBOR_LIST_BYTES + budget.HASH_GRID_POINT_BYTES


def test_neighbor_solver_cells_allocate_no_more_than_the_lists(sphere):
    scene = Scene(fluids=[Fluid(viscosity=0.001)])
    solver = lambda p: SolverNeighbor(sphere, p, search="cells")
    per_particle = _bytes_per_particle(solver, sphere, scene)
    # the slot table: about SLOTS_PER_PARTICLE slots per particle, rounded per axis
    table = _bytes_per_particle(lambda p: solver(p).sorted_cells.arrays.slot_start, sphere, scene) * 2
    assert per_particle - table == pytest.approx(20 + 8 + 16 + 40)
    assert per_particle <= budget.NEIGHBOR_SOLVER_BYTES


def test_walls_add_what_the_budget_counts():
    surface = Surface.from_mesh(plane(1.0, 8), device="cpu")
    scene = Scene(fluids=[Fluid(viscosity=0.001)], wall="no_slip")

    def solver(particles):
        walls = Walls.build(surface, particles, scene.obstacles, None, scene.wall)
        return SolverNeighbor(surface, particles, search="lists", walls=walls)

    per_particle = _bytes_per_particle(solver, surface, scene)
    assert per_particle == budget.NEIGHBOR_LIST_BYTES + budget.WALL_SOLVER_BYTES


def test_field_solver_allocates_what_the_budget_counts(sphere):
    # the UV sphere has a seam, so the splat list keeps room for folds; a fixed resolution keeps
    # the fields (per texel, not per particle) the same at both counts
    scene = Scene(fluids=[Fluid(viscosity=0.001)])
    per_particle = _bytes_per_particle(lambda p: SolverField(sphere, p, resolution=128), sphere, scene)
    assert per_particle == budget.FIELD_SOLVER_BYTES


def test_estimate_counts_walls_only_when_the_scene_has_them():
    plain = budget.estimate_bake_memory(Scene(particle_count=1000, wall="none"), 100)["solver_scratch"]
    walled = budget.estimate_bake_memory(Scene(particle_count=1000), 100)["solver_scratch"]  # slip by default
    assert walled - plain == 1000 * budget.WALL_SOLVER_BYTES


def test_auto_field_resolution_estimate_grows_for_a_viscous_scene_as_the_solver_does():
    # the kernel texels follow kernel_texels_needed: the estimate's side grows by their ratio
    # (within the ceiling of a texel); both stay below AUTO_RESOLUTION_MAX here
    inviscid = budget.field_resolution(Scene(solver="field", particle_count=3000), 0.5)
    viscous = budget.field_resolution(Scene(solver="field", particle_count=3000, fluids=[Fluid(viscosity=0.001)]), 0.5)
    assert viscous / inviscid == pytest.approx(AUTO_VISCOUS_KERNEL_TEXELS / AUTO_KERNEL_TEXELS, rel=0.01)


def test_film_allocates_what_the_budget_counts_on_every_tile(tmp_path):
    # a plane on tiles 1001 and 1002: the film keeps a grid a tile, and the baker's view of it a
    # covered texel
    from flowtex.baker import Baker
    from flowtex.mesh_io import load_mesh
    from flowtex.simulation import Simulation
    from flowtex.texels import build_bake_texel_map
    from test_udim import write_tiled_plane

    mesh = load_mesh(write_tiled_plane(tmp_path / "tiles.obj", offsets=[(0, 0), (1, 0)]))
    scene = Scene(resolution=32, particle_count=200, fluids=[Fluid(deposit_rate=1e-4)])
    surface = Surface.from_mesh(mesh, device="cpu")
    particles, state = seed_particles(surface, scene)
    simulation = Simulation(surface, particles, state, scene)
    baker = Baker(surface, particles, build_bake_texel_map(mesh, scene.resolution, device="cpu"), scene, mesh)
    estimate = budget.estimate_bake_memory(scene, len(mesh.faces), covered_fraction=baker.texel_count / (2 * 32**2),
                                           tiles=2)
    film_bytes = _array_bytes(simulation.state.texel_film)
    assert film_bytes == 2 * 32**2 * budget.FILM_TEXEL_BYTES == estimate["film_host"]
    # beside each fluid's parcel volume, a float64
    assert film_bytes + _array_bytes(baker.film) - 8 * len(scene.fluids) == estimate["film_texels"]
    assert "film_texels" not in budget.estimate_bake_memory(Scene(resolution=32), len(mesh.faces))
    # a normal map adds the residue's slope: a share a texel, and its blocks'
    normal = replace(scene, maps=("color", "normal"))
    slope = Baker(surface, particles, build_bake_texel_map(mesh, scene.resolution, device="cpu"), normal, mesh)
    blocks = len(slope.residue_blocks[1])
    assert _array_bytes(slope.residue_blocks) == (budget.FILM_SLOPE_TEXEL_BYTES * slope.texel_count
                                                   + budget.FILM_SLOPE_BLOCK_BYTES * blocks)
    counted = budget.estimate_bake_memory(normal, len(mesh.faces), covered_fraction=slope.texel_count / (2 * 32**2),
                                          tiles=2)["film_texels"] - estimate["film_texels"]
    assert counted == (budget.FILM_SLOPE_TEXEL_BYTES * slope.texel_count
                       + budget.FILM_SLOPE_BLOCK_BYTES * budget.residue_blocks(normal, slope.texel_count))


@pytest.mark.parametrize("count, resolution", [(200, 32), (300, 1024), (80, 1024)])
def test_residue_blocks_estimate_is_the_bakers_count_within_a_fifth(count, resolution):
    # blocks of one texel, of 5 x 5 and of 9 x 9 (measured): the estimate takes the
    # smoothing length from the count and the coverage; the baker from the particles placed
    from flowtex.baker import Baker
    from flowtex.texels import build_bake_texel_map

    mesh = plane(1.0, 8)
    scene = Scene(resolution=resolution, particle_count=count, maps=("normal",), fluids=[Fluid(deposit_rate=1e-4)])
    surface = Surface.from_mesh(mesh, device="cpu")
    particles, _ = seed_particles(surface, scene, poisson=False)
    baker = Baker(surface, particles, build_bake_texel_map(mesh, resolution, device="cpu"), scene, mesh)
    actual = len(baker.residue_blocks[1])
    assert budget.residue_blocks(scene, baker.texel_count) == pytest.approx(actual, rel=0.2)


@pytest.mark.parametrize("fluids", [1, 2])
def test_the_trail_allocates_what_the_budget_counts(fluids):
    # the trail, the steady particles' fraction, the slices swept at once (16 here; the slice
    # being taken in is kept in the first's place), the flags of the texels run over, and
    # wetness's state
    from flowtex.baker import Baker
    from flowtex.texels import build_bake_texel_map

    mesh = plane(1.0, 8)
    scene = Scene(resolution=64, particle_count=200, maps=("wetness",),
                  fluids=[Fluid(name=f"paint{f}") for f in range(fluids)])
    surface = Surface.from_mesh(mesh, device="cpu")
    particles, _ = seed_particles(surface, scene, poisson=False)
    baker = Baker(surface, particles, build_bake_texel_map(mesh, scene.resolution, device="cpu"), scene, mesh)
    names = ("texel_trail", "texel_steady", "texel_steady_fluid", "texel_slices", "texel_ran_over", "wetness")
    held = sum(getattr(baker, name).capacity for name in names if getattr(baker, name).shape[0] == baker.texel_count)
    covered_fraction = baker.texel_count / 64**2
    counted = (budget.estimate_bake_memory(scene, len(mesh.faces), covered_fraction=covered_fraction)["baker_texels"]
               - budget.estimate_bake_memory(replace(scene, maps=("mask",)), len(mesh.faces),
                                             covered_fraction=covered_fraction)["baker_texels"])
    assert baker.slices_at_once == 16 and held == counted
    # at 8192 x 8192 the slices are swept one at a time, as many as fit in the buffer's bytes at 1024
    assert budget.trail_slices_at_once(8192**2 // 2, 2) == 1
    assert budget.trail_slices_at_once(1024**2 // 2, 2) == 16


def test_the_steering_maps_allocate_what_the_budget_counts_for_every_tile_of_a_set(tmp_path):
    # a plane on tiles 1001 and 1002; sets with a file a tile, of different sizes, and a tile 1003
    # file the plane does not use (counted: the estimate does not know the mesh's tiles)
    from PIL import Image

    from flowtex.adhesion import wettability_map
    from flowtex.film import Film
    from flowtex.mesh_io import load_mesh
    from flowtex.obstacles import Obstacles
    from flowtex.scene import Obstacle
    from test_udim import write_tiled_plane

    sizes = {1001: (8, 8), 1002: (4, 16)}
    for stem in ("tape", "wax", "porous"):
        for tile, size in sizes.items():
            Image.new("L", size[::-1], 100).save(tmp_path / f"{stem}.{tile}.png")  # below 0.5: no solid
    mesh = load_mesh(write_tiled_plane(tmp_path / "tiles.obj", offsets=[(0, 0), (1, 0)]))
    surface = Surface.from_mesh(mesh, device="cpu")
    scene = Scene(fluids=[Fluid(adhesion=4.0)], obstacles=[Obstacle(kind="mask", image=tmp_path / "tape.<UDIM>.png")],
                  wettability=tmp_path / "wax.<UDIM>.png", absorbency=tmp_path / "porous.<UDIM>.png", resolution=32,
                  particle_count=100)
    particles, _ = seed_particles(surface, scene)
    obstacles = Obstacles.build(surface, scene.obstacles).data
    allocated = (_array_bytes((obstacles.mask, obstacles.mask_gradient)) + _array_bytes((wettability_map(surface, scene)[0],))
                 + _array_bytes((Film(surface, particles, scene).arrays.absorbency,)))
    # per map: the tiles' starts and sizes, 12 bytes a tile, are too small to count
    tile_tables = 3 * 12 * len(sizes)
    assert allocated - tile_tables == budget.estimate_bake_memory(scene, len(mesh.faces), tiles=2)["steering_maps"]
    Image.new("L", (32, 32), 0).save(tmp_path / "porous.1003.png")
    grown = budget.estimate_bake_memory(scene, len(mesh.faces), tiles=2)["steering_maps"] - (allocated - tile_tables)
    assert grown == 32 * 32 * budget.STEERING_MAP_TEXEL_BYTES
    assert "steering_maps" not in budget.estimate_bake_memory(Scene(), len(mesh.faces))


def test_steering_maps_too_large_for_the_host_name_their_images(tmp_path, monkeypatch):
    from PIL import Image

    for tile in (1001, 1002):
        Image.new("L", (2048, 2048), 255).save(tmp_path / f"wax.{tile}.png")
    scene = Scene(fluids=[Fluid(adhesion=4.0)], wettability=tmp_path / "wax.<UDIM>.png", resolution=32,
                  particle_count=100)
    estimate = budget.estimate_bake_memory(scene, 100, tiles=2)
    assert estimate["steering_maps"] == 2 * 2048**2 * budget.STEERING_MAP_TEXEL_BYTES + 100 * budget.STEERING_MAP_FACE_BYTES
    monkeypatch.setattr(budget, "host_available_memory", lambda: sum(estimate.values()) - 1)
    with pytest.raises(FlowtexError, match=r"^the steering maps need about 32 MiB for the obstacle, wettability and "
                                           r"absorbency images \(.* in all\) but the cpu has .* free; give those maps "
                                           r"smaller images$"):
        budget.check_memory(scene, 100, "cpu", tiles=2)
