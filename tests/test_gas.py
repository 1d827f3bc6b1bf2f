"""The jax-cfd gas solver: Taylor-Green decay, projection, sub-cycling, direct forcing."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mpsjax  # noqa: F401  (x64)
from mpsjax import gas
from mpsjax.config import ConfigError

TWO_PI = 2 * math.pi


def _tg_config(**kw):
    base = {"shape": (64, 64), "domain": ((0.0, TWO_PI),) * 2, "boundaries": ("periodic",) * 2,
            "density": 1.0, "viscosity": 0.05, "convection": "linear"}
    base.update(kw)
    return gas.GasConfig(**base)


@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32])
def test_taylor_green_decay_rate(dtype):
    """Kinetic energy of the 2D Taylor-Green vortex decays as exp(-4 nu t) (amplitude exp(-2 nu
    t)); the measured amplitude decay rate is within 1% of 2 nu at 64^2."""
    cfg = _tg_config()
    s0 = gas.taylor_green(cfg, dtype=dtype)
    step = gas.make_gas_step(cfg)
    dt, n = 0.01, 200

    @jax.jit
    def run(s):
        return jax.lax.scan(lambda c, _: (step(c, jnp.asarray(dt, dtype))[0], None), s, None,
                            length=n)[0]

    s1 = run(s0)
    e = [sum(float(jnp.sum(jnp.asarray(u, jnp.float64) ** 2)) for u in s.velocity)
         for s in (s0, s1)]
    rate = -math.log(e[1] / e[0]) / (2 * n * dt)
    assert s1.velocity[0].dtype == dtype
    assert abs(rate / (2 * cfg.viscosity) - 1) < 0.01
    # the decaying field stays divergence free at rounding level
    eps = float(jnp.finfo(dtype).eps)
    assert float(jnp.max(jnp.abs(gas.divergence(cfg, s1.velocity)))) < 100 * eps / min(cfg.step)


@pytest.mark.parametrize("bnd", [("periodic", "periodic"), ("wall", "wall"), ("periodic", "wall"),
                                 ("wall", "wall", "wall")])
def test_projection_divergence_free(bnd):
    """A random face field projected with walls or periodic axes is divergence free to
    rounding (relative to the divergence it started with)."""
    d = len(bnd)
    shape = (24, 16, 12)[:d]
    cfg = gas.GasConfig(shape=shape, domain=((0.0, 1.0), (0.0, 0.75), (0.0, 0.5))[:d],
                        boundaries=bnd, density=1.2, viscosity=1e-3)
    rng = np.random.default_rng(1)
    s = gas.make_gas_state(cfg, tuple(rng.standard_normal(shape) for _ in range(d)))
    div = jax.jit(lambda v: jnp.max(jnp.abs(gas.divergence(cfg, v))))   # one program each
    div0 = float(div(s.velocity))
    u, _ = jax.jit(lambda v: gas.project(cfg, v))(s.velocity)
    div1 = float(div(u))
    assert div0 > 1.0
    assert div1 < 1e-13 * div0
    # no-slip walls: the normal velocity on the upper wall face is zero
    for axis, b in enumerate(bnd):
        if b == "wall":
            assert float(jnp.max(jnp.abs(jnp.take(u[axis], -1, axis=axis)))) == 0.0


def test_wall_box_forced_step_float32():
    """A body force in a closed box is balanced by pressure: the velocity stays divergence free
    and the total momentum stays zero; float32 runs."""
    cfg = gas.GasConfig(shape=(16, 12), domain=((0.0, 1.0), (0.0, 0.75)), boundaries=("wall",) * 2,
                        viscosity=1e-3)
    s = gas.make_gas_state(cfg, dtype=jnp.float32)
    acc = (jnp.ones(cfg.shape, jnp.float32), jnp.zeros(cfg.shape, jnp.float32))
    s1, _, n = jax.jit(gas.make_gas_advance(cfg))(s, jnp.float32(0.01), acc)
    assert s1.velocity[0].dtype == jnp.float32 and int(n) >= 1
    assert float(jnp.max(jnp.abs(gas.divergence(cfg, s1.velocity)))) < 1e-4
    assert float(jnp.max(jnp.abs(gas.momentum(cfg, s1)))) < 1e-6
    # the pressure gradient balances the force: p rises along +x by rho * a * L
    p = np.asarray(s1.pressure, np.float64).mean(axis=1)
    assert abs((p[-1] - p[0]) / (cfg.density * 1.0 * (1.0 - cfg.step[0])) - 1) < 1e-3


def test_substeps_follow_the_courant_limit():
    """advance splits the liquid dt into n = ceil(dt / stable_dt) equal gas steps, advances the
    time by exactly dt, and reports n beyond max_substeps instead of hiding it."""
    cfg = _tg_config(shape=(16, 16), courant=0.5, viscosity=0.0, max_substeps=4)
    s = gas.taylor_green(cfg)
    dt_stable = float(gas.stable_dt(cfg, s))
    assert dt_stable == pytest.approx(0.5 * cfg.step[0] / float(jnp.max(jnp.abs(s.velocity[0]))))
    adv = jax.jit(gas.make_gas_advance(cfg))
    s1, _, n = adv(s, 2.5 * dt_stable)
    assert int(n) == 3 and float(s1.time) == pytest.approx(2.5 * dt_stable, rel=1e-14)
    _, _, n = adv(s, 6.5 * dt_stable)
    assert int(n) == 7 > cfg.max_substeps


def test_direct_forcing_imposes_target_and_reports_momentum():
    """chi = 1 everywhere with a uniform target: the gas takes the target velocity exactly and
    the reported direct-forcing momentum is rho_g V (U - 0)."""
    cfg = _tg_config(shape=(16, 16))
    s = gas.make_gas_state(cfg)
    ones = tuple(jnp.ones(cfg.shape) for _ in range(2))
    target = (3.0 * ones[0], -1.0 * ones[1])
    s1, dmom = jax.jit(gas.make_gas_step(cfg))(s, 0.01, None, ones, target)
    np.testing.assert_allclose(s1.velocity[0], 3.0, rtol=1e-13)
    np.testing.assert_allclose(s1.velocity[1], -1.0, rtol=1e-13)
    vol = TWO_PI ** 2 * cfg.density
    np.testing.assert_allclose(gas.total(dmom), [3.0 * vol, -1.0 * vol], rtol=1e-12)
    np.testing.assert_allclose(gas.momentum(cfg, s1), gas.total(dmom), rtol=1e-12)


def test_config_errors_name_the_key():
    with pytest.raises(ConfigError, match="gas.boundaries"):
        gas.GasConfig(shape=(8, 8), domain=((0, 1), (0, 1)), boundaries=("periodic", "outflo"))
    with pytest.raises(ConfigError, match="gas.convection"):
        gas.GasConfig(shape=(8, 8), domain=((0, 1), (0, 1)), boundaries=("wall", "wall"),
                      convection="linear")
    with pytest.raises(ConfigError, match="gas.domain"):
        gas.GasConfig(shape=(8, 8), domain=((0, 1), (1, 0)), boundaries=("wall", "wall"))


def test_compat_installed():
    """mpsjax.jaxcfd_compat gives jax-cfd's modules the removed jax.tree_* aliases (through a
    proxy of jax: jax itself is unchanged, tests/test_layering.py) and wraps _pad."""
    from jax_cfd.base import array_utils, boundaries, grids
    for mod in (array_utils, boundaries, grids):
        assert mod.jax.tree_map is jax.tree_util.tree_map and mod.jax.numpy is jax.numpy
    assert getattr(boundaries.ConstantBoundaryConditions._pad, "__wrapped_by_mpsjax__", False)


def test_sponge_layer_absorbs_the_mean_flow():
    """A uniform stream through a periodic box with a sponge layer at the upper x end: the
    projection keeps every cross-section's flux equal, so the stream decays at the box-averaged
    rate, u = U exp(-<k> t) (within 1%); no sponge, no decay."""
    cfg = gas.GasConfig(shape=(32, 8), domain=((0.0, 4.0), (0.0, 1.0)),
                        boundaries=("periodic",) * 2, viscosity=0.0, convection="linear",
                        sponge=((0, "upper", 8, 20.0),))
    s = gas.make_gas_state(cfg, (jnp.ones(cfg.shape), jnp.zeros(cfg.shape)))
    k = gas.sponge_rate(cfg)[0]
    assert float(k[:16].max()) == 0.0 and float(k[-1, 0]) == pytest.approx(20.0)
    step = jax.jit(gas.make_gas_step(cfg))
    dt, n = 1e-3, 100
    for _ in range(n):
        s, _ = step(s, dt)
    # <k> t = 0.53 here; the implicit damping is first order in dt
    expected = math.exp(-float(jnp.mean(k)) * n * dt)
    np.testing.assert_allclose(s.velocity[0], expected, rtol=0.01)
    np.testing.assert_allclose(s.velocity[1], 0.0, atol=1e-12)
    with pytest.raises(ConfigError, match="gas.sponge"):
        gas.GasConfig(shape=(8, 8), domain=((0, 1), (0, 1)), boundaries=("periodic",) * 2,
                      sponge=((0, "top", 2, 1.0),))


# ---- open (pressure-outflow) boundaries ------------------------------------------------------

OPEN_CASES = [(("wall", "outflow"), "wall"), ("outflow", ("outflow", "wall")),
              (("outflow", "wall"), "periodic", "wall")]


@pytest.mark.parametrize("bnd", OPEN_CASES)
def test_outflow_projection_divergence_free_flux_balance(bnd):
    """A random face field projected with outflow sides (q = 0 on the face) is divergence free
    to rounding, counting the lower open faces the projection returns; hence the net flux
    through the open faces is zero (what enters through one leaves through the others)."""
    d = len(bnd)
    shape = (24, 16, 12)[:d]
    cfg = gas.GasConfig(shape=shape, domain=((0.0, 1.0), (0.0, 0.75), (0.0, 0.5))[:d],
                        boundaries=bnd)
    assert cfg.sides[0] in (("wall", "outflow"), ("outflow", "outflow"), ("outflow", "wall"))
    rng = np.random.default_rng(1)
    u0 = tuple(jnp.asarray(rng.standard_normal(shape)) for _ in range(d))
    u, low, _ = jax.jit(lambda v: gas.project(cfg, v, with_lower=True))(u0)
    div0 = float(jnp.max(jnp.abs(gas.divergence(cfg, u0))))
    assert float(jnp.max(jnp.abs(gas.divergence(cfg, u, low)))) < 1e-13 * div0
    net, scale = 0.0, 0.0
    for a, (lo, hi) in enumerate(cfg.sides):
        area = cfg.cell_volume / cfg.step[a]
        if hi == "outflow":
            net += area * float(jnp.sum(jnp.take(u[a], -1, axis=a)))
            scale += area * float(jnp.sum(jnp.abs(jnp.take(u[a], -1, axis=a))))
        if lo == "outflow":
            net -= area * float(jnp.sum(low[a]))
            scale += area * float(jnp.sum(jnp.abs(low[a])))
        if hi == "wall":
            assert float(jnp.max(jnp.abs(jnp.take(u[a], -1, axis=a)))) == 0.0
    assert scale > 0.1 and abs(net) < 1e-13 * scale


def test_outflow_pressure_gauge_is_on_the_face():
    """A body force a in a channel closed at x = 0 and open at x = L: no flow, and the pressure
    is hydrostatic, p = rho a (x - L), zero on the outflow face (not in the last cell)."""
    cfg = gas.GasConfig(shape=(16, 8), domain=((0.0, 2.0), (0.0, 1.0)),
                        boundaries=(("wall", "outflow"), "wall"), density=1.3, viscosity=1e-2)
    acc = (jnp.full(cfg.shape, 3.0), jnp.zeros(cfg.shape))
    s, _ = jax.jit(gas.make_gas_step(cfg))(gas.make_gas_state(cfg), 0.01, acc)
    np.testing.assert_allclose(s.velocity[0], 0.0, atol=1e-13)
    np.testing.assert_allclose(s.velocity[1], 0.0, atol=1e-13)
    xc = np.asarray(gas.cell_coordinates(cfg)[0])
    np.testing.assert_allclose(s.pressure, 1.3 * 3.0 * (xc - 2.0), rtol=1e-12)


def test_open_channel_matches_periodic_channel():
    """A body-force driven channel (no-slip walls across) open at both ends (p = 0 there) is
    translation invariant, so it must follow the periodic channel exactly: the explicit terms
    read only zero-gradient ghosts at the open faces (no garbage from outside the box)."""
    res = {}
    for bx in ("periodic", "outflow"):
        cfg = gas.GasConfig(shape=(16, 12), domain=((0.0, 2.0), (0.0, 1.0)),
                            boundaries=(bx, "wall"), density=1.0, viscosity=0.05)
        acc = (jnp.ones(cfg.shape), jnp.zeros(cfg.shape))
        step = gas.make_gas_step(cfg)

        def run(s, step=step, acc=acc):
            return jax.lax.scan(lambda c, _: (step(c, 0.01, acc)[0], None), s, None, length=60)[0]
        res[bx] = jax.jit(run)(gas.make_gas_state(cfg))
    u = np.asarray(res["outflow"].velocity[0])
    assert u.max() > 0.5                       # the start-up flow (steady max 2.5) is well on
    np.testing.assert_allclose(u, res["periodic"].velocity[0], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(res["outflow"].velocity[1], 0.0, atol=1e-14)
    # the same flux through every section, the open upper face included
    flux = u.sum(axis=1)
    np.testing.assert_allclose(flux, flux[0], rtol=1e-12)


def _vortex_in_stream(cfg, x0, dtype, stream=1.0, radius=0.25, strength=0.5):
    """Uniform stream plus a Gaussian vortex, psi = G exp(-r^2/R^2), differenced from nodal psi
    (so discretely divergence free)."""
    (xl, _), (yl, _) = cfg.domain
    hx, hy = cfg.step
    nx, ny = cfg.shape
    x, y = np.meshgrid(xl + hx * np.arange(nx + 1), yl + hy * np.arange(ny + 1), indexing="ij")
    psi = strength * np.exp(-((x - x0) ** 2 + y ** 2) / radius ** 2)
    u = stream + (psi[1:, 1:] - psi[1:, :-1]) / hy
    v = -(psi[1:, 1:] - psi[:-1, 1:]) / hx
    return gas.make_gas_state(cfg, (u, v), dtype)


def _vortex_run(bx, dtype=jnp.float64, n=160):
    cfg = gas.GasConfig(shape=(64, 32), domain=((0.0, 4.0), (-1.0, 1.0)),
                        boundaries=(bx, "periodic"), density=1.0, viscosity=1e-3)
    s0 = _vortex_in_stream(cfg, 3.0, dtype)
    step = gas.make_gas_step(cfg)
    s1 = jax.jit(lambda s: jax.lax.scan(lambda c, _: (step(c, jnp.asarray(1e-2, dtype))[0], None),
                                        s, None, length=n)[0])(s0)

    def disturbance(s):
        u, v = (np.asarray(a, np.float64) for a in s.velocity)
        return np.sum((u - 1.0) ** 2 + v ** 2), np.max(np.abs(u - 1.0))
    return s1, disturbance(s0), disturbance(s1)


def test_vortex_leaves_through_the_outflow():
    """A vortex carried by a unit stream toward the open end of a channel (open at both ends,
    periodic across) leaves the box within the transit time: its disturbance energy falls below
    5% (periodic ends: the vortex re-enters, > 40% left; the difference is not dissipation), no
    reflection grows back, and the result does not depend on the ghost-layer depth (the
    explicit terms never reach the closed end of the extension)."""
    s_open, (e0, m0), (e1, m1) = _vortex_run("outflow")
    _, _, (e_per, _) = _vortex_run("periodic")
    assert e1 < 0.05 * e0 and e_per > 0.4 * e0
    assert m1 < 0.15 * m0
    assert float(jnp.max(jnp.abs(s_open.pressure))) < 0.1        # ~3 while the vortex was in
    ghost = gas.GHOST
    try:
        gas.GHOST = ghost + 2
        s_deep, _, _ = _vortex_run("outflow")
    finally:
        gas.GHOST = ghost
    for a, b in zip(s_open.velocity, s_deep.velocity):
        np.testing.assert_array_equal(a, b)


def test_outflow_float32():
    """The open-boundary vortex run (40 steps) in float32 follows float64 (to 1e-5 of the
    stream)."""
    s32, _, (e1, _) = _vortex_run("outflow", jnp.float32, n=40)
    s64, _, _ = _vortex_run("outflow", jnp.float64, n=40)
    assert s32.velocity[0].dtype == jnp.float32 and np.isfinite(e1)
    for a, b in zip(s32.velocity, s64.velocity):
        np.testing.assert_allclose(np.asarray(a, np.float64), b, atol=1e-5)


def test_bad_outflow_boundaries_name_the_key():
    for bad in [("outflow", "outlet"), (("wall", "periodic"), "wall"), (("outflow",), "wall"),
                "outflow"]:
        with pytest.raises(ConfigError, match="gas.boundaries"):
            gas.GasConfig(shape=(8, 8), domain=((0, 1), (0, 1)), boundaries=bad)
    with pytest.raises(ConfigError, match="gas.convection"):
        gas.GasConfig(shape=(8, 8), domain=((0, 1), (0, 1)), boundaries=("outflow", "periodic"),
                      convection="linear")


def test_outflow_step_differentiable():
    """jax.grad through 3 steps of a box open at both x ends and the upper y side (direct
    forcing toward a stream in a band) w.r.t. the target speed matches central differences."""
    cfg = gas.GasConfig(shape=(12, 8), domain=((0.0, 1.5), (0.0, 1.0)),
                        boundaries=(("outflow", "outflow"), ("wall", "outflow")), viscosity=1e-2,
                        ib_iterations=1)
    step = gas.make_gas_step(cfg)
    x = np.asarray(gas.face_coordinates(cfg, 0)[0])
    band = tuple(jnp.asarray((x < 0.4) & (x > 0.1), float) for _ in range(2))

    def outflux(speed):
        target = (speed * band[0], 0.0 * band[1])
        s = gas.make_gas_state(cfg)
        for _ in range(3):
            s, _ = step(s, 0.02, None, band, target)
        return jnp.sum(s.velocity[0][-1]) + jnp.sum(s.velocity[1][:, -1])

    g = float(jax.jit(jax.grad(outflux))(0.7))
    f = jax.jit(outflux)
    fd_ = (float(f(0.7 + 1e-4)) - float(f(0.7 - 1e-4))) / 2e-4
    assert abs(g) > 0.1 and abs(g / fd_ - 1) < 1e-6
