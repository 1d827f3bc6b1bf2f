import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import lattice
from mpsjax import effects, kernels, neighbors, operators as op
from mpsjax.effects import anticlustering, collision
from mpsjax.model import Model, make_params
from mpsjax.scheme import Scheme
from mpsjax.state import make_state

# each a single program: op by op, the eager evaluation compiled ~150 one-op programs per test
_anticlustering = jax.jit(anticlustering, static_argnums=0)
_collision = jax.jit(collision, static_argnums=0)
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


def test_collision_reverses_close_approaches_with_restitution_and_conserves_momentum(rng):
    """effects.collision (Lee et al. 2011): an approaching fluid pair at 0.3 l0 leaves with
    v_n -> -e v_n (equal and opposite), a fluid particle approaching a wall at 0.3 l0 bounces
    with -e v_n and keeps its tangential velocity; a separating pair, an approaching pair at
    0.6 l0 and the wall are untouched; positions move by dt du."""
    m, _, _ = _setup(rng, 2, "BK", jitter=0.0)
    m = dataclasses.replace(m, collision_ratio=0.5, collision_restitution=0.2)
    x = np.array([[0.0, 0.0], [0.3, 0.0], [3.0, 0.0], [3.3, 0.0], [0.0, 5.0], [0.6, 5.0]])
    u = np.array([[1.0, 0.0], [-1.0, 0.0], [1.0, 0.5], [0.0, 0.0], [1.0, 0.0], [-1.0, 0.0]])
    kind = np.array([0, 0, 0, 1, 0, 0])
    st = make_state(x, u, kind, jnp.float64)
    nb = neighbors.allocate(x, np.ones(len(x), bool), 2.1, 0.0)
    pp = _pairs(st.position, nb.idx, st.active, 100.0)
    dt = 1e-2
    xn, un = (np.asarray(v) for v in _collision(m, {}, st, pp, None, None, dt, st.position))
    want = u.copy()
    want[0, 0], want[1, 0] = -0.2, 0.2          # v_n = -2 -> +0.4, shared equally
    want[2, 0] = -0.2                           # against the fixed wall: the whole change
    np.testing.assert_allclose(un, want, rtol=0, atol=1e-14)
    np.testing.assert_allclose(xn, x + dt * (want - u), rtol=0, atol=1e-14)
    assert np.abs((un - u)[[0, 1, 4, 5]].sum(0)).max() < 1e-14   # fluid pairs: momentum kept
    st = st.replace(velocity=jnp.asarray(-u))     # every pair separating: nothing happens
    assert np.array_equal(np.asarray(_collision(m, {}, st, pp, None, None, dt, st.position)[1]), -u)


def test_collision_skips_its_pair_pass_only_when_no_pair_can_be_close(rng):
    """effects.collision is given the pairs at r*: the pass at r^{n+1} is skipped (lax.cond)
    only when no pair can have come within distance_ratio * l0 since r* (r*_ij less both
    displacements).  A pair 0.8 l0 apart at r* that has closed to 0.3 l0 still collides, with
    the same velocities as from pairs at r^{n+1}; with no pair near, nothing changes."""
    m, _, _ = _setup(rng, 2, "BK", jitter=0.0)
    m = dataclasses.replace(m, collision_ratio=0.5, collision_restitution=0.2)
    x_star = np.array([[0.0, 0.0], [0.8, 0.0], [5.0, 0.0], [5.8, 0.0]])
    x = x_star + np.array([[0.25, 0.0], [-0.25, 0.0], [0.0, 0.0], [0.0, 0.0]])
    u = np.array([[1.0, 0.0], [-1.0, 0.0], [1.0, 0.0], [-1.0, 0.0]])
    st = make_state(x, u, np.zeros(4), jnp.float64)
    idx = neighbors.allocate(x_star, np.ones(4, bool), 2.1, 0.0).idx
    at_star = _pairs(jnp.asarray(x_star), idx, st.active, 100.0)
    at_new = _pairs(st.position, idx, st.active, 100.0)
    dt = 1e-2
    xs, us = (np.asarray(v) for v in _collision(m, {}, st, at_star, None, None, dt, x_star))
    xn, un = (np.asarray(v) for v in _collision(m, {}, st, at_new, None, None, dt, st.position))
    np.testing.assert_array_equal(us, un)
    np.testing.assert_array_equal(xs, xn)
    assert us[0, 0] == pytest.approx(-0.2) and us[1, 0] == pytest.approx(0.2)
    np.testing.assert_array_equal(us[2:], u[2:])      # 0.8 l0 apart: no collision
    far = st.replace(position=jnp.asarray(x_star))     # nobody moved since r*: skipped
    xf, uf = (np.asarray(v) for v in _collision(m, {}, far, at_star, None, None, dt, x_star))
    np.testing.assert_array_equal(uf, u)
    np.testing.assert_array_equal(xf, x_star)


