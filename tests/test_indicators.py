"""Instability indicators (issue 16, deliverable 7): the fluid's kinetic energy against what gravity
and compression gave it, its fastest particle against sqrt(2 g dh_max), the field solver's forces
against the pairwise sums; a bake that breaks a bound says so on stderr and in the report."""

from types import SimpleNamespace

import numpy as np
import pytest

from flowtex.bake import bake
from flowtex.indicators import SPEED_RATIO_LIMIT, MotionBounds, elastic_energy_per_mass
from flowtex.primitives import uv_sphere
from flowtex.scene import Fluid, Scene
from flowtex.solvers.field_grid import AUTO_KERNEL_TEXELS

G = np.array([0.0, -9.81, 0.0])


def _particles(count: int, stiffness: float = 100.0):
    """The constants MotionBounds reads, for ``count`` particles of one fluid of unit mass."""
    fluid = SimpleNamespace(mass=np.ones(1), rest_density=np.ones(1), stiffness=np.full(1, stiffness))
    return SimpleNamespace(particle_fluid=SimpleNamespace(numpy=lambda: np.zeros(count, np.int32)),
                           host_fluid=fluid, sound_speed_max=float(np.sqrt(stiffness)))


def _free_fall(bounds: MotionBounds, times, boost: float = 1.0) -> None:
    """Frames of particles falling from rest at the origin: x = g t^2 / 2, v = boost * g t."""
    rho = np.ones(3)
    for frame, t in enumerate(times, start=1):
        bounds.record(frame, np.tile(0.5 * G * t * t, (3, 1)), np.tile(boost * G * t, (3, 1)), rho, G)


def test_free_fall_meets_both_bounds_exactly_and_a_faster_fall_breaks_them(capsys):
    # free fall turns all of gravity's work into kinetic energy: both ratios are 1, the bound's
    # own value (the work is exact for constant gravity)
    bounds = MotionBounds(_particles(3), np.zeros((3, 3)), np.ones(3), G)
    _free_fall(bounds, np.linspace(0.1, 1.0, 10))
    assert bounds.energy_ratio == pytest.approx(1.0, rel=1e-6)
    assert bounds.speed_ratio == pytest.approx(1.0, rel=1e-3)
    assert bounds.warnings() == [] and capsys.readouterr().err == ""
    # four times the speed: sixteen times the kinetic energy, four times the speed bound
    bounds = MotionBounds(_particles(3), np.zeros((3, 3)), np.ones(3), G)
    _free_fall(bounds, np.linspace(0.1, 1.0, 10), boost=4.0)
    assert bounds.energy_ratio > 1.0 and bounds.speed_ratio > SPEED_RATIO_LIMIT
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("warning: frame ") for line in err)
    speed, energy = err
    assert "times the speed its largest drop" in speed and "kinetic energy" in energy
    assert all("time_step_factor" in line for line in err) and len(bounds.warnings()) == 2


def test_a_fluid_set_moving_keeps_its_own_speed_within_the_bound():
    # no gravity, no compression: a fluid that starts moving at 2 units/s and coasts is at the
    # bound (its start's speed), and one with no sound speed at rest has nothing to outrun
    v = np.tile([2.0, 0.0, 0.0], (3, 1))
    bounds = MotionBounds(_particles(3), np.zeros((3, 3)), np.ones(3), np.zeros(3), v)
    for frame, t in enumerate(np.linspace(0.25, 1.0, 4), start=1):
        bounds.record(frame, v * t, v, np.ones(3), np.zeros(3))
    assert bounds.speed_ratio == pytest.approx(1.0, rel=1e-3) and bounds.warnings() == []
    still = MotionBounds(_particles(3, stiffness=0.0), np.zeros((3, 3)), np.ones(3), np.zeros(3))
    for frame in (1, 2):
        still.record(frame, np.zeros((3, 3)), np.zeros((3, 3)), np.ones(3), np.zeros(3))
    assert still.speed_ratio == 0.0 and still.energy_ratio == 0.0


