"""Two-phase coupling: region classification, exact momentum exchange, droplet drag relaxation."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import fixed_dt_steps

import mpsjax
from mpsjax import coupling, gas, neighbors
from mpsjax import operators as op
from mpsjax.kernels import KERNELS
from mpsjax.model import Model, make_params
from mpsjax.scheme import Scheme
from mpsjax.state import FLUID, make_state


def _model(dim, l0, scheme="MPS-IL-GM-BK", effects=("gas",)):
    sch = Scheme.from_name(scheme)
    k = KERNELS[sch.kernel]
    re = 2.1 * l0
    lc = op.lattice_constants(k, re, l0, dim)
    return Model(scheme=sch, dim=dim, spacing=l0, re_n=re, re_lap=re, lc_n=lc, lc_lap=lc,
                 effects=effects, surface_threshold=0.97, ecs_gamma=0.97, gc_det_min=0.3,
                 cg_tolerance=1e-10, cg_max_iterations=500, ac_distance_ratio=0.99, courant=0.2,
                 dt_min=1e-12, dt_max=1.0, viscous_number=0.125)


def _liquid(model, position, velocity, dtype=jnp.float64):
    st = make_state(position, velocity, np.full(len(position), FLUID), dtype)
    nbrs = neighbors.allocate(st.position, st.active, model.r_search, 0.5 * model.spacing)

    @jax.jit
    def density(x, idx, active):   # the kernel vanishes beyond r_e: the skin list is enough
        return op.number_density(op.pairs(x, idx, active, model.far), model.kernel, model.re_n)

    n = density(st.position, nbrs.idx, st.active)
    return st.replace(n_init=n, number_density=n), nbrs


def _coupled_steps(model, gcfg, n_steps):
    """``run(params, cstate, nbrs, dt) -> (cstate, nbrs, CoupledInfo per step)``: the coupled
    step alone, repeated at a fixed dt."""
    step = coupling.make_coupled_step(model, gcfg)

    def advance(params, cs, nb, dt):
        cs, info = step(params, cs, nb.idx, dt, nb.tight_capacity)
        return cs, nb, info

    return fixed_dt_steps(advance, n_steps, liquid=lambda c: c.liquid)


def _params(model, rho_l, dtype=jnp.float64):
    return make_params(rho_l, 0.0, [0.0] * model.dim, 0.0, 0.0, 1.0, dtype)


def _block(lo, n, l0):
    g = np.stack(np.meshgrid(*[np.arange(k) for k in n], indexing="ij"), -1).reshape(-1, len(n))
    return np.asarray(lo) + (g + 0.5) * l0


def _blob_and_droplets(dtype=jnp.float64):
    """2D periodic gas 16 x 16 (h = 1 mm) in a Taylor-Green-like swirl; a 8 x 8 liquid block at
    l0 = h/2 moving at (2, 1) m/s (covers cells: region 1) and 5 isolated droplets."""
    h = 1e-3
    gcfg = gas.GasConfig(shape=(16, 16), domain=((0.0, 16 * h),) * 2, boundaries=("periodic",) * 2,
                         density=1.2, viscosity=1.5e-5, courant=0.5, max_substeps=8)
    l0 = h / 2
    model = _model(2, l0)
    blob = _block([4 * h, 4 * h], (8, 8), l0)
    rng = np.random.default_rng(0)
    drops = np.array([[1.3, 12.1], [12.2, 2.7], [13.5, 13.1], [2.2, 2.4], [10.6, 9.9]]) * h
    x = np.concatenate([blob, drops])
    v = np.concatenate([np.tile([2.0, 1.0], (len(blob), 1)), rng.standard_normal((5, 2))])
    st, nbrs = _liquid(model, x, v, dtype)
    k = 2 * math.pi / (16 * h)
    (x0, y0), (x1, y1) = gas.face_coordinates(gcfg, 0), gas.face_coordinates(gcfg, 1)
    gs = gas.make_gas_state(gcfg, (0.5 * jnp.sin(k * x0) * jnp.cos(k * y0),
                                   -0.5 * jnp.cos(k * x1) * jnp.sin(k * y1)), dtype)
    return model, gcfg, coupling.CoupledState(st, gs), nbrs, len(blob)


def test_classification_regions():
    """The block's interior is region 1 (covers cells), isolated droplets region 3, and the
    block's thin corners/edges where the volume fraction drops below 1/2 region 2."""
    model, gcfg, cs, _, nblob = _blob_and_droplets()
    region, alpha, surface = jax.jit(coupling.classify, static_argnums=(0, 1, 2))(
        model, gcfg, coupling.CouplingConfig(), cs.liquid)
    region = np.asarray(region)
    assert set(region[nblob:]) == {coupling.REGION_FREE}
    assert bool(np.all(np.asarray(surface)[nblob:]))
    # the block's volume fraction: 1 in its core, > 0.9 one cell from its edge (the two CIC
    # passes smooth over a cell), < 1/2 at its corners
    a = np.asarray(alpha)[:nblob].reshape(8, 8)
    np.testing.assert_allclose(a[3:5, 3:5], 1.0, rtol=1e-12)
    assert a[2:6, 2:6].min() > 0.9 and a[0, 0] < 0.5
    assert set(region[:nblob].reshape(8, 8)[2:6, 2:6].ravel()) == {coupling.REGION_LARGE}
    assert coupling.REGION_SMALL in set(region[:nblob])      # the block's corners
    assert coupling.REGION_FREE not in set(region[:nblob])


