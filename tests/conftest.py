import sys
from pathlib import Path

import numpy as np
import pytest

import jax  # noqa: E402

# the tests check accuracy in float64 (importing mpsjax no longer turns it on: api.build does,
# for a float64 config; tests that build states by hand need it from the start)
jax.config.update("jax_enable_x64", True)

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import mpsjax  # noqa: E402,F401
from mpsjax import neighbors  # noqa: E402


def lattice(n, d, l0=1.0):
    g = np.stack(np.meshgrid(*[np.arange(n) * l0] * d, indexing="ij"), -1).reshape(-1, d)
    return g - g.mean(0)


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


def fixed_dt_steps(advance, n_steps, liquid=lambda c: c):
    """A test harness (not a driver: no detector, no redo): a jitted ``run(params, c, nbrs, dt)
    -> (c, nbrs, infos)`` of ``n_steps`` calls ``advance(params, c, nbrs, dt) -> (c, nbrs, info)``
    on a list updated first on ``liquid(c)``'s particles, ``infos`` stacked per step.  For unit
    tests of one step function (the coupled step, the inflow); runs go through mpsjax.driver."""
    def body(params, dt, carry):
        c, nb = carry
        st = liquid(c)
        nb = neighbors.update(nb, st.position, st.active, velocity=st.velocity, dt=dt)
        c, nb, info = advance(params, c, nb, dt)
        return (c, nb), info

    @jax.jit
    def run(params, c, nbrs, dt):
        (c, nbrs), infos = jax.lax.scan(lambda cr, _: body(params, dt, cr), (c, nbrs), None,
                                        length=n_steps)
        return c, nbrs, infos

    return run