def test_collision_short_list_and_whole_list_agree(rng):
    """A crowded cluster (spacing 0.45 l0, distance_ratio 0.5): collision's candidates evaluated
    as a short list and every pair of the list give the same velocity changes, momentum kept."""
    m, _, _ = _setup(rng, 2, "BK", jitter=0.0)
    m = dataclasses.replace(m, collision_ratio=0.5, collision_restitution=0.2)
    x = lattice(6, 2, 0.45) + rng.uniform(-0.1, 0.1, (36, 2))
    st = make_state(x, rng.normal(size=x.shape), np.zeros(len(x)), jnp.float64)
    pp = _pairs(st.position, neighbors.allocate(x, np.ones(len(x), bool), 2.1, 0.0).idx,
                st.active, 100.0)
    cand = pp.valid & (pp.r < 0.6)

    @jax.jit
    def both(st, pp, cand):
        return effects._short(m, st, pp, cand, 200), effects._whole(m, st, pp)

    short, whole = (np.asarray(v) for v in both(st, pp, cand))
    assert 0 < int(cand.sum()) <= 200 and np.abs(whole).max() > 0.1     # collisions happened
    np.testing.assert_allclose(short, whole, rtol=1e-13, atol=1e-13)
    assert np.abs(whole.sum(0)).max() < 1e-12


def test_blended_approach_test_makes_the_force_smooth_at_zero_normal_velocity(rng):
    """anticlustering.approach_width: the pair's velocity change phi v_n has a kink at v_n = 0
    with the paper's v_n < 0 test (slope phi_0 on the approaching side, 0 on the other) and is
    C1 with the blended one; far from v_n = 0 the blend leaves eq. 18 unchanged."""
    m, _, _ = _setup(rng, 2, "BK", jitter=0.0)
    params = make_params(1000.0, 0.0, np.zeros(2), 3.0, 2.0, 1.0, jnp.float64)   # c_s = 1 m/s
    x = np.array([[0.0, 0.0], [0.5, 0.0]])
    nb = neighbors.allocate(x, np.ones(2, bool), 2.1, 0.0)
    s0 = make_state(x, np.zeros((2, 2)), np.zeros(2), jnp.float64)
    pairs = op.pairs(s0.position, nb.idx, s0.active, 100.0)

    def accel(model, vn):          # particle 1's acceleration along the line of centres
        st = s0.replace(velocity=jnp.stack([jnp.zeros(2), jnp.stack([vn, jnp.zeros(())])]))
        return anticlustering(model, params, st, pairs, 1e-3)[1, 0]

    blended = dataclasses.replace(m, ac_approach_width=0.1)
    grad = jax.jit(jax.vmap(jax.grad(accel, argnums=1), in_axes=(None, 0)), static_argnums=0)
    slope = {k: np.asarray(grad(mm, jnp.asarray([-1e-6, 1e-6])))
             for k, mm in (("paper", m), ("blended", blended))}
    assert abs(slope["paper"][0]) > 1 and slope["paper"][1] == 0      # the kink
    assert abs(slope["blended"][0] - slope["blended"][1]) < 1e-6 * abs(slope["paper"][0])
    # an approach faster than the blend (-v_n > 0.1 c_s) is damped exactly as eq. 18
    assert float(accel(blended, -0.5)) == pytest.approx(float(accel(m, -0.5)), rel=1e-14)
