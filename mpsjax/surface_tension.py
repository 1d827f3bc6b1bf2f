"""Surface tension as the Laplace pressure on the free surface: the Dirichlet value of the PPE
on free-surface particles is p_s = sigma kappa instead of 0 (Young-Laplace, p_in - p_out =
sigma kappa; the usual MPS free-surface treatment of capillarity, e.g. Nomura et al. 2001,
"Numerical analysis of droplet breakup behavior using particle method", J. Nucl. Sci. Technol.
38, 1057, and Duan, Koshizuka & Oka 2003, who both set the free-surface pressure from a
particle curvature).  The interior pressure then carries the jump by construction, and the
pressure gradient along the surface (high at convex corners, low on flat sides) rounds a drop.

Curvature of free-surface particle i (pairs at r*, fluid neighbours only), two models
(``CURVATURES``, setting ``surface_tension.curvature``; docs/two_phase.md):
  * ``colour_fit``: outward normal nhat_i = -g_i/|g_i|, g_i = sum_j w(r_ij) r_ij/r_ij (the
    kernel-weighted colour gradient; g points into the liquid); kappa_i = (d - 1)
    sum_j w (nhat_j - nhat_i) . xi_ij / sum_j w |xi_ij|^2 over the free-surface neighbours
    (xi = P_i r_ij the tangential part: a scalar tangential fit of div nhat).  On a strained
    lattice its normals rotate 1.6-1.8 x the exact amount (the w/r weights, smoothed), and in 3D
    the scalar fit weights the principal curvatures by the neighbours' directions;
  * ``kernel_gradient``: g_i = -sum_j w'(r_ij) r_ij/r_ij, the SPH colour gradient
    sum_j V_j (c_j - c_i) grad W_ij (Brackbill, Kothe & Zemach 1992; Morris 2000, Int. J. Numer.
    Meth. Fluids 33, 333) with c = 1 in the liquid and 0 on the missing lattice sites
    outside (sum_j grad W_ij = 0 over a complete neighbourhood); kappa_i = tr(A_i Bn_i^-1),
    A = sum_j w (nhat_j - nhat_i) (x) xi_ij, Bn = sum_j w xi_ij (x) xi_ij + (tr B/(d-1)) nhat nhat:
    the least-squares tangential gradient of nhat (the renormalised-gradient idea of Randles &
    Libersky 1996 applied to div nhat: exact for any linear normal field whatever the
    neighbours' directions); the scalar fit above where the tangential neighbours span < d - 1
    directions.  In 2D the two fits coincide;
  * both: g smoothed ``NORMAL_SMOOTHING`` times over the fluid neighbours; kappa averaged over i
    and its free-surface neighbours (weights w, ``SMOOTHING`` passes), moved to the interface
    l0/2 outside the centres and clipped to |kappa| <= 1/l0;
  * the band (setting ``surface_tension.band_width``, ``model.curvature_band``): with width 0
    every free-surface particle counts fully; with width > 0 neighbour j weighs w s_j in the fit
    and in the smoothing passes, s_j = S(m_j/width) the smooth indicator of its free-surface
    margin (mpsjax.surface), so a particle entering the surface (m = 0+) takes the curvature of
    the surface layer around it instead of its own (that of a surface l0 deeper) and changes
    its neighbours' curvature continuously (docs/two_phase.md, "Surface tension").
"""
from __future__ import annotations

import jax.numpy as jnp

from . import operators as op
from . import surface as fs
from .state import FLUID

SMOOTHING = 2
NORMAL_SMOOTHING = 3
CURVATURES = ("colour_fit", "kernel_gradient")
# Bn's determinant (tr B/(d-1))^d times this or less: the tangential neighbours of i span fewer
# than d - 1 directions (a filament's tip), the scalar fit is used there
TENSOR_DET_MIN = 0.05


def _check(method):
    if method not in CURVATURES:
        raise ValueError(f"surface_tension.curvature: unknown model {method!r} "
                         f"({' | '.join(CURVATURES)})")


def normals(model, pairs, fluid, method="colour_fit"):
    """Outward unit normal (zero where undefined) of curvature model ``method`` (module
    docstring), smoothed ``NORMAL_SMOOTHING`` times over the fluid neighbours; and the fluid
    pair weights w."""
    _check(method)
    on = pairs.valid & fluid[:, None] & fluid[pairs.j]
    w = jnp.where(on, model.kernel.w(pairs.r, model.re_n), 0.0)
    if method == "colour_fit":
        weight = w / pairs.r
    else:   # the SPH colour gradient -sum w'(r) r_ij/r (Morris 2000), w' <= 0
        weight = -jnp.where(on, model.kernel.dw(pairs.r, model.re_n), 0.0) / pairs.r
    g = jnp.sum(weight[..., None] * pairs.rij, axis=1)
    for _ in range(NORMAL_SMOOTHING):
        g = g + jnp.sum(w[..., None] * op.gather(g, pairs), axis=1)
    g2 = jnp.sum(g * g, axis=-1)
    ok = fluid & (g2 > 0)
    gabs = jnp.sqrt(jnp.where(ok, g2, 1.0))   # sqrt only of g2 > 0: a finite derivative everywhere
    return jnp.where(ok[:, None], -g / gabs[:, None], 0.0), w


