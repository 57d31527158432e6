"""A film left behind, soaking in and drying (issue 17, parts 3 and 4): the exact volume balance,
the run length a parcel's volume sets, drying that stops motion, absorption where the map is
porous, the stain that shows the residue, and scenes without a film building nothing."""

import dataclasses
import math

import numpy as np
import pytest
from PIL import Image

from flowtex import budget
from flowtex.baker import Baker
from flowtex.images import linear_to_srgb8, srgb_to_linear
from flowtex.film import SETTLED, parcel_areas, parcel_volumes, wet_albedo
from flowtex.particles import particles_at, seed_particles
from flowtex.primitives import plane
from flowtex.report import measurements
from flowtex.scene import Fluid, Scene, Source
from flowtex.simulation import Simulation
from flowtex.surface import Surface
from flowtex.texels import build_bake_texel_map

TOP_BAND = Source(kind="uv_rect", rect=(0.3, 0.7, 0.7, 0.9))


def simulate(scene: Scene, frames: int, mesh=None):
    mesh = mesh if mesh is not None else plane(size=1.0, divisions=8)
    surface = Surface.from_mesh(mesh, device="cpu")
    particles, state = seed_particles(surface, scene)
    simulation = Simulation(surface, particles, state, scene)
    for frame in range(2, frames + 2):
        simulation.advance_frame(frame)
    return simulation, particles, mesh


