"""The pressure Poisson equation: source terms (eqs. 7, 9/14, 11), matrix-free operator and a
jitted Jacobi-preconditioned CG under ``jax.lax.custom_linear_solve`` (implicit gradients).

Sign convention (method notes item 1): compression must raise the pressure, so with the
Laplacian <lap p>_i = sum_j a_ij (p_j - p_i) we solve  -<lap p>_i = (rho/dt) S_i  where S_i > 0
for compression:
  standard (Koshizuka & Oka 1996, eq. 7):  S = (n* - n0) / (n0 dt)
  HS (Khayyer & Gotoh 2009, eq. 9/14):     S = (Dn/Dt)* / n0
  ECS (Khayyer & Gotoh 2011, eq. 11):      S = HS + |(n^k - n_r)/n_r| (Dn/Dt)^k / n0
                                                + |dt (Dn/Dt)^k / n0| (n^k - n_r)/(n_r dt)
  with n_r = n0 where n^k > gamma n0 and n_r = (n_i)_s (the particle's initial number density)
  otherwise.
Dirichlet p = 0 on free-surface particles; dummy particles carry no pressure.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp


def source_standard(n_star, n0, dt):
    """Eq. 7 (sign per method notes): S = (n* - n0)/(n0 dt)."""
    return (n_star - n0) / (n0 * dt)


def source_hs(dndt_star, n0_div):
    """Eq. 9 (2D) / 14 (3D): S = (Dn/Dt)*/n0."""
    return dndt_star / n0_div


def source_ecs(dndt_star, dndt_k, n_k, n_init, n0, n0_div, gamma, dt):
    """Eq. 11: HS plus the two error-compensating parts of Khayyer & Gotoh (2011)."""
    n_ref = jnp.where(n_k > gamma * n0, n0, jnp.maximum(n_init, 1e-12 * n0))
    dev = (n_k - n_ref) / n_ref
    rate = dndt_k / n0_div
    return dndt_star / n0_div + jnp.abs(dev) * rate + jnp.abs(dt * rate) * dev / dt


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SolveInfo:
    iterations: jax.Array
    residual: jax.Array   # ||b - A p|| / ||b|| (0 when b = 0)
    converged: jax.Array


def _pcg(matvec, b, x0, minv, tol, maxiter):
    """Jacobi-preconditioned conjugate gradients; stops at ||r|| <= tol ||b|| or on breakdown."""
    bnorm = jnp.sqrt(jnp.vdot(b, b))
    thresh = tol * bnorm
    r = b - matvec(x0)
    z = minv * r
    rz = jnp.vdot(r, z)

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
        z = minv * r
        rz_new = jnp.vdot(r, z)
        beta = rz_new / jnp.where(rz == 0, 1.0, rz)
        return x, r, z, z + beta * p, rz_new, k + 1, bad

    x, r, *_rest, k, bad = jax.lax.while_loop(
        cond, body, (x0, r, z, z, rz, jnp.asarray(0, jnp.int32), jnp.asarray(False)))
    rnorm = jnp.sqrt(jnp.vdot(r, r))
    res = jnp.where(bnorm > 0, rnorm / jnp.where(bnorm > 0, bnorm, 1.0), 0.0)
    return x, SolveInfo(iterations=k, residual=res, converged=(rnorm <= thresh) & ~bad)


def make_operator(a, j, unknown):
    """Matrix-free PPE operator A p = -<lap p> on unknown rows, identity elsewhere.

    a: (N, K) Laplacian pair coefficients, already masked to pressure-carrying pairs; j: (N, K)
    neighbour indices.  Symmetric whenever a is (a depends on |r_ij| only)."""
    diag = jnp.sum(a, axis=1)
    aj = jnp.where(unknown[j], a, 0.0)

    def matvec(x):
        off = jnp.sum(aj * x[j], axis=1)  # scalar gather
        return jnp.where(unknown, diag * x - off, x)

    minv = jnp.where(unknown & (diag > 0), 1.0 / jnp.where(diag > 0, diag, 1.0), 1.0)
    return matvec, minv


def solve(a, j, unknown, rhs, x0, tol, maxiter):
    """Solve A p = rhs (rhs already zero off the unknown rows) by PCG; gradients by the implicit
    function theorem (custom_linear_solve: the backward pass is one more CG solve)."""
    matvec, minv = make_operator(a, j, unknown)
    x0 = jax.lax.stop_gradient(jnp.where(unknown, x0, 0.0))
    minv_c = jax.lax.stop_gradient(minv)

    def _solve(mv, b):
        x, info = _pcg(mv, b, x0, minv_c, tol, maxiter)
        return x, info

    def _tsolve(mv, b):  # transpose of a symmetric operator: same solve, cold start
        x, info = _pcg(mv, b, jnp.zeros_like(b), minv_c, tol, maxiter)
        return x, info

    p, info = jax.lax.custom_linear_solve(matvec, rhs, _solve, _tsolve, symmetric=True,
                                          has_aux=True)
    return p, info
