"""Surface tension as the Laplace pressure on the free surface: the Dirichlet value of the PPE
on free-surface particles is p_s = sigma kappa instead of 0 (Young-Laplace, p_in - p_out =
sigma kappa; the usual MPS free-surface treatment of capillarity, e.g. Nomura et al. 2001,
"Numerical analysis of droplet breakup behavior using particle method", J. Nucl. Sci. Technol.
38, 1057, and Duan, Koshizuka & Oka 2003, who both set the free-surface pressure from a
particle curvature).  The interior pressure then carries the jump by construction, and the
pressure gradient along the surface (high at convex corners, low on flat sides) rounds a drop.

Curvature of free-surface particle i (module functions, pairs at r*, fluid neighbours only):
  * outward normal nhat_i = -g_i/|g_i|, g_i = sum_j w(r_ij) r_ij/r_ij summed once more over the
    neighbours (smoothed colour-function gradient; g points into the liquid);
  * a weighted least-squares fit of the free-surface neighbours j (and i itself) in the frame
    of nhat_i:  eta = a + b . xi - (c/2) |xi|^2,  xi = P_i r_ij (tangential), eta = nhat_i . r_ij,
    weights w(r_ij); kappa_i = (d - 1) c  (c = 1/R for a circle, a sphere gives 2/R);
  * kappa averaged over i and its free-surface neighbours (weights w, ``SMOOTHING`` passes) and
    clipped to |kappa| <= 1/l0 (a particle cannot resolve a smaller radius).
"""
from __future__ import annotations

import jax.numpy as jnp

from . import operators as op
from .state import FLUID

SMOOTHING = 2
NORMAL_SMOOTHING = 3


def normals(model, pairs, fluid):
    """Outward unit normal (zero where undefined) from the kernel-weighted colour gradient,
    smoothed ``NORMAL_SMOOTHING`` times over the fluid neighbours (module docstring)."""
    on = pairs.valid & fluid[:, None] & fluid[pairs.j]
    w = jnp.where(on, model.kernel.w(pairs.r, model.re_n), 0.0)
    e = pairs.rij / pairs.r[..., None]
    g = jnp.sum(w[..., None] * e, axis=1)
    for _ in range(NORMAL_SMOOTHING):
        g = g + jnp.sum(w[..., None] * op.gather(g, pairs), axis=1)
    g2 = jnp.sum(g * g, axis=-1)
    ok = fluid & (g2 > 0)
    gabs = jnp.sqrt(jnp.where(ok, g2, 1.0))   # sqrt only of g2 > 0: a finite derivative everywhere
    return jnp.where(ok[:, None], -g / gabs[:, None], 0.0), w


def curvature(model, pairs, fluid, surface):
    """kappa_i on the free-surface fluid particles (0 elsewhere), module docstring."""
    d, l0 = model.dim, model.spacing
    band = fluid & surface
    nhat, w = normals(model, pairs, fluid)
    wb = jnp.where(band[pairs.j] & band[:, None], w, 0.0)
    en = jnp.sum(pairs.rij * nhat[:, None, :], axis=-1)
    xi = pairs.rij - en[..., None] * nhat[:, None, :]                     # tangential r_ij
    dn = op.gather(nhat, pairs) - nhat[:, None, :]
    num = jnp.sum(wb * jnp.sum(dn * xi, axis=-1), axis=1)
    den = jnp.sum(wb * jnp.sum(xi * xi, axis=-1), axis=1)
    ok = band & (den > 0.25 * l0 ** 2 * jnp.max(w))
    kappa = jnp.where(ok, (d - 1) * num / jnp.where(ok, den, 1.0), 0.0)
    w_self = model.kernel.w(jnp.asarray(l0, w.dtype), model.re_n)
    for _ in range(SMOOTHING):
        ws = jnp.where(ok[pairs.j] & ok[:, None], w, 0.0)
        kappa = jnp.where(ok, (w_self * kappa + jnp.sum(ws * op.gather(kappa, pairs), axis=1))
                          / (w_self + jnp.sum(ws, axis=1)), 0.0)
    # the interface lies l0/2 outside the surface particles' centres: curvature of that offset
    # surface (radius 1/kappa + l0/2 per principal direction, d - 1 of them)
    kappa = kappa / jnp.maximum(1.0 + kappa * l0 / (2 * (d - 1)), 0.5)
    return jnp.clip(kappa, -1.0 / l0, 1.0 / l0)


def laplace_pressure(model, params, state, pairs, surface):
    """Dirichlet values of the PPE: sigma kappa on free-surface fluid particles, 0 elsewhere
    (``pairs`` at the positions the PPE is solved at)."""
    if "surface_tension" not in params:
        raise ValueError("effect 'surface_tension' needs params['surface_tension'] "
                         "(config key fluid.surface_tension; model.make_params(surface_tension=))")
    fluid = state.active & (state.kind == FLUID)
    kappa = curvature(model, pairs, fluid, surface)
    return jnp.where(fluid & surface, params["surface_tension"] * kappa, 0.0)
