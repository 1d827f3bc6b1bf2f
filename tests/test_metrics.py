"""Comparison metrics (mpsjax/metrics.py): known values, differentiability, bad input."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mpsjax  # noqa: F401  (enables x64)
from mpsjax import metrics
from mpsjax.references import elliptical_drop, swirl_initial_pressure
from mpsjax.state import B_INTERNAL, B_SURFACE, FLUID, WALL, make_state


def test_pressure_error_known_values():
    t_ref = np.linspace(0, 0.5, 11)
    p_ref = -1000 - 2000 * t_ref                   # linear: interpolation is exact
    t = np.linspace(0, 0.5, 101)
    exact = -1000 - 2000 * t
    assert float(metrics.pressure_history_error(t, exact, t_ref, p_ref)) < 1e-14
    assert float(metrics.pressure_history_error(t, 1.1 * exact, t_ref, p_ref)) == pytest.approx(0.1, rel=1e-12)
    bad = np.where(t > 0.2, 0.0, exact)           # wrong only after 0.2 s
    assert float(metrics.pressure_history_error(t, bad, t_ref, p_ref, window=(0, 0.2))) < 1e-14
    assert float(metrics.pressure_history_error(t, bad, t_ref, p_ref, window=(0, 0.5))) > 0.5


def test_pressure_error_is_differentiable():
    t_ref = np.linspace(0, 1, 21)
    p_ref = np.cos(t_ref) + 2
    t = np.linspace(0, 1, 50)
    p = jnp.asarray(np.cos(t) + 2 + 0.1 * np.sin(7 * t))
    f = lambda q: metrics.pressure_history_error(t, q, t_ref, p_ref, window=(0.1, 0.9))
    g = jax.grad(f)(p)
    pr = np.interp(t, t_ref, p_ref)
    m = (t >= 0.1) & (t <= 0.9)
    den = np.sum(m * pr**2)
    e = np.sqrt(np.sum(m * (np.asarray(p) - pr) ** 2) / den)
    np.testing.assert_allclose(np.asarray(g), m * (np.asarray(p) - pr) / (den * e), rtol=1e-10, atol=1e-14)
    assert jax.jit(f)(p) == pytest.approx(e, rel=1e-12)


def test_pressure_error_bad_input():
    t_ref = np.linspace(0, 0.5, 11)
    with pytest.raises(ValueError, match="outside the reference"):
        metrics.pressure_history_error(t_ref, t_ref, t_ref, t_ref + 1, window=(0, 0.6))
    with pytest.raises(ValueError, match="no samples"):
        metrics.pressure_history_error(np.array([0.4, 0.5]), np.ones(2), t_ref, t_ref + 1, window=(0, 0.1))
    with pytest.raises(ValueError, match="increasing"):
        metrics.pressure_history_error(t_ref, t_ref, t_ref[::-1], t_ref)


def test_surface_distance_line():
    h = 0.02
    ref = np.stack([np.arange(-1, 1 + 1e-9, h), np.zeros(101)], 1)   # y = 0, sampled every h
    x = np.linspace(-0.5, 0.5, 37)
    pts = np.stack([x, np.full_like(x, 0.003)], 1)
    mean, mx = metrics.surface_distance(pts, ref, l0=0.01, link=1.5 * h)
    assert mean == pytest.approx(0.3, rel=1e-9) and mx == pytest.approx(0.3, rel=1e-9)
    # nearest-point distance carries the sampling bias (up to h/2 along the line)
    mean_p, mx_p = metrics.surface_distance(pts, ref, l0=0.01)
    assert mx_p > 0.9 and mean_p > mean


def test_surface_distance_circle_and_errors():
    th = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    ref = np.stack([np.cos(th), np.sin(th)], 1)
    pts = 1.05 * ref[::7]
    mean, mx = metrics.surface_distance(pts, ref, l0=0.025, link=0.03)
    assert mean == pytest.approx(2.0, abs=1e-3) and mx == pytest.approx(2.0, abs=1e-3)
    with pytest.raises(ValueError, match="must be"):
        metrics.surface_distance(pts, np.zeros((4, 3)), 0.01)
    with pytest.raises(ValueError, match="no points"):
        metrics.surface_distance(np.zeros((0, 2)), ref, 0.01)
    with pytest.raises(ValueError, match="non-finite"):
        metrics.surface_distance(np.full((2, 2), np.nan), ref, 0.01)


def test_surface_particles_selects_flagged_fluid():
    pos = np.arange(8.0).reshape(4, 2)
    s = make_state(pos, np.zeros_like(pos), np.array([FLUID, FLUID, WALL, FLUID]), jnp.float64)
    s = s.replace(flag=jnp.array([B_SURFACE, B_INTERNAL, B_SURFACE, B_SURFACE]),
                  active=jnp.array([True, True, True, False]))
    np.testing.assert_array_equal(metrics.surface_particles(s), pos[[0]])


def test_exact_solution_errors():
    assert metrics.hydrostatic_error(1960.0 * 1.01, 1000.0, 9.8, 0.2) == pytest.approx(0.01, rel=1e-9)
    a, b = elliptical_drop(0.0076)
    assert a == pytest.approx(1.9445, abs=1e-4)             # README: exact a(0.0076 s)
    ea, eb = metrics.elliptical_drop_error(0.0076, 1.02 * a, b)
    assert ea == pytest.approx(0.02, rel=1e-6) and eb < 1e-12


def test_elliptical_drop_solution_conserves_area_and_converges_as_h4():
    """Monaghan's ODE keeps a b = R^2 (incompressible); the RK4 error falls 16x per halving."""
    for t, R, A in [(0.0076, 1.0, 100.0), (0.02, 0.5, -40.0)]:
        a, b = elliptical_drop(t, R, A)
        assert a * b == pytest.approx(R * R, rel=1e-13)
        ref = elliptical_drop(t, R, A, steps_per_unit=16000)
        e1, e2 = (abs(elliptical_drop(t, R, A, steps_per_unit=n)[0] / ref[0] - 1) for n in (200, 400))
        assert 12 < e1 / e2 < 20 and e1 > 1e-12
        assert abs(a / ref[0] - 1) < 1e-13
    g = np.linspace(-0.45, 0.45, 10)
    x = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
    pe = swirl_initial_pressure(x[:, 0], x[:, 1], 1.0, 10.0, 1000.0)
    assert metrics.swirl_initial_pressure_error(x, pe, 1.0, 10.0, 1000.0) < 1e-12
    assert metrics.swirl_initial_pressure_error(x, 0.97 * pe, 1.0, 10.0, 1000.0) == pytest.approx(0.03, rel=1e-9)
