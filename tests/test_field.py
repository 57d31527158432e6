"""The field solver (the paper's field maps): its split of the SPH sums is exact, its fields
converge to the neighbour solver's pairwise sums as the resolution grows, seams are folded, it
allocates only the fields a scene needs, and it bakes."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from flowtex.bake import bake
from flowtex.particles import seed_particles
from flowtex.primitives import plane, uv_sphere
from flowtex.scene import Fluid, Scene, Source
from flowtex.scene_file import load_scene
from flowtex.solvers.field import SolverField
from flowtex.solvers.field_grid import AUTO_KERNEL_TEXELS, AUTO_VISCOUS_KERNEL_TEXELS, vertices_split_within_charts
from flowtex.state import Control
from flowtex.surface import Surface
from flowtex.validation import field_seam_errors, field_sums, pairwise_sums, stirred_fluid, sum_errors
from flowtex.uv import unwrap_uvs

SAMPLES = Path(__file__).parent.parent / "samples"


# --- the split, in numpy, independent of any grid -----------------------------------------------


def spiky_gradient(offset: np.ndarray, h: float) -> np.ndarray:
    """grad_x W_spiky(|x|) for offsets (..., 2), zero at the origin as in flowtex.sph."""
    r = np.linalg.norm(offset, axis=-1, keepdims=True)
    safe = np.where(r > 0, r, 1.0)
    return np.where((r > 0) & (r < h), -30.0 / (np.pi * h**5) * (h - r) ** 2 / safe * offset, 0.0)


def wendland_gradient_factor(r: np.ndarray, h: float) -> np.ndarray:
    """W'(r) / r of the Wendland C2 kernel, as in flowtex.sph."""
    return np.where(r < h, -140.0 / (np.pi * h**4) * np.clip(1.0 - r / h, 0.0, None) ** 3, 0.0)


@pytest.fixture
def random_fluid():
    """120 particles in a unit square of two fluids with different viscosities and sound speeds,
    with random densities, pressures and velocities: the sums must agree for any values, not just
    physical ones."""
    rng = np.random.default_rng(3)
    n, h = 120, 0.25
    second = rng.random(n) < 0.5
    return {
        "x": rng.random((n, 2)), "h": h, "m": rng.uniform(0.5, 2.0, n), "rho": rng.uniform(800.0, 1200.0, n),
        "p": rng.uniform(0.0, 500.0, n), "v": rng.normal(size=(n, 2)), "nu": np.where(second, 0.01, 0.05),
        "c": np.where(second, 3.0, 5.0), "kappa": rng.uniform(0.5, 1.0, n),
    }


def test_pressure_split_reproduces_the_symmetric_pairwise_sum_exactly(random_fluid):
    f = random_fluid
    x, h, m, rho, p, kappa = f["x"], f["h"], f["m"], f["rho"], f["p"], f["kappa"]
    offset = x[:, None, :] - x[None, :, :]  # x_i - x_j
    grad = spiky_gradient(offset, h)  # the j = i term is zero, as in the pairwise sum
    term = p / (kappa * rho**2)  # p / rho^2 over the gradient's moment
    pairwise = -np.einsum("ij,ijd->id", m[None, :] * (term[:, None] + term[None, :]), grad)
    # the two fields, evaluated at the particles' own positions, every particle splatting (self included)
    field0 = np.einsum("j,ijd->id", m * term, grad)
    field1 = np.einsum("j,ijd->id", m, grad)
    split = -(field0 + term[:, None] * field1)
    np.testing.assert_allclose(split, pairwise, rtol=1e-12, atol=1e-12 * np.abs(pairwise).max())
    # momentum: the pair terms cancel, m_i a_i sums to zero
    np.testing.assert_allclose((m[:, None] * pairwise).sum(axis=0), 0.0, atol=1e-12 * np.abs(m[:, None] * pairwise).sum())


