"""Neighbour search behind one small interface: ``allocate`` (outside jit), ``update`` (jittable).

A neighbour list holds, for every particle, the indices of the particles within
``cutoff = r_search + skin`` at the last rebuild (padding index N).  It stays valid while no
particle has moved more than ``skin/2`` from where it was at that rebuild, measured in the best
of a fixed, a rigid and an affine frame fitted to the motion (``_slack``); ``update`` rebuilds
inside jit when that is about to be violated.  A rebuild whose counts exceed the static
capacities sets ``overflow``: the caller must discard the steps computed since and re-allocate
(``allocate`` again, with larger capacities) outside jit -- never use an overflowed list.

Backend ``hash`` (default): a cell list over an unbounded grid of cubic cells of side ``cutoff``,
stored in a spatial hash table (Teschner et al. 2003), so particles may travel arbitrarily far
(swirl, drop, jet) without a bounding box; candidates from a hash collision are removed by
comparing integer cell coordinates, so no pair is listed twice.
Backend ``jax_md``: jax-md's dense cell list (``jax_md.partition.neighbor_list``) in a box fitted
around the particles at allocation (with room to spread); a particle leaving the box counts as
an overflow, so the integrator re-allocates a larger box.  It needs every slot active, and costs
the ~8 s ``import jax_md``; measured against ``hash`` in docs/dependencies.md.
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
    origin: jax.Array         # (d,) jax_md backend: lower corner of its box (zeros for hash)
    md: object                # jax_md backend: jax-md's NeighborList (None for hash)
    cutoff: float = dataclasses.field(metadata=dict(static=True))
    skin: float = dataclasses.field(metadata=dict(static=True))
    capacity: int = dataclasses.field(metadata=dict(static=True))
    bucket_capacity: int = dataclasses.field(metadata=dict(static=True))
    table_size: int = dataclasses.field(metadata=dict(static=True))
    tight_capacity: int = dataclasses.field(metadata=dict(static=True))  # see operators.compact
    box_size: tuple = dataclasses.field(metadata=dict(static=True))       # jax_md backend only
    factor: float = dataclasses.field(metadata=dict(static=True))         # capacity multiplier
    backend: str = dataclasses.field(metadata=dict(static=True))


def _cells(position, cell_size):
    return jnp.floor(position / cell_size).astype(jnp.int32)


def _mix(h):
    h = (h ^ (h >> 16)) * jnp.uint32(0x45D9F3B)
    h = (h ^ (h >> 16)) * jnp.uint32(0x45D9F3B)
    return h ^ (h >> 16)


def _hash(cells, table_size):
    """Hash of integer cell coordinates: each coordinate is folded into an avalanche mix in turn,
    so distinct nearby cells spread over the whole (power-of-two) table."""
    h = jnp.zeros(cells.shape[:-1], jnp.uint32)
    for a in range(cells.shape[-1]):
        h = _mix(h * jnp.uint32(_PRIMES[a]) + cells[..., a].astype(jnp.uint32) + jnp.uint32(0x9E3779B9))
    return (h % jnp.uint32(table_size)).astype(jnp.int32)


def _inclusive_rank(ok):
    """Inclusive running count of ``ok`` (N, C, B) over the flattened (C, B) axis, as two small
    triangular matmuls (XLA's cumsum on CPU is far slower for rows of ~10^3 entries)."""
    c, b = ok.shape[1], ok.shape[2]
    o = ok.astype(jnp.float32)
    inner = o @ jnp.triu(jnp.ones((b, b), jnp.float32))              # within a cell
    tot = inner[:, :, -1]
    before = tot @ jnp.triu(jnp.ones((c, c), jnp.float32), k=1)       # cells before this one
    return (inner + before[:, :, None]).astype(jnp.int32)


def _cell_key(cells):
    """Exact scalar key of integer cell coordinates (|c| < 2^20 per axis), for equality tests."""
    k = jnp.zeros(cells.shape[:-1], jnp.int64)
    for a in range(cells.shape[-1]):
        k = k * (1 << 21) + (cells[..., a].astype(jnp.int64) + (1 << 20))
    return k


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
    key = _cell_key(cells)
    same_cell = key[cand] == _cell_key(ncell)[:, :, None]  # drop hash collisions
    d2 = 0.0
    for a in range(d):  # one component at a time: fast scalar gathers
        xa = position[:, a]
        d2 = d2 + (xa[cand] - xa[:, None, None]) ** 2
    close = d2 < cutoff * cutoff
    me = jnp.arange(n)[:, None, None]
    ok = in_bucket & same_cell & close & (cand != me) & active[:, None, None] & active[cand]
    rank = _inclusive_rank(ok).reshape(n, -1) - 1
    ok = ok.reshape(n, -1)
    cand = cand.reshape(n, -1)
    counts = jnp.sum(ok, axis=1)
    # scatter into a flat array: valid targets are unique, the rest fall off the end
    lin = jnp.where(ok & (rank < capacity), jnp.arange(n)[:, None] * capacity + rank, n * capacity)
    idx = jnp.full((n * capacity,), n, jnp.int32).at[lin.reshape(-1)].set(
        cand.reshape(-1).astype(jnp.int32), mode="drop", unique_indices=True).reshape(n, capacity)
    return idx, jnp.max(counts).astype(jnp.int32), jnp.max(count).astype(jnp.int32)


_build_hash_jit = jax.jit(_build_hash, static_argnums=(2, 3, 4, 5))


def _rebuild(nbrs: NeighborList, position, active) -> NeighborList:
    md = nbrs.md
    if nbrs.backend == "jax_md":
        shifted = position - nbrs.origin
        md = nbrs.md.update(shifted)
        idx = md.idx
        mc = jnp.max(jnp.sum(idx < position.shape[0], axis=1)).astype(jnp.int32)
        mb = jnp.asarray(0, jnp.int32)
        inside = jnp.all((shifted >= 0) & (shifted < jnp.asarray(nbrs.box_size, position.dtype)))
        overflow = md.did_buffer_overflow.astype(bool) | ~inside
    else:
        idx, mc, mb = _build_hash(position, active, nbrs.cutoff, nbrs.capacity,
                                  nbrs.bucket_capacity, nbrs.table_size)
        overflow = (mc > nbrs.capacity) | (mb > nbrs.bucket_capacity)
    return dataclasses.replace(
        nbrs, idx=idx, md=md, reference=position, overflow=nbrs.overflow | overflow,
        rebuilds=nbrs.rebuilds + 1, max_count=jnp.maximum(nbrs.max_count, mc),
        max_bucket=jnp.maximum(nbrs.max_bucket, mb))


def _centred(x, w):
    c = jnp.sum(w[:, None] * x, 0) / jnp.maximum(jnp.sum(w), 1.0)
    return c, x - c


def _rigid_fit(a, b, w):
    """Least-squares rotation b ~ R a of centred point sets (Kabsch 1976):
    H = sum w a b^T = U S V^T, R = V diag(1, .., det(V U^T)) U^T."""
    h = (w[:, None] * a).T @ b
    u, _, vt = jnp.linalg.svd(h)
    flip = jnp.sign(jnp.linalg.det(vt.T @ u.T))
    dsign = jnp.ones(h.shape[0], h.dtype).at[-1].set(jnp.where(flip == 0, 1.0, flip))
    return vt.T @ (dsign[:, None] * u.T)


def _affine_fit(a, b, w):
    """Least-squares linear map b ~ F a of centred point sets: F = (sum w b a^T)(sum w a a^T)^-1
    (regularised, so a degenerate set still gives a finite F)."""
    d = a.shape[1]
    aa = (w[:, None] * a).T @ a
    ba = (w[:, None] * b).T @ a
    reg = 1e-12 * jnp.maximum(jnp.trace(aa), jnp.finfo(a.dtype).tiny) * jnp.eye(d, dtype=a.dtype)
    return jnp.linalg.solve(aa + reg, ba.T).T


def _slack(nbrs: NeighborList, position, active, velocity=None, dt=0.0):
    """How far [m] every particle may still move before the list can miss a pair (negative: it
    may already), with ``velocity`` less the room for the next move (the list is also used at
    r* = r^n + dt u*; u* may exceed u^n by the explicit forces: 25% spare).

    Measured in three frames x ~ F x0 + c fitted to the positions at the last rebuild, and the
    best is taken; each is exact for its own F, however poor the fit.  A pair absent from the
    list had |x0_i - x0_j| >= r_search + skin = r_c, so with e = max|x_i - F x0_i - c| it is now
    at least sigma_min(F) r_c - 2 e apart, and no pair is missed while
    e <= (sigma_min(F) r_c - r_search) / 2:
      * fixed (F = I): the usual Verlet criterion, e <= skin/2;
      * rigid (F = R, Kabsch): sigma_min = 1, so a swirl's rotation or a jet's translation uses
        none of the skin;
      * affine (least squares): an elliptical drop's stretching uses little of it.
    For the next move the velocity is measured against the same frame's fitted velocity field
    u ~ v_c + G (x - x_c): e grows by at most dt |G| e + 1.25 dt max|u - u_fit| (+ (|G| dt)^2/2
    r_max for a rigid rotation's curvature) and sigma_min shrinks by at most a factor
    1 - dt |G|."""
    x = jax.lax.stop_gradient(position)
    x0 = jax.lax.stop_gradient(nbrs.reference)
    w = active.astype(x.dtype)
    d = x.shape[1]
    r_s = nbrs.cutoff - nbrs.skin
    c0, a = _centred(x0, w)
    c1, b = _centred(x, w)
    amax = lambda v: jnp.max(jnp.where(active, v, 0.0))
    rot, lin = _rigid_fit(a, b, w), _affine_fit(a, b, w)
    eye, zero = jnp.eye(d, dtype=x.dtype), jnp.zeros(d, x.dtype)
    # (name, F, c, sigma_min(F)): x ~ x0 F^T + c
    frames = [("fixed", eye, zero, 1.0), ("rigid", rot, c1 - rot @ c0, 1.0),
              ("affine", lin, c1 - lin @ c0, jnp.linalg.svd(lin, compute_uv=False)[-1])]
    if velocity is not None:
        u = jax.lax.stop_gradient(velocity)
        vc, uc = _centred(u, w)
        g_aff = _affine_fit(b, uc, w)
        g_rig = 0.5 * (g_aff - g_aff.T)          # the rotation part of the velocity gradient
        rmax = amax(jnp.linalg.norm(b, axis=-1))
        # per frame: velocity gradient G, fitted velocity field, |G|
        moves = {"fixed": (jnp.zeros_like(u), 0.0),
                 "rigid": (vc + b @ g_rig.T, jnp.linalg.norm(g_rig, 2)),
                 "affine": (vc + b @ g_aff.T, jnp.linalg.norm(g_aff, 2))}
    best = -jnp.inf
    for name, f, c, sig in frames:
        e = amax(jnp.linalg.norm(x - (x0 @ f.T + c), axis=-1))
        if velocity is not None:
            u_fit, gn = moves[name]
            e = e * (1.0 + dt * gn) + 1.25 * dt * amax(jnp.linalg.norm(u - u_fit, axis=-1))
            if name == "rigid":
                e = e + 0.5 * (gn * dt) ** 2 * rmax
            if name == "affine":
                sig = sig * jnp.maximum(1.0 - dt * gn, 0.0)
        best = jnp.maximum(best, 0.5 * (sig * nbrs.cutoff - r_s) - e)
    return best


def update(nbrs: NeighborList, position, active, force=False, velocity=None,
           dt=0.0) -> NeighborList:
    """Rebuild if the slack (``_slack``: what is left of the skin after the displacement since
    the last rebuild and, with ``velocity`` and ``dt``, the next move) is negative, or if
    ``force``."""
    need = (_slack(nbrs, position, active, velocity, dt) < 0.0) | force
    return jax.lax.cond(need, lambda: _rebuild(nbrs, position, active), lambda: nbrs)


def still_valid(nbrs: NeighborList, position, active):
    """True while no pair within r_search can be missing from the list (``_slack`` >= 0) and no
    rebuild overflowed."""
    return (_slack(nbrs, position, active) >= 0.0) & ~nbrs.overflow


def allocate(position, active, r_search, skin, capacity_factor=1.5, backend="hash",
             min_capacity=None) -> NeighborList:
    """Measure the counts at ``position`` and allocate a list with spare capacity (outside jit).

    ``min_capacity`` (capacity, bucket_capacity) lets a re-allocation after an overflow grow."""
    if backend not in ("hash", "jax_md"):
        raise ValueError(f"neighbors.backend: unknown backend {backend!r} (hash | jax_md)")
    if backend == "jax_md":
        return _allocate_jax_md(position, active, r_search, skin, capacity_factor, min_capacity)
    position = jnp.asarray(position)
    active = jnp.asarray(active, bool)
    n, d = position.shape
    cutoff = float(r_search + skin)
    n_active = max(int(np.sum(np.asarray(active))), 1)
    table = 1 << max(4, math.ceil(math.log2(8 * n_active)))
    # exact measurement with generous capacities, then spare room on top
    hashes = np.asarray(_hash(_cells(position, cutoff), table))[np.asarray(active)]
    probe_b = int(np.max(np.bincount(hashes, minlength=1)))
    idx, mc, mb = _build_hash_jit(position, active, cutoff, max(1, 3 ** d * probe_b), probe_b, table)
    mc, mb = int(mc), int(mb)
    mt = _tight_count(idx, position, r_search)  # for the per-step compacted lists
    cap = max(4, math.ceil(mc * capacity_factor))
    bcap = max(4, math.ceil(mb * capacity_factor))
    tcap = max(4, math.ceil(mt * capacity_factor))
    if min_capacity is not None:
        cap, bcap = max(cap, min_capacity[0]), max(bcap, min_capacity[1])
        tcap = max(tcap, min_capacity[2])
    nbrs = NeighborList(
        idx=jnp.full((n, cap), n, jnp.int32), reference=position, overflow=jnp.asarray(False),
        rebuilds=jnp.asarray(0, jnp.int32), max_count=jnp.asarray(0, jnp.int32),
        max_bucket=jnp.asarray(0, jnp.int32), cutoff=cutoff, skin=float(skin), capacity=cap,
        bucket_capacity=bcap, table_size=table, tight_capacity=min(tcap, cap), backend=backend,
        origin=jnp.zeros(d, position.dtype), md=None, box_size=(), factor=capacity_factor)
    return jax.jit(_rebuild)(nbrs, position, active)


def _tight_count(idx, position, r_search):
    """Largest number of neighbours within r_search (no skin) in a built list."""
    n = position.shape[0]
    jj = np.asarray(idx)
    valid = jj < n
    pos = np.asarray(position)
    dist = np.linalg.norm(pos[np.where(valid, jj, 0)] - pos[:, None, :], axis=-1)
    return int(np.max(np.sum(valid & (dist < r_search), axis=1), initial=0))


def _allocate_jax_md(position, active, r_search, skin, capacity_factor, min_capacity):
    try:
        from jax_md import partition, space  # lazy: importing jax_md takes ~8 s
    except ImportError:
        raise ValueError("neighbors.backend: jax_md needs the jax-md package "
                         "(pip install 'mpsjax[jaxmd]')") from None
    act = np.asarray(active)
    if not act.all():
        raise ValueError("neighbors.backend: jax_md does not support inactive particle slots "
                         "(use 'hash')")
    n, d = position.shape
    cutoff = float(r_search + skin)
    p = np.asarray(position)
    lo, hi = p.min(axis=0), p.max(axis=0)
    margin = np.maximum(2.0 * cutoff, 0.25 * (hi - lo))   # room to spread before re-allocating
    origin = lo - margin
    box = np.maximum(hi - lo + 2 * margin, 3.01 * cutoff)  # >= 3 cells: no O(N^2) fallback
    factor = capacity_factor
    fn = partition.neighbor_list(space.free()[0], jnp.asarray(box), cutoff, dr_threshold=0.0,
                                 capacity_multiplier=factor, format=partition.Dense)
    md = fn.allocate(jnp.asarray(position) - jnp.asarray(origin))
    cap = md.idx.shape[1]
    mc = int(np.max(np.sum(np.asarray(md.idx) < n, axis=1)))
    tcap = max(4, math.ceil(_tight_count(md.idx, position, r_search) * capacity_factor))
    if min_capacity is not None:
        tcap = max(tcap, min_capacity[2])
    return NeighborList(
        idx=md.idx, reference=jnp.asarray(position), overflow=jnp.asarray(False),
        rebuilds=jnp.asarray(0, jnp.int32), max_count=jnp.asarray(mc, jnp.int32),
        max_bucket=jnp.asarray(0, jnp.int32), origin=jnp.asarray(origin, position.dtype), md=md,
        cutoff=cutoff, skin=float(skin), capacity=cap, bucket_capacity=0, table_size=0,
        tight_capacity=min(tcap, cap), box_size=tuple(float(b) for b in box), backend="jax_md",
        factor=factor)


def grow(nbrs: NeighborList, position, active, factor=1.5) -> NeighborList:
    """Re-allocate after an overflow with capacities at least ``factor`` times the old ones."""
    if nbrs.backend == "jax_md":  # jax-md sizes its cell and neighbour buffers by one multiplier
        return _allocate_jax_md(position, active, nbrs.cutoff - nbrs.skin, nbrs.skin,
                                nbrs.factor * factor, (0, 0, math.ceil(nbrs.tight_capacity * factor)))
    need_c = max(int(nbrs.max_count), nbrs.capacity)
    need_b = max(int(nbrs.max_bucket), nbrs.bucket_capacity)
    return allocate(position, active, nbrs.cutoff - nbrs.skin, nbrs.skin, backend=nbrs.backend,
                    min_capacity=(math.ceil(need_c * factor), math.ceil(need_b * factor),
                                  math.ceil(nbrs.tight_capacity * factor)))


