"""Validation cases with known answers (flowtex.validation): each case reproduces its answer
within what was measured at the test size, and refining the case cuts the error where the method
converges. Thresholds are the errors measured on the CPU (docs/ACCURACY.md) with a margin."""

import dataclasses
import functools
import math

import numpy as np
import pytest

from flowtex.solvers.field_grid import AUTO_VISCOUS_KERNEL_TEXELS
from flowtex.study import CaseResult, Settings
from flowtex.validation import CASES, poiseuille_velocity, torus_geodesics

SMALL = 500
LARGE = 2000


# The field solver's tests use 128^2 fields: a kernel's median radius is 8 texels in the basin
# and on the dye's sphere at the test size, resolved (docs/FIELD_SOLVER.md asks 5 for forces
# within a few percent), at a quarter of the default's cost.
FIELD_RESOLUTION = 128


@functools.cache
def run(name: str, device: str, *, solver: str = "neighbor", count: int = SMALL, time_step_factor: float = 1.0,
        field_resolution: int | str = 256) -> CaseResult:
    return CASES[name](Settings(solver=solver, particle_count=count, field_resolution=field_resolution,
                                time_step_factor=time_step_factor), device)


# --- the analytic answers themselves ----------------------------------------------------------


def test_poiseuille_series_starts_at_rest_holds_the_walls_and_settles_on_the_parabola():
    y = np.linspace(0.0, 1.0, 41)
    steady = 8.0 / 2.0 * y * (1.0 - y)
    np.testing.assert_allclose(poiseuille_velocity(y, 0.0), 0.0, atol=2e-3)  # 50 terms of a series for 0
    np.testing.assert_allclose(poiseuille_velocity(y, 5.0), steady, atol=1e-12)
    np.testing.assert_allclose(poiseuille_velocity(np.array([0.0, 1.0]), 0.1), 0.0, atol=1e-12)
    # in between it rises monotonically in time
    middle = [poiseuille_velocity(np.array([0.5]), t)[0] for t in (0.05, 0.1, 0.2, 0.4)]
    assert np.all(np.diff(middle) > 0) and middle[-1] < 1.0


def test_torus_reference_geodesics_keep_speed_and_clairauts_constant_and_the_outer_equator():
    rng = np.random.default_rng(0)
    phi, theta = rng.uniform(0, 2 * np.pi, 20), rng.uniform(-1.0, 1.0, 20)
    rho = 1.0 + 0.4 * np.cos(theta)
    x0 = np.stack([rho * np.cos(phi), 0.4 * np.sin(theta), -rho * np.sin(phi)], axis=1)
    along = np.stack([-np.sin(phi), np.zeros(20), -np.cos(phi)], axis=1)
    across = np.stack([-np.sin(theta) * np.cos(phi), np.cos(theta), np.sin(theta) * np.sin(phi)], axis=1)
    heading = rng.uniform(-np.pi, np.pi, 20)[:, None]
    v0 = np.cos(heading) * along + np.sin(heading) * across
    v0[0] = along[0]
    x0[0] = [1.4 * np.cos(phi[0]), 0.0, -1.4 * np.sin(phi[0])]
    times = np.linspace(0.0, 2 * np.pi * 1.4, 2000)
    x = torus_geodesics(x0, v0, times)

    speed = np.linalg.norm(np.diff(x, axis=0), axis=2) / np.diff(times)[:, None]
    np.testing.assert_allclose(speed, 1.0, rtol=1e-4)  # chords of a unit-speed curve
    clairaut = np.cross(x[1:-1], x[2:] - x[:-2])[..., 1] / (2 * np.diff(times)[0])
    np.testing.assert_allclose(clairaut - clairaut[0], 0.0, atol=1e-4)
    # the outer equator is a geodesic of length 2 pi 1.4: back where it started, never off it
    np.testing.assert_allclose(x[:, 0, 1], 0.0, atol=1e-9)
    np.testing.assert_allclose(x[-1, 0], x0[0], atol=1e-8)


# --- every case -------------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(CASES))
def test_case_reports_finite_errors_its_wall_time_and_steps(device, name):
    result = run(name, device)

    assert result.case == name and result.settings.particle_count == SMALL
    assert result.error == result.errors[next(iter(result.errors))]
    assert all(math.isfinite(value) and value >= 0.0 for value in result.errors.values())
    assert result.steps > 0 and 0.0 < result.wall_seconds
    assert result.details["particles"] > 0.5 * SMALL


# --- Poiseuille flow --------------------------------------------------------------------------