def test_viscosity_split_reproduces_morris_pairwise_sum_exactly(random_fluid):
    f = random_fluid
    x, h, m, rho, v, nu, kappa = f["x"], f["h"], f["m"], f["rho"], f["v"], f["nu"], f["kappa"]
    factor = wendland_gradient_factor(np.linalg.norm(x[:, None, :] - x[None, :, :], axis=-1), h)
    # Morris, Fox & Zhu: m_j (mu_i + mu_j) / (rho_i rho_j) (x_ij . grad W) / r^2 v_ij with mu = rho nu,
    # each density times its particle's gradient moment kappa; j = i adds zero
    weight = kappa * rho
    pair = m[None, :] * (nu[:, None] / weight[None, :] + nu[None, :] / weight[:, None]) * factor
    pairwise = np.einsum("ij,ijd->id", pair, v[:, None, :] - v[None, :, :])
    # four fields, every particle's own splat included; the self terms cancel in the reader
    a1 = np.einsum("ij,jd->id", (m / weight)[None, :] * factor, v)
    a0 = ((m / weight)[None, :] * factor).sum(axis=1)
    b1 = np.einsum("ij,jd->id", (m * nu)[None, :] * factor, v)
    b0 = ((m * nu)[None, :] * factor).sum(axis=1)
    split = nu[:, None] * (a0[:, None] * v - a1) + (b0[:, None] * v - b1) / weight[:, None]
    np.testing.assert_allclose(split, pairwise, rtol=1e-10, atol=1e-12 * np.abs(pairwise).max())
    # momentum: the pair terms cancel
    np.testing.assert_allclose((m[:, None] * pairwise).sum(axis=0), 0.0, atol=1e-12 * np.abs(m[:, None] * pairwise).sum())


def artificial_viscosity_sums(f, alpha=0.02):
    """Monaghan's term pairwise, with its switch (the neighbour solver's), without it, and the
    field solver's separable form from its two tensor fields."""
    x, h, m, rho, v, c = f["x"], f["h"], f["m"], f["rho"], f["v"], f["c"]
    offset = x[:, None, :] - x[None, :, :]
    v_ij = v[:, None, :] - v[None, :, :]
    r2 = np.sum(offset**2, axis=-1)
    grad = spiky_gradient(offset, h)
    approach = np.einsum("ijd,ijd->ij", v_ij, offset)
    mu_ij = h * approach / (r2 + 0.01 * h * h)
    pair = m[None, :] * alpha * 0.5 * (c[:, None] + c[None, :]) * mu_ij / (0.5 * (rho[:, None] + rho[None, :]))
    switched = np.einsum("ij,ijd->id", np.where(approach < 0.0, pair, 0.0), grad)
    always = np.einsum("ij,ijd->id", pair, grad)
    kernel = grad / (r2 + 0.01 * h * h)[..., None]  # K x = (W'/r) x / (r^2 + 0.01 h^2)
    s = np.sqrt(c / rho)
    tensor = np.einsum("j,ijd,ije->ijde", m * s, kernel, offset)  # m_j s_j K x x^T
    t0 = tensor.sum(axis=1)
    t1 = np.einsum("ijde,je->id", tensor, v)
    split = alpha * h * s[:, None] * (np.einsum("ide,ie->id", t0, v) - t1)
    return switched, always, split


def test_artificial_viscosity_split_is_the_unswitched_pairwise_term_to_second_order(random_fluid):
    switched, always, split = artificial_viscosity_sums(random_fluid)
    # one fluid at one density: the fields reproduce the unswitched pairwise term exactly
    uniform = {**random_fluid, "rho": np.full(120, 1000.0), "c": np.full(120, 4.0)}
    _, always_uniform, split_uniform = artificial_viscosity_sums(uniform)
    np.testing.assert_allclose(split_uniform, always_uniform, rtol=1e-9, atol=1e-12 * np.abs(always_uniform).max())
    # densities +-20% and sound speeds 3 and 5: sqrt(c_i/rho_i) sqrt(c_j/rho_j) against the
    # means' ratio is off by second order in their differences (measured 1.7%)
    assert np.linalg.norm(split - always) < 0.025 * np.linalg.norm(always)
    # the switch the fields cannot carry: damping receding pairs too makes the term 1.59 times
    # the switched one's norm on these random velocities (half the pairs approach)
    assert np.linalg.norm(always - switched) > 0.5 * np.linalg.norm(switched)


