import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import lattice
from mpsjax import kernels, neighbors, operators as op


def _pairs(x, re):
    act = np.ones(len(x), bool)
    nb = neighbors.allocate(x, act, re, 0.0)
    return _jit(op.pairs, jnp.asarray(x), nb.idx, jnp.asarray(act), 100.0)


def _jit(f, *args):
    """``f(*args)`` as one jitted program (evaluated op by op, a test compiled ~50 one-op
    programs); kernels, radii and names stay Python constants of the closure ``f``."""
    return jax.jit(f)(*args)


def _interior(x, width):
    return np.all(np.abs(x) < np.abs(x).max() - width, axis=1)


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("kname", ["OK", "BK"])
def test_gc_gradient_exact_for_linear_fields_on_disordered_particles(d, kname, rng):
    l0, re = 1.0, 2.1
    x = lattice(11 if d == 2 else 7, d, l0) + rng.uniform(-0.25, 0.25, (11**2 if d == 2 else 7**3, d))
    k = kernels.KERNELS[kname]
    p = _pairs(x, re)
    a = np.array([0.7, -1.3, 2.1][:d])
    phi = jnp.asarray(x @ a + 5.0)
    lc = op.lattice_constants(k, re, l0, d)
    C = _jit(lambda p: op.correction_matrix(p, k, re, p.valid, det_min=0.0), p)
    g = np.asarray(_jit(lambda phi, p, C: op.gradient(phi, p, k, re, lc.n0, p.valid, "self", C), phi, p, C))
    # exact everywhere the moment matrix is invertible, including boundary particles
    np.testing.assert_allclose(g, np.broadcast_to(a, g.shape), rtol=1e-9, atol=1e-9)
    # the uncorrected gradient (eq. 4) is not exact on the same particles
    g4 = np.asarray(_jit(lambda phi, p: op.gradient(phi, p, k, re, lc.n0, p.valid, "self", None), phi, p))
    inner = _interior(x, re + 0.5)
    assert np.max(np.abs(g4[inner] - a)) > 1e-2


def test_gc_falls_back_where_moment_matrix_is_degenerate():
    # particles on a line in 2D: the moment matrix is singular
    x = np.stack([np.arange(6.0), np.zeros(6)], 1)
    p = _pairs(x, 2.1)
    C = op.correction_matrix(p, kernels.ORIGINAL, 2.1, p.valid, det_min=0.3)
    assert np.all(np.asarray(C) == 0)
    g = op.gradient(jnp.asarray(x[:, 0]), p, kernels.ORIGINAL, 2.1, 3.0, p.valid, "self", C)
    assert np.all(np.isfinite(np.asarray(g)))


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("kname", ["OK", "BK"])
@pytest.mark.parametrize("form", ["il", "hl", "lambda"])
def test_laplacian_of_quadratic_on_lattice(d, kname, form, rng):
    l0 = 0.1
    re = 2.1 * l0
    x = lattice(15 if d == 2 else 9, d, l0)
    k = kernels.KERNELS[kname]
    lc = op.lattice_constants(k, re, l0, d)
    p = _pairs(x, re)
    a = _jit(lambda p: op.laplacian_coefficients(form, p, k, re, lc, p.valid), p)
    c = np.array([1.0, 2.0, 0.5][:d])
    phi = jnp.asarray((x**2) @ c + x @ np.arange(1.0, d + 1))   # lap = 2 sum(c)
    lap = np.asarray(_jit(op.laplacian, phi, a, p))
    inner = _interior(x, re + 1e-9)
    exact = 2 * c.sum()
    # on the regular lattice the lattice-normalised models are exact up to rounding for
    # isotropic quadratics; anisotropic c leaves the lattice's 4th-order anisotropy error
    err = np.max(np.abs(lap[inner] - exact)) / exact
    assert err < 0.35, err
    iso = jnp.asarray(np.sum(x**2, 1))
    lap_iso = np.asarray(_jit(op.laplacian, iso, a, p))[inner]
    np.testing.assert_allclose(lap_iso, 2 * d, rtol=1e-9)


