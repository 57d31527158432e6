"""Smoothing kernels of the paper, normalised in two dimensions (Moro et al. 2007, appendix).

The fluid lives on a surface, so a kernel integrates to one over a disc of radius ``h`` in the
tangent plane, not over a ball. Distances ``r`` are 3D chord lengths between points on the
surface; for ``h`` small against the radius of curvature they equal the geodesic distance of the
paper, ``||J (u_i - u_j)||``, to second order.

Normalisation constants are computed once on the host, one function per constant, and handed to
the kernels (as Warp's SPH example does) so the device code never recomputes ``pi h^8``.
"""

import math

import warp as wp


def poly6_constant(h: float) -> float:
    """:math:`4 / (\\pi h^8)`, the 2D normalisation of :math:`W_{poly6}`."""
    return 4.0 / (math.pi * h**8)


def spiky_gradient_constant(h: float) -> float:
    """:math:`-30 / (\\pi h^5)`, from :math:`W_{spiky} = 10/(\\pi h^5)(h-r)^3` differentiated in r."""
    return -30.0 / (math.pi * h**5)


def viscosity_laplacian_constant(h: float) -> float:
    """:math:`40 / (\\pi h^5)`, the customary 2D Laplacian of :math:`W_{vis}` (the paper's footnote)."""
    return 40.0 / (math.pi * h**5)


@wp.func
def w_poly6(r: float, h: float, poly6: float):
    """Density kernel :math:`W_{poly6}(r, h) = 4/(\\pi h^8) (h^2 - r^2)^3` for r < h."""
    if r >= h:
        return 0.0
    q = h * h - r * r
    return poly6 * q * q * q


@wp.func
def grad_w_spiky(x_ij: wp.vec3, r: float, h: float, spiky_grad: float):
    """Gradient of :math:`W_{spiky}` with respect to x_i: :math:`-30/(\\pi h^5) (h - r)^2 \\hat{x}_{ij}`."""
    if r >= h or r <= 1.0e-12 * h:
        return wp.vec3(0.0)
    q = h - r
    return (spiky_grad * q * q / r) * x_ij


@wp.func
def lap_w_viscosity(r: float, h: float, visc_lap: float):
    """Laplacian of :math:`W_{vis}`, :math:`40/(\\pi h^5) (h - r)` (2D form, singular term dropped)."""
    if r >= h:
        return 0.0
    return visc_lap * (h - r)