def half_white(tmp_path, size: int = 64):
    """An absorbency map porous (white) on the right half of UV, sealed (black) on the left."""
    image = np.zeros((size, size), dtype=np.uint8)
    image[:, size // 2:] = 255
    path = tmp_path / "absorbency.png"
    Image.fromarray(image).save(path)
    return path


def test_volume_balance_is_exact_with_deposit_drying_and_absorbency(tmp_path):
    """residue + absorbed + moving + in flight + lost = poured, to float64 round-off, while the
    fluid runs (frame 8), and once it has dried (frame 14, past drying_time 0.5 s)."""
    scene = Scene(fluids=[Fluid(name="paint", deposit_rate=2e-5, drying_time=0.5, source=TOP_BAND)],
                  particle_count=150, fps=24.0, resolution=64, absorbency=half_white(tmp_path),
                  absorption_rate=2e-4)
    simulation, particles, _ = simulate(scene, frames=7)
    running = simulation.film.volume_balance(simulation.state)
    assert running["residue_m3"] > 0.0 and running["absorbed_m3"] > 0.0 and running["moving_m3"] > 0.0
    assert running["relative_error"] < 1e-12
    for frame in range(9, 16):
        simulation.advance_frame(frame)
    dried = measurements(simulation, _NoBaker())["errors"]["volume_balance"]
    assert dried["moving_m3"] == 0.0 and dried["settled_particles"] == particles.particle_count
    assert dried["relative_error"] < 1e-12
    assert dried["poured_m3"] == pytest.approx(float(parcel_volumes(particles, scene)[0]) * particles.particle_count)


def lone_parcel(deposit_rate: float):
    """One particle near the top of an upright plane (gravity runs down it), laying a film."""
    scene = Scene(fluids=[Fluid(name="paint", deposit_rate=deposit_rate)], particle_count=1, fps=24.0, resolution=256)
    mesh = plane(size=1.0, divisions=8)
    surface = Surface.from_mesh(mesh, device="cpu")
    face = np.array([int(np.argmax(surface.host_points[surface.host_faces].mean(axis=1)[:, 1]))])
    particles, state = particles_at(surface, scene, face, np.array([[1 / 3, 1 / 3, 1 / 3]]), np.array([0]), 0.02)
    return Simulation(surface, particles, state, scene), particles, scene


def test_a_lone_parcel_thins_as_it_runs_and_stops_after_the_run_length_its_volume_sets():
    """Run length L = V / (t w), w = 2 sqrt(A / pi): the parcel's volume falls by t w per metre
    run, and it settles (and stays) where the volume is spent, part of the way through its last
    step. The path is straight down the plane, so the distance from the start is the path
    length; the tolerance 1e-5 covers float32 positions and path pieces summed over the ~170
    steps of the run (measured: 2e-8). The volume after a frame follows t w per metre run."""
    simulation, particles, scene = lone_parcel(deposit_rate=1e-4)
    area = parcel_areas(particles)[0]
    volume = parcel_volumes(particles, scene)[0]
    width = 2.0 * math.sqrt(area / math.pi)
    run_length = volume / (1e-4 * width)
    mpu = particles.meters_per_simulation_unit
    assert 0.05 < run_length / mpu < 0.6  # it stops on the plane
    start = simulation.state.particle_x.numpy()[0].astype(np.float64)
    simulation.advance_frame(2)
    thinned = simulation.state.particle_volume.numpy()[0]
    travelled = np.linalg.norm(simulation.state.particle_x.numpy()[0] - start) * mpu
    assert 0.0 < travelled < run_length
    assert thinned == pytest.approx(volume - 1e-4 * width * travelled, rel=1e-3)
    for frame in range(3, 40):
        simulation.advance_frame(frame)
        if simulation.state.particle_airborne.numpy()[0] == SETTLED:
            break
    assert simulation.state.particle_airborne.numpy()[0] == SETTLED
    stop = simulation.state.particle_x.numpy()[0].copy()
    assert np.linalg.norm(stop - start) * mpu == pytest.approx(run_length, rel=1e-5)
    simulation.advance_frame(frame + 1)
    np.testing.assert_array_equal(simulation.state.particle_x.numpy()[0], stop)


def test_a_drip_of_more_volume_runs_farther():
    """Parcels following over the film another laid only top it up: a drip of twice the
    volume (twice the width) runs farther than the smaller one: L = V / (t W) doubles (measured
    1.82 times, docs/ACCURACY.md), where parcels each laying their own film would all stop
    after a lone parcel's run length, whatever the drip's size."""
    lengths = []
    for count, radius in ((40, 0.05), (160, 0.1)):
        scene = Scene(fluids=[Fluid(name="paint", deposit_rate=1e-4,
                                    source=Source(kind="sphere", center=(0.0, 0.35, 0.0), radius=radius))],
                      particle_count=count, fps=24.0, resolution=256)
        simulation, particles, _ = simulate(scene, frames=30)
        x = simulation.state.particle_x.numpy()
        lengths.append(0.35 / simulation.surface.stats.length_unit - x[:, 1].min())
    assert lengths[1] > 1.5 * lengths[0]


def test_a_dried_parcel_stops_moving_and_its_volume_becomes_residue():
    scene = Scene(fluids=[Fluid(name="paint", drying_time=0.25, source=TOP_BAND)], particle_count=80, fps=24.0,
                  resolution=64)
    simulation, particles, _ = simulate(scene, frames=4)
    assert np.all(simulation.state.particle_airborne.numpy() == 0)
    for frame in range(6, 9):
        simulation.advance_frame(frame)
    state = simulation.state
    assert np.all(state.particle_airborne.numpy() == SETTLED)
    assert np.all(state.particle_v.numpy() == 0.0)
    x = state.particle_x.numpy().copy()
    simulation.advance_frame(9)
    np.testing.assert_array_equal(simulation.state.particle_x.numpy(), x)
    balance = simulation.film.volume_balance(simulation.state)
    assert balance["residue_m3"] == pytest.approx(balance["poured_m3"], rel=1e-12)


def test_volume_soaks_in_where_the_absorbency_map_is_white_and_not_where_it_is_black(tmp_path):
    scene = Scene(fluids=[Fluid(name="paint", source=TOP_BAND)], particle_count=120, fps=24.0, resolution=64,
                  absorbency=half_white(tmp_path), absorption_rate=1e-4)
    simulation, _, _ = simulate(scene, frames=3)
    absorbed = simulation.state.texel_film.numpy()[:, 1].reshape(64, 64)
    assert absorbed[:, 32:].sum() > 0.0
    assert absorbed[:, :31].sum() == 0.0  # a stamp reaches one texel past the line at most
    balance = simulation.film.volume_balance(simulation.state)
    assert balance["absorbed_m3"] == pytest.approx(absorbed.sum(), rel=1e-12)
    assert balance["relative_error"] < 1e-12


def settled_plane(residue_per_texel, fluid_per_texel=None, colors=((0.8, 0.5, 0.3),), size=32,
                  maps=("stain", "wetness", "thickness")):
    """A plane whose particles have all settled, with a residue (and the fluid that left it, one
    fluid of each colour) set per texel of a ``size`` x ``size`` map, and a baker over it:
    (baker, state, scene, mesh)."""
    fluids = [Fluid(name=f"paint{k}", color=color, deposit_rate=1e-5, drying_time=1.0, source=TOP_BAND)
              for k, color in enumerate(colors)]
    scene = Scene(fluids=fluids, particle_count=40, fps=24.0, resolution=size, maps=maps)
    mesh = plane(size=1.0, divisions=8)
    surface = Surface.from_mesh(mesh, device="cpu")
    particles, state = seed_particles(surface, scene)
    simulation = Simulation(surface, particles, state, scene)
    state = simulation.state
    state.particle_airborne.fill_(int(SETTLED))
    state.particle_volume.zero_()
    texels = state.texel_film.numpy()
    texels[:, 0] = residue_per_texel(np.arange(size * size) % size)
    if fluid_per_texel is not None:
        texels[:, 4] = fluid_per_texel(np.arange(size * size) % size)
    state.texel_film.assign(texels)
    baker = Baker(surface, particles, build_bake_texel_map(mesh, size, device="cpu"), scene, mesh)
    return baker, state, scene, mesh


def running_plane(scene: Scene):
    """``scene`` poured on a plane, with a baker at the scene's resolution that has baked the
    first frame: (simulation, baker)."""
    simulation, particles, mesh = simulate(scene, 0)
    texel_map = build_bake_texel_map(mesh, scene.resolution, device="cpu")
    baker = Baker(simulation.surface, particles, texel_map, scene, mesh)
    baker.bake(simulation.state)
    return simulation, baker


def settled_bake(residue_per_texel, fluid_per_texel=None, colors=((0.8, 0.5, 0.3),)):
    """The images of :func:`settled_plane` at 32 x 32, and its baker."""
    baker, state, _, _ = settled_plane(residue_per_texel, fluid_per_texel, colors)
    return baker.bake(state), baker


def test_the_stain_grows_with_the_residue_and_the_thickness_map_shows_it():
    """A residue rising along U: the stain's alpha rises with it, is 0 where there is none, and
    the thickness map is the residue's volume over the texel's area (the fluid has settled)."""
    residue = lambda column: 1e-9 * column  # m^3 per texel
    images, baker = settled_bake(residue)
    alpha = images["stain"][16, :, 3].astype(int)
    assert alpha[0] == 0 and alpha[-1] > 0
    assert np.all(np.diff(alpha[1:-1]) >= 0) and alpha[-2] > alpha[1]
    texel_area = baker.surface.host_face_area.sum() / (32 * 32) * baker.particles.meters_per_simulation_unit**2
    np.testing.assert_allclose(images["thickness"][16, 1:-1], residue(np.arange(1, 31)) / texel_area, rtol=1e-5)


def test_the_normal_map_tilts_by_the_slope_of_a_residue_ramp():
    """A residue rising steadily along U (the plane's +x), the fluid settled: the thickness map is
    a ramp t = c x, and the normal map leans by its slope everywhere a footprint away from the
    plane's edges, n = normalize(-c, 0, 1) (the residue smoothed over a particle's footprint
    before its gradient is taken, as SPH takes the fluid's); it was flat, the residue unseen."""
    baker, state, scene, mesh = settled_plane(lambda column: 2e-8 * column, size=64, maps=("thickness", "normal"))
    images = baker.bake(state)
    thickness = images["thickness"].astype(np.float64)
    texel_m = baker.particles.meters_per_simulation_unit * baker.surface.stats.diagonal / math.sqrt(2) / 64
    ramp = np.diff(thickness[32, 8:-8]) / texel_m
    assert np.ptp(ramp) < 1e-3 * ramp.mean()
    normal = images["normal"].astype(np.float64) * 2.0 - 1.0
    reach = int(math.ceil(baker.radius / (baker.surface.stats.diagonal / math.sqrt(2)) * 64)) + 1
    inner = normal[reach:-reach, reach:-reach]
    slope_x, slope_y = -inner[..., 0] / inner[..., 2], -inner[..., 1] / inner[..., 2]
    assert ramp.mean() > 0.01, "steep enough to test"
    np.testing.assert_allclose(slope_x, ramp.mean(), rtol=0.01)
    np.testing.assert_allclose(slope_y, 0.0, atol=0.01 * ramp.mean())
    # the slope is kept from frame to frame and only the blocks whose residue changed are laid
    # again: after a change to a third of the texels it is the slope a fresh bake finds
    texels = state.texel_film.numpy()
    texels[: len(texels) // 3, 0] *= 1.5
    state.texel_film.assign(texels)
    kept = baker.bake(state)["normal"].copy()
    fresh = Baker(baker.surface, baker.particles, baker.texel_map, scene, mesh)
    np.testing.assert_allclose(kept, fresh.bake(state)["normal"], atol=1e-5)


def test_the_residue_slope_in_blocks_tilts_the_normals_as_one_texel_blocks_do(monkeypatch):
    """A residue in waves along U 24 texels long (1.4 smoothing lengths of 17 texels, 192 x 192):
    the normal map from the blocks RESIDUE_BLOCK_LENGTH h wide (2 texels) tilts within 2% of the
    tilt's rms of the map from one-texel blocks (measured 0.9%; 4-texel blocks, h/4, give 4.3%)."""
    residue = lambda column: 2e-8 * (1.0 + np.sin(2.0 * np.pi * column / 24.0))

    def normals(block_length):
        monkeypatch.setattr("flowtex.baker.RESIDUE_BLOCK_LENGTH", block_length)
        baker, state, _, _ = settled_plane(residue, size=192, maps=("thickness", "normal"))
        normal = baker.bake(state)["normal"].astype(np.float64) * 2.0 - 1.0
        texel = np.median(np.sqrt(baker.texel_area))
        return normal / np.linalg.norm(normal, axis=-1, keepdims=True), baker.radius / texel

    blocks, radius = normals(budget.RESIDUE_BLOCK_LENGTH)
    texels, _ = normals(1e-6)
    assert int(budget.RESIDUE_BLOCK_LENGTH * radius) >= 2, "the blocks must span several texels to test them"
    inner = (slice(int(radius) + 2, -int(radius) - 2),) * 2
    error = np.degrees(np.arccos(np.clip((blocks * texels).sum(-1), -1.0, 1.0)))[inner]
    tilt = np.degrees(np.arccos(np.clip(texels[..., 2], -1.0, 1.0)))[inner]
    assert np.sqrt(np.mean(tilt**2)) > 1.0, "waves steep enough to test"
    assert np.sqrt(np.mean(error**2)) < 0.02 * np.sqrt(np.mean(tilt**2))


def test_residue_where_no_trail_was_recorded_has_the_colour_of_the_fluid_that_left_it():
    """The rim of the square a parcel lays its film over lies past its path's coverage: the
    stain there is the depositing fluid's dye, not the first fluid's (blue drips had red rims)."""
    red, blue = (0.8, 0.1, 0.1), (0.1, 0.2, 0.9)
    images, _ = settled_bake(lambda column: np.full(column.shape, 1e-8), lambda column: (column >= 16).astype(float),
                             colors=(red, blue))
    stain = images["stain"][16]
    for columns, color in ((slice(2, 14), red), (slice(18, 30), blue)):
        dye8 = linear_to_srgb8(srgb_to_linear(np.asarray(color, dtype=np.float32)))
        np.testing.assert_array_equal(stain[columns, :3], np.broadcast_to(dye8, (12, 3)))
    assert np.all(stain[2:30, 3] > 0)


def test_wet_residue_is_darker_and_wet_until_the_fluid_dries():
    """Residue laid while the paint runs is wet (the wetness map high under it, the stain
    darkened by Lekner & Dorf's A (1 - r_e)(1 - r_i) / (1 - r_i A)) until drying_time; then the
    stain is the dry colour and, once no fluid passes, no longer wet."""
    scene = Scene(fluids=[Fluid(name="paint", color=(0.8, 0.5, 0.3), deposit_rate=3e-5, drying_time=0.3,
                                source=TOP_BAND)],
                  particle_count=120, fps=12.0, resolution=64, maps=("stain", "wetness"))
    simulation, baker = running_plane(scene)
    simulation.advance_frame(2)
    wet = {k: v.copy() for k, v in baker.bake(simulation.state).items()}
    simulation.advance_frame(3)
    simulation.advance_frame(4)  # 0.25 s: still wet
    simulation.advance_frame(5)  # 0.33 s: dried
    dry = baker.bake(simulation.state)
    stained = (wet["stain"][..., 3] > 128) & (dry["stain"][..., 3] > 128)
    assert stained.sum() > 20
    assert np.all(wet["wetness"][stained] > 128)
    wet_rgb = wet["stain"][stained][:, :3].astype(float).mean(axis=0)
    dry_rgb = dry["stain"][stained][:, :3].astype(float).mean(axis=0)
    assert np.all(wet_rgb < dry_rgb - 10)
    # a frame later no fluid passes: the dry stain stays, its wetness is gone
    simulation.advance_frame(6)
    later = baker.bake(simulation.state)
    assert np.all(later["wetness"][stained] == 0)
    np.testing.assert_array_equal(later["stain"][stained], dry["stain"][stained])
    assert wet_albedo(0.5) == pytest.approx(0.5 * 0.6456, rel=1e-3)


def test_fluid_that_soaked_in_stains_deeper_than_the_same_volume_of_residue_on_top():
    """The same volume per texel lies as dry residue on the left half and soaked into the
    surface on the right: the stain is as opaque on both (the same pigment), but the porous
    half keeps the fluid in its pores, so its colour is the dye darkened by Lekner & Dorf's
    wet albedo as far as the soaked fluid's opacity 1 - exp(-absorbed / hiding); the residue's
    is the dry dye. Both halves were the dry dye, so the porous pattern did not show."""
    color = (0.2, 0.45, 0.75)
    volume = 1e-8  # m^3 per texel: about two hiding depths
    baker, state, _, _ = settled_plane(lambda column: np.where(column < 16, volume, 0.0), colors=(color,))
    texels = state.texel_film.numpy()
    texels[:, 1] = np.where(np.arange(32 * 32) % 32 >= 16, volume, 0.0)
    state.texel_film.assign(texels)
    stain = baker.bake(state)["stain"][4:28]
    residue, soaked = stain[:, 2:14], stain[:, 18:30]
    np.testing.assert_array_equal(soaked[..., 3], residue[..., 3])
    assert residue[..., 3].min() > 128
    dye = srgb_to_linear(np.asarray(color, dtype=np.float32))
    np.testing.assert_array_equal(residue[..., :3], np.broadcast_to(linear_to_srgb8(dye), residue[..., :3].shape))
    texel_area = baker.surface.host_face_area.sum() / (32 * 32) * baker.particles.meters_per_simulation_unit**2
    share = 1.0 - math.exp(-volume / texel_area / baker.film.hiding)
    deep = dye + share * (np.array([wet_albedo(float(c)) for c in dye]) - dye)
    np.testing.assert_allclose(soaked[..., :3].astype(int) - linear_to_srgb8(deep).astype(int), 0, atol=1)
    assert np.all(soaked[..., :3].astype(int) < residue[..., :3].astype(int) - 10)


def test_paint_running_over_a_half_porous_plane_stains_the_porous_half_deeper(tmp_path):
    """Paint poured across the line between a sealed (left) and a porous (right) half of UV runs
    down both, soaking in on the right at 1e-3 m/s (a 1 mm film in 1 s, so a parcel loses up to
    30% before it dries at 0.3 s): after drying the right half holds the absorbed volume and its
    stain is darker than the left's, which is the dry dye; before, both showed the dye alike."""
    color = (0.8, 0.5, 0.3)
    scene = Scene(fluids=[Fluid(name="paint", color=color, deposit_rate=3e-5, drying_time=0.3, source=TOP_BAND)],
                  particle_count=120, fps=12.0, resolution=64, maps=("stain",), absorbency=half_white(tmp_path),
                  absorption_rate=1e-3)
    simulation, baker = running_plane(scene)
    for frame in range(2, 6):  # to 0.33 s: dried
        simulation.advance_frame(frame)
    stain = baker.bake(simulation.state)["stain"]
    absorbed = simulation.state.texel_film.numpy()[:, 1].reshape(64, 64)
    assert absorbed[:, 32:].sum() > 20 * absorbed[:, :32].sum()  # a stamp reaches a texel past the line
    stained = stain[..., 3] > 128
    sealed, porous = stained.copy(), stained.copy()
    sealed[:, 30:], porous[:, :34] = False, False
    assert sealed.sum() > 100 and porous.sum() > 100
    dye8 = linear_to_srgb8(srgb_to_linear(np.asarray(color, dtype=np.float32)))
    np.testing.assert_array_equal(stain[sealed][:, :3], np.broadcast_to(dye8, (sealed.sum(), 3)))
    assert np.all(stain[porous][:, :3].mean(axis=0) < dye8 - 10)


def test_the_colour_map_shows_the_wet_film_a_running_paint_leaves_without_holes():
    """A parcel thins as it lays its film, so the fluid's own fraction falls below the coverage's
    start where its film lies: counted alone it left the colour map in holes and specks mid-run
    (64% of the stained area under half the stain's alpha here) where the stain was continuous.
    The wet residue is paint on the surface as the fluid is: while it is wet and nothing soaks
    in, the colour map's alpha is the stain's, texel for texel, and so is the composite's."""
    scene = Scene(fluids=[Fluid(name="paint", color=(0.8, 0.5, 0.3), deposit_rate=3e-5, drying_time=10.0,
                                source=TOP_BAND)],
                  particle_count=150, fps=24.0, resolution=64, maps=("color", "stain", "composite"))
    simulation, baker = running_plane(scene)
    for frame in range(2, 12):
        simulation.advance_frame(frame)
        images = baker.bake(simulation.state)
    color_alpha, stain_alpha = images["color"][..., 3], images["stain"][..., 3]
    stained = stain_alpha > 128
    assert stained.sum() > 100 and simulation.film.volume_balance(simulation.state)["residue_m3"] > 0.0
    np.testing.assert_array_equal(color_alpha, stain_alpha)
    # the composite lays the paint over the (white) base by the same alpha
    base = np.float32(1.0)
    paint = srgb_to_linear(np.float32(0.8))
    alpha = color_alpha[stained].astype(np.float32) / 255
    red = srgb_to_linear(images["composite"][stained][:, 0].astype(np.float32) / 255)
    np.testing.assert_allclose(red, paint * alpha + base * (1 - alpha), atol=0.01)


def test_a_scene_without_film_keys_builds_no_film_pass_and_no_buffer():
    scene = Scene(fluids=[Fluid(name="paint", source=TOP_BAND)], particle_count=60, resolution=32,
                  maps=("stain", "thickness"))
    simulation, particles, mesh = simulate(scene, frames=1)
    assert simulation.film is None and "film" not in simulation.passes
    state = simulation.state
    assert state.particle_volume is None and state.texel_film is None and state.film_clock is None
    assert state.particle_airborne is None
    baker = Baker(simulation.surface, particles, build_bake_texel_map(mesh, 32, device="cpu"), scene, mesh)
    assert baker.film is None and baker.residue_thickness is None
    assert "volume_balance" not in measurements(simulation, _NoBaker())["errors"]


def test_a_checkpoint_restores_the_film_bit_for_bit(tmp_path):
    """The residue, the parcels' volumes, the owners of the film and the drying clock are in
    the checkpoint: frames run again from it come out the same."""
    scene = Scene(fluids=[Fluid(name="paint", deposit_rate=2e-5, drying_time=0.3, source=TOP_BAND)],
                  particle_count=60, fps=24.0, resolution=64, absorbency=half_white(tmp_path))
    simulation, _, _ = simulate(scene, frames=2)
    saved = {name: np.array(array) for name, array in simulation.checkpoint().items()}
    for frame in (4, 5, 6, 7, 8):
        simulation.advance_frame(frame)
    first = simulation.state.texel_film.numpy().copy(), simulation.state.particle_volume.numpy().copy()
    simulation.restore(saved)
    for frame in (4, 5, 6, 7, 8):
        simulation.advance_frame(frame)
    np.testing.assert_array_equal(simulation.state.texel_film.numpy(), first[0])
    np.testing.assert_array_equal(simulation.state.particle_volume.numpy(), first[1])


def test_uvs_that_spill_over_the_square_s_edge_keep_a_film():
    """An atlas whose UVs reach a little past [0, 1] (Spot's run from -0.052 to 1.0007) is baked
    into the UV square, and so is its residue."""
    scene = Scene(fluids=[Fluid(name="paint", deposit_rate=2e-5, source=TOP_BAND)], particle_count=40,
                  fps=24.0, resolution=32)
    mesh = plane(size=1.0, divisions=8)
    spilling = dataclasses.replace(mesh, face_uvs=mesh.face_uvs * 1.06 - 0.05)
    simulation, _, _ = simulate(scene, frames=2, mesh=spilling)
    assert simulation.film.volume_balance(simulation.state)["residue_m3"] > 0.0


def test_on_udim_tiles_the_residue_lies_on_its_own_tile_and_the_balance_stays_exact(tmp_path):
    """A 2 x 1 plane whose halves fill tiles 1001 and 1002; paint poured at the top of the second
    half (v up to 1, the tile's edge) runs down it (gravity along the plane), leaves a film and
    dries. The film's texels are the baker's stacked tiles, so the residue shows in tile 1002's
    stain and none in 1001's (whose block lies just above 1002's: a parcel's square at the edge
    keeps to its own tile), and residue + moving + absorbed = poured to round-off."""
    from flowtex.bake import bake
    from test_udim import write_tiled_plane

    mesh = write_tiled_plane(tmp_path / "tiles.obj", offsets=[(0, 0), (1, 0)], span=1.0)
    scene = Scene(fluids=[Fluid(name="paint", deposit_rate=2e-5, drying_time=0.15,
                                source=Source(kind="sphere", center=(1.5, 0.0, 0.8), radius=0.25))],
                  particle_count=120, fps=12.0, frames=3, resolution=32, gravity=(0.0, 0.0, -9.81), maps=("stain",))
    result = bake(mesh, scene, out_dir=tmp_path / "out", device="cpu")
    balance = result.report["errors"]["volume_balance"]
    assert balance["residue_m3"] > 0.0 and balance["moving_m3"] == 0.0, "dried by frame 3"
    assert balance["relative_error"] < 1e-12
    stain = {tile: np.asarray(Image.open(tmp_path / "out" / f"stain.0003.{tile}.png")) for tile in (1001, 1002)}
    assert (stain[1001][..., 3] == 0).all()
    rows, cols = np.nonzero(stain[1002][..., 3])
    # about the pour's u (0.5), from the tile's top row down
    assert len(rows) > 20 and rows.min() == 0 and abs(cols.mean() - 15.5) < 3


def test_paint_running_over_boxtextureds_tiles_leaves_residue_on_several_and_the_balance_holds(shared_meshes, tmp_path):
    """BoxTextured's six sides are tiles 1001..1006: paint poured over a top edge runs from the
    top side down the others, crossing tile edges with its volume, and the balance holds."""
    from flowtex.bake import bake

    scene = Scene(fluids=[Fluid(name="paint", deposit_rate=2e-5, drying_time=1.2,
                                source=Source(kind="sphere", center=(0.5, 0.5, 0.0), radius=0.45))],
                  particle_count=800, fps=12.0, frames=16, resolution=64, maps=("stain",))
    result = bake(shared_meshes / "BoxTextured.glb", scene, out_dir=tmp_path, device="cpu")
    balance = result.report["errors"]["volume_balance"]
    assert balance["moving_m3"] == 0.0 and balance["relative_error"] < 1e-12
    stained = [tile for tile in result.report["mesh"]["udim_tiles"]
               if np.asarray(Image.open(tmp_path / f"stain.0016.{tile}.png"))[..., 3].any()]
    assert len(stained) >= 3, stained


class _NoBaker:
    def dye_conservation(self):
        return {}


def test_the_bake_s_calibration_leaves_the_balance_exact_and_the_run_unchanged():
    """A bake times a few steps and restores the simulation (Simulation.estimate_seconds): the
    second state's phases are then older than the first's, and parcels that had settled in the
    calibration must not stay settled there (they kept their volume and left the balance)."""
    from flowtex.primitives import uv_sphere

    scene = Scene(fluids=[Fluid(name="paint", deposit_rate=1e-4)], particle_count=200, resolution=32)
    surface = Surface.from_mesh(uv_sphere(), device="cpu")
    runs = []
    for calibrate in (False, True):
        simulation = Simulation(surface, *seed_particles(surface, scene), scene)
        if calibrate:
            simulation.estimate_seconds(2)
        simulation.advance_frame(2)
        runs.append(simulation)
    plain, calibrated = (run.film.volume_balance(run.state) for run in runs)
    assert calibrated["relative_error"] < 1e-12 and calibrated == plain
    np.testing.assert_array_equal(runs[1].state.particle_volume.numpy(), runs[0].state.particle_volume.numpy())


def test_the_stain_shows_the_paint_where_it_stands_before_it_has_left_any_film():
    """Frame 1 of a scene with a film: nothing has run, so no residue, but the stain shows the
    poured paint where it stands (its alpha the colour map's coverage), wet; it was blank."""
    scene = Scene(fluids=[Fluid(name="paint", color=(0.8, 0.5, 0.3), deposit_rate=3e-5, source=TOP_BAND)],
                  particle_count=120, fps=12.0, resolution=64, maps=("color", "stain", "wetness"))
    mesh = plane(size=1.0, divisions=8)
    surface = Surface.from_mesh(mesh, device="cpu")
    particles, state = seed_particles(surface, scene)
    simulation = Simulation(surface, particles, state, scene)
    images = Baker(surface, particles, build_bake_texel_map(mesh, 64, device="cpu"), scene, mesh).bake(simulation.state)
    standing = images["color"][..., 3] > 0
    assert standing.mean() > 0.05
    np.testing.assert_array_equal(images["stain"][..., 3][standing], images["color"][..., 3][standing])
    assert np.all(images["wetness"][standing] >= images["color"][..., 3][standing] - 1)
