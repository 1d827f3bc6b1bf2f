"""What a run will need, estimated from its settings before anything is allocated: particles,
neighbour-list slots, gas-grid cells, bytes of memory per device, steps and snapshot files
(docs/config.md, "Input validation and resource limits").

The memory model is one formula, ``Estimate.bytes``, with the byte coefficients below (float64;
float32 scales the per-particle, per-slot and per-cell terms by itemsize / 8).  They were fitted
to the peak RSS of short CPU runs (scripts/resource_calibration.py, docs/config.md); refit them
there after a change of the memory per particle."""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from .errors import ConfigError

# -- the memory model (docs/config.md, "Resource estimate"; scripts/resource_calibration.py):
#    bytes = BASE (+ GAS_BASE with a gas grid)
#            + s (N (PER_PARTICLE + slots PER_SLOT + build_slots PER_BUILD_SLOT + probes)
#                 + cells PER_CELL),   s = itemsize / 8, probes: the scene's (SceneSize)
BASE_BYTES = 550e6     # interpreter, jax, XLA's compiler and the compiled programs (measured:
                       # swirl2d with 121 particles peaks at 557 MB)
PER_PARTICLE = 2000.0  # state, scene data, snapshots, probe rows: per particle (active or a slot)
PER_SLOT = 183.0       # per particle and slot of its skin neighbour list (the list, the tight list,
                       # the pair geometry and the step's pair temporaries; refitted after the
                       # blocked neighbour search of issue 15: 3D ~24 kB per particle)
PER_BUILD_SLOT = 0.0   # per particle and slot of neighbors.allocate's measuring pass: 0 since it
                       # runs block by block (constant memory; it was 55 B with the generous build)
PER_CELL = 1060.0      # per gas-grid cell (staggered velocity, pressure, the projection's work;
                       # jet3d at 16 and 24 cells/mm: +147 MB for +138752 cells)
GAS_BASE_BYTES = 680e6  # a run with a gas grid: jax-cfd and the coupled program (jet3d)
PER_PARTICLE_HELD = 150.0  # per particle of a built, idle member of a sweep (State + SceneData
                           # arrays: measured 105 B in 2D, 137 B in 3D)

# -- warnings (allowed, but announced): steps, particle-steps, snapshot files
WARN_STEPS = 100_000
WARN_PARTICLE_STEPS = 1e10
WARN_FILES = 1000


@dataclasses.dataclass(frozen=True)
class Estimate:
    """The resources of one run (one member of a sweep)."""

    particles: int          # every slot, the inflow's inactive ones included
    inactive: int           # of which inactive at the start (the jet's inflow slots)
    slots: int              # neighbour-list slots per particle (skin list capacity)
    tight_slots: int        # slots of the per-step compacted list (within r_search)
    build_slots: int        # slots per particle of neighbors.allocate's first build
    probe_bytes: float      # bytes per particle of the scene's probes (SceneSize.probe_bytes)
    gas_cells: int
    itemsize: int           # bytes of a float (8: float64, 4: float32)
    steps: int              # expected time steps (t_end / dt of the scene's speed scale)
    snapshots: int          # particle snapshot files (0 with output.vtk false)

    @property
    def parts(self) -> dict:
        """Bytes of the particle and the gas terms of the memory model (no base)."""
        s = self.itemsize / 8
        return {"particles": s * self.particles * (PER_PARTICLE + self.slots * PER_SLOT
                                                   + self.build_slots * PER_BUILD_SLOT
                                                   + self.probe_bytes),
                "gas": s * self.gas_cells * PER_CELL}

    @property
    def base(self) -> float:
        return BASE_BYTES + (GAS_BASE_BYTES if self.gas_cells else 0.0)

    @property
    def bytes(self):
        """The memory model's bytes per device (an int; inf beyond float range)."""
        total = self.base + sum(self.parts.values())
        return int(total) if math.isfinite(total) else total

    def as_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["bytes_per_device"] = self.bytes
        d["coefficients"] = {"base": self.base, "per_particle": PER_PARTICLE,
                             "per_slot": PER_SLOT, "per_build_slot": PER_BUILD_SLOT,
                             "per_cell": PER_CELL}
        return d

    def describe(self) -> str:
        """One line: particles, slots, cells, memory, steps, files."""
        gas = f", {self.gas_cells} gas cells" if self.gas_cells else ""
        return (f"{self.particles} particles ({self.inactive} inactive slots), {self.slots} "
                f"neighbour slots each{gas}; ~{gb(self.bytes)} of memory per device; "
                f"~{self.steps} steps, {self.snapshots} snapshot files")


