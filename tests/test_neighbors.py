import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import lattice
from mpsjax import neighbors
from mpsjax import operators as op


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


def _missing(nb, y, act=None):
    """Brute force: does the list miss a pair closer than r_search at positions y?"""
    y = np.asarray(y)
    act = np.ones(len(y), bool) if act is None else np.asarray(act)
    m = _brute(y, act, nb.cutoff - nb.skin)
    idx = np.asarray(nb.idx)
    return any(not set(np.nonzero(m[i])[0]) <= set(idx[i][idx[i] < len(y)]) for i in range(len(y)))


def test_skin_rebuild_only_when_needed():
    x = lattice(8, 2, 0.1)
    act = jnp.ones(len(x), bool)
    nb = neighbors.allocate(x, act, 0.21, 0.1)             # r_c = 0.31
    small = jnp.asarray(x) + 0.01 * jnp.asarray(np.sin(np.arange(x.size)).reshape(x.shape))
    assert int(neighbors.update(nb, small, act).rebuilds) == int(nb.rebuilds)
    # one particle pushed 0.06 into its neighbours: beyond skin/2, so it is searched directly,
    # but nothing that was beyond r_c comes within r_search: the list is kept
    moved = jnp.asarray(x).at[27].add(jnp.asarray([0.06, 0.0]))
    assert not _missing(nb, moved) and bool(neighbors.still_valid(nb, moved, act))
    assert int(neighbors.update(nb, moved, act).rebuilds) == int(nb.rebuilds)
    # pushed 0.2: the particle 0.4 away (not listed) is now 0.2 < r_search away
    big = jnp.asarray(x).at[27].add(jnp.asarray([0.2, 0.0]))
    assert _missing(nb, big) and not bool(neighbors.still_valid(nb, big, act))
    assert int(neighbors.update(nb, big, act).rebuilds) == int(nb.rebuilds) + 1
    # room for the next move: a velocity that would carry particle 27 to a pair it misses
    u = jnp.zeros_like(small).at[27].set(jnp.asarray([1.0, 0.0]))
    assert int(neighbors.update(nb, small, act, velocity=u, dt=0.05).rebuilds) == int(nb.rebuilds)
    assert int(neighbors.update(nb, small, act, velocity=u, dt=0.09).rebuilds) == int(nb.rebuilds) + 1
    assert _missing(nb, small + 0.2 * u)


@pytest.mark.parametrize("d", [2, 3])
def test_check_agrees_with_brute_force(rng, d):
    """Random non-rigid displacements of growing size: the list is reported valid exactly when
    brute force finds no pair within r_search missing from it (while the particles beyond
    skin/2 are few enough to be searched directly), and never valid when one is missing."""
    n_side = 12 if d == 2 else 6
    x = lattice(n_side, d, 0.1) + rng.normal(scale=0.01, size=(n_side**d, d))
    act = np.ones(len(x), bool)
    act[::17] = False
    nb = neighbors.allocate(x, act, 0.21, 0.1)
    cap = neighbors.mover_capacity(len(x))
    check = jax.jit(lambda nb, y: neighbors.still_valid(nb, y, jnp.asarray(act)))
    seen = {True: 0, False: 0}
    for trial in range(40):
        y = x.copy()
        k = rng.integers(1, 12)
        who = rng.choice(len(x), size=k, replace=False)
        y[who] += rng.normal(size=(k, d)) * rng.uniform(0.02, 0.15)
        miss = _missing(nb, y, act)
        ok = bool(check(nb, jnp.asarray(y)))
        assert not (ok and miss), trial
        movers = np.sum(act & (np.linalg.norm(y - x, axis=1) > 0.05))
        if movers <= cap:
            assert ok == (not miss), trial
            seen[ok] += 1
    assert seen[True] >= 5 and seen[False] >= 5, seen