def test_channel_flow_follows_the_transient_series_and_the_steady_parabola(device):
    errors = run("poiseuille_uniform", device).errors

    # Morris's viscosity over the gradient's moment is consistent on the lattice, its rows sliding
    # or not: measured 0.0020 over the whole transient, 0.0027 at the centre at 0.5 s (the paper's
    # Laplacian, 15% weak, made 0.098 and 0.18); the issue asks 1% at study sizes (1914 particles:
    # 0.0018)
    assert errors["velocity_l2"] < 0.005
    assert errors["centre_speed"] < 0.006
    # the flow stays parallel to the walls (measured 0.0009)
    assert errors["cross_flow_max"] < 0.005


def test_exact_solver_never_reads_the_uv_map(device):
    uniform, stretched = run("poiseuille_uniform", device), run("poiseuille_stretched", device)

    assert uniform.errors == stretched.errors


def test_field_solver_at_auto_resolution_meets_poiseuilles_profile_on_both_maps(device):
    # "auto" gives a viscous scene kernels of 20 texels (AUTO_VISCOUS_KERNEL_TEXELS), where the
    # channel's velocity is within 1% of the analytic on both UV maps (issue 16's target;
    # measured here 0.72% and 0.80%, at 2000 particles 0.78% on the stretched map, which 16
    # texels missed: docs/FIELD_SOLVER.md)
    for name in ("poiseuille_uniform", "poiseuille_stretched"):
        result = run(name, device, solver="field", field_resolution="auto")
        assert result.details["field_kernel_texels"] >= AUTO_VISCOUS_KERNEL_TEXELS
        assert result.errors["velocity_l2"] < 0.01


def test_stretched_uv_map_gives_the_field_solver_the_same_profile_in_world_units(device):
    uniform = run("poiseuille_uniform", device, solver="field")
    stretched = run("poiseuille_stretched", device, solver="field")

    assert stretched.details["field_parameterisation"] == "bake"
    # at 256^2 the kernels span 12 texels: measured 0.0137 and 0.0198 (0.024 and 0.034 at the
    # centre), the fields' interpolation error, second order in the texel (0.053 at 6 texels,
    # 0.0053 at 25 on the uniform map); the neighbour solver's pairwise sums give 0.002
    for result in (uniform, stretched):
        assert result.details["field_kernel_texels"] > 12.0
        assert result.errors["velocity_l2"] < 0.03
        assert result.errors["cross_flow_max"] < 0.015
    # a Jacobian off by 2 in v alone makes 0.51 of the uniform case (measured before issue 16)
    assert abs(stretched.errors["velocity_l2"] - uniform.errors["velocity_l2"]) < 0.02
    assert abs(stretched.errors["centre_speed"] - uniform.errors["centre_speed"]) < 0.03


# --- hydrostatic rest ------------------------------------------------------------------------


def test_basin_settles_to_a_hydrostatic_profile(device):
    result = run("hydrostatic", device)

    # pressure grows linearly with the weight above (measured 0.056 off the fitted line)
    assert result.errors["pressure_shape_l2"] < 0.08
    # spurious velocities after 1 s, in units of sqrt(g D) (measured 0.0066 rms, 0.027 at most)
    assert result.errors["velocity_rms"] < 0.01
    assert result.errors["velocity_max"] < 0.04


def test_pressure_force_carries_the_weight_of_the_column_at_the_nominal_stiffness(device):
    """p = k (rho - rho0) carries rho0 g depth, so a fluid compresses by g depth / c^2 (2% at the
    bottom here): the pressure read from the density is the weight above. The paper's force held
    2.48 times the weight (half a gradient, and the spiky gradient 13% weak on the lattice)."""
    coarse, fine = run("hydrostatic", device), run("hydrostatic", device, count=LARGE)

    # the rest is a layer under the free surface, whose kernels reach into the air: first order
    # in the spacing (measured 1.064 and 1.033)
    assert 1.0 < coarse.details["pressure_over_weight"] < 1.11
    assert 1.0 < fine.details["pressure_over_weight"] < 1.06
    assert fine.errors["pressure_l2"] < 0.7 * coarse.errors["pressure_l2"]  # measured 0.0673, 0.0416


def test_field_solver_settles_the_basin_like_the_neighbour_solver(device):
    field = run("hydrostatic", device, solver="field", field_resolution=FIELD_RESOLUTION)
    neighbor = run("hydrostatic", device)

    # the split of the pressure sum is exact, so the field solver carries the same weight
    # (measured 1.046 against 1.064: its fields at 8 texels)
    assert field.details["pressure_over_weight"] == pytest.approx(neighbor.details["pressure_over_weight"], rel=0.03)
    # measured 0.060 off the fitted line (the neighbour solver 0.056)
    assert field.errors["pressure_shape_l2"] < 0.08
    # with the same artificial viscosity about the same spurious velocities (measured 0.0073 rms
    # and 0.027 at most, in units of sqrt(g D); 0.0116 and 0.053 without it)
    assert field.errors["velocity_rms"] < 0.011
    assert field.errors["velocity_max"] < 0.045


