"""Cohesion and surface tension: a pairwise force whose line tension follows from its integral.

A fluid on a surface is a film: its density is areal [kg/m^2], its pressure a force per length of
a line drawn in it [N/m], and its edge has a *line tension* :math:`\\sigma` [N = J/m], the work it
takes to lengthen the edge by one metre. A round patch of radius R then holds the pressure
:math:`\\Delta p = \\sigma / R` (Laplace's law in two dimensions), and a patch of any other shape
pulls itself round. Each fluid's ``surface_tension`` in the scene is this :math:`\\sigma`.

The force is pairwise-force SPH (Tartakovsky & Meakin 2005, "Modeling of surface tension and
contact angles with smoothed particle hydrodynamics", Phys. Rev. E 72; Tartakovsky & Panchenko
2016, J. Comput. Phys. 305), the cohesion half of Akinci, Akinci & Teschner 2013 ("Versatile
surface tension and adhesion for SPH fluids"): particles i, j of areas :math:`V = m/\\rho_0` share
the pair energy :math:`u_{ij} = V_i V_j\\, \\sigma_{ij}\\, \\epsilon(r_{ij})`, with the shape

.. math:: \\epsilon(r) = \\frac{1}{Z h^3} (1 - q)^3 (s - q), \\qquad q = r/h < 1,

and the force on i is :math:`F_i = -\\partial u_{ij} / \\partial x_i`, i.e. the acceleration

.. math:: a_i = \\sum_j \\sigma_{ij} \\frac{m_j}{\\rho_{0,i}\\rho_{0,j}} \\frac{1}{Z h^4} (1 - q)^2 (3s + 1 - 4q)\\, \\hat x_{ij},

repulsive closer than :math:`q = (3s+1)/4`, attractive beyond, smooth where it ends. The pair
terms are equal and opposite, so momentum is conserved to round-off. The two constants s and Z
follow from two conditions (derived, not fitted; :func:`hexagonal_pair_shape`):

- *No pressure in the bulk.* A pair force adds the virial pressure
  :math:`\\frac{n}{4} \\sum_j r_j f(r_j)` (n the number density, the sum over one particle's neighbours)
  inside the fluid, which the equation of state would have to take up by compressing the film.
  s makes that sum zero.
- *The edge's tension is* :math:`\\sigma`. Cutting the film along a line and pulling the halves apart
  frees the pair energy across the cut and makes two edges: a pair of separation :math:`d_j` crosses a
  unit length of a cut with normal e in :math:`n |d_j \\cdot e|` places, whose mean over the cut's
  directions is :math:`2 n r_j / \\pi`, so :math:`2\\sigma = -\\frac{n}{\\pi} \\sum_j r_j u_j` and
  :math:`\\sigma = -\\sigma_{ij}\\, \\frac{n V^2}{2\\pi} \\sum_j r_j \\epsilon(r_j)`. Z makes that :math:`\\sigma_{ij}`.

Both sums run over the particles' real neighbours, not a mean field. Particles at rest in the
film lie in a hexagonal packing (the measured pair distribution of a resting drop peaks at 1.07
and 1.86 spacings: docs/ACCURACY.md, "Surface tension"), so the sums are the hexagonal lattice's
at the film's h = 2 spacings: six neighbours at q = 0.537, six at q = 0.931, which give s = 0.403
and Z = 1.714e-3. The mean field (pair distribution 1 everywhere: sums become integrals) gives
s = 1/3, Z = 1/630 instead, and was measured first: on the packing its shape's virial is not
zero but about :math:`-6\\sigma/h`, which compressed a resting drop by 12% and put 25 to 69 times the
Laplace pressure in it.

Two fluids meet with :math:`\\sigma_{ij} = (\\sigma_i + \\sigma_j)/2`, so no tension acts between them
(their interfacial tension :math:`\\sigma_i + \\sigma_j - 2\\sigma_{ij}` is zero): paints run side by
side and mix where they meet as before; a fluid without tension is held by one with half.

The time step: capillary waves of wavenumber k on the edge of a film of areal density
:math:`\\rho` run at :math:`\\omega^2 = \\sigma k^3 / \\rho` (the 2D form of the deep-water dispersion); an
explicit step resolves the shortest, :math:`k = \\pi/\\Delta x` with :math:`\\Delta x` the spacing, when
:math:`\\Delta t < \\sqrt{\\rho\\, \\Delta x^3 / (2 \\pi \\sigma)}` (Brackbill, Kothe & Zemach 1992, eq. 61, the
areal density and line tension in place of the volume density and surface tension).

Where the sums run. The neighbour solver's own neighbours: its lists on the CPU, its sorted cells
on a GPU (launches only). The field solver has no neighbours: this force sorts the particles
into cells of its own each step (:class:`~flowtex.solvers.cells.SortedCells`, launches only) and
sums over them, the one pairwise pass of that solver (docs/PERFORMANCE.md has its cost).
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from flowtex.particles import ParticleModel
from flowtex.solvers.cells import SortedCells, SortedCellsArrays, cell_of_point, row_span
from flowtex.sph import counts_as_neighbor, in_plane, poly6_constant
from flowtex.state import Control, State
from flowtex.surface import Surface

def hexagonal_pair_shape(smoothing_per_spacing: float) -> tuple[float, float]:
    """The pair shape's s and Z (the module's docstring) for particles in a hexagonal packing of
    one unit of area each, h = ``smoothing_per_spacing``: s zeroes the bulk virial
    :math:`\\sum_j q_j (1-q_j)^2 (3s + 1 - 4q_j)`, Z makes the cut's tension
    :math:`-\\frac{n V^2}{2\\pi h^2 Z} \\sum_j q_j (1-q_j)^3 (s - q_j)` one, with n = 1 and V the area
    :math:`1/\\sum_j W_{poly6}` that the particles' mass gives each at rest density (flowtex.particles)."""
    h = smoothing_per_spacing
    pitch = math.sqrt(2.0 / math.sqrt(3.0))  # nearest neighbours' distance at unit area per particle
    reach = int(h / pitch) + 2
    row, column = np.meshgrid(np.arange(-reach, reach + 1), np.arange(-reach, reach + 1), indexing="ij")
    points = np.stack([(column + 0.5 * (row % 2)) * pitch, row * math.sqrt(3.0) / 2.0 * pitch], axis=-1)
    r = np.linalg.norm(points.reshape(-1, 2), axis=1)
    area = 1.0 / np.sum(poly6_constant(h) * np.clip(h * h - r * r, 0.0, None) ** 3)
    q = r[(r > 0.0) & (r < h)] / h
    shape = -np.sum(q * (1 - q) ** 2 * (1 - 4 * q)) / (3.0 * np.sum(q * (1 - q) ** 2))
    norm = -area**2 / (2.0 * math.pi * h * h) * np.sum(q * (1 - q) ** 3 * (shape - q))
    return float(shape), float(norm)


