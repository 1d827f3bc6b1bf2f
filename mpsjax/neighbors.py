"""Neighbour search behind one small interface: ``allocate`` (outside jit), ``update`` (jittable).

A neighbour list holds, for every particle, the indices of the particles within
``cutoff = r_search + skin`` at the last rebuild (padding index N).  It stays valid while no
particle has moved more than ``skin/2`` from where it was at that rebuild; ``update`` rebuilds
inside jit when that is about to be violated.  A rebuild whose counts exceed the static
capacities sets ``overflow``: the caller must discard the steps computed since and re-allocate
(``allocate`` again, with larger capacities) outside jit -- never use an overflowed list.

Backend ``hash`` (default): a cell list over an unbounded grid of cubic cells of side ``cutoff``,
stored in a spatial hash table (Teschner et al. 2003), so particles may travel arbitrarily far
(swirl, drop, jet) without a bounding box; candidates from a hash collision are removed by
comparing integer cell coordinates, so no pair is listed twice.
Why not jax-md's own cell list: see docs/dependencies.md (measured there).
"""
from __future__ import annotations

import dataclasses
import itertools
import math

import jax
import jax.numpy as jnp
import numpy as np

_PRIMES = (73856093, 19349663, 83492791)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class NeighborList:
    idx: jax.Array            # (N, capacity) int32, padding = N
    reference: jax.Array      # (N, d) positions at the last rebuild
    overflow: jax.Array       # () bool: a rebuild exceeded a capacity (list unusable)
    rebuilds: jax.Array       # () int32, number of rebuilds since allocation
    max_count: jax.Array      # () int32, largest neighbour count seen at the rebuilds
    max_bucket: jax.Array     # () int32, largest cell occupancy seen at the rebuilds
    cutoff: float = dataclasses.field(metadata=dict(static=True))
    skin: float = dataclasses.field(metadata=dict(static=True))
    capacity: int = dataclasses.field(metadata=dict(static=True))
    bucket_capacity: int = dataclasses.field(metadata=dict(static=True))
    table_size: int = dataclasses.field(metadata=dict(static=True))
    backend: str = dataclasses.field(metadata=dict(static=True))


def _cells(position, cell_size):
    return jnp.floor(position / cell_size).astype(jnp.int32)


def _hash(cells, table_size):
    h = jnp.zeros(cells.shape[:-1], jnp.uint32)
    for a in range(cells.shape[-1]):
        h = h ^ (cells[..., a].astype(jnp.uint32) * jnp.uint32(_PRIMES[a]))
    return (h % jnp.uint32(table_size)).astype(jnp.int32)


def _build_hash(position, active, cutoff, capacity, bucket_capacity, table_size):
    """Cell-list build over a hashed infinite grid; returns (idx, max_count, max_bucket)."""
    n, d = position.shape
    cells = _cells(position, cutoff)
    h = jnp.where(active, _hash(cells, table_size), table_size)  # inactive -> sentinel bucket
    order = jnp.argsort(h)
    sorted_h = h[order]
    buckets = jnp.arange(table_size, dtype=jnp.int32)
    start = jnp.searchsorted(sorted_h, buckets, side="left").astype(jnp.int32)
    count = jnp.searchsorted(sorted_h, buckets, side="right").astype(jnp.int32) - start
    offsets = jnp.asarray(list(itertools.product((-1, 0, 1), repeat=d)), jnp.int32)  # (3^d, d)
    ncell = cells[:, None, :] + offsets[None, :, :]                                   # (N, 3^d, d)
    hb = _hash(ncell, table_size)                                                     # (N, 3^d)
    slot = jnp.arange(bucket_capacity, dtype=jnp.int32)
    pos_in_sorted = start[hb][..., None] + slot                                       # (N, 3^d, B)
    in_bucket = slot < count[hb][..., None]
    cand = order[jnp.clip(pos_in_sorted, 0, n - 1)]
    same_cell = jnp.all(cells[cand] == ncell[:, :, None, :], axis=-1)  # drop hash collisions
    dx = position[cand] - position[:, None, None, :]
    close = jnp.sum(dx * dx, axis=-1) < cutoff * cutoff
    me = jnp.arange(n)[:, None, None]
    ok = in_bucket & same_cell & close & (cand != me) & active[:, None, None] & active[cand]
    ok = ok.reshape(n, -1)
    cand = cand.reshape(n, -1)
    rank = jnp.cumsum(ok, axis=1) - 1
    counts = jnp.sum(ok, axis=1)
    target = jnp.where(ok & (rank < capacity), rank, capacity)  # overflowing entries dropped
    idx = jnp.full((n, capacity + 1), n, jnp.int32)
    idx = idx.at[jnp.arange(n)[:, None], target].set(jnp.where(ok, cand, n).astype(jnp.int32))
    return idx[:, :capacity], jnp.max(counts).astype(jnp.int32), jnp.max(count).astype(jnp.int32)