# --- geodesics ------------------------------------------------------------------------------


def test_free_particles_on_a_sphere_come_back_round_their_great_circles(device):
    errors = run("geodesic_sphere", device).errors

    # measured 1.1e-4 rms, 1.8e-4 at most, in radii (the walk that followed the polyhedron:
    # 0.048 and 0.19); off the great circles' planes only by rounding (6e-7)
    assert errors["return_distance"] < 1.5e-4
    assert errors["return_distance_max"] < 2.5e-4
    assert errors["great_circle_deviation"] < 1e-5
    assert errors["speed_drift"] < 1e-5


def test_free_particles_on_a_torus_follow_its_geodesics(device):
    errors = run("geodesic_torus", device).errors

    # measured 0.031 rms of the tube radius after one revolution, Clairaut's constant within
    # 0.010 (the walk that followed the polyhedron: 0.24 and 0.12)
    assert errors["geodesic_distance"] < 0.04
    assert errors["clairaut_drift"] < 0.015
    assert errors["speed_drift"] < 1e-5


@pytest.mark.parametrize("name", ["geodesic_sphere", "geodesic_torus"])
def test_geodesic_error_falls_on_a_finer_mesh(device, name):
    coarse, fine = run(name, device), run(name, device, count=LARGE)

    # four times the faces cut the error by 22 on the sphere (to float32's rounding; order 4)
    # and by 4.1 on the torus (order 2)
    assert fine.error < 0.3 * coarse.error
    assert fine.details["faces"] > 3 * coarse.details["faces"]


def test_time_step_factor_scales_the_steps_and_leaves_the_settled_state_alone(device):
    default, halved = run("hydrostatic", device), run("hydrostatic", device, time_step_factor=0.5)

    # about 50 substeps a frame, so rounding up to whole substeps hardly shows
    assert 1.9 < halved.steps / default.steps < 2.1
    assert halved.errors["pressure_shape_l2"] == pytest.approx(default.errors["pressure_shape_l2"], rel=0.25)


# --- dye transport ----------------------------------------------------------------------------


def test_dye_turned_once_round_the_sphere_is_conserved(device):
    errors = run("dye_rotation", device).errors

    # measured: each fluid's dye kept to 9e-4 and baked to 1.3% of the particles' volume
    assert errors["dye_conservation"] < 0.005
    assert errors["dye_total"] < 0.03


@pytest.mark.xfail(strict=True, reason="known regression, open in issue 16: the blob's l2 error at 500 particles "
                                       "was 0.30 before the symmetric pressure, 0.39 after it, 0.41 with the "
                                       "smooth-surface walk too (this 2-core CPU, 2026-12-16)")
def test_dye_turned_once_round_the_sphere_comes_back(device):
    assert run("dye_rotation", device).errors["dye_l2"] < 0.4


def test_dye_error_falls_with_more_particles(device):
    coarse, fine = run("dye_rotation", device), run("dye_rotation", device, count=LARGE)

    # measured 0.46 of the coarse error at four times the particles (first order in h)
    assert fine.error < 0.7 * coarse.error
    assert fine.errors["dye_conservation"] < 0.005


def test_field_solver_turns_the_dye_round_the_sphere_and_back(device):
    field = run("dye_rotation", device, solver="field", field_resolution=FIELD_RESOLUTION)
    neighbor = run("dye_rotation", device)

    # the UV sphere's poles lie at a point per fan triangle, more images than the seam fold
    # makes; on those UVs the field solver's fluid heated until the turn broke up (dye_l2 1.0,
    # particles 1.1 radii off), so it works in its own atlas
    assert field.details["field_parameterisation"] == "atlas"
    assert field.details["field_kernel_texels"] > 5.0
    # measured 0.339 of the blob's norm (the neighbour solver 0.390); particles 0.18 radii off
    assert field.errors["dye_l2"] < 0.42
    assert field.error < 1.4 * neighbor.error
    assert field.errors["position_rms"] < 0.25
    # measured 9e-4 and 1.3%
    assert field.errors["dye_conservation"] < 0.005
    assert field.errors["dye_total"] < 0.03


def test_settings_are_what_a_study_sweeps():
    fields = {f.name: f.default for f in dataclasses.fields(Settings)}

    assert fields == {"solver": "neighbor", "particle_count": 2000, "field_resolution": 256, "time_step_factor": 1.0}
    assert set(CASES) == {"poiseuille_uniform", "poiseuille_stretched", "hydrostatic", "geodesic_sphere",
                          "geodesic_torus", "dye_rotation"}