# --- convergence to the neighbour solver ------------------------------------------------------------


def field_errors(surface, particles, state, resolution: int, where=None, **options) -> dict[str, float]:
    """The field solver's sums at ``resolution`` against the exact pairwise sums, over ``where``."""
    solver = SolverField(surface, particles, resolution=resolution, check_interval=0, artificial_viscosity=0.0, **options)
    where = np.ones(particles.particle_count, dtype=bool) if where is None else where
    return sum_errors(field_sums(solver, state), pairwise_sums(surface, particles, state), where)


def assert_converges(table: dict[int, dict[str, float]], small: dict[str, float]) -> None:
    resolutions = sorted(table)
    for name, bound in small.items():
        values = [table[r][name] for r in resolutions]
        assert all(b < a for a, b in zip(values, values[1:])), f"{name} error does not fall with resolution: {values}"
        assert values[-1] < bound, f"{name} error at {resolutions[-1]}^2 is {values[-1]:.4f}"


def test_fields_converge_to_pairwise_sums_on_a_plane(device):
    inner = Source(kind="uv_rect", rect=(0.1, 0.1, 0.9, 0.9))
    surface, particles, state = stirred_fluid(plane(divisions=16), 700, inner, device=device)
    table = {r: field_errors(surface, particles, state, r) for r in (64, 128, 256)}
    # measured (2026-12-16): density 2.6%, 0.59%, 0.14%; pressure 18%, 3.6%, 0.89%; viscosity
    # (Morris's) 17%, 4.0%, 0.95%: second order (the paper's Laplacian was 4.2%, 1.3%, 0.44%:
    # Wendland's W'/r is more sharply peaked than W_vis'' Laplacian)
    assert_converges(table, small={"density": 0.005, "pressure": 0.03, "viscous": 0.02})


def test_paper_metric_distance_is_exact_on_an_affine_map(device):
    """On a plane with uniform UVs the metric distance of eq. 13 is the 3D distance: the paper's
    kernel and flowtex's default give the same fields."""
    inner = Source(kind="uv_rect", rect=(0.1, 0.1, 0.9, 0.9))
    surface, particles, state = stirred_fluid(plane(divisions=8), 300, inner, device=device)
    metric = field_sums(SolverField(surface, particles, resolution=128, distance="metric", check_interval=0), state)
    exact = field_sums(SolverField(surface, particles, resolution=128, distance="surface", check_interval=0), state)
    for a, b in zip(dataclasses.astuple(metric), dataclasses.astuple(exact)):
        np.testing.assert_allclose(a, b, rtol=2e-3, atol=2e-3 * np.abs(b).max())


def away_from_poles(surface, state) -> np.ndarray:
    """Particles of a unit UV sphere with |y| < 0.7 (mesh units)."""
    return np.abs(state.particle_x.numpy()[:, 1] * surface.stats.length_unit) < 0.7


def test_fields_converge_to_pairwise_sums_on_a_sphere_away_from_the_poles(device):
    mesh = uv_sphere(segments=32, rings=16)
    surface, particles, state = stirred_fluid(mesh, 1000, Source(kind="sphere", center=(0.0, 0.0, 0.0), radius=2.0),
                                              device=device)
    where = away_from_poles(surface, state)
    table = {r: field_errors(surface, particles, state, r, where, parameterisation="bake") for r in (64, 128, 256)}
    # measured (2026-12-16): density 4.1%, 0.96%, 0.24%; pressure 37%, 7.6%, 1.7%; viscosity
    # 28%, 6.7%, 1.6%
    assert_converges(table, small={"density": 0.006, "pressure": 0.04, "viscous": 0.03})