@pytest.mark.parametrize("d", [2, 3])
def test_rigid_motion_keeps_the_list_valid(rng, d):
    """Distances are invariant under a rigid motion: a list that is still within skin/2 in the
    best-fit rigid frame holds every pair within r_search (checked by brute force), however far
    the particles have turned and travelled; a non-rigid part beyond skin/2 still rebuilds."""
    n_side = 8 if d == 2 else 5
    x = lattice(n_side, d, 0.1) + rng.normal(scale=0.01, size=(n_side**d, d))
    act = jnp.ones(len(x), bool)
    r_search, skin = 0.21, 0.1
    nb = neighbors.allocate(x, act, r_search, skin)
    th = 0.7
    rot = np.eye(d)
    rot[:2, :2] = [[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]]
    wobble = rng.normal(size=x.shape)
    wobble *= 0.045 / np.max(np.linalg.norm(wobble, axis=1))   # non-rigid part < skin/2
    y = x @ rot.T + 3.0 + wobble                                 # turned 40 degrees, moved 3 m
    nb2 = neighbors.update(nb, jnp.asarray(y), act)
    assert int(nb2.rebuilds) == int(nb.rebuilds) and bool(neighbors.still_valid(nb, y, act))
    m = _brute(y, np.ones(len(y), bool), r_search)
    idx = np.asarray(nb2.idx)
    for i in range(len(y)):
        assert set(np.nonzero(m[i])[0]) <= set(idx[i][idx[i] < len(y)]), i
    # the rigid velocity is not counted as the next move either
    u = jnp.asarray((y - y.mean(0)) @ np.array([[0, -1] + [0] * (d - 2), [1, 0] + [0] * (d - 2)]
                                                + [[0] * d] * (d - 2)).T * 10.0)
    assert int(neighbors.update(nb, jnp.asarray(y), act, velocity=u, dt=1e-3).rebuilds) == int(nb.rebuilds)
    z = y + 2.2 * wobble                                         # non-rigid part ~0.1 > skin/2
    assert bool(neighbors.still_valid(nb, z, act)) == (not _missing(nb, z))
    z = y.copy()
    z[0] = y[1] + 0.3 * (y[1] - y[0])   # pushed through its neighbour, next to unlisted ones
    assert _missing(nb, z) and not bool(neighbors.still_valid(nb, z, act))
    assert int(neighbors.update(nb, jnp.asarray(z), act).rebuilds) == int(nb.rebuilds) + 1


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
            "particles.spacing=0.1", "time.t_end=0.05", f"neighbors.backend={backend}"])
        r = mpsjax.simulate(cfg)
        assert r.status == "completed"
        out[backend] = r.rows["p_centre"]
    np.testing.assert_allclose(out["hash"], out["jax_md"], rtol=1e-9)


def test_affine_stretch_keeps_the_list_valid_while_sigma_min_allows(rng):
    """A stretch x -> F x0 (an elliptical drop's flow) leaves every pair absent from the list at
    least sigma_min(F) (r_search + skin) apart: no rebuild while that is >= r_search (checked by
    brute force), a rebuild once the compression is stronger."""
    x = lattice(12, 2, 0.1) + rng.normal(scale=0.01, size=(144, 2))
    act = jnp.ones(len(x), bool)
    nb = neighbors.allocate(x, act, 0.21, 0.1)            # r_c = 0.31
    y = x @ np.diag([1.2, 1 / 1.2]).T                      # sigma_min 0.83: 0.83 r_c > 0.21
    assert np.max(np.linalg.norm(y - x, axis=1)) > 0.1     # far beyond the fixed frame's skin/2
    nb2 = neighbors.update(nb, jnp.asarray(y), act)
    assert int(nb2.rebuilds) == int(nb.rebuilds) and bool(neighbors.still_valid(nb, y, act))
    m = _brute(y, np.ones(len(y), bool), 0.21)
    idx = np.asarray(nb2.idx)
    for i in range(len(y)):
        assert set(np.nonzero(m[i])[0]) <= set(idx[i][idx[i] < len(y)]), i
    z = x @ np.diag([2.0, 1 / 2.0]).T                      # rows 4 apart (0.4) now 0.2 apart
    assert _missing(nb, z) and not bool(neighbors.still_valid(nb, z, act))
    assert int(neighbors.update(nb, jnp.asarray(z), act).rebuilds) == int(nb.rebuilds) + 1


def _brute_periodic(x, act, cutoff, period):
    """Brute-force pairs closer than ``cutoff`` by the minimum image along the periodic axes."""
    dx = x[:, None] - x[None]
    per = np.asarray(period)
    dx = np.where(per > 0, dx - per * np.round(dx / np.where(per > 0, per, 1.0)), dx)
    m = (np.linalg.norm(dx, axis=-1) < cutoff) & act[:, None] & act[None]
    np.fill_diagonal(m, False)
    return m


