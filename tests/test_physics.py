"""Validation against exact solutions and the stability suite (marked heavy; run by `make test`)."""
from pathlib import Path

import numpy as np
import pytest

import mpsjax
from mpsjax import neighbors
from mpsjax.references import elliptical_drop

heavy = pytest.mark.heavy


ROOT = Path(__file__).resolve().parents[1]


def run(scene, *overrides):
    """Run the shipped config of ``scene`` with ``overrides``."""
    cfg = mpsjax.load_config(ROOT / "configs" / f"{scene}.yaml", overrides=list(overrides))
    b = mpsjax.build(cfg)
    return b, mpsjax.simulate(b)


@pytest.mark.parametrize("scheme", ["MPS-HS-HL-ECS-GC-OK-AC", "MPS-HS-HL-ECS-GC-BK-AC"])
def test_swirl2d_first_pressure_solve(scheme):
    """Initial centre pressure -0.14734 rho omega^2 L^2 within 5% (l0 = 25 mm, 1681 particles)."""
    b, r = run("swirl2d", f"scheme={scheme}", "time.t_end=1e-3")
    assert b.state.n == 1681
    exact = -0.14734 * 1000 * 10.0**2 * 1.0**2
    assert r.rows["p_centre"][0] == pytest.approx(exact, rel=0.05)
    assert r.rows["n_ratio_centre"][0] == pytest.approx(1.0, abs=1e-3)


@heavy
def test_hydrostatic2d_bottom_pressure():
    """H = 0.2 m, l0 = 5 mm, as shipped (the smooth free surface): over t in [0.2, 1] s the
    bottom-centre pressure has mean within 1 %, standard deviation <= 5 % and largest deviation
    <= 20 % of rho g H (the paper's hard switch: std 61 %, max 212 %; docs/method_notes.md)."""
    b, r = run("hydrostatic2d")
    assert r.status == "completed"
    t, p = r.rows["time"], r.rows["p_bottom"]
    rgh = 1000 * 9.8 * 0.2
    late = p[t >= 0.2]
    assert late.mean() == pytest.approx(rgh, rel=0.01)
    assert late.std() <= 0.05 * rgh
    assert np.abs(late - rgh).max() <= 0.20 * rgh
    # the water stays in the tank and at rest on average
    assert float(np.max(np.asarray(r.state.position)[np.asarray(r.state.fluid), 1])) < 0.21


@heavy
def test_elliptical_drop_semi_axes_and_flags():
    """5025 particles at 0.0076 s, as shipped (smooth free surface, shifting): both semi-axes
    within 1 % of Monaghan's exact solution; at most 0.5 % of the particles more than 3 l0
    inside the exact ellipse flagged free surface (the paper's criterion: +31 % and 13.5 %)."""
    b, r = run("elliptical_drop2d")
    assert r.status == "completed"
    a_exact, b_exact = elliptical_drop(float(r.rows["time"][-1]), 1.0, 100.0)
    assert elliptical_drop(0.0076, 1.0, 100.0)[0] == pytest.approx(1.9445, abs=1e-4)
    assert r.rows["semi_major"][-1] == pytest.approx(a_exact, rel=0.01)
    assert r.rows["semi_minor"][-1] == pytest.approx(b_exact, rel=0.01)
    x = np.asarray(r.state.position)
    c = x.mean(0)
    q = np.hypot((x[:, 0] - c[0]) / a_exact, (x[:, 1] - c[1]) / b_exact)
    deep = q < 1 - 3 * b.model.spacing / b_exact   # >= 3 l0 from the ellipse (b < a)
    assert deep.sum() > 2000
    assert np.mean(np.asarray(r.state.flag)[deep] == 0) <= 0.005


@heavy
def test_swirl3d_case4_completes():
    """The paper's Case 4 in 3D (9261 particles, without the shipped collision model) past its
    float64 burst near 0.18 s to 0.25 s; the paper's whole run to 0.5 s is
    scripts/reproduce_paper.py's (docs/paper_reproduction.md)."""
    b, r = run("swirl3d", "scheme=MPS-HS-HL-ECS-GC-BK-AC", "effects=[]", "time.t_end=0.25")
    assert b.state.n == 9261
    assert r.status == "completed", r.reason
    assert float(r.state.time) == pytest.approx(0.25)


