import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import lattice
from mpsjax import kernels, neighbors, operators as op
from mpsjax.effects import anticlustering
from mpsjax.model import Model, make_params
from mpsjax.scheme import Scheme
from mpsjax.state import make_state

# each a single program: op by op, the eager evaluation compiled ~150 one-op programs per test
_anticlustering = jax.jit(anticlustering, static_argnums=0)
_pairs = jax.jit(op.pairs)


def _setup(rng, d, kname, jitter=0.35):
    l0 = 1.0
    n = 8 if d == 2 else 5
    x = lattice(n, d, l0) + rng.uniform(-jitter, jitter, (n**d, d))
    u = rng.normal(size=x.shape)
    s = make_state(x, u, np.zeros(len(x)), jnp.float64)
    sch = Scheme.from_name(f"MPS-HS-HL-ECS-GC-{kname}-AC")
    k = kernels.KERNELS[kname]
    lc = op.lattice_constants(k, 2.1, l0, d)
    m = Model(sch, d, l0, 2.1, 2.1, lc, lc, ("anticlustering",), 0.97, 0.97, 0.3, 1e-8, 100,
              0.99, 0.2, 1e-9, 1.0, 0.125)
    nb = neighbors.allocate(x, np.ones(len(x), bool), 2.1, 0.0)
    p = _pairs(s.position, nb.idx, s.active, 100.0)
    return m, s, p


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("kname", ["OK", "BK"])
@pytest.mark.parametrize("dt", [1e-4, 1e-2, 1.0])
def test_momentum_conserved_and_kinetic_energy_never_added(rng, d, kname, dt):
    for trial in range(5):
        m, s, p = _setup(rng, d, kname)
        params = make_params(1000.0, 0.0, np.zeros(d), 1.0 + trial, 2.0, 20.0, jnp.float64)
        acc = np.asarray(_anticlustering(m, params, s, p, dt))
        assert np.abs(acc).max() > 0, "force inactive: test would be vacuous"
        # linear momentum (equal masses): sum of accelerations is zero to rounding
        assert np.abs(acc.sum(0)).max() <= 1e-12 * np.abs(acc).max() * len(acc)
        u0 = np.asarray(s.velocity)
        u1 = u0 + dt * acc
        e0, e1 = 0.5 * np.sum(u0**2), 0.5 * np.sum(u1**2)
        assert e1 <= e0 * (1 + 1e-14)
        # power of the continuous force (eq. 17) is never positive
        assert np.sum(u0 * acc) <= 1e-12 * np.abs(u0 * acc).sum()


def test_only_approaching_close_pairs_interact(rng):
    d = 2
    m, s, p = _setup(rng, d, "OK", jitter=0.0)  # regular lattice: every distance >= l0 > 0.99 l0
    params = make_params(1000.0, 0.0, np.zeros(d), 1.0, 2.0, 20.0, jnp.float64)
    assert np.abs(np.asarray(_anticlustering(m, params, s, p, 1e-3))).max() == 0
    # two particles closer than 0.99 l0 separating: no force
    x = np.array([[0.0, 0.0], [0.5, 0.0]])
    st = make_state(x, np.array([[-1.0, 0.0], [1.0, 0.0]]), np.zeros(2), jnp.float64)
    nb = neighbors.allocate(x, np.ones(2, bool), 2.1, 0.0)
    pp = _pairs(st.position, nb.idx, st.active, 100.0)
    assert np.abs(np.asarray(_anticlustering(m, params, st, pp, 1e-3))).max() == 0
    # approaching: repulsive, along the line of centres
    st = st.replace(velocity=jnp.asarray([[1.0, 0.0], [-1.0, 0.0]]))
    a = np.asarray(_anticlustering(m, params, st, pp, 1e-3))
    assert a[0, 0] < 0 < a[1, 0] and a[0, 1] == 0
