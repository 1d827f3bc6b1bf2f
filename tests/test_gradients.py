"""Gradients through a rollout (mpsjax.rollout, mpsjax.calibration.loss_and_grad) against central
finite differences, on a tiny 2D swirl (l0 = 0.1 m, 36 steps) in which the anti-clustering
force acts; the same tiny problem serves tests/test_calibration.py (one compile per process)."""
import dataclasses
from pathlib import Path

import numpy as np
import pytest

import mpsjax
from mpsjax import calibration as cal
from mpsjax import rollout as ro

ROOT = Path(__file__).resolve().parents[1]
CONFIG = str(ROOT / "configs" / "calibrate_swirl2d.yaml")
# tiny and short; tolerance 1e-12 so that the CG error is far below the finite-difference step
TINY = ["particles.spacing=0.1", "time.t_end=0.1", "pressure.tolerance=1.0e-12",
        "calibration.reference=run"]  # the twin run (alpha = 3, beta = 2) of the config
# a point away from the twin run's truth (alpha = 3, beta = 2), every parameter off its default
POINT = {"anticlustering.alpha": 1.3, "anticlustering.beta": 0.7,
         "anticlustering.sound_speed": 1.2, "fluid.density": 1010.0, "geometry.omega": 9.9}


def tiny_config(*extra):
    return mpsjax.load_config(CONFIG, TINY + list(extra))


def test_rollout_on_the_forward_schedule_is_the_forward_run():
    """The differentiable rollout on the Courant schedule of mpsjax.simulate reproduces that run."""
    cfg = tiny_config()
    p = cal.problem(cfg)
    fwd = p.forward_rows  # mpsjax.simulate at the config's parameters
    j, rows = p.loss({})
    np.testing.assert_allclose(np.asarray(rows["p_centre"]), fwd["p_centre"], rtol=1e-12,
                               atol=1e-9)
    np.testing.assert_allclose(np.asarray(rows["time"]), fwd["time"], rtol=1e-14)
    assert j < 1e-20  # the twin reference was run at the config's own alpha, beta


def test_gradients_match_central_differences():
    cfg = tiny_config()
    p = cal.problem(cfg)
    loss, grads = cal.loss_and_grad(cfg, POINT)
    j, rows = p.loss(POINT)
    assert loss == pytest.approx(j, rel=1e-12)
    # the anti-clustering force is active: approaching pairs closer than 0.99 l0 exist
    assert cal.ac_pairs_max(rows) > 0
    assert float(np.min(np.asarray(rows["r_min_fluid"]))) < 0.99 * p.built.model.spacing
    for key in POINT:  # alpha, beta, c_s (AC); density (the PPE source); omega (initial state)
        h = 1e-5 * abs(POINT[key])
        up = cal.loss(cfg, {**POINT, key: POINT[key] + h})
        down = cal.loss(cfg, {**POINT, key: POINT[key] - h})
        fd = (up - down) / (2 * h)
        assert grads[key] != 0.0, key
        assert abs(grads[key] - fd) <= 1e-4 * abs(fd), (key, grads[key], fd)


def test_forward_mode_jacobian_gives_the_reverse_mode_gradient():
    """Problem.jacobian (levenberg_marquardt's dr/dtheta, vmapped jvp): J = sum r^2 and
    2 (dr/dtheta)^T r equal value_and_grad's J and gradient."""
    p = cal.problem(tiny_config())
    values = {k: POINT[k] for k in ("anticlustering.alpha", "anticlustering.beta")}
    j, g, _ = p.value_and_grad(values)
    jj, r, dr, _ = p.jacobian(values)
    assert r.shape == (p.steps,) and jj == pytest.approx(j, rel=1e-12)
    for k in values:
        assert g[k] != 0 and 2 * float(dr[k] @ r) == pytest.approx(g[k], rel=1e-9), k