def test_paper_normalisation_of_hl_is_inconsistent_in_2d():
    """Documents why the default normalisation is 'lattice' (docs/method_notes.md)."""
    l0, re, d = 1.0, 2.1, 2
    x = lattice(15, d, l0)
    p = _pairs(x, re)
    lc = op.lattice_constants(kernels.ORIGINAL, re, l0, d, "paper")
    a = op.laplacian_coefficients("hl", p, kernels.ORIGINAL, re, lc, p.valid)
    lap = np.asarray(op.laplacian(jnp.asarray(np.sum(x**2, 1)), a, p))
    c = np.argmin(np.sum(x**2, 1))
    assert lap[c] / (2 * d) == pytest.approx(2.126, abs=5e-3)


@pytest.mark.parametrize("d", [2, 3])
def test_dn_dt_rotation_zero_and_expansion_exact(d):
    l0, re = 1.0, 2.1
    x = lattice(11 if d == 2 else 7, d, l0)
    k = kernels.BSPLINE
    p = _pairs(x, re)
    lc = op.lattice_constants(k, re, l0, d)
    u = np.zeros_like(x)
    u[:, 0], u[:, 1] = x[:, 1], -x[:, 0]
    dn_dt = jax.jit(lambda u, p: op.dn_dt(u, p, k, re))
    np.testing.assert_allclose(np.asarray(dn_dt(jnp.asarray(u), p)), 0, atol=1e-12)
    eps = 0.3
    r = np.asarray(dn_dt(jnp.asarray(eps * x), p)) / lc.n0_div
    inner = _interior(x, re + 1e-9)
    np.testing.assert_allclose(r[inner], -d * eps, rtol=1e-10)   # Dn/Dt = -n div u


def test_gm_gradient_uses_minimum_pressure():
    l0, re, d = 1.0, 2.1, 2
    x = lattice(9, d, l0)
    p = _pairs(x, re)
    k = kernels.BSPLINE
    lc = op.lattice_constants(k, re, l0, d)
    const = jnp.full(len(x), 3.0)
    gm_of = jax.jit(lambda phi, p: op.gradient(phi, p, k, re, lc.n0, p.valid, "min"))
    assert np.allclose(np.asarray(gm_of(const, p)), 0)
    # a local pressure dip at c: at its neighbour, p_min is the dip (eq. 8), so every term
    # (p_j - p_min) >= 0 -- compare with the sum written out
    c = int(np.argmin(np.sum(x**2, 1)))
    phi = np.zeros(len(x)); phi[c] = -1.0
    gm = np.asarray(gm_of(jnp.asarray(phi), p))
    i = int(np.argsort(np.sum((x - x[c]) ** 2, 1))[1])
    r = x - x[i]
    dist = np.linalg.norm(r, axis=1)
    m = (dist > 0) & (dist < re)
    w = np.asarray(k.w(jnp.asarray(dist[m]), re))
    ref = d / lc.n0 * np.sum(((phi[m] + 1.0) * w / dist[m] ** 2)[:, None] * r[m], axis=0)
    np.testing.assert_allclose(gm[i], ref, rtol=1e-12, atol=1e-12)


def test_number_density_lattice_n0():
    l0, re, d = 0.02, 0.042, 3
    x = lattice(9, d, l0)
    p = _pairs(x, re)
    for k in (kernels.ORIGINAL, kernels.BSPLINE):
        lc = op.lattice_constants(k, re, l0, d)
        n = np.asarray(op.number_density(p, k, re))
        c = np.argmin(np.sum(x**2, 1))
        assert n[c] == pytest.approx(lc.n0, rel=1e-12)



def test_gc_gradient_never_holds_an_n_k_d_array():
    """The GC matrix (eq. 15) and the corrected gradient (eq. 12) work on the components of r_ij
    one at a time (issue 15): the compiled program's temporaries stay below one (N, K, d)
    float64 array plus the per-particle matrices and sums (before: 2.4 of them, an (N, K, d)
    product per moment and per gradient)."""
    x = lattice(9, 3, 1.0)
    p = _pairs(x, 2.1)
    n, k = p.j.shape
    kern = kernels.BSPLINE

    def f(phi, p):
        c = op.correction_matrix(p, kern, 2.1, p.valid, det_min=0.3)
        return op.gradient(phi, p, kern, 2.1, 30.0, p.valid, "self", c)

    temp = jax.jit(f).lower(jnp.asarray(x[:, 0]), p).compile().memory_analysis().temp_size_in_bytes
    bound = (n * k * 3 + n * (3 * 3 + 3)) * 8
    assert temp < bound, (temp, bound)