def test_periodic_axis_matches_brute_force_minimum_image(rng):
    """A box periodic along z (positions not wrapped: some beyond either end): the list equals
    the brute-force minimum-image search with no duplicates, pair vectors are the minimum image,
    and after particles drift across the ends the validity check agrees with brute force."""
    lz = 0.8
    x = lattice(8, 3, 0.1) + rng.normal(scale=0.02, size=(512, 3))
    x[:, 2] += lz * rng.integers(-2, 3, size=512)          # unwrapped images of the same box
    act = rng.random(512) > 0.1
    period = (0.0, 0.0, lz)
    nb = neighbors.allocate(x, act, 0.21, 0.05, period=period)
    assert not bool(nb.overflow) and nb.period == period
    idx = np.asarray(nb.idx)
    m = _brute_periodic(x, act, nb.cutoff, period)
    for i in range(len(x)):
        got = idx[i][idx[i] < len(x)]
        assert len(got) == len(set(got)) and set(got) == set(np.nonzero(m[i])[0]), i
    pr = op.pairs(jnp.asarray(x), nb.idx, jnp.asarray(act), 10.0, period)
    assert float(jnp.max(jnp.where(pr.valid, pr.r, 0.0))) < nb.cutoff
    # a small drift of everything along z keeps it valid; a large one of a few must rebuild right
    check = jax.jit(lambda nb, y: neighbors.still_valid(nb, y, jnp.asarray(act)))
    assert bool(check(nb, jnp.asarray(x + [0.0, 0.0, 0.01])))
    y = x.copy()
    y[:5, 2] += 0.37
    assert bool(check(nb, jnp.asarray(y))) == (not (_brute_periodic(y, act, 0.21, period)
                                                    & ~(idx_mask(idx, len(x)))).any())
    nb2 = jax.jit(lambda nb, y: neighbors.update(nb, y, jnp.asarray(act), force=True))(nb, jnp.asarray(y))
    m2 = _brute_periodic(y, act, nb.cutoff, period)
    idx2 = np.asarray(nb2.idx)
    assert all(set(idx2[i][idx2[i] < len(x)]) == set(np.nonzero(m2[i])[0]) for i in range(len(x)))
    with pytest.raises(ValueError, match="at least 3 cells"):
        neighbors.allocate(x, act, 0.21, 0.05, period=(0.0, 0.0, 0.6))


def idx_mask(idx, n):
    """(N, N) mask of the pairs held in a neighbour index array."""
    m = np.zeros((n, n), bool)
    rows = np.repeat(np.arange(n), idx.shape[1])
    keep = idx.reshape(-1) < n
    m[rows[keep], idx.reshape(-1)[keep]] = True
    return m


def test_blocked_build_is_exact_and_its_temporaries_do_not_grow_with_n(rng, monkeypatch):
    """The cell-list build evaluates its candidates block by block (neighbors._map_blocks): with
    blocks of 64 particles (and a padded last block) the list is still exactly the brute-force
    one, and the XLA temporaries of a build at 8x the particles grow far less than 8x (they were
    (N, 3^d, B) candidate buffers: ~25 kB per particle in swirl3d, issue 15)."""
    monkeypatch.setattr(neighbors, "BLOCK_ENTRIES", 1)      # -> the 64-particle minimum
    x = lattice(7, 3, 0.1) + rng.normal(scale=0.02, size=(343, 3))
    act = rng.random(343) > 0.1
    nb = neighbors.allocate(x, act, 0.21, 0.05)
    _check(nb, x, act)

    def temp(k):
        pts = jnp.asarray(lattice(k, 2, 0.1))
        f = jax.jit(neighbors._build_hash, static_argnums=(2, 3, 4, 5))
        lowered = f.lower(pts, jnp.ones(len(pts), bool), 0.26, 12, 12, 1 << 12)
        return lowered.compile().memory_analysis().temp_size_in_bytes

    assert temp(48) < 3 * temp(16)      # 2304 vs 256 particles: 9x


def test_float32_lists_have_no_duplicates_when_cells_collide_in_the_hash_table(rng):
    """Without x64 (float32 runs, GPU users) the cell key is int32: it must still tell apart
    cells along every axis, or a hash collision of two neighbouring cells lists a particle twice
    (the int64 key, cut to int32, dropped the first axis in 3D).  A 16-bucket table makes such
    collisions certain; every row equals brute force, without duplicates."""
    import dataclasses
    with jax.enable_x64(False):
        x = np.asarray(lattice(8, 3, 1.0) + rng.normal(scale=0.05, size=(512, 3)), np.float32)
        act = np.ones(len(x), bool)
        nb = neighbors.allocate(jnp.asarray(x), jnp.asarray(act), 1.2, 0.3)
        nb = dataclasses.replace(nb, table_size=16, bucket_capacity=len(x))
        nb = neighbors._rebuild_jit(nb, jnp.asarray(x), jnp.asarray(act))
        assert nb.idx.dtype == jnp.int32 and not bool(nb.overflow)
        _check(nb, x, act)
