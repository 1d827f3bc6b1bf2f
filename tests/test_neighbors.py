import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import lattice
from mpsjax import neighbors


def _brute(x, act, cutoff):
    d = np.linalg.norm(x[:, None] - x[None], axis=-1)
    m = (d < cutoff) & act[:, None] & act[None]
    np.fill_diagonal(m, False)
    return m


def _check(nb, x, act):
    idx = np.asarray(nb.idx)
    m = _brute(x, act, nb.cutoff)
    for i in range(len(x)):
        got = idx[i][idx[i] < len(x)]
        assert len(got) == len(set(got)), "duplicate neighbour"
        assert set(got) == set(np.nonzero(m[i])[0]), i


def test_hash_cell_list_matches_brute_force_with_inactive_slots(rng):
    x = lattice(9, 3, 0.1) + rng.normal(scale=0.02, size=(729, 3))
    act = rng.random(729) > 0.1
    nb = neighbors.allocate(x, act, 0.21, 0.05)
    assert not bool(nb.overflow)
    _check(nb, x, act)


def test_far_travel_and_spreading(rng):
    """Particles far from the origin, in negative coordinates, and spread over a large region."""
    x = lattice(12, 2, 0.1) * np.array([30.0, 1.0]) + np.array([-1e4, 3e3])
    x += rng.normal(scale=0.01, size=x.shape)
    act = np.ones(len(x), bool)
    nb = neighbors.allocate(x, act, 0.21, 0.05)
    _check(nb, x, act)


def test_overflow_detected_and_grow_fixes_it(rng):
    x = lattice(10, 2, 0.1)
    act = np.ones(len(x), bool)
    nb = neighbors.allocate(x, act, 0.21, 0.05, capacity_factor=1.0)
    # cluster a group of particles: the list must report overflow, never silently truncate
    y = x.copy()
    y[:30] = y[:30] * 0.05
    nb2 = jax.jit(lambda nb, y: neighbors.update(nb, y, jnp.asarray(act)))(nb, jnp.asarray(y))
    assert bool(nb2.overflow)
    nb3 = neighbors.grow(nb2, jnp.asarray(y), jnp.asarray(act))
    assert not bool(nb3.overflow)
    _check(nb3, y, act)


def test_skin_rebuild_only_when_needed():
    x = lattice(8, 2, 0.1)
    act = jnp.ones(len(x), bool)
    nb = neighbors.allocate(x, act, 0.21, 0.1)
    small = jnp.asarray(x) + 0.01
    assert int(neighbors.update(nb, small, act).rebuilds) == int(nb.rebuilds)
    big = jnp.asarray(x) + 0.06
    assert int(neighbors.update(nb, big, act).rebuilds) == int(nb.rebuilds) + 1
    assert not bool(neighbors.still_valid(nb, big, act))


def test_jax_md_backend_matches_brute_force_and_flags_leaving_the_box(rng):
    x = lattice(8, 3, 0.1) + rng.normal(scale=0.01, size=(512, 3))
    act = np.ones(len(x), bool)
    nb = neighbors.allocate(x, act, 0.21, 0.05, backend="jax_md")
    assert nb.backend == "jax_md" and not bool(nb.overflow)
    _check(nb, x, act)
    y = x.copy()
    y[0] += 100.0   # far outside the fitted box: must be reported, never silently wrong
    nb2 = jax.jit(lambda nb, y: neighbors.update(nb, y, jnp.asarray(act)))(nb, jnp.asarray(y))
    assert bool(nb2.overflow)
    with pytest.raises(ValueError, match="inactive"):
        neighbors.allocate(x, rng.random(len(x)) > 0.5, 0.21, 0.05, backend="jax_md")


def test_both_backends_give_the_same_run():
    import mpsjax
    out = {}
    for backend in ("hash", "jax_md"):
        cfg = mpsjax.load_config(data={"scene": "swirl2d"}, overrides=[
            "particles.spacing=0.05", "time.t_end=0.05", f"neighbors.backend={backend}"])
        r = mpsjax.simulate(cfg)
        assert r.status == "completed"
        out[backend] = r.rows["p_centre"]
    np.testing.assert_allclose(out["hash"], out["jax_md"], rtol=1e-9)
