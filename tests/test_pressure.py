import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import lattice
from mpsjax import kernels, neighbors, operators as op, pressure


def _system(rng, d=2, n=12):
    l0, re = 1.0, 2.1
    x = lattice(n, d, l0) + rng.uniform(-0.1, 0.1, (n**d, d))
    act = np.ones(len(x), bool)
    nb = neighbors.allocate(x, act, re, 0.0)
    p = op.pairs(jnp.asarray(x), nb.idx, jnp.asarray(act), 100.0)
    k = kernels.ORIGINAL
    lc = op.lattice_constants(k, re, l0, d)
    n = op.number_density(p, k, re)
    unknown = ~op.free_surface(n, lc.n0, 0.97)
    a = op.laplacian_coefficients("hl", p, k, re, lc, p.valid)
    rhs = jnp.where(unknown, jnp.asarray(rng.normal(size=len(x))), 0.0)
    return a, p, unknown, rhs


def _dense(a, p, unknown):
    N = a.shape[0]
    A = np.zeros((N, N))
    a, j, un = np.asarray(a), np.asarray(p.j), np.asarray(unknown)
    for i in range(N):
        if not un[i]:
            A[i, i] = 1.0
            continue
        A[i, i] = a[i].sum()
        for k in range(a.shape[1]):
            if un[j[i, k]]:
                A[i, j[i, k]] -= a[i, k]
    return A


def test_cg_matches_dense_solve_and_reports_iterations(rng):
    a, p, unknown, rhs = _system(rng)
    x, info = pressure.solve(a, p.j, unknown, rhs, jnp.zeros_like(rhs), 1e-12, 1000)
    A = _dense(a, p, unknown)
    assert np.allclose(A, A.T)
    ref = np.linalg.solve(A, np.asarray(rhs))
    np.testing.assert_allclose(np.asarray(x), ref, rtol=1e-8, atol=1e-8 * np.abs(ref).max())
    assert bool(info.converged) and 0 < int(info.iterations) < 1000
    assert float(info.residual) <= 1e-12


def test_unconverged_solve_is_reported(rng):
    a, p, unknown, rhs = _system(rng)
    x, info = pressure.solve(a, p.j, unknown, rhs, jnp.zeros_like(rhs), 1e-12, 3)
    assert int(info.iterations) == 3
    assert not bool(info.converged)
    assert float(info.residual) > 1e-12


def test_indefinite_operator_is_reported_not_converged(rng):
    a, p, unknown, rhs = _system(rng)
    x, info = pressure.solve(-a, p.j, unknown, rhs, jnp.zeros_like(rhs), 1e-10, 500)
    assert not bool(info.converged)


def test_implicit_gradient_matches_finite_differences(rng):
    """d/ds of w . x(s) with A(s) x = b(s): implicit differentiation through custom_linear_solve."""
    a, p, unknown, rhs = _system(rng, n=8)
    w = jnp.asarray(rng.normal(size=rhs.shape))

    def f(s):
        x, _ = pressure.solve(a * (1 + 0.3 * s), p.j, unknown, rhs * (1 + s**2), jnp.zeros_like(rhs),
                              1e-13, 2000)
        return jnp.vdot(w, x)

    g = float(jax.grad(f)(0.3))
    h = 1e-5
    fd = (float(f(0.3 + h)) - float(f(0.3 - h))) / (2 * h)
    assert g == pytest.approx(fd, rel=1e-6)


@pytest.mark.parametrize("d", [2, 3])
def test_sources_signs(d):
    # compression (n* > n0, Dn/Dt > 0) gives a positive source, hence higher pressure
    assert float(pressure.source_standard(1.01, 1.0, 1e-3)) > 0
    assert float(pressure.source_hs(0.5, 2.0)) > 0
    # ECS reduces to HS when n^k = n0 and (Dn/Dt)^k = 0
    assert float(pressure.source_ecs(0.5, 0.0, 2.0, 2.0, 2.0, 2.0, 0.97, 1e-3)) == pytest.approx(0.25)
    # ECS pushes back towards n0: compressed state adds a positive correction
    assert float(pressure.source_ecs(0.0, 0.1, 2.1, 2.0, 2.0, 2.0, 0.97, 1e-3)) > 0
