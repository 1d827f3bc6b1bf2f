"""Inflow through a nozzle (mpsjax.inflow): particles appear in preallocated slots at the
expected rate, the mass flux through the exit is rho u width, and the growing count does not
recompile the jitted rollout."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import fixed_dt_steps

import mpsjax  # noqa: F401
from mpsjax import inflow, neighbors
from mpsjax import operators as op
from mpsjax.config import ConfigError
from mpsjax.kernels import KERNELS
from mpsjax.model import Model, make_params
from mpsjax.scheme import Scheme
from mpsjax.state import make_state
from mpsjax.step import make_step

L0, U, DT = 1e-3, 1.0, 2e-4


def _model():
    sch = Scheme.from_name("MPS-HS-HL-ECS-GC-BK")
    re = 2.1 * L0
    lc = op.lattice_constants(KERNELS[sch.kernel], re, L0, 2)
    return Model(scheme=sch, dim=2, spacing=L0, re_n=re, re_lap=re, lc_n=lc, lc_lap=lc,
                 effects=(), surface_threshold=0.97, ecs_gamma=0.97, gc_det_min=0.3,
                 cg_tolerance=1e-8, cg_max_iterations=500, ac_distance_ratio=0.99, courant=0.2,
                 dt_min=1e-12, dt_max=1.0, viscous_number=0.125)


def _scene(model, nozzle, n_slots):
    pos, vel, kind, active = nozzle.particles(n_slots)
    st = make_state(pos, vel, kind, jnp.float64, active=active)
    nb = neighbors.allocate(st.position, st.active, model.re_n, 0.0)
    n = op.number_density(op.pairs(st.position, nb.idx, st.active, model.far), model.kernel,
                          model.re_n)
    return st.replace(n_init=n, number_density=n)


def test_injection_rate_flux_and_no_recompilation():
    model = _model()
    nz = inflow.Nozzle(dim=2, axis=0, exit=0.0, centre=(0.0,), width=6 * L0, length=4 * L0,
                       velocity=U, spacing=L0)
    n_steps = 25
    st = _scene(model, nz, nz.slots_for(4 * n_steps * DT))
    params = make_params(1000.0, 0.0, [0.0, 0.0], 0.0, 0.0, 1.0, jnp.float64)
    # a wide skin: displacement alone would rebuild every 5th step at most; activations force it
    nb = neighbors.allocate(st.position, st.active, model.r_search, 2.0 * L0, capacity_factor=2.0)
    advance = inflow.with_inflow(make_step(model), inflow.make_inflow(nz, model.lc_n.n0))

    def step(params, c, nb, dt):
        st, _, ist, nb, info, finfo = advance(params, c[0], c[1], nb, dt)
        return (st, ist), nb, (info, finfo)

    steps = fixed_dt_steps(step, n_steps, liquid=lambda c: c[0])

    def run(params, st, nb, dt, ist):
        (st, ist), nb, infos = steps(params, (st, ist), nb, dt)
        return st, nb, ist, infos
    ist = inflow.init_state(nz, jnp.float64)
    n_fluid0 = int(jnp.sum(st.fluid))
    counts, beyond, t = [n_fluid0], [], []
    for rep in range(4):
        st, nb, ist, (infos, finfo) = run(params, st, nb, DT, ist)
        assert not bool(nb.overflow) and not bool(jnp.any(infos.overflow))
        assert bool(jnp.all(infos.solve.converged))
        assert not bool(jnp.any(finfo.missed)) and not bool(jnp.any(finfo.out_of_slots))
        counts.append(int(jnp.sum(st.fluid)))
        beyond.append(int(jnp.sum(st.fluid & (st.position[:, 0] > nz.exit))))
        t.append(float(st.time))
    assert int(nb.rebuilds) >= int(U * t[-1] / L0 + 1e-9)  # at least one per injected layer
    # the injected particles were seen by the list: inside the channel (all of it injected
    # during the run) away from the open inlet their number density is n0's
    inner = np.asarray(st.fluid & (st.position[:, 0] < nz.exit) & (st.position[:, 0] > -2 * L0)
                       & (jnp.abs(st.position[:, 1]) < 2 * L0))
    assert inner.sum() > 0 and np.all(np.asarray(st.number_density)[inner] > 0.9 * model.lc_n.n0)
    # one compiled executable for all four calls, although the active count grew
    assert steps._cache_size() == 1
    # count = initial + one layer of m particles per l0 / u (exactly: the plug is kinematic)
    expected = [n_fluid0 + nz.per_layer * math.floor(U * (k * n_steps * DT) / L0 + 1e-9)
                for k in range(5)]
    assert counts == expected and counts[-1] > n_fluid0 + 50
    rate = (counts[-1] - counts[0]) / t[-1]
    assert abs(rate / nz.rate() - 1) < 0.05            # u * width / l0^2 per second
    # mass through the exit plane: rho u width per unit depth, within 10 % once the plug
    # reaches it (the particles beyond the exit are free, moved by the MPS step)
    flux = 1000.0 * L0 ** 2 * (beyond[-1] - beyond[0]) / (t[-1] - t[0])
    assert abs(flux / (1000.0 * U * nz.width) - 1) < 0.10, flux
    v = np.asarray(st.velocity)[np.asarray(st.fluid)]
    assert np.all(np.isfinite(v)) and abs(np.mean(v[:, 0]) / U - 1) < 0.1


def test_out_of_slots_is_reported():
    model = _model()
    nz = inflow.Nozzle(dim=2, axis=0, exit=0.0, centre=(0.0,), width=4 * L0, length=3 * L0,
                       velocity=U, spacing=L0)
    st = _scene(model, nz, 4)          # one layer of slots only
    apply = jax.jit(inflow.make_inflow(nz, model.lc_n.n0))
    ist = inflow.init_state(nz, jnp.float64)
    n_inj, oos = [], []
    for _ in range(12):
        st, ist, info = apply({}, st, st, ist, DT)
        n_inj.append(int(info.injected))
        oos.append(bool(info.out_of_slots))
    assert sum(n_inj) == 4 and any(oos) and not oos[4]
    _st2, _, info = apply({}, st, st, inflow.init_state(nz, jnp.float64), 3 * L0 / U)
    assert bool(info.missed)


def test_bad_nozzle_is_a_config_error():
    with pytest.raises(ConfigError, match="velocity"):
        inflow.Nozzle(dim=2, axis=0, exit=0.0, centre=(0.0,), width=4 * L0, length=3 * L0,
                      velocity=-1.0, spacing=L0)
