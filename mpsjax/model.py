"""The static description of a simulation (what the jitted step is traced from) and its
differentiable parameters."""
from __future__ import annotations

import dataclasses
from typing import Tuple

import jax.numpy as jnp

from . import kernels, operators
from .scheme import Scheme


@dataclasses.dataclass(frozen=True)
class Model:
    """Everything static about a run.  ``effects`` names exactly the explicit forces the scene
    asked for; the step is composed from them at trace time (mpsjax.effects)."""

    scheme: Scheme
    dim: int
    spacing: float                 # l0
    re_n: float                    # radius for number density, gradient, Dn/Dt, AC
    re_lap: float                  # radius for the Laplacians (PPE and viscosity)
    lc_n: operators.LatticeConstants
    lc_lap: operators.LatticeConstants
    effects: Tuple[str, ...]
    surface_threshold: float       # beta_fs
    ecs_gamma: float
    gc_det_min: float
    cg_tolerance: float
    cg_max_iterations: int
    ac_distance_ratio: float       # the 0.99 l0 switch of eq. 18
    courant: float
    dt_min: float
    dt_max: float
    viscous_number: float
    preconditioner: str = "jacobi"  # PCG: jacobi | two_level (pressure.two_level)
    coarse_cell: float = 0.0        # two_level: aggregate cell size [m]
    coarse_size: int = 0            # two_level: number of aggregates (static; extra cells merge)
    surface_detection: str = "number_density"   # mpsjax.surface.DETECTIONS
    surface_width: float = 0.0      # band of the smooth Dirichlet condition (0: hard switch)
    surface_asymmetry: float = 0.2  # a_th of the 'asymmetry' detection
    density_relaxation: float = 0.0  # gamma of the mixed source (0: the scheme's source alone)
    switch_width: float = 0.0       # GC det and ECS gamma switches blended (relative width)
    ac_switch_width: float = 0.0    # eq. 18's distance switch blended over this many l0
    shifting_max: float = 0.2       # |dr| < shifting_max l0 (effect 'shifting')
    period: tuple = ()              # per axis a periodic box length or 0; () none (neighbors)

    @property
    def kernel(self) -> kernels.Kernel:
        return kernels.KERNELS[self.scheme.kernel]

    @property
    def r_search(self) -> float:
        return max(self.re_n, self.re_lap)

    @property
    def far(self) -> float:
        return 10.0 * self.r_search


def make_params(density, viscosity, gravity, alpha, beta, sound_speed, dtype,
                surface_tension=0.0, shifting=0.0):
    """The continuous parameters of a run as a pytree of arrays (differentiable, vmappable);
    ``surface_tension`` is sigma [N/m] of the 'surface_tension' effect, ``shifting`` the
    coefficient A of the 'shifting' effect."""
    return dict(
        density=jnp.asarray(density, dtype),
        viscosity=jnp.asarray(viscosity, dtype),
        gravity=jnp.asarray(gravity, dtype),
        alpha=jnp.asarray(alpha, dtype),
        beta=jnp.asarray(beta, dtype),
        sound_speed=jnp.asarray(sound_speed, dtype),
        surface_tension=jnp.asarray(surface_tension, dtype),
        shifting=jnp.asarray(shifting, dtype),
    )