def test_kernel_footprint_is_the_oriented_ellipse_of_the_metric(device):
    """One particle on a plane whose UVs are sheared and stretched (not conformal): the texels it
    splats into are those with du^T G du < h^2, an oriented ellipse (eq. 13; eq. 14's axis-aligned
    ellipse is the conformal case)."""
    mesh = plane(divisions=4)
    shear = np.array([[0.8, 0.3], [0.0, 0.5]])
    mesh = dataclasses.replace(mesh, face_uvs=0.1 + mesh.face_uvs @ shear.T)
    surface, particles, state = stirred_fluid(mesh, 1, Source(kind="uv_rect", rect=(0.5, 0.3, 0.52, 0.32)),
                                              viscosity=0.0, device=device)
    solver = SolverField(surface, particles, resolution=128, distance="metric", parameterisation="bake", check_interval=0)
    solver.locate_particles(state)
    solver.splat_density(state)
    touched = solver.field_density.numpy() > 0.0
    grid = solver.field_grid
    p = solver.splats.uv.numpy()[0]
    g = grid.host_face_metric[state.particle_face.numpy()[0]]
    assert abs(g[0, 1]) > 0.1 * np.sqrt(g[0, 0] * g[1, 1]), "the metric has a cross term: the ellipse is oriented"
    y, x = np.mgrid[0:128, 0:128]
    dx, dy = x - p[0], y - p[1]
    inside = g[0, 0] * dx * dx + 2 * g[0, 1] * dx * dy + g[1, 1] * dy * dy < particles.smoothing_length**2
    assert inside.sum() > 30
    # texels on the ellipse's rim take W = 0 exactly; everything else matches
    rim = np.abs(np.sqrt(g[0, 0] * dx * dx + 2 * g[0, 1] * dx * dy + g[1, 1] * dy * dy) - particles.smoothing_length) < 1e-3 * particles.smoothing_length
    assert np.array_equal(touched | rim, inside | rim)


# --- seams ----------------------------------------------------------------------------------------


def test_fold_carries_fluid_across_a_sphere_meridian(device):
    """The UV sphere's seam runs inside its one chart, from u = 1 back to u = 0. (Away from the
    poles: each triangle of a pole's fan has a UV apex of its own, with gaps between them.)"""
    everywhere = Source(kind="sphere", center=(0.0, 0.0, 0.0), radius=2.0)
    surface, particles, state = stirred_fluid(uv_sphere(), 800, everywhere, device=device)
    where = away_from_poles(surface, state)
    folded = field_seam_errors(surface, particles, state, 256, where=where, parameterisation="bake")
    unfolded = field_seam_errors(surface, particles, state, 256, where=where, parameterisation="bake", fold_seams=False)
    # measured: 7% without the fold, 0.2% with it, as in the interior
    assert unfolded["density_near"] > 0.05
    assert folded["density_near"] < 2.0 * folded["density_far"] + 0.005


def test_fold_into_the_same_chart_adds_no_particle_twice(device):
    """Near a UV sphere's poles the fold's image lands in the particle's own chart, where its
    own kernel reaches too (the seams between the fan's triangles, and the meridian where a
    kernel spans the whole width in UV): the texels its own splat visits take nothing from the
    fold. (Before that rule the density there was 9% too high, the pressure force off by 3 times itself.)"""
    surface, particles, state = stirred_fluid(uv_sphere(segments=32, rings=16), 500,
                                              Source(kind="sphere", center=(0.0, 0.0, 0.0), radius=2.0), viscosity=0.0,
                                              device=device)
    latitude = np.abs(state.particle_x.numpy()[:, 1] * surface.stats.length_unit)
    where = (latitude > np.sin(np.radians(45.0))) & (latitude < np.sin(np.radians(70.0)))
    errors = field_errors(surface, particles, state, 128, where, parameterisation="bake")
    # measured: density 0.28%, pressure force 4.4%
    assert errors["density"] < 0.01
    assert errors["pressure"] < 0.1


