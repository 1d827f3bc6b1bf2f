"""The forced jet (issue 16 part 3): ``inflow.perturbation`` modulates the nozzle's exit velocity
u(t) = U (1 + eps0 sin 2 pi f t) as traced, differentiable parameters (a new forcing compiles
nothing), and bad forcing settings are one-line ConfigErrors.  The long break-up run is
scripts/forced_jet.py (docs/two_phase.md)."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mpsjax
from mpsjax import inflow
from mpsjax.config import ConfigError
from mpsjax.references import forced_jet_breakup_length, rayleigh_plateau
from mpsjax.state import make_state

L0, U, DT = 1e-3, 1.0, 2e-4


def _nozzle_state(t0):
    nz = inflow.Nozzle(dim=2, axis=0, exit=0.0, centre=(0.0,), width=4 * L0, length=3 * L0,
                       velocity=U, spacing=L0)
    pos, vel, kind, active = nz.particles(8)
    st = make_state(pos, vel, kind, jnp.float64, active=active)
    return nz, st.replace(time=jnp.asarray(t0, jnp.float64))


def test_perturbation_sets_the_exit_velocity_traced_and_differentiable():
    """After one inflow application from t0 the channel plug moved by dt U (1 + eps0 sin 2 pi f
    (t0 + dt/2)) with that velocity, for two forcings through one compiled executable; the
    derivative of the plug's summed x with respect to eps0 is the exact N dt U sin(...)."""
    t0 = 3.1e-3
    nz, st = _nozzle_state(t0)
    apply = jax.jit(inflow.make_inflow(nz, 1.0))
    ist = inflow.init_state(nz, jnp.float64)
    driven = np.asarray(st.active & (st.kind == 0) & (st.position[:, 0] < nz.exit))
    assert driven.sum() == nz.per_layer * nz.channel_layers
    for eps0, f in ((0.0, 0.0), (0.2, 150.0), (0.45, 610.0)):
        params = inflow.perturbation_params(eps0, f, jnp.float64)
        new, _, info = apply(params, st, st, ist, DT)
        u = U * (1 + eps0 * math.sin(2 * math.pi * f * (t0 + 0.5 * DT)))
        dx = np.asarray(new.position - st.position)[driven]
        assert np.allclose(dx[:, 0], DT * u, rtol=0, atol=1e-15) and np.all(dx[:, 1] == 0)
        assert np.allclose(np.asarray(new.velocity)[driven][:, 0], u, rtol=0, atol=1e-14)
    assert apply._cache_size() == 1                  # eps0 and f are traced: one executable
    # no forcing parameters (a hand-made params dict): the plain speed U
    new, _, _ = apply({}, st, st, ist, DT)
    assert np.allclose(np.asarray(new.velocity)[driven][:, 0], U)

    def plug_x(eps0, f):
        params = {"inflow_amplitude": eps0, "inflow_frequency": f}
        return jnp.sum(jnp.where(driven, apply(params, st, st, ist, DT)[0].position[:, 0], 0.0))

    g = jax.grad(plug_x)(jnp.asarray(0.2), jnp.asarray(150.0))
    exact = driven.sum() * DT * U * math.sin(2 * math.pi * 150.0 * (t0 + 0.5 * DT))
    assert abs(float(g) / exact - 1) < 1e-12, (float(g), exact)


def test_perturbation_config_reaches_params_and_bad_values_are_errors():
    cfg = mpsjax.load_config("configs/jet2d.yaml", overrides=[
        "inflow.perturbation.amplitude=0.1", "inflow.perturbation.frequency=2e4"])
    assert cfg["inflow"]["perturbation"] == {"amplitude": 0.1, "frequency": 2e4}
    params = mpsjax.build(cfg).params            # the run's traced parameters carry the forcing
    assert (float(params["inflow_amplitude"]), float(params["inflow_frequency"])) == (0.1, 2e4)
    for ov, msg in ((["inflow.perturbation.amplitude=1.0", "inflow.perturbation.frequency=10"],
                     r"inflow.perturbation.amplitude: must be < 1"),
                    (["inflow.perturbation.amplitude=-0.1"], "amplitude: must be >= 0"),
                    (["inflow.perturbation.amplitude=0.1"],
                     "inflow.perturbation.frequency: must be > 0 when"),
                    (["inflow.perturbation.frequency=-5"], "frequency: must be >= 0"),
                    (["inflow.perturbation.frequency=nan"], "frequency: is NaN"),
                    (["inflow.perturbation.amplitud=0.1"], "unknown key")):
        with pytest.raises(ConfigError, match=msg):
            mpsjax.load_config("configs/jet2d.yaml", overrides=ov)
    with pytest.raises(ConfigError, match="inflow.perturbation.amplitude: is set but scene "
                                          "swirl2d has no 'inflow'"):
        mpsjax.load_config(data={"scene": "swirl2d", "inflow": {"perturbation": {
            "amplitude": 0.1, "frequency": 5.0}}})
    with pytest.raises(ConfigError, match="inflow.perturbation: expected a section"):
        mpsjax.load_config(data={"scene": "jet2d", "inflow": {"perturbation": 3}})
    with pytest.raises(ConfigError, match="frequency: must be > 0 when"):
        inflow.perturbation_params(0.1, 0.0, jnp.float64)


def test_breakup_length_estimate():
    """references.forced_jet_breakup_length: the time at which the seeded linear mode
    r' = (eps0 k U a / (2 omega)) sinh(omega t) reaches a, asinh(2 omega/(eps0 k U))/omega, is
    U t_b to the large-t approximation (within 3 %); the viscous omega is the root of Weber's
    omega^2 + 3 nu k^2 omega = omega_R^2; a stable k a is an error."""
    u, a, ka, eps0, sigma, rho = 1.5, 2.82e-4, 0.7, 0.1, 0.0728, 1000.0
    lb, om = forced_jet_breakup_length(u, a, ka, eps0, sigma, rho)
    k = ka / a
    assert om == pytest.approx(math.sqrt(float(rayleigh_plateau(ka, sigma, rho, a))), rel=1e-12)
    exact = u * math.asinh(2 * om / (eps0 * k * u)) / om
    assert abs(lb / exact - 1) < 0.03, (lb, exact)
    nu = 1e-5
    _, om_v = forced_jet_breakup_length(u, a, ka, eps0, sigma, rho, nu)
    assert om_v ** 2 + 3 * nu * k * k * om_v == pytest.approx(om ** 2, rel=1e-12) and om_v < om
    with pytest.raises(ValueError, match="not Rayleigh-unstable"):
        forced_jet_breakup_length(u, a, 1.2, eps0, sigma, rho)