def capillary_time_step(spacing: float, tension_per_density: float) -> float:
    """:math:`\\sqrt{\\Delta x^3 / (2\\pi\\, \\sigma/\\rho)}`, the capillary wave limit (Brackbill et al. 1992)."""
    return math.sqrt(spacing**3 / (2.0 * math.pi * tension_per_density))


def cohesion_constant(h: float, norm: float) -> float:
    """:math:`1 / (Z h^4)`, the force of the pair shape :math:`-\\epsilon'(r) = (1-q)^2 (3s + 1 - 4q) / (Z h^4)`."""
    return 1.0 / (norm * h**4)


@wp.func
def cohesion_pair_accel(x_ij: wp.vec3, tension_ij: float, m_j: float, rest_i: float, rest_j: float, h: float,
                        cohesion: float, shape: float):
    """One neighbour's acceleration on i, :math:`\\sigma_{ij} \\frac{m_j}{\\rho_{0,i}\\rho_{0,j}} \\frac{1}{Z h^4} (1-q)^2 (3s+1-4q)\\, \\hat x_{ij}`
    (``cohesion`` is :func:`cohesion_constant`, ``shape`` is s); times :math:`m_i` it is antisymmetric in i, j."""
    r = wp.length(x_ij)
    if r >= h or r <= 1.0e-12 * h:
        return wp.vec3(0.0)
    q = r / h
    s = 1.0 - q
    return (tension_ij * m_j / (rest_i * rest_j) * cohesion * s * s * (3.0 * shape + 1.0 - 4.0 * q) / r) * x_ij


@wp.kernel
def add_cohesion_lists(
    particle_x: wp.array(dtype=wp.vec3),
    particle_face: wp.array(dtype=wp.int32),
    particle_fluid: wp.array(dtype=wp.int32),
    neighbor_count: wp.array(dtype=wp.int32),
    neighbor_index: wp.array2d(dtype=wp.int32),
    face_normal: wp.array(dtype=wp.vec3),
    fluid_mass: wp.array(dtype=float),
    fluid_rest_density: wp.array(dtype=float),
    fluid_tension: wp.array(dtype=float),
    h: float,
    cohesion: float,
    shape: float,
    particle_accel: wp.array(dtype=wp.vec3),
):
    """Adds each particle's cohesion (:func:`cohesion_pair_accel`) over the neighbour solver's
    lists, in its tangent plane; two fluids pair with the mean of their tensions."""
    i = wp.tid()
    x = particle_x[i]
    fluid = particle_fluid[i]
    rest = fluid_rest_density[fluid]
    tension = fluid_tension[fluid]
    accel = wp.vec3(0.0)
    for k in range(neighbor_count[i]):
        j = neighbor_index[i, k]
        fluid_j = particle_fluid[j]
        accel += cohesion_pair_accel(x - particle_x[j], 0.5 * (tension + fluid_tension[fluid_j]), fluid_mass[fluid_j],
                                     rest, fluid_rest_density[fluid_j], h, cohesion, shape)
    particle_accel[i] = particle_accel[i] + in_plane(accel, face_normal[particle_face[i]])