def test_auto_takes_its_own_atlas_where_a_vertex_lies_at_many_points_of_one_chart():
    """A UV sphere's poles (a point per triangle of each fan) and the corner of a torus's two
    seams (four points) need more images than the fold's one per chart: "auto" unwraps instead."""
    from flowtex.primitives import torus

    for mesh in (uv_sphere(), torus(1.0, 0.4, 40, 16)):
        surface = Surface.from_mesh(mesh, device="cpu")
        assert vertices_split_within_charts(surface, surface.host_face_uvs) > 0
        particles, _ = seed_particles(surface, Scene(particle_count=50))
        assert SolverField(surface, particles, resolution=64, check_interval=0).parameterisation == "atlas"
    # a plane and the solver's own atlas have none
    flat = Surface.from_mesh(plane(divisions=4), device="cpu")
    assert vertices_split_within_charts(flat, flat.host_face_uvs) == 0
    sphere = Surface.from_mesh(uv_sphere(), device="cpu")
    assert vertices_split_within_charts(sphere, unwrap_uvs(sphere.host_points, sphere.host_faces)) == 0


@pytest.mark.parametrize("parameterisation", ["bake", "atlas"])
def test_fold_removes_most_of_the_seam_error_on_spot(shared_meshes, parameterisation):
    """Spot's 13 UV charts (or the 59 of the solver's own atlas): without the fold, fluid at a seam
    misses what lies across it."""
    from flowtex.mesh_io import load_mesh

    mesh = load_mesh(shared_meshes / "spot_triangulated.obj")
    surface, particles, state = stirred_fluid(mesh, 2500, Source(kind="sphere", center=(0.0, 0.0, 0.0), radius=100.0),
                                              viscosity=0.0, device="cpu")
    folded = field_seam_errors(surface, particles, state, 256, parameterisation=parameterisation)
    unfolded = field_seam_errors(surface, particles, state, 256, parameterisation=parameterisation, fold_seams=False)
    # measured at 256^2 (bake / atlas): 19.8% / 22.9% without, 2.3% / 0.96% with; interior 1.9% / 0.59%
    assert unfolded["density_near"] > 0.1
    assert folded["density_near"] < unfolded["density_near"] / 4.0
    assert folded["density_near"] < 1.5 * folded["density_far"] + 0.01


# --- what is allocated and run --------------------------------------------------------------------


def small_solver(viscosities, device="cpu", **options):
    surface = Surface.from_mesh(uv_sphere(), device=device)
    fluids = [Fluid(name=f"f{i}", viscosity=nu) for i, nu in enumerate(viscosities)]
    particles, state = seed_particles(surface, Scene(particle_count=200, fluids=fluids))
    return SolverField(surface, particles, resolution=64, **options), state


def test_no_viscosity_fields_for_an_inviscid_fluid():
    solver, _ = small_solver([0.0])
    assert "splat_viscosity" not in solver.passes and "gather_viscosity" not in solver.passes
    assert not hasattr(solver, "field_viscosity0") and not hasattr(solver, "field_viscosity_nu0")


def test_a_viscous_fluid_has_morris_four_viscosity_fields():
    # mu_i + mu_j over rho_i rho_j needs both nu_i / rho_j and nu_j / rho_i, whatever the viscosities
    for viscosities in ([0.002, 0.002], [0.0, 0.002]):
        solver, _ = small_solver(viscosities)
        assert hasattr(solver, "field_viscosity0") and hasattr(solver, "field_viscosity_nu0")
        assert solver.passes[-3:] == ["splat_viscosity", "gather_viscosity", "integrate"]