@heavy
def test_swirl3d_case4_float32_at_courant_0_2_completes():
    """float32 (GPU users), configs/swirl3d.yaml as shipped (Courant 0.2, the collision model):
    past the paper settings' blow-up at 0.183 s (a pair on the rotation axis closing to
    0.09 l0), to 0.25 s, every solve reaching the float32 default tolerance (1e-5 true
    residual), no pair of fluid particles closer than 0.3 l0 at the end.  The whole run to 0.5 s
    completes too (docs/method_notes.md, "Close pairs on the swirl3d axis")."""
    b, r = run("swirl3d", "precision=float32", "time.t_end=0.25")
    assert b.model.courant == 0.2 and "collision" in b.model.effects
    assert r.status == "completed", r.reason
    assert r.state.position.dtype == np.float32
    assert float(np.max(r.rows["cg_residual"])) <= 1e-5
    assert float(np.max(r.rows["u_max"])) < 1.5 * 7.071     # corner speed omega L / sqrt(2)
    x = np.asarray(r.state.position, np.float64)
    nb = neighbors.allocate(x, np.ones(len(x), bool), 0.3 * b.model.spacing, 0.0)
    assert np.all(np.asarray(nb.idx) == len(x))     # no neighbour within 0.3 l0


# lists with room for the whole run, so that it compiles once: with the defaults (skin 0.5 l0,
# 1.5 x the lattice's counts) the swirl redoes a chunk twice (r* leaves the skin near 0.05 s, a
# cell holds 15 > 14 later), each redo a new compile that took 2/3 of the test; the redo itself
# is tested in tests/test_driver.py and tests/test_sweep.py.  The lists do not change the physics
ROOMY = ["neighbors.skin=0.75", "neighbors.capacity_factor=2"]

# bounds: |p| below 5x the scene's pressure scale (extrude: rho U L / dt_max = 2e4 Pa;
# swirl: rho omega^2 L^2 = 1e5 Pa; dam break: rho g H = 3.9e3 Pa, impacts reach ~10x), and the
# centre particle's n/n0 within [0.7, 1.5]
STABILITY = [
    ("extrude3d", ["scheme=MPS-HS-HL-ECS-GC-BK-AC"], 1e5, (0.7, 1.5)),
    ("swirl2d", ["scheme=MPS-HS-HL-ECS-GC-OK-AC", "particles.spacing=0.05", *ROOMY], 5e5, (0.7, 1.5)),
    ("dambreak2d", ["scheme=MPS-HS-HL-ECS-GC-BK-AC"], 2e5, None),
]


# the float64 dam break's stability is asserted on tests/test_dambreak.py's run (the same run)
CASES = [(*case, precision) for case in STABILITY for precision in ("float64", "float32")
         if (case[0], precision) != ("dambreak2d", "float64")]


@heavy
@pytest.mark.parametrize("scene,overrides,p_bound,n_bounds,precision", CASES,
                         ids=[f"{c[0]}-{c[-1]}" for c in CASES])
def test_stability_suite(scene, overrides, p_bound, n_bounds, precision):
    b, r = run(scene, *overrides, f"precision={precision}")
    assert r.status == "completed", r.reason
    assert r.state.position.dtype == np.dtype(precision)
    assert r.max_abs_pressure < p_bound
    if n_bounds is not None:
        n = r.rows["n_ratio_centre"]
        assert n_bounds[0] < n.min() and n.max() < n_bounds[1]
    if scene == "dambreak2d":
        # past the first impact on the far wall (x = 0.8 m)
        assert r.rows["front"].max() > 0.79


def test_exact_swirl_initial_pressure_series():
    from mpsjax.references import swirl_initial_pressure
    assert swirl_initial_pressure(0.0, 0.0, 1.0, 10.0, 1000.0) / 1e5 == pytest.approx(-0.14734, abs=1e-5)
    assert abs(swirl_initial_pressure(0.5, 0.1, 1.0, 10.0, 1000.0)) < 1e-6


@heavy
def test_swirl2d_case5_surface_rows_stay_attached():
    """The shipped swirl2d (Case 5) to t = 0.2 s keeps its free surface attached: few fluid
    particles with fewer than 5 neighbours within r_e (rows shed behind the arms, seen with
    beta_fs = 0.97, have ~10%; docs/method_notes.md)."""
    b, r = run("swirl2d", "time.t_end=0.2", *ROOMY)
    assert r.status == "completed" and r.reallocations == 0
    pos = np.asarray(r.state.position)
    d = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=-1)
    count = np.sum(d < b.model.re_n, axis=1) - 1
    assert np.mean(count < 5) < 0.05