@pytest.fixture(scope="module")
def droplet_run():
    """12 isolated droplets (>= 3 r_e apart) released at 10 m/s in random directions into a
    periodic 12 x 12 gas at rest (h = 1 cm); particle mass / gas cell mass = 1e-3, so the gas
    barely moves locally; 40 coupled steps of 2.5 tau / 40, recorded per step (one compile)."""
    h = 1e-2
    gcfg = gas.GasConfig(shape=(12, 12), domain=((0.0, 12 * h),) * 2, boundaries=("periodic",) * 2,
                         density=1.2, viscosity=1.5e-5, max_substeps=4)
    rho_l = 1000.0
    l0 = math.sqrt(1e-3 * gcfg.density * h * h / rho_l)          # m / M_cell = 1e-3
    model = _model(2, l0)
    rng = np.random.default_rng(0)
    x = []
    while len(x) < 12:
        p = rng.random(2) * 12 * h
        if all(np.linalg.norm(p - q) > 6.3 * l0 for q in x):
            x.append(p)
    v0 = 10.0
    ang = rng.random(12) * 2 * math.pi
    st, nbrs = _liquid(model, np.array(x), v0 * np.stack([np.cos(ang), np.sin(ang)], 1))
    cs = coupling.CoupledState(st, gas.make_gas_state(gcfg))
    params = _params(model, rho_l)
    d = coupling.droplet_diameter(l0 ** 2, 2)
    mu = gcfg.density * gcfg.viscosity
    tau0 = coupling.schiller_naumann_tau(rho_l, d, gcfg.density, mu, v0)
    n_steps = 40
    dt = jnp.asarray(2.5 * tau0 / n_steps)
    run = _coupled_steps(model, gcfg, 1)

    @jax.jit
    def measure(cs):
        ug = coupling.transfer.gather_faces(gcfg, cs.liquid.position, cs.gas.velocity)
        return (jnp.linalg.norm(cs.liquid.velocity - ug, axis=1),
                coupling.total_momentum(model, gcfg, params, cs))

    hist = {"w": [np.full(12, v0)], "p": [measure(cs)[1]], "infos": [], "overflow": []}
    for _ in range(n_steps):
        cs, nbrs, info = run(params, cs, nbrs, dt)
        w, p = measure(cs)
        hist["w"].append(np.asarray(w))
        hist["p"].append(p)
        hist["infos"].append(info)
        hist["overflow"].append(bool(nbrs.overflow) or bool(jnp.any(info.step.overflow)))
    return {"hist": hist, "dt": float(dt), "n_steps": n_steps, "v0": v0, "rho_l": rho_l, "d": d,
            "mu": mu, "gcfg": gcfg, "tau0": tau0}