def test_artificial_viscosity_fields_only_when_it_is_on():
    damped, _ = small_solver([0.0])
    undamped, _ = small_solver([0.0], artificial_viscosity=0.0)
    assert damped.field_damping0.shape == (64, 64) and undamped.field_damping0.shape == (1, 1)


def test_auto_resolution_spans_the_kernel_over_its_texels_and_grows_with_the_particles():
    surface = Surface.from_mesh(uv_sphere(), device="cpu")
    resolutions = []
    for count in (200, 800):
        particles, _ = seed_particles(surface, Scene(particle_count=count))
        solver = SolverField(surface, particles, check_interval=0)
        assert solver.resolution_is_auto and solver.resolution_warning is None
        # the smallest step of 64 texels that reaches the threshold
        assert AUTO_KERNEL_TEXELS <= solver.kernel_texels < AUTO_KERNEL_TEXELS * solver.resolution / (solver.resolution - 64)
        resolutions.append(solver.resolution)
    # h halves with four times the particles, so the resolution about doubles
    assert 1.7 < resolutions[1] / resolutions[0] < 2.3


def test_auto_resolution_gives_a_viscous_fluid_the_kernels_its_laminar_viscosity_needs(capsys):
    # the channel flow's velocity is within 1% of the analytic on both UV maps at 20 texels, not at
    # the pressure's 10 (docs/FIELD_SOLVER.md, section 6)
    surface = Surface.from_mesh(uv_sphere(), device="cpu")
    scene = Scene(particle_count=200, fluids=[Fluid(viscosity=0.001)])
    particles, _ = seed_particles(surface, scene)
    solver = SolverField(surface, particles, check_interval=0)
    assert solver.resolution_warning is None and capsys.readouterr().err == ""
    texels = AUTO_VISCOUS_KERNEL_TEXELS
    assert texels <= solver.kernel_texels < texels * solver.resolution / (solver.resolution - 64)
    # a resolution that suits the pressure alone warns a viscous scene
    inviscid, _ = seed_particles(surface, Scene(particle_count=200))
    pressure_only = SolverField(surface, inviscid, check_interval=0).resolution
    assert pressure_only < solver.resolution
    SolverField(surface, particles, resolution=pressure_only, check_interval=0)
    assert f"fewer than the {texels:g} accurate forces need" in capsys.readouterr().err


def test_explicit_resolution_below_the_threshold_runs_with_a_warning(capsys):
    surface = Surface.from_mesh(uv_sphere(), device="cpu")
    particles, _ = seed_particles(surface, Scene(particle_count=200))
    solver = SolverField(surface, particles, resolution=64, check_interval=0)
    warning = capsys.readouterr().err.strip()
    assert warning.count("\n") == 0 and warning.startswith("warning: field_resolution 64 gives kernels of")
    assert f'"auto" picks {solver.auto_resolution}' in warning
    assert solver.diagnostics()["field_resolution_warning"] in warning
    SolverField(surface, particles, resolution=solver.auto_resolution, check_interval=0)
    assert capsys.readouterr().err == ""


def test_no_fold_pass_without_seams():
    surface = Surface.from_mesh(plane(divisions=4), device="cpu")
    particles, _ = seed_particles(surface, Scene(particle_count=50))
    solver = SolverField(surface, particles, resolution=64)
    assert solver.seam_folds is None and "fold_seams" not in solver.passes


def test_fold_buffer_grows_when_a_step_needs_more_room():
    solver, state = small_solver([0.0])
    solver._allocate_splats(1)
    control = Control.create((0.0, -9.81, 0.0), "cpu", dt=1e-4)
    out = state.clone()
    solver.step(state, out, control)
    needed = int(solver.splats.fold_count.numpy()[0])
    assert needed > 1
    assert solver._splat_dim() - solver.splats.direct_count >= needed
    assert solver.diagnostics()["field_fold_overflow"] == needed - 1


