"""The gas velocity inlet (``inflow`` sides of gas.boundaries, ``gas.inflow_velocity``): a uniform
stream through an inflow/outflow box is steady, a box started at rest carries the inflow's flux
through every section after one step, walls take a boundary layer without changing the flux,
and the settings are checked (docs/two_phase.md, "Gas inflow")."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mpsjax
from mpsjax import coupling, gas
from mpsjax.config import ConfigError

H = 0.5


def _box(boundaries, u):
    return gas.GasConfig(shape=(16, 8), domain=((0.0, 1.0), (0.0, H)), boundaries=boundaries,
                         viscosity=1e-2, inflow_velocity=u)


@pytest.mark.parametrize("boundaries,u", [((("inflow", "outflow"), "periodic"), (2.0, 0.0)),
                                          (("periodic", ("inflow", "outflow")), (0.0, 1.5)),
                                          ((("outflow", "inflow"), "periodic"), (-2.0, 0.0))])
def test_uniform_inflow_stream_is_steady(boundaries, u):
    """A co-flow / cross-flow entering at one side and leaving at the opposite open side: the
    uniform stream is an exact steady solution (the ghosts hold the inflow, the outflow copies),
    and from rest one projection already gives it (continuity along the stream)."""
    cfg = _box(boundaries, u)
    step = jax.jit(gas.make_gas_step(cfg))   # one program (op by op: ~80 one-op compiles)
    st = gas.make_gas_state(cfg)
    assert all(np.allclose(np.asarray(f), c) for f, c in zip(st.velocity, u))
    for _ in range(5):
        st, _ = step(st, 0.01)
    for f, c in zip(st.velocity, u):
        assert np.max(np.abs(np.asarray(f) - c)) < 1e-12
    assert float(jnp.max(jnp.abs(st.pressure - st.pressure.mean()))) < 1e-9
    rest = gas.make_gas_state(cfg, velocity=tuple(jnp.zeros(cfg.shape) for _ in u))
    st1, _ = step(rest, 0.01)
    for f, c in zip(st1.velocity, u):
        assert np.max(np.abs(np.asarray(f) - c)) < 1e-10


def test_inflow_between_walls_keeps_the_section_flux():
    """Co-flow into a channel with no-slip walls across: the walls slow the gas next to them
    (a boundary layer) while every section carries the inflow's flux U H, and the field stays
    divergence-free."""
    cfg = _box((("inflow", "outflow"), "wall"), (2.0, 0.0))
    step = jax.jit(gas.make_gas_step(cfg))
    st = gas.make_gas_state(cfg)
    for _ in range(40):
        st, _ = step(st, 0.005)
    ux = np.asarray(st.velocity[0])
    flux = ux.sum(axis=1) * cfg.step[1]
    assert np.max(np.abs(flux / (2.0 * H) - 1)) < 1e-10, flux
    assert ux[-1, 0] < 0.9 * 2.0 and ux[-1, 4] > 2.0          # slower at the wall, faster inside
    assert float(jnp.max(jnp.abs(gas.divergence(cfg, st.velocity)))) < 1e-10


def test_gas_inflow_settings_and_the_coflow_jet():
    with pytest.raises(ConfigError, match="gas.inflow_velocity: .* no side of gas.boundaries is "
                                          "'inflow'"):
        mpsjax.load_config("configs/jet2d.yaml", overrides=["gas.inflow_velocity=5"])
    with pytest.raises(ConfigError, match="an 'inflow' side needs an 'outflow' side"):
        mpsjax.load_config("configs/jet2d.yaml", overrides=["gas.boundaries=[[inflow, wall], wall]"])
    with pytest.raises(ConfigError, match="gas.inflow_velocity: expected a number"):
        mpsjax.load_config("configs/jet2d.yaml", overrides=[
            "gas.boundaries=[[inflow, outflow], outflow]", "gas.inflow_velocity=[1, 2, 3]"])
    with pytest.raises(ConfigError, match="gas.boundaries: expected a list of 2"):
        mpsjax.load_config("configs/jet2d.yaml", overrides=["gas.boundaries=[inflow, outflow]"])
    with pytest.raises(ConfigError, match="gas.inflow_velocity: is set but scene swirl2d"):
        mpsjax.load_config(data={"scene": "swirl2d", "gas": {"inflow_velocity": 1.0}})
    # a co-flow along the jet: the gas starts at the inflow velocity and the nozzle body is a
    # pipe (its wall layers), not the plate across the whole upstream box
    plain = mpsjax.build(mpsjax.load_config("configs/jet2d.yaml")).scene.extra
    b = mpsjax.build(mpsjax.load_config("configs/jet2d.yaml", overrides=[
        "gas.boundaries=[[inflow, outflow], outflow]", "gas.inflow_velocity=5"])).scene.extra
    assert b.gas.inflow_velocity == (5.0, 0.0) and b.gas.sides[0] == ("inflow", "outflow")
    assert np.allclose(np.asarray(gas.make_gas_state(b.gas).velocity[0]), 5.0)
    pipe, plate = (coupling.nozzle_solid(e.gas, e.nozzle)[1] for e in (b, plain))
    y = np.asarray(gas.face_coordinates(b.gas, 1)[1])
    thick = 0.5 * b.nozzle.width + b.nozzle.layers * b.nozzle.spacing
    assert pipe.sum() > 0 and np.all(np.abs(y[pipe]) <= thick) and plate.sum() > 2 * pipe.sum()