def batch_bytes(est: Estimate, members: int) -> float:
    """Memory of ``members`` copies of a run vmapped on one device (a sweep's batch): one base,
    the rest of ``Estimate.bytes`` per member."""
    return est.base + members * (est.bytes - est.base)


def held_bytes(est: Estimate, members: int) -> float:
    """Memory of ``members`` built runs waiting on the host (a sweep builds every member first)."""
    return members * est.particles * PER_PARTICLE_HELD * est.itemsize / 8


def rollout_bytes(est: Estimate, chunk=None) -> float:
    """Memory of a differentiable rollout over est.steps steps in remat chunks of ``chunk``
    steps (None: sqrt(steps), mpsjax.rollout): a saved carry per chunk plus one chunk's step
    residuals, each counted as one step's working set (``Estimate.bytes`` less the base)."""
    chunk = chunk or max(1, math.isqrt(est.steps))
    return est.base + (math.ceil(est.steps / chunk) + chunk) * (est.bytes - est.base)


def lattice_neighbours(dim: int, radius: float) -> int:
    """Points of the unit lattice Z^dim other than 0 closer than ``radius`` to 0 (the neighbours
    of an interior particle within ``radius`` l0)."""
    m = int(math.ceil(radius))
    ax = np.arange(-m, m + 1) ** 2
    r2 = sum(np.ix_(*[ax] * dim)) if dim > 1 else ax
    return int(np.count_nonzero(r2 < radius ** 2)) - 1


def neighbour_slots(dim, r_search, skin, factor):
    """(skin-list slots, tight slots, first-build slots) per particle as ``neighbors.allocate``
    sizes them: the lattice neighbours within r_search + skin (and within r_search) times
    capacity_factor; the first build's 3^d cells of side r_search + skin, each full (all in units
    of l0)."""
    cap = max(4, math.ceil(factor * lattice_neighbours(dim, r_search + skin)))
    tight = max(4, math.ceil(factor * lattice_neighbours(dim, r_search)))
    return cap, min(cap, tight), (3 * math.ceil(r_search + skin)) ** dim


def expected_steps(t_end, dt, interval):
    """(steps, snapshot files) of a run to t_end at a step dt that lands on every output time
    k interval (driver.simulate: each interval takes ceil(interval/dt) steps), snapshots at
    t = 0 and the output times."""
    n_int = min(math.floor(t_end / interval * (1 + 1e-12)), 10 ** 15)
    per = math.ceil(min(min(interval, t_end) / dt, 1e18) - 1e-9)
    rest = max(t_end - n_int * interval, 0.0)
    steps = min(n_int * per + math.ceil(min(rest / dt, 1e18) - 1e-9), 10 ** 18)   # counts, not sizes
    return int(steps), int(n_int + 1)


def gb(n) -> str:
    return f"{n / 1e9:.3g} GB"


def available_bytes():
    """The machine's available memory (/proc/meminfo MemAvailable), or None where unknown."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def memory_limit(max_memory_gb):
    """(bytes, where the limit comes from) of the memory a run may use: the smaller of
    limits.max_memory_gb and MemAvailable; (None, None) when neither is known."""
    avail = available_bytes()
    cands = [] if avail is None else [(avail, f"the {gb(avail)} available (MemAvailable)")]
    if max_memory_gb is not None:
        cands.append((max_memory_gb * 1e9, f"limits.max_memory_gb = {max_memory_gb:g}"))
    return min(cands) if cands else (None, None)


def check_memory(needed, max_memory_gb, what, change):
    """ConfigError naming ``change`` (the setting to change) when ``needed`` bytes exceed the
    limit (``memory_limit``); ``what`` says what needs them."""
    limit, source = memory_limit(max_memory_gb)
    if limit is not None and needed > limit:
        raise ConfigError(f"{change}: {what} needs ~{gb(needed)} of memory, more than {source}; "
                          f"change {change} (or set limits.max_memory_gb)")


def size_warnings(est: Estimate, interval_key="output.interval") -> list:
    """One-line warnings of a very long run or very many snapshot files (allowed)."""
    out = []
    if est.steps > WARN_STEPS or est.steps * (est.particles - est.inactive) > WARN_PARTICLE_STEPS:
        out.append(f"time.t_end: a long run: ~{est.steps} steps of {est.particles} particles "
                   f"({est.steps * est.particles:.3g} particle-steps)")
    every = est.snapshots > 100 and est.snapshots >= est.steps
    if est.snapshots > WARN_FILES or every:
        out.append(f"{interval_key}: {est.snapshots} snapshot files for ~{est.steps} steps"
                   + (" (a snapshot every step)" if every else ""))
    return out