def band_weight(model, pairs, band, margin=None):
    """s_i in [0, 1] of the free-surface particles ``band`` (0 elsewhere): 1 with
    ``model.curvature_band`` = 0, else the smooth indicator S(m_i/width) of the free-surface
    margin m_i (mpsjax.surface; m = 0 where a particle enters the surface): ``margin`` where the
    caller has it (the step), else computed on ``pairs``."""
    if model.curvature_band == 0:
        return band.astype(pairs.r.dtype)
    m = margin
    if m is None:
        m = fs.margin(model, pairs, op.number_density(pairs, model.kernel, model.re_n), pairs.valid)
    return jnp.where(band, fs.indicator(m, model.curvature_band), 0.0)


def _divergence(model, pairs, nhat, band, w, tensor, s):
    """(div nhat, ok) at the free-surface particles (module docstring): the scalar fit
    (d - 1) tr A/tr B, or with ``tensor`` tr(A Bn^-1) where Bn is regular; ok where the
    tangential neighbours carry enough weight.  Neighbour j weighs w s_j (``band_weight``)."""
    d, l0 = model.dim, model.spacing
    on = band[pairs.j] & band[:, None]
    wb = jnp.where(on, w * s[pairs.j], 0.0)                     # free-surface pairs
    en = jnp.sum(pairs.rij * nhat[:, None, :], axis=-1)
    xi = pairs.rij - en[..., None] * nhat[:, None, :]                     # tangential r_ij
    dn = op.gather(nhat, pairs) - nhat[:, None, :]
    tr_a = jnp.sum(wb * jnp.sum(dn * xi, axis=-1), axis=1)
    tr_b = jnp.sum(wb * jnp.sum(xi * xi, axis=-1), axis=1)
    tr_b_all = jnp.sum(jnp.where(on, w, 0.0) * jnp.sum(xi * xi, axis=-1), axis=1)
    # against a lattice neighbour's weight w(l0), not the largest w of the state (which jumps
    # whenever any two particles anywhere come closer than l0)
    w_l0 = model.kernel.w(jnp.asarray(l0, w.dtype), model.re_n)
    ok = band & (tr_b_all > 0.25 * l0 ** 2 * w_l0) & (tr_b > 0)
    scalar = jnp.where(ok, (d - 1) * tr_a / jnp.where(ok, tr_b, 1.0), 0.0)
    if not tensor or d == 2:             # in 2D tr(A Bn^-1) = tr A/tr B exactly
        return scalar, ok
    a = jnp.einsum("nk,nka,nkb->nab", wb, dn, xi)
    bn = (jnp.einsum("nk,nka,nkb->nab", wb, xi, xi)
          + (tr_b / (d - 1))[:, None, None] * nhat[:, :, None] * nhat[:, None, :])
    adj, det = op.adjugate_det(bn)
    regular = ok & (det > TENSOR_DET_MIN * (tr_b / (d - 1)) ** d)
    full = jnp.einsum("nab,nba->n", a, adj) / jnp.where(regular, det, 1.0)
    return jnp.where(regular, full, scalar), ok


def curvature(model, pairs, fluid, surface, method=None, margin=None):
    """kappa_i on the free-surface fluid particles (0 elsewhere), module docstring; ``method``
    one of ``CURVATURES`` (default: the model's ``curvature``); ``margin``: the free-surface
    margin on ``pairs`` if the caller has it (``band_weight``)."""
    method = method or model.curvature
    d, l0 = model.dim, model.spacing
    band = fluid & surface
    nhat, w = normals(model, pairs, fluid, method)
    s = band_weight(model, pairs, band, margin)
    kappa, ok = _divergence(model, pairs, nhat, band, w, method == "kernel_gradient", s)
    w_self = model.kernel.w(jnp.asarray(l0, w.dtype), model.re_n) * s
    for _ in range(SMOOTHING):
        ws = jnp.where(ok[pairs.j] & ok[:, None], w * s[pairs.j], 0.0)
        total = w_self + jnp.sum(ws, axis=1)
        kappa = jnp.where(ok & (total > 0), (w_self * kappa + jnp.sum(
            ws * op.gather(kappa, pairs), axis=1)) / jnp.where(total > 0, total, 1.0), 0.0)
    # the interface lies l0/2 outside the surface particles' centres: curvature of that offset
    # surface (radius 1/kappa + l0/2 per principal direction, d - 1 of them)
    kappa = kappa / jnp.maximum(1.0 + kappa * l0 / (2 * (d - 1)), 0.5)
    return jnp.clip(kappa, -1.0 / l0, 1.0 / l0)


def laplace_pressure(model, params, state, pairs, surface, margin=None):
    """Dirichlet values of the PPE: sigma kappa on free-surface fluid particles, 0 elsewhere
    (``pairs`` at the positions the PPE is solved at; ``margin`` the step's free-surface margin
    on them, so the curvature band does not compute it again)."""
    if "surface_tension" not in params:
        raise ValueError("effect 'surface_tension' needs params['surface_tension'] "
                         "(config key fluid.surface_tension; model.make_params(surface_tension=))")
    fluid = state.active & (state.kind == FLUID)
    kappa = curvature(model, pairs, fluid, surface, margin=margin)
    return jnp.where(fluid & surface, params["surface_tension"] * kappa, 0.0)