def test_checkpoint_continues_bit_for_bit():
    solver, state = small_solver([0.0, 0.002])
    control = Control.create((0.0, -9.81, 0.0), "cpu", dt=2e-3)
    a, b = state, state.clone()
    for _ in range(3):
        solver.step(a, b, control)
        a, b = b, a
    saved = {name: array.numpy().copy() for name, array in solver.checkpoint_arrays().items()}
    saved_state = a.clone()
    solver.step(a, b, control)
    expected = b.particle_x.numpy().copy()
    fresh, _ = small_solver([0.0, 0.002])
    fresh.restore_arrays(saved)
    out = saved_state.clone()
    fresh.step(saved_state, out, control)
    assert np.array_equal(out.particle_x.numpy(), expected)
    assert fresh.step_count == solver.step_count


# --- bakes ------------------------------------------------------------------------------------------


def test_bake_with_the_field_solver_loses_no_particles(device, tmp_path):
    scene = Scene(particle_count=400, frames=4, resolution=64, solver="field",
                  fluids=[Fluid(name="a"), Fluid(name="b", viscosity=0.002)])
    result = bake(uv_sphere(), scene, out_dir=tmp_path, device=device)
    report = result.report
    assert report["status"] == "finished"
    assert report["errors"]["particles_lost"] == 0
    # "auto" gives kernels of 10 texels: density and forces within the sweep's 0.3% and 2%
    # (docs/FIELD_SOLVER.md, section 6; measured 0.0019 and 0.0054 here, at 448² and 11.3 texels)
    assert report["steps"]["field_resolution_auto"] and report["errors"]["field_kernel_texels"] >= 10.0
    assert 0.0 <= report["errors"]["field_vs_pairwise_error"] < 0.005
    assert 0.0 <= report["errors"]["field_vs_pairwise_force_error"] < 0.02
    assert report["steps"]["field_resolution_warning"] is None
    assert {"splat_density", "gather_density", "splat_pressure", "gather_pressure", "splat_viscosity"} <= set(report["passes"])
    assert "neighbors" not in report["passes"]


PAPER_SAMPLES = sorted(SAMPLES.glob("paper_*.toml"))


def test_the_papers_scenes_are_samples():
    assert {p.stem for p in PAPER_SAMPLES} >= {"paper_sph_letters", "paper_bunny", "paper_many_31k", "paper_many_227k"}


@pytest.mark.parametrize("path", PAPER_SAMPLES, ids=lambda p: p.stem)
def test_paper_sample_bakes_with_the_field_solver(path, tmp_path, request):
    scene = load_scene(path)
    assert path.read_text().startswith("# "), "each sample says in one line what it shows"
    assert scene.solver == "field"
    # "auto": a field map below what its kernels need makes the bake "unstable" (flowtex.indicators)
    scene.frames, scene.resolution, scene.particle_count, scene.field_resolution = 2, 32, 300, "auto"
    if path.stem == "paper_sph_letters":
        mesh = plane(divisions=32)
    elif path.stem == "paper_bunny":
        from flowtex.mesh_io import load_mesh

        mesh = load_mesh(request.getfixturevalue("shared_meshes") / "bunny.off")
    else:
        mesh = uv_sphere()
    result = bake(mesh, scene, out_dir=tmp_path, device="cpu")
    assert result.report["status"] == "finished"
    assert result.report["errors"]["particles_lost"] == 0
    assert ("obstacles" in result.report["passes"]) == bool(scene.obstacles)


def test_the_letters_mask_is_the_one_flowtex_draws():
    from PIL import Image

    from flowtex.primitives import sph_letters_mask

    drawn = np.asarray(sph_letters_mask(512))
    assert np.array_equal(np.asarray(Image.open(SAMPLES / "paper_sph_letters.png").convert("L")), drawn)
    # the letters sit in the lower part of the plane, below the paint's starting band
    rows = np.flatnonzero(drawn.max(axis=1) > 127)
    assert 1.0 - rows.max() / 512 > 0.05 and 1.0 - rows.min() / 512 < 0.5