def test_total_momentum_exchange_is_exact(droplet_run):
    """Free droplets in a periodic gas: the total liquid + gas momentum is conserved to 1e-10
    relative over the coupled run (no external force) while most of the droplets' momentum goes
    to the gas."""
    h = droplet_run["hist"]
    gcfg = droplet_run["gcfg"]
    assert not any(h["overflow"])
    for info in h["infos"]:
        assert int(jnp.max(info.gas_substeps)) <= gcfg.max_substeps
        assert int(jnp.max(info.outside)) == 0
        assert int(info.regions[0, coupling.REGION_FREE]) == 12
    pl0, pg0 = h["p"][0]
    pg1 = h["p"][-1][1]
    scale = float(jnp.sum(jnp.abs(pl0)))
    assert float(jnp.max(jnp.abs(pg1))) > 0.5 * float(jnp.max(jnp.abs(pl0)))   # real exchange
    drift = max(float(jnp.max(jnp.abs(pl + pg - pl0 - pg0))) for pl, pg in h["p"])
    assert drift < 1e-10 * scale


def test_block_exchange_equal_and_opposite():
    """With a liquid block (region 1, direct forcing) and droplets: the exchanged impulses are
    equal and opposite every step, the gas momentum changes by exactly the impulse it received,
    and the gas inside the block moves with it."""
    model, gcfg, cs, nbrs, _ = _blob_and_droplets()
    params = _params(model, 1000.0)
    run = _coupled_steps(model, gcfg, 3)
    dt = jnp.asarray(4e-5)
    # with the block: exchange equal and opposite, gas momentum change = its impulse
    out, _, infos = run(params, cs, nbrs, dt)
    assert int(jnp.min(infos.regions[:, coupling.REGION_LARGE])) > 0
    imp = float(jnp.max(jnp.abs(infos.impulse_liquid)))
    assert imp > 0
    np.testing.assert_allclose(infos.impulse_liquid + infos.impulse_gas, 0.0, atol=1e-10 * imp)
    dpg = gas.momentum(gcfg, out.gas) - gas.momentum(gcfg, cs.gas)
    np.testing.assert_allclose(dpg, jnp.sum(infos.impulse_gas, axis=0),
                               atol=1e-10 * float(jnp.max(jnp.abs(dpg))))
    # the direct forcing makes the gas inside the block move with it at (2, 1) m/s (within 10%
    # with 3 forcing/projection passes; one pass leaves it ~20% short)
    assert gcfg.ib_iterations == 3
    for comp, target in ((0, 2.0), (1, 1.0)):
        ug = np.asarray(out.gas.velocity[comp])[5:8, 5:8].mean()
        assert abs(ug / target - 1) < 0.1


def test_droplet_relaxes_with_the_drag_time_constant(droplet_run):
    """A free droplet released at v0 in still gas: its velocity relative to the gas decays as
    the Schiller-Naumann law predicts (1/e time within 5% of the law's ODE solution)."""
    r = droplet_run
    v0, rho_l, d, mu, rho_g = r["v0"], r["rho_l"], r["d"], r["mu"], r["gcfg"].density
    assert 8 < rho_g * v0 * d / mu < 9                          # Re
    t = np.arange(r["n_steps"] + 1) * r["dt"]
    w = np.array(r["hist"]["w"])                                 # (steps + 1, 12)
    # reference: dw/dt = -w / tau(|w|), fine RK4
    ww, tt, hh = v0, 0.0, r["tau0"] / 2000
    f = lambda q: -q / coupling.schiller_naumann_tau(rho_l, d, rho_g, mu, q)
    while ww > v0 / math.e:
        k1 = f(ww); k2 = f(ww + hh / 2 * k1); k3 = f(ww + hh / 2 * k2); k4 = f(ww + hh * k3)
        ww, tt = ww + hh / 6 * (k1 + 2 * k2 + 2 * k3 + k4), tt + hh
    for p in range(12):
        t_e = float(np.interp(1.0, -np.log(w[:, p] / v0), t))    # w(t_e) = v0 / e
        assert abs(t_e / tt - 1) < 0.05
    # at Re ~ 8 the Schiller-Naumann correction is large: the test tells it from Stokes drag
    tau_stokes = rho_l * d ** 2 / (18 * mu)
    assert tt < tau_stokes / 1.3 and t_e < tau_stokes / 1.25