def test_elastic_energy_is_the_integral_of_pressure_over_density_squared():
    # u(rho) = int_{rho0}^{rho} k (r - rho0) / r^2 dr, and 0 below rest (pressure floored at 0)
    rho = np.array([0.5, 1.0, 1.02, 1.3])
    dr = 0.3 / 200000
    r = 1.0 + dr * (np.arange(200000) + 0.5)
    integral = float(np.sum(100.0 * (r - 1.0) / r**2) * dr)
    u = elastic_energy_per_mass(rho, 1.0, 100.0)
    assert u[0] == 0.0 and u[1] == 0.0
    assert u[2] == pytest.approx(0.5 * 100.0 * 0.02**2, rel=0.03)
    assert u[3] == pytest.approx(integral, rel=1e-8)


def test_a_stable_bake_stays_within_both_bounds(tmp_path, capsys):
    scene = Scene(particle_count=300, frames=8, resolution=32, fluids=[Fluid(drag=0.0)])
    report = bake(uv_sphere(), scene, out_dir=tmp_path, device="cpu").report
    errors = report["errors"]
    # measured: 0.98 and 0.72 (frictionless, so the energy comes close to its bound)
    assert 0.0 < errors["energy_ratio"] <= 1.0
    assert 0.0 < errors["speed_ratio"] <= 1.0
    assert report["status"] == "finished" and report["warnings"] == []
    assert "warning" not in capsys.readouterr().err


def test_a_step_too_long_trips_the_speed_bound_on_stderr_and_in_the_report(tmp_path, capsys):
    # four times the stable step: the seeded start's relaxation fires particles off (measured 6.7
    # times the bound at 400 particles)
    scene = Scene(particle_count=300, frames=3, resolution=32, time_step_factor=4.0, fluids=[Fluid(drag=0.0)])
    report = bake(uv_sphere(), scene, out_dir=tmp_path, device="cpu").report
    assert report["errors"]["speed_ratio"] > SPEED_RATIO_LIMIT
    lines = [line for line in capsys.readouterr().err.splitlines() if line.startswith("warning:")]
    assert len(lines) == 1 and "time_step_factor" in lines[0]
    # every frame is baked, and the status says the motion broke a bound
    assert report["status"] == "unstable" and report["frames_written"] == 3
    assert report["warnings"] == [lines[0][len("warning: "):]]


def test_field_fields_far_below_auto_warn_of_their_forces(tmp_path, capsys):
    scene = Scene(particle_count=200, frames=2, resolution=32, solver="field", field_resolution=64)
    report = bake(uv_sphere(), scene, out_dir=tmp_path, device="cpu").report
    errors = report["errors"]
    # 64² puts 2.1 texels across a kernel here, a fifth of what "auto" would
    assert errors["field_kernel_texels"] < AUTO_KERNEL_TEXELS / 4
    assert errors["field_vs_pairwise_force_error"] > 0.05
    err = capsys.readouterr().err
    assert "kernels of" in err and "pressure force is" in err
    assert len(report["warnings"]) == 2 and "pressure force" in report["warnings"][1]
    assert report["status"] == "unstable"


def test_a_resumed_bake_keeps_the_bound_an_earlier_run_broke(tmp_path, capsys):
    # the warning and the maxima travel in the checkpoint: the resumed run's status is unstable too
    # (checkpoint_seconds=0 saves one every frame, the interrupted bake's last is resumed)
    scene = Scene(particle_count=300, frames=4, resolution=32, time_step_factor=4.0, fluids=[Fluid(drag=0.0)])
    first = bake(uv_sphere(), scene, out_dir=tmp_path / "whole", device="cpu").report
    stops = []

    def stop_after_frame_three(done, total):
        if done == 3 and not stops:
            stops.append(done)
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        bake(uv_sphere(), scene, out_dir=tmp_path / "resumed", device="cpu", checkpoint_seconds=0.0,
             progress=stop_after_frame_three)
    capsys.readouterr()
    resumed = bake(uv_sphere(), scene, out_dir=tmp_path / "resumed", device="cpu", resume=True).report
    assert resumed["resumed_at_frame"] >= 2 and resumed["status"] == first["status"] == "unstable"
    assert resumed["errors"]["speed_ratio"] == pytest.approx(first["errors"]["speed_ratio"], rel=1e-6)
    assert resumed["warnings"] == first["warnings"]
    # said on stderr when it broke, in the first run: not again on resuming
    assert "warning:" not in capsys.readouterr().err
