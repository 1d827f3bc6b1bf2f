"""The pressure Poisson equation: source terms (eqs. 7, 9/14, 11), matrix-free operator and a
jitted preconditioned CG (Jacobi, or the two-level aggregation preconditioner) under
``jax.lax.custom_linear_solve`` (implicit gradients).

Sign convention (method notes item 1): compression must raise the pressure, so with the
Laplacian <lap p>_i = sum_j a_ij (p_j - p_i) we solve  -<lap p>_i = (rho/dt) S_i  where S_i > 0
for compression:
  standard (Koshizuka & Oka 1996, eq. 7):  S = (n* - n0) / (n0 dt)
  HS (Khayyer & Gotoh 2009, eq. 9/14):     S = (Dn/Dt)* / n0
  ECS (Khayyer & Gotoh 2011, eq. 11):      S = HS + |(n^k - n_r)/n_r| (Dn/Dt)^k / n0
                                                + |dt (Dn/Dt)^k / n0| (n^k - n_r)/(n_r dt)
  with n_r = n0 where n^k > gamma n0 and n_r = (n_i)_s (the particle's initial number density)
  otherwise.
Dirichlet p = 0 on free-surface particles (or given values: ``solve(known=)``, surface tension);
dummy particles carry no pressure.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from .surface import smoothstep


def source_standard(n_star, n0, dt):
    """Eq. 7 (sign per method notes): S = (n* - n0)/(n0 dt)."""
    return (n_star - n0) / (n0 * dt)


def source_hs(dndt_star, n0_div):
    """Eq. 9 (2D) / 14 (3D): S = (Dn/Dt)*/n0."""
    return dndt_star / n0_div


def source_ecs(dndt_star, dndt_k, n_k, n_init, n0, n0_div, gamma, dt, width=0.0):
    """Eq. 11: HS plus the two error-compensating parts of Khayyer & Gotoh (2011); ``width`` > 0
    blends n_r between (n_i)_s and n0 over n^k/n0 in gamma +- width/2 instead of switching."""
    n_s = jnp.maximum(n_init, 1e-12 * n0)
    if width == 0:
        n_ref = jnp.where(n_k > gamma * n0, n0, n_s)
    else:
        chi = smoothstep((n_k / n0 - gamma) / width + 0.5)
        n_ref = chi * n0 + (1.0 - chi) * n_s
    dev = (n_k - n_ref) / n_ref
    rate = dndt_k / n0_div
    return dndt_star / n0_div + jnp.abs(dev) * rate + jnp.abs(dt * rate) * dev / dt


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SolveInfo:
    iterations: jax.Array
    residual: jax.Array   # ||b - A p|| / ||b|| (0 when b = 0)
    converged: jax.Array


def _pcg(matvec, b, x0, precond, tol, maxiter, restarts=3):
    """Preconditioned conjugate gradients (``precond``: r -> M^-1 r, symmetric positive
    definite); stops at ||b - A x|| <= tol ||b|| or on breakdown.

    CG updates its residual by a recurrence, which in float32 drifts below the true one (on
    the swirl and dam-break PPEs it reaches 1e-8 while ||b - A x|| / ||b|| stays at 4e-6 to
    2e-5).  So the stop is judged on the true residual, recomputed when the recurrence says
    converged, and CG restarts from there (residual replacement) up to ``restarts`` times while
    iterations remain.  The reported residual is the true one."""
    bnorm = jnp.sqrt(jnp.vdot(b, b))
    thresh = tol * bnorm

    def cond(c):
        x, r, z, p, rz, k, bad = c
        return (k < maxiter) & (jnp.sqrt(jnp.vdot(r, r)) > thresh) & ~bad

    def body(c):
        x, r, z, p, rz, k, bad = c
        ap = matvec(p)
        pap = jnp.vdot(p, ap)
        bad = ~(pap > 0)  # indefinite or singular operator: stop, reported as not converged
        alpha = jnp.where(bad, 0.0, rz / jnp.where(bad, 1.0, pap))
        x = x + alpha * p
        r = r - alpha * ap
        z = precond(r)
        rz_new = jnp.vdot(r, z)
        beta = rz_new / jnp.where(rz == 0, 1.0, rz)
        return x, r, z, z + beta * p, rz_new, k + 1, bad

    def outer_cond(c):
        x, r, k, bad, m = c
        return (jnp.sqrt(jnp.vdot(r, r)) > thresh) & (k < maxiter) & ~bad & (m <= restarts)

    def outer_body(c):
        x, r, k, bad, m = c
        z = precond(r)
        x, *_rest, k, bad = jax.lax.while_loop(cond, body, (x, r, z, z, jnp.vdot(r, z), k, bad))
        return x, b - matvec(x), k, bad, m + 1

    x, r, k, bad, _ = jax.lax.while_loop(
        outer_cond, outer_body,
        (x0, b - matvec(x0), jnp.asarray(0, jnp.int32), jnp.asarray(False), jnp.asarray(0)))
    rnorm = jnp.sqrt(jnp.vdot(r, r))
    res = jnp.where(bnorm > 0, rnorm / jnp.where(bnorm > 0, bnorm, 1.0), 0.0)
    return x, SolveInfo(iterations=k, residual=res, converged=(rnorm <= thresh) & ~bad)


def make_operator(a, j, unknown, penalty=None):
    """Matrix-free PPE operator A p = -<lap p> (+ diag(penalty) p) on unknown rows, identity
    elsewhere.

    a: (N, K) Laplacian pair coefficients, already masked to pressure-carrying pairs; j: (N, K)
    neighbour indices.  Symmetric whenever a is (a depends on |r_ij| only); a penalty >= 0 keeps
    it positive definite."""
    diag = jnp.sum(a, axis=1)
    aj = jnp.where(unknown[j], a, 0.0)
    d_known = diag - jnp.sum(aj, axis=1)     # couplings to Dirichlet (free-surface) neighbours
    if penalty is not None:
        d_known = d_known + penalty
        diag = diag + penalty

    def matvec(x):
        # in differences, sum_j a_ij (x_i - x_j): for a smooth x these are small and nearly
        # exact, where diag x_i - sum_j a_ij x_j cancels large terms (in float32 that capped the
        # reachable residual at ~eps cond(A), 2e-5 on a 60 x 60 patch)
        off = jnp.sum(aj * (x[:, None] - x[j]), axis=1)  # scalar gather
        return jnp.where(unknown, off + d_known * x, x)

    minv = jnp.where(unknown & (diag > 0), 1.0 / jnp.where(diag > 0, diag, 1.0), 1.0)
    return matvec, minv


def coarse_grid(position, mask, spacing, coarse_cell, max_size=800):
    """Host-side sizing of the two-level preconditioner: the aggregate cell size h (at least
    ``coarse_cell`` l0, grown until at most ``max_size`` cells are occupied) and the static
    number of aggregates M (1.5 x the occupied cells, room for the flow to spread)."""
    import numpy as np
    x = np.asarray(position)[np.asarray(mask)]
    d = x.shape[1]
    h = coarse_cell * spacing
    for _ in range(20):
        count = len(np.unique(np.floor(x / h).astype(np.int64), axis=0))
        if count <= max_size:
            break
        h *= (count / max_size) ** (1.0 / d) * 1.01
    return h, int(np.ceil(1.5 * count)) + 8


def aggregates(position, mask, h, size):
    """Aggregate id of every particle: the rank of its cell of side ``h`` among the occupied
    cells (cells beyond ``size`` share the last id); particles outside ``mask`` get ``size``."""
    c = jnp.floor(position / h).astype(jnp.int64)
    big = jnp.asarray(1 << 40, jnp.int64)
    c = c - jnp.min(jnp.where(mask[:, None], c, big), axis=0)
    c = jnp.where(mask[:, None], c, 0)
    dims = jnp.max(c, axis=0) + 1
    key = c[:, -1]
    for ax in range(position.shape[1] - 2, -1, -1):
        key = key * dims[ax] + c[:, ax]
    key = jnp.where(mask, key, jnp.iinfo(jnp.int64).max)
    order = jnp.argsort(key)
    ks = key[order]
    first = jnp.concatenate([jnp.ones(1, bool), ks[1:] != ks[:-1]])
    ids = jnp.zeros(position.shape[0], jnp.int32).at[order].set(
        (jnp.cumsum(first) - 1).astype(jnp.int32))
    return jnp.where(mask, jnp.minimum(ids, size - 1), size)


def two_level(a, j, unknown, ids, size, penalty=None):
    """Additive two-level preconditioner M^-1 = D^-1 + P A_c^-1 P^T for the PPE operator of
    ``make_operator`` (Nicolaides 1987 / aggregation AMG): P is piecewise constant over the
    aggregates ``ids`` of the unknown rows, A_c = P^T A P is assembled by scattering the pair
    coefficients and factored by Cholesky.  Symmetric positive definite, so PCG stays exact; it
    removes the slow, smooth error modes that make Jacobi-PCG's iteration count grow with the
    domain size.  Falls back to Jacobi if the factorisation is not finite."""
    _, minv = make_operator(a, j, unknown, penalty)
    diag = jnp.sum(a, axis=1) + (0.0 if penalty is None else penalty)
    gi = jnp.where(unknown, ids, size)
    off = jnp.where(unknown[j] & unknown[:, None], a, 0.0)
    ac = jnp.zeros((size + 1, size + 1), a.dtype)
    ac = ac.at[gi, gi].add(jnp.where(unknown, diag, 0.0))
    ac = ac.at[jnp.broadcast_to(gi[:, None], j.shape), gi[j]].add(-off)[:size, :size]
    dc = jnp.diag(ac)
    ac = ac + jnp.diag(jnp.where(dc > 0, 1e-10 * dc, 1.0))   # empty aggregates: identity
    chol = jnp.linalg.cholesky(ac)
    ok = jnp.all(jnp.isfinite(chol))
    chol = jnp.where(ok, chol, jnp.eye(size, dtype=a.dtype))

    def precond(r):
        rc = jnp.zeros(size + 1, r.dtype).at[gi].add(r)[:size]
        yc = jax.scipy.linalg.cho_solve((chol, True), rc)
        coarse = jnp.where(unknown, jnp.concatenate([yc, jnp.zeros(1, r.dtype)])[gi], 0.0)
        return minv * r + jnp.where(ok, coarse, 0.0)

    return precond


def surface_penalty(a, s, eps=1e-6):
    """Diagonal penalty of the smooth free-surface condition (docs/method_notes.md):
    kappa_i = a_ii s_i / (1 - s_i + eps), a_ii = sum_j a_ij.  Solving (A + diag kappa) p =
    (1 - s) b + kappa p_s gives the interior equation at s = 0 and p_i -> p_s (to a relative
    eps) at s = 1, continuously in s; A + diag kappa stays SPD, so CG applies."""
    return jnp.sum(a, axis=1) * s / (1.0 - s + eps)


def solve(a, j, unknown, rhs, x0, tol, maxiter, coarse=None, known=None, penalty=None):
    """Solve A p = rhs (rhs already zero off the unknown rows) by PCG; gradients by the implicit
    function theorem (custom_linear_solve: the backward pass is one more CG solve).

    ``coarse``: None (Jacobi) or (aggregate ids, number of aggregates) for ``two_level``.
    ``known``: None (p = 0 off the unknown rows) or the non-zero Dirichlet values there: the
    operator stays the symmetric one of ``make_operator`` and the known values move to the rhs,
    -<lap p>_i = rhs_i  =>  sum_j a_ij (p_i - p_j) = rhs_i + sum_{j known} a_ij p_j.
    ``penalty``: None, or the diagonal kappa of ``surface_penalty`` (the smooth surface: every
    pressure-carrying particle is unknown; ``known`` then enters as kappa p_s on the rhs)."""
    if penalty is not None:
        if known is not None:
            rhs = rhs + jnp.where(unknown, penalty * known, 0.0)
        known = None
    if known is not None:
        known = jnp.where(unknown, 0.0, known)
        rhs = rhs + jnp.where(unknown, jnp.sum(a * known[j], axis=1), 0.0)
    matvec, minv = make_operator(a, j, unknown, penalty)
    x0 = jax.lax.stop_gradient(jnp.where(unknown, x0, 0.0))
    if coarse is None:
        minv_c = jax.lax.stop_gradient(minv)   # the preconditioner is not differentiated

        def precond(r):
            return minv_c * r
    else:
        precond = two_level(jax.lax.stop_gradient(a), j, unknown, coarse[0], coarse[1],
                            None if penalty is None else jax.lax.stop_gradient(penalty))

    def _solve(mv, b):
        x, info = _pcg(mv, b, x0, precond, tol, maxiter)
        return x, info

    def _tsolve(mv, b):  # transpose of a symmetric operator: same solve, cold start
        x, info = _pcg(mv, b, jnp.zeros_like(b), precond, tol, maxiter)
        return x, info

    p, info = jax.lax.custom_linear_solve(matvec, rhs, _solve, _tsolve, symmetric=True,
                                          has_aux=True)
    if known is not None:
        p = jnp.where(unknown, p, known)
    return p, info
