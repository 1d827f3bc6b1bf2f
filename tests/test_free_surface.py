"""The free surface (mpsjax.surface, pressure.surface_penalty) and particle shifting: detection on
lattices, the smooth Dirichlet condition against the hard switch, pressure continuity across the
threshold, shifting's effect on a clustered pair."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import lattice
from mpsjax import kernels, neighbors, operators as op, pressure, surface
from mpsjax import shifting


# the pair geometry and the operators below as jitted programs: op by op, a test compiled
# ~50-100 one-op programs
_op_pairs = jax.jit(op.pairs)


def _pairs(x, re=2.1):
    act = np.ones(len(x), bool)
    nb = neighbors.allocate(x, act, re, 0.0)
    return _op_pairs(jnp.asarray(x), nb.idx, jnp.asarray(act), 100.0)


def _asym(x, l0=1.0, re=2.1):
    @jax.jit
    def asym(p):
        return surface.asymmetry(p, jnp.where(p.valid, kernels.BSPLINE.w(p.r, re), 0.0), l0)
    return np.asarray(asym(_pairs(x, re)))


@pytest.mark.parametrize("stretch", [1.0, 1.9, 0.6])
def test_asymmetry_is_zero_inside_any_lattice_and_large_on_its_surface(stretch):
    """Interior of a lattice stretched along x and compressed along y (area kept, the drop's
    columns): A = 0 to rounding; the top row of a half-plane: A = 0.426 (2D BK, r_e = 2.1 l0),
    the row below it 3e-4 -- while n/n0 of the stretched interior is far from 1 (the paper's
    criterion misfires there)."""
    x = lattice(24, 2) * np.array([stretch, 1.0 / stretch])
    a = _asym(x)
    inner = (np.abs(x[:, 0]) < x[:, 0].max() - 3 * stretch) & (np.abs(x[:, 1]) < x[:, 1].max() - 3 / stretch)
    assert inner.sum() > 50
    assert np.abs(a[inner]).max() < 1e-12
    if stretch == 1.0:
        top = (x[:, 1] == x[:, 1].max()) & (np.abs(x[:, 0]) < 8)
        below = (np.isclose(x[:, 1], x[:, 1].max() - 1)) & (np.abs(x[:, 0]) < 8)
        np.testing.assert_allclose(a[top], 0.426, atol=2e-3)
        assert np.abs(a[below]).max() < 1e-3            # 3e-4: w(2 l0) of BK at 2.1 l0
    else:   # the number density of the stretched interior is off, A is not
        p = _pairs(x)
        n = np.asarray(jax.jit(lambda p: op.number_density(p, kernels.BSPLINE, 2.1))(p))
        lc = op.lattice_constants(kernels.BSPLINE, 2.1, 1.0, 2)
        assert np.abs(n[inner] / lc.n0 - 1).max() > 0.05


def test_indicator_is_continuous_and_its_zero_width_limit_is_the_switch():
    m = jnp.linspace(-1, 1, 2001)
    s = np.asarray(surface.indicator(m, 0.5))
    assert s[0] == 0 and s[-1] == 1 and np.all(np.diff(s) >= 0)
    assert np.abs(np.diff(s)).max() < 4e-3          # no jump: max slope 15/8 per width
    assert np.all(s[np.asarray(m) <= 0] == 0) and s[1250] == pytest.approx(0.5)  # m <= 0: exact
    hard = np.asarray(surface.indicator(m, 0.0))
    np.testing.assert_array_equal(hard, (np.asarray(m) > 0).astype(float))


def _ppe(x, re=2.1):
    p = _pairs(x, re)
    k = kernels.BSPLINE
    lc = op.lattice_constants(k, re, 1.0, 2)
    a, n = jax.jit(lambda p: (op.laplacian_coefficients("hl", p, k, re, lc, p.valid),
                              op.number_density(p, k, re)))(p)
    return p, a, n, lc


def test_penalty_at_full_weight_is_the_hard_dirichlet_solve(rng):
    """s in {0, 1}: (A + diag kappa) p = (1 - s) b gives the hard-switch pressure to ~eps."""
    x = lattice(14, 2) + rng.uniform(-0.1, 0.1, (196, 2))
    p, a, n, lc = _ppe(x)
    surf = np.asarray(op.free_surface(n, lc.n0, 0.97))
    b = jnp.asarray(rng.uniform(1, 2, len(x)))
    hard, ih = jax.jit(lambda a, j, un, b: pressure.solve(a, j, un, jnp.where(un, b, 0.0),
                                                          jnp.zeros_like(b), 1e-12, 2000))(
        a, p.j, jnp.asarray(~surf), b)
    s = jnp.asarray(surf, float)
    soft, isoft = jax.jit(lambda a, j, s, b: pressure.solve(
        a, j, jnp.ones(len(x), bool), (1 - s) * b, jnp.zeros_like(b), 1e-12, 2000,
        penalty=pressure.surface_penalty(a, s)))(a, p.j, s, b)
    assert bool(ih.converged) and bool(isoft.converged)
    scale = float(jnp.abs(hard).max())
    assert float(jnp.abs(soft - hard).max()) < 1e-5 * scale
    assert float(jnp.abs(soft[surf]).max()) < 1e-5 * scale


def test_smooth_surface_pressure_is_continuous_as_a_particle_crosses_the_threshold():
    """Pull one particle of a block's top row outwards in 200 small steps: with the hard switch
    the pressure of its neighbour jumps when it flips to the surface; with the smooth condition
    (width 0.5) the largest change between steps is a small fraction of that jump."""
    x0 = lattice(12, 2)
    top = int(np.argmax(x0[:, 1] - 1e-3 * np.abs(x0[:, 0])))     # top row, centre
    below = int(np.argmin(np.linalg.norm(x0 - (x0[top] - [0, 1]), axis=1)))
    k = kernels.BSPLINE
    model = type("M", (), dict(lc_n=op.lattice_constants(k, 2.1, 1.0, 2), surface_threshold=0.97,
                               surface_detection="number_density", kernel=k, re_n=2.1,
                               spacing=1.0))()
    # one skin list for every shift (only the top particle moves, by at most 0.6 < skin), one
    # jitted evaluation mapped over the 200 shifts
    nb = neighbors.allocate(x0, np.ones(len(x0), bool), 2.1, 0.7)
    lc = op.lattice_constants(k, 2.1, 1.0, 2)

    def below_pressure(shift):
        x = jnp.asarray(x0).at[top, 1].add(shift)
        p = op.pairs(x, nb.idx, jnp.ones(len(x0), bool), 100.0)
        a = op.laplacian_coefficients("hl", p, k, 2.1, lc, p.valid)
        m = surface.margin(model, p, op.number_density(p, k, 2.1), p.valid)
        b, zero = jnp.ones(len(x0)), jnp.zeros(len(x0))
        un = ~(m > 0)
        hard, ih = pressure.solve(a, p.j, un, jnp.where(un, b, 0.0), zero, 1e-12, 3000)
        s = surface.indicator(m, 0.5)
        soft, i_s = pressure.solve(a, p.j, jnp.ones(len(x0), bool), (1 - s) * b, zero, 1e-12,
                                   3000, penalty=pressure.surface_penalty(a, s))
        return hard[below], soft[below], ih.converged & i_s.converged

    hard, soft, ok = jax.jit(lambda sh: jax.lax.map(below_pressure, sh))(
        jnp.linspace(-0.6, 0.0, 200))   # the top particle moves down into the block
    assert bool(jnp.all(ok))
    history = {0.0: np.asarray(hard), 0.5: np.asarray(soft)}
    jump_hard = np.abs(np.diff(history[0.0])).max()
    jump_soft = np.abs(np.diff(history[0.5])).max()
    assert jump_hard > 0.05 * np.abs(history[0.0]).max()       # the switch flips at least once
    assert jump_soft < 0.1 * jump_hard


def test_shifting_pushes_a_close_pair_apart_and_keeps_a_lattice():
    """A pair at 0.1 l0 inside a moving lattice is pushed apart (by at most max_shift l0 each);
    on the undisturbed lattice interior the shift is zero."""
    x = lattice(10, 2)
    i = int(np.argmin(np.linalg.norm(x, axis=1)))
    j = int(np.argmin(np.linalg.norm(x - (x[i] + [1.0, 0.0]), axis=1)))
    x[j] = x[i] + [0.1, 0.0]
    u = jnp.ones_like(jnp.asarray(x)) * jnp.asarray([0.0, 1.0])
    p = _pairs(x)
    k = kernels.BSPLINE
    model = type("M", (), dict(lc_n=op.lattice_constants(k, 2.1, 1.0, 2), kernel=k, re_n=2.1,
                               spacing=1.0, dim=2, shifting_max=0.2))()
    disp = jax.jit(lambda u, p: shifting.displacement(model, {"shifting": jnp.asarray(2.0)}, u, p,
                                                      jnp.zeros(len(u)), 0.2))
    dr = np.asarray(disp(u, p))
    assert dr[i, 0] < -0.05 and dr[j, 0] > 0.05                    # apart along the pair
    assert np.abs(dr).max() <= 0.2 + 1e-12
    x2 = lattice(10, 2)
    dr2 = np.asarray(disp(u, _pairs(x2)))
    inner = np.abs(x2).max(axis=1) < 2.5
    assert np.abs(dr2[inner]).max() < 1e-12


# the paper's settings; swirl2d Case 5 was stored with beta_fs = 0.93 (configs/swirl2d.yaml then)
PAPER = list(surface.PAPER_SETTINGS) + ["pressure.surface_threshold=0.93"]


@pytest.mark.heavy
def test_paper_free_surface_reproduces_the_stored_case5_probes():
    """swirl2d Case 5 with the paper's detection, hard switch and no shifting, run to 0.2 s (an
    output time of the stored run's interval, 0.05 s, so its steps are the stored run's): every probe equal to the one stored from
    the code before the smooth free surface (3cd0a14) to 1e-10 of its largest value.  Beyond
    0.2 s the lean pair geometry of issue 15 (r_ij and the correction matrix summed component by
    component, which changes the last bits of a few sums) is amplified by the swirl to 4e-8 of
    p_centre's scale and 3e-7 of p_abs_max's by 0.5 s (measured; 5e-10 up to 0.3 s), so the
    rest of the stored run (to 0.5 s) is not rerun here."""
    import csv
    from pathlib import Path
    import mpsjax
    root = Path(__file__).resolve().parents[1]
    cfg = mpsjax.load_config(root / "configs" / "swirl2d.yaml",
                             PAPER + ["output.vtk=false", "time.t_end=0.2", "output.interval=0.05"])
    assert "shifting" not in (cfg["effects"] or [])
    b = mpsjax.build(cfg)
    # stored from `mpsjax run` (its steps land on the snapshot times)
    r = mpsjax.simulate(b, output_times=mpsjax.api.output_times(b))
    assert r.status == "completed", r.reason
    with open(root / "tests" / "data" / "swirl2d_case5_paper_probes.csv") as f:
        ref = list(csv.DictReader(f))
    ref = [row for row in ref if float(row["time"]) <= 0.2 + 1e-12]
    assert len(r.rows["time"]) == len(ref) > 10
    for k in ref[0]:
        want = np.array([float(row[k]) for row in ref])
        got, scale = np.asarray(r.rows[k]), np.abs(want).max()
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-10 * scale, err_msg=k)