@wp.kernel
def add_cohesion_sorted(
    cells: SortedCellsArrays,
    fluid_mass: wp.array(dtype=float),
    fluid_rest_density: wp.array(dtype=float),
    fluid_tension: wp.array(dtype=float),
    h: float,
    cohesion: float,
    shape: float,
    particle_accel: wp.array(dtype=wp.vec3),
):
    """:func:`add_cohesion_lists` over particles sorted by cell (cells h wide), nine rows of three
    cells around each, as the neighbour solver's sorted passes read them; each particle's result
    is added in its own place."""
    k = wp.tid()
    x = cells.x[k]
    n = cells.normal[k]
    fluid = cells.fluid[k]
    rest = fluid_rest_density[fluid]
    tension = fluid_tension[fluid]
    accel = wp.vec3(0.0)
    cell = cell_of_point(x, cells.lower, cells.inv_cell, cells.dims)
    for row in range(9):
        span = row_span(cells, cell, row)
        for j in range(span[0], span[1]):
            x_ij = x - cells.x[j]
            if wp.dot(x_ij, x_ij) >= h * h or j == k:
                continue
            if not counts_as_neighbor(n, cells.normal[j]):
                continue
            fluid_j = cells.fluid[j]
            accel += cohesion_pair_accel(x_ij, 0.5 * (tension + fluid_tension[fluid_j]), fluid_mass[fluid_j], rest,
                                         fluid_rest_density[fluid_j], h, cohesion, shape)
    i = cells.sorted_particle[k]
    particle_accel[i] = particle_accel[i] + in_plane(accel, n)


class SurfaceTension:
    """The cohesion pass (a :class:`~flowtex.solvers.base.SurfaceForce`), built only when some
    fluid has a surface tension: one launch over the pairs (and, in the field solver, the sort
    into cells before it).

    Args:
        surface: The static surface.
        particles: The particles' constants.
        line_tension: Each fluid's line tension :math:`\\sigma` [N], shape (F,).
        own_cells: Sort the particles into cells of this pass's own (a solver without
            neighbours: the field solver) instead of reading the solver's.
    """

    name = "tension"

    def __init__(self, surface: Surface, particles: ParticleModel, line_tension, *, own_cells: bool):
        self.particles = particles
        self.device = surface.device
        mpu = particles.meters_per_simulation_unit
        sigma = np.asarray(line_tension, dtype=np.float64)
        # sigma / rho0 is m^3/s^2; the model's rest density is the scene's number, so sigma in
        # the model's units is sigma / mpu^3
        self.fluid_tension = wp.array(sigma / mpu**3, dtype=float, device=self.device)
        self.tension_per_density_max = float(np.max(sigma / particles.host_fluid.rest_density)) / mpu**3
        self.shape, norm = hexagonal_pair_shape(particles.smoothing_length / particles.spacing)
        self.cohesion = cohesion_constant(particles.smoothing_length, norm)
        self.cells = SortedCells(surface, particles.particle_count, particles.smoothing_length) if own_cells else None
        self.face_normal = surface.face_normal

    @staticmethod
    def build(surface: Surface, particles: ParticleModel, scene) -> SurfaceTension | None:
        """The pass for ``scene``, or None when no fluid has a surface tension."""
        sigma = [fluid.surface_tension for fluid in scene.fluids]
        if max(sigma) <= 0.0:
            return None
        return SurfaceTension(surface, particles, sigma, own_cells=scene.solver == "field")

    def time_step_limits(self) -> dict[str, float]:
        """The capillary wave limit [s] (:func:`capillary_time_step`), for the step planner."""
        return {"tension": capillary_time_step(self.particles.spacing, self.tension_per_density_max)}

    def add(self, solver, state: State, particle_accel: wp.array, control: Control) -> None:
        """Adds the cohesion of every particle of ``state`` to ``particle_accel``."""
        p = self.particles
        constants = [p.fluid_mass, p.fluid_rest_density, self.fluid_tension, p.smoothing_length, self.cohesion, self.shape]
        cells = self.cells if self.cells is not None else solver.sorted_cells
        if cells is None:
            wp.launch(add_cohesion_lists, dim=p.particle_count,
                      inputs=[state.particle_x, state.particle_face, p.particle_fluid, solver.neighbor_count,
                              solver.neighbor_index, self.face_normal, *constants],
                      outputs=[particle_accel], device=self.device)
            return
        if self.cells is not None:
            self.cells.build(state, p.particle_fluid, self.face_normal)
        wp.launch(add_cohesion_sorted, dim=p.particle_count, inputs=[cells.arrays, *constants],
                  outputs=[particle_accel], device=self.device)