def test_block_float32():
    """The coupled step runs in float32: finite, float32 throughout, exchange equal and opposite
    to float32 rounding."""
    model, gcfg, cs, nbrs, _ = _blob_and_droplets(jnp.float32)
    params = _params(model, 1000.0, jnp.float32)
    run = _coupled_steps(model, gcfg, 2)
    out, _, infos = run(params, cs, nbrs, jnp.asarray(4e-5, jnp.float32))
    assert out.liquid.velocity.dtype == jnp.float32 and out.gas.velocity[0].dtype == jnp.float32
    assert bool(jnp.all(jnp.isfinite(out.liquid.velocity)))
    assert all(bool(jnp.all(jnp.isfinite(u))) for u in out.gas.velocity)
    imp = float(jnp.max(jnp.abs(infos.impulse_liquid)))
    assert imp > 0
    np.testing.assert_allclose(infos.impulse_liquid + infos.impulse_gas, 0.0, atol=1e-5 * imp)


def test_block_3d():
    """d = 3: a 6^3 liquid block (region 1) and 3 droplets (region 3) in a periodic 8^3 gas: the
    exchange is equal and opposite and the gas inside the block moves with it (within 10%)."""
    h = 1e-3
    gcfg = gas.GasConfig(shape=(8, 8, 8), domain=((0.0, 8 * h),) * 3,
                         boundaries=("periodic",) * 3, density=1.2, viscosity=1.5e-5,
                         max_substeps=4)
    model = _model(3, h / 2)
    blob = _block([2 * h, 2 * h, 2 * h], (6, 6, 6), h / 2)
    drops = np.array([[6.3, 6.1, 1.2], [1.1, 6.6, 6.3], [6.5, 1.4, 6.0]]) * h
    target = np.array([2.0, 1.0, 0.5])
    v = np.concatenate([np.tile(target, (len(blob), 1)),
                        np.random.default_rng(0).standard_normal((3, 3))])
    st, nbrs = _liquid(model, np.concatenate([blob, drops]), v)
    cs = coupling.CoupledState(st, gas.make_gas_state(gcfg))
    run = _coupled_steps(model, gcfg, 3)
    out, nb, infos = run(_params(model, 1000.0), cs, nbrs, jnp.asarray(4e-5))
    assert not bool(nb.overflow) and not bool(jnp.any(infos.step.overflow))
    regions = np.asarray(infos.regions[-1])
    assert regions[coupling.REGION_LARGE] > 100 and regions[coupling.REGION_FREE] == 3
    imp = float(jnp.max(jnp.abs(infos.impulse_liquid)))
    np.testing.assert_allclose(infos.impulse_liquid + infos.impulse_gas, 0.0, atol=1e-12 * imp)
    for comp in range(3):
        ug = float(out.gas.velocity[comp][2:4, 2:4, 2:4].mean())
        assert abs(ug / target[comp] - 1) < 0.1


def test_coupled_step_needs_the_gas_effect():
    model = _model(2, 1e-4, effects=())
    gcfg = gas.GasConfig(shape=(8, 8), domain=((0, 1e-3),) * 2, boundaries=("periodic",) * 2)
    with pytest.raises(ValueError, match="'gas'"):
        coupling.make_coupled_step(model, gcfg)
    with pytest.raises(mpsjax.ConfigError, match="coupling.alpha_large"):
        coupling.CouplingConfig(alpha_large=0.0)