def _rebuild(nbrs: NeighborList, position, active) -> NeighborList:
    idx, mc, mb = _build_hash(position, active, nbrs.cutoff, nbrs.capacity,
                              nbrs.bucket_capacity, nbrs.table_size)
    overflow = (mc > nbrs.capacity) | (mb > nbrs.bucket_capacity)
    return dataclasses.replace(
        nbrs, idx=idx, reference=position, overflow=nbrs.overflow | overflow,
        rebuilds=nbrs.rebuilds + 1, max_count=jnp.maximum(nbrs.max_count, mc),
        max_bucket=jnp.maximum(nbrs.max_bucket, mb))


def max_displacement(nbrs: NeighborList, position, active):
    disp = jnp.sqrt(jnp.sum((position - nbrs.reference) ** 2, axis=-1))
    return jnp.max(jnp.where(active, disp, 0.0))


def update(nbrs: NeighborList, position, active, margin=0.0, force=False) -> NeighborList:
    """Rebuild if any particle has moved more than ``skin/2 - margin`` since the last rebuild
    (``margin``: how far particles may still move before the list is used again)."""
    need = (max_displacement(nbrs, position, active) + margin > 0.5 * nbrs.skin) | force
    return jax.lax.cond(need, lambda: _rebuild(nbrs, position, active), lambda: nbrs)


def still_valid(nbrs: NeighborList, position, active):
    """True while every particle is within skin/2 of its reference position (and no overflow)."""
    return (max_displacement(nbrs, position, active) <= 0.5 * nbrs.skin) & ~nbrs.overflow


def allocate(position, active, r_search, skin, capacity_factor=1.5, backend="hash",
             min_capacity=None) -> NeighborList:
    """Measure the counts at ``position`` and allocate a list with spare capacity (outside jit).

    ``min_capacity`` (capacity, bucket_capacity) lets a re-allocation after an overflow grow."""
    if backend != "hash":
        raise ValueError(f"neighbors.backend: unknown backend {backend!r} (available: 'hash')")
    position = jnp.asarray(position)
    active = jnp.asarray(active, bool)
    n, d = position.shape
    cutoff = float(r_search + skin)
    n_active = max(int(np.sum(np.asarray(active))), 1)
    table = 1 << max(4, math.ceil(math.log2(2 * n_active)))
    # exact measurement with generous capacities, then spare room on top
    hashes = np.asarray(_hash(_cells(position, cutoff), table))[np.asarray(active)]
    probe_b = int(np.max(np.bincount(hashes, minlength=1)))
    _, mc, mb = _build_hash(position, active, cutoff, max(1, 3 ** d * probe_b), probe_b, table)
    mc, mb = int(mc), int(mb)
    cap = max(4, math.ceil(mc * capacity_factor))
    bcap = max(4, math.ceil(mb * capacity_factor))
    if min_capacity is not None:
        cap, bcap = max(cap, min_capacity[0]), max(bcap, min_capacity[1])
    nbrs = NeighborList(
        idx=jnp.full((n, cap), n, jnp.int32), reference=position, overflow=jnp.asarray(False),
        rebuilds=jnp.asarray(0, jnp.int32), max_count=jnp.asarray(0, jnp.int32),
        max_bucket=jnp.asarray(0, jnp.int32), cutoff=cutoff, skin=float(skin), capacity=cap,
        bucket_capacity=bcap, table_size=table, backend=backend)
    return _rebuild(nbrs, position, active)


def grow(nbrs: NeighborList, position, active, factor=1.5) -> NeighborList:
    """Re-allocate after an overflow with capacities at least ``factor`` times the old ones."""
    need_c = max(int(nbrs.max_count), nbrs.capacity)
    need_b = max(int(nbrs.max_bucket), nbrs.bucket_capacity)
    return allocate(position, active, nbrs.cutoff - nbrs.skin, nbrs.skin, backend=nbrs.backend,
                    min_capacity=(math.ceil(need_c * factor), math.ceil(need_b * factor)))