def test_only_the_requested_gradients_are_returned_and_bad_keys_are_named():
    cfg = tiny_config()
    _, g = cal.loss_and_grad(cfg, {"anticlustering.alpha": 2.0})
    assert list(g) == ["anticlustering.alpha"]
    with pytest.raises(mpsjax.ConfigError, match="particles.spacing"):
        cal.loss_and_grad(cfg, {"particles.spacing": 0.1})


def test_overflowed_neighbour_list_is_regrown_not_used():
    """A list too small for the rollout is detected (flag), grown outside jit and the rollout
    redone: the loss equals the one computed with an ample list."""
    cfg = tiny_config()
    p = cal.problem(cfg)
    j_ok, _ = p.loss(POINT)
    good = p.nbrs
    p.nbrs = dataclasses.replace(good, tight_capacity=4)   # room for 4 pairs: overflows at once
    try:
        j, _ = p.loss(POINT)
        assert p.nbrs.tight_capacity > 4
        assert j == pytest.approx(j_ok, rel=1e-10)
    finally:
        p.nbrs = good


@pytest.mark.heavy
def test_unconverged_solve_is_an_error_not_a_gradient():
    import jax.numpy as jnp
    from mpsjax import neighbors
    b = mpsjax.build(tiny_config("pressure.max_iterations=2"))
    m = b.model
    nb = neighbors.allocate(b.state.position, b.state.active, m.r_search, 0.5 * m.spacing)
    f = ro.make_rollout(m, b.probes, 3)
    dts = jnp.full(5, 2e-3)
    with pytest.raises(ro.RolloutError, match="did not reach pressure.tolerance"):
        ro.run_checked(lambda nb: (None, f(b.params, ro.init_carry(b.state, nb), dts)[0]), nb,
                       b.state.position, b.state.active, m.r_search, 1.5)


@pytest.mark.heavy
def test_float32_gradients_are_finite():
    cfg = mpsjax.load_config(CONFIG, ["particles.spacing=0.1", "time.t_end=0.05",
                                      "precision=float32", "pressure.tolerance=1e-5"])
    loss, g = cal.loss_and_grad(cfg, POINT)
    assert np.isfinite(loss) and loss > 0
    assert all(np.isfinite(v) and v != 0 for v in g.values()), g


@pytest.mark.heavy
def test_loss_is_smooth_so_the_gradient_describes_it():
    """With the smooth free surface and blended switches (the defaults) dJ/dalpha and dJ/dbeta
    agree with central differences at relative steps 1e-3 and 1e-4 within 1 % at four points
    of the calibration range, and an 11-point scan of alpha over +-1e-3 leaves a quadratic by
    less than 1e-6 J (the paper's hard switch: jumps of 0.4 % between alpha = 1 and 1 + 1e-4 at
    l0 = 0.05, docs/gradients.md)."""
    cfg = tiny_config("calibration.reference=vof:swirl2d_gerris_l9")   # (3, 2) is no minimum
    A, B = "anticlustering.alpha", "anticlustering.beta"
    for a, b in [(1.0, 2.0), (3.0, 2.0), (0.3, 0.5), (6.0, 6.0)]:
        _, g = cal.loss_and_grad(cfg, {A: a, B: b})
        for h in (1e-3, 1e-4):
            fa = (cal.loss(cfg, {A: a * (1 + h), B: b}) - cal.loss(cfg, {A: a * (1 - h), B: b})) / (2 * h * a)
            fb = (cal.loss(cfg, {A: a, B: b * (1 + h)}) - cal.loss(cfg, {A: a, B: b * (1 - h)})) / (2 * h * b)
            assert fa == pytest.approx(g[A], rel=0.01), (a, b, h, fa, g[A])
            assert fb == pytest.approx(g[B], rel=0.01, abs=1e-3 * abs(g[A])), (a, b, h, fb, g[B])
    xs = 1.0 + np.linspace(-1e-3, 1e-3, 11)
    ys = np.array([cal.loss(cfg, {A: x, B: 2.0}) for x in xs])
    resid = ys - np.polyval(np.polyfit(xs - 1.0, ys, 2), xs - 1.0)
    assert np.abs(resid).max() < 1e-6 * ys.mean()
