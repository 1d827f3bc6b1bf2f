"""Inflow through a nozzle: particles injected at the jet velocity into preallocated inactive
slots (``State.active``), so the particle count grows without recompiling.

Geometry (``Nozzle``): a straight channel along +e_axis, of opening ``width`` (a square in 3D)
and ``length`` upstream of the exit plane, lined with wall particles (one WALL layer and
``layers - 1`` DUMMY layers, like the tank of mpsjax.scenes) on its sides; its inlet (the
upstream end) is open.  The fluid in the channel (axis coordinate < exit) moves as a plug at the
jet velocity u (a velocity condition, the inflow boundary): after every step its particles are
put back at x^n + dt u e_axis with velocity u e_axis.  Every time the most upstream layer has
moved one l0 away from its start, the next layer of the nozzle lattice (m^(d-1) particles,
m = round(width / l0)) is activated behind it, in the first free slots (rank by a cumulative
sum over the inactive mask), with velocity u, n = n_init = n0, flag B = -1.  So the count grows
at u * width^(d-1) / l0^d per second and the mass flux is rho u width^(d-1), exactly.
At most one layer per step (u dt < l0, the Courant limit); a step that would need more, or
that finds too few free slots, is reported (``InflowInfo.missed`` / ``out_of_slots``): the run
is then invalid.  The caller must rebuild the neighbour list after a step that activated
particles (``with_inflow`` forces it: ``neighbors.update(force=...)``).

Forced jet (``inflow.perturbation``): the exit velocity is modulated,
u(t) = U (1 + eps0 sin 2 pi f t) (Rayleigh 1879; Goedde & Yuen 1970; Eggers & Villermaux 2008,
sec. 5.3 forced jets), with eps0 = ``params["inflow_amplitude"]`` and f =
``params["inflow_frequency"]`` traced (a new forcing compiles nothing, and the plug positions are
differentiable in both).  Over a step the plug moves by dt u(t^n + dt/2) (midpoint rule), which
is also its velocity.
"""
from __future__ import annotations

import dataclasses
import itertools
import math

import jax
import jax.numpy as jnp
import numpy as np

from . import neighbors
from .errors import ConfigError
from .state import B_INTERNAL, DUMMY, FLUID, WALL, State


@dataclasses.dataclass(frozen=True)
class Nozzle:
    """exit: axis coordinate of the exit plane; centre: lateral centre (d - 1 coordinates, the
    other axes in increasing order); width: opening; length: channel length upstream of the
    exit (>= r_e so that the exit layers see a full channel); velocity: jet speed u > 0."""

    dim: int
    axis: int
    exit: float
    centre: tuple[float, ...]
    width: float
    length: float
    velocity: float
    spacing: float
    layers: int = 4

    def __post_init__(self):
        if self.velocity <= 0:
            raise ConfigError(f"geometry.velocity: the jet velocity must be > 0, got {self.velocity!r}")
        if self.width < self.spacing:
            raise ConfigError(f"geometry.width: the nozzle opening {self.width} is below the spacing {self.spacing}")
        if len(self.centre) != self.dim - 1:
            raise ConfigError(f"inflow: nozzle centre needs {self.dim - 1} coordinates")

    @property
    def lateral_axes(self):
        return tuple(a for a in range(self.dim) if a != self.axis)

    @property
    def across(self) -> int:
        """m: particles across the opening."""
        return max(1, round(self.width / self.spacing))

    @property
    def per_layer(self) -> int:
        return self.across ** (self.dim - 1)

    @property
    def inlet(self) -> float:
        """Axis coordinate of the inlet plane (n_channel whole layers upstream of the exit)."""
        return self.exit - self.channel_layers * self.spacing

    @property
    def channel_layers(self) -> int:
        return max(1, math.ceil(self.length / self.spacing - 1e-9))

    def rate(self) -> float:
        """Particles injected per second: u width^(d-1) / l0^d (with width = m l0)."""
        return self.velocity * self.per_layer / self.spacing

    def layer(self, coordinate) -> np.ndarray:
        """The m^(d-1) lattice points of one cross-section at the given axis coordinate."""
        l0, m = self.spacing, self.across
        offs = (np.arange(m) + 0.5 - 0.5 * m) * l0
        pts = np.zeros((self.per_layer, self.dim))
        for k, combo in enumerate(itertools.product(offs, repeat=self.dim - 1)):
            for a, o, c in zip(self.lateral_axes, combo, self.centre):
                pts[k, a] = c + o
            pts[k, self.axis] = coordinate
        return pts

    def walls(self):
        """(positions, kinds) of the channel's side walls: for every lateral offset outside the
        opening by q = 1 .. layers spacings (depth q = 1 WALL, deeper DUMMY), along the channel
        from ``layers`` spacings upstream of the inlet to the last layer before the exit."""
        l0, m = self.spacing, self.across
        half = 0.5 * m * l0
        n_lat = m + 2 * self.layers
        offs = (np.arange(n_lat) + 0.5 - 0.5 * n_lat) * l0
        xs = self.exit - (np.arange(self.channel_layers + self.layers) + 0.5) * l0
        pos, kind = [], []
        for combo in itertools.product(offs, repeat=self.dim - 1):
            depth = max(math.ceil((abs(o) - half) / l0 - 1e-9) for o in combo)
            if depth < 1:
                continue
            for x in xs:
                p = np.zeros(self.dim)
                for a, o, c in zip(self.lateral_axes, combo, self.centre):
                    p[a] = c + o
                p[self.axis] = x
                pos.append(p)
                kind.append(WALL if depth == 1 else DUMMY)
        return np.array(pos).reshape(-1, self.dim), np.array(kind, np.int32)

    def initial_fluid(self) -> np.ndarray:
        """The channel full of fluid: layers at exit - (k + 1/2) l0, k = 0 .. channel_layers-1."""
        return np.concatenate([self.layer(self.exit - (k + 0.5) * self.spacing)
                               for k in range(self.channel_layers)])

    def particles(self, n_slots: int):
        """(position, velocity, kind, active) of a nozzle scene: the channel's fluid moving at
        the jet velocity, its wall and dummy particles, then at least ``n_slots`` inactive fluid
        slots (whole layers at the inlet) for the inflow to activate."""
        fl = self.initial_fluid()
        wpos, wkind = self.walls()
        slots = np.tile(self.layer(self.inlet), (math.ceil(n_slots / self.per_layer), 1))
        pos = np.concatenate([fl, wpos, slots])
        kind = np.concatenate([np.full(len(fl), FLUID), wkind, np.full(len(slots), FLUID)])
        active = np.arange(len(pos)) < len(fl) + len(wpos)
        vel = np.zeros_like(pos)
        vel[: len(fl), self.axis] = self.velocity
        return pos, vel, kind, active

    def slots_for(self, t_end: float, spare: float = 1.1) -> int:
        """Inactive slots needed to inject until t_end (with a spare fraction)."""
        layers = math.ceil(self.velocity * t_end / self.spacing) + 1
        return math.ceil(spare * layers * self.per_layer)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class InflowState:
    upstream: jax.Array   # () axis coordinate of the most upstream injected layer


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class InflowInfo:
    injected: jax.Array       # () int32 particles activated this step
    missed: jax.Array         # () bool: more than one layer was due (u dt > l0)
    out_of_slots: jax.Array   # () bool: too few inactive slots for the layer


# the traced parameters of the forcing (``perturbation_params``; absent: no forcing)
PERTURBATION = {"amplitude": "inflow_amplitude", "frequency": "inflow_frequency"}


def perturbation_params(amplitude: float, frequency: float, dtype) -> dict:
    """The forcing's entries of the parameter pytree: {inflow_amplitude, inflow_frequency}."""
    if not (0.0 <= amplitude < 1.0):
        raise ConfigError(f"inflow.perturbation.amplitude: must be in [0, 1) (the exit velocity "
                          f"U (1 + amplitude sin 2 pi f t) stays > 0), got {amplitude!r}")
    if not (frequency >= 0.0 and math.isfinite(frequency)):
        raise ConfigError(f"inflow.perturbation.frequency: must be a finite number >= 0 [Hz], "
                          f"got {frequency!r}")
    if amplitude > 0 and frequency == 0:
        raise ConfigError("inflow.perturbation.frequency: must be > 0 when "
                          f"inflow.perturbation.amplitude ({amplitude!r}) is > 0")
    return {PERTURBATION["amplitude"]: np.asarray(amplitude, dtype),
            PERTURBATION["frequency"]: np.asarray(frequency, dtype)}


def exit_velocity(nozzle: Nozzle, params, t):
    """u(t) = U (1 + eps0 sin 2 pi f t) (the forced jet; U without the forcing parameters)."""
    if PERTURBATION["amplitude"] not in params:
        return jnp.asarray(nozzle.velocity, jnp.result_type(t))
    eps0, f = params[PERTURBATION["amplitude"]], params[PERTURBATION["frequency"]]
    return nozzle.velocity * (1.0 + eps0 * jnp.sin(2.0 * math.pi * f * t))


def init_state(nozzle: Nozzle, dtype) -> InflowState:
    return InflowState(upstream=jnp.asarray(nozzle.exit - (nozzle.channel_layers - 0.5)
                                            * nozzle.spacing, dtype))


def make_inflow(nozzle: Nozzle, n0: float):
    """Return ``apply(params, old, new, istate, dt) -> (state, istate, InflowInfo)``: after a
    step from ``old`` to ``new``, drive the channel fluid as a plug at u (``exit_velocity`` at
    the step's midpoint) and activate the next layer when it is due (module docstring).
    ``n0``: the interior number density (n, n_init of new particles)."""
    ax, l0 = nozzle.axis, nozzle.spacing
    layer = nozzle.layer(0.0)
    start = nozzle.inlet + 0.5 * l0
    k = nozzle.per_layer

    def apply(params, old: State, new: State, ist: InflowState, dt):
        dtype = new.position.dtype
        u = exit_velocity(nozzle, params, old.time + 0.5 * dt).astype(dtype)
        e = jnp.zeros(nozzle.dim, dtype).at[ax].set(1.0)
        fluid = old.active & (old.kind == FLUID)
        driven = fluid & (old.position[:, ax] < nozzle.exit)
        x = jnp.where(driven[:, None], old.position + dt * u * e, new.position)
        v = jnp.where(driven[:, None], u * e, new.velocity)
        upstream = ist.upstream + dt * u
        due = upstream - l0 >= start - 1e-9 * l0
        missed = upstream - 2 * l0 >= start - 1e-9 * l0
        free = ~new.active
        rank = jnp.cumsum(free.astype(jnp.int32)) - 1
        enough = jnp.sum(free) >= k
        go = due & enough
        take = go & free & (rank < k)
        slot = jnp.clip(rank, 0, k - 1)
        pts = jnp.asarray(layer, dtype).at[:, ax].set(upstream - l0)
        x = jnp.where(take[:, None], pts[slot], x)
        v = jnp.where(take[:, None], u * e, v)
        st = new.replace(
            position=x, velocity=v,
            active=new.active | take,
            kind=jnp.where(take, FLUID, new.kind).astype(jnp.int32),
            pressure=jnp.where(take, 0.0, new.pressure),
            number_density=jnp.where(take, n0, new.number_density),
            n_init=jnp.where(take, n0, new.n_init),
            flag=jnp.where(take, B_INTERNAL, new.flag).astype(jnp.int32))
        ist = InflowState(upstream=jnp.where(go, upstream - l0, upstream))
        info = InflowInfo(injected=jnp.sum(take).astype(jnp.int32), missed=missed,
                          out_of_slots=due & ~enough)
        return st, ist, info

    return apply


def with_inflow(step, inflow, liquid=lambda c: c, with_liquid=lambda c, s: s):
    """``advance(params, c, istate, nbrs, dt) -> (c, stepped, istate, nbrs, info, inflow_info)``:
    the step ``step(params, c, idx, dt, tight) -> (stepped, info)`` on ``nbrs``, then the
    inflow (``make_inflow``) on its particles (``liquid``/``with_liquid`` get/set the State in
    ``c``), the list rebuilt right after a step that activated slots."""
    def advance(params, c, ist, nb, dt):
        st = liquid(c)
        stepped, info = step(params, c, nb.idx, dt, nb.tight_capacity)
        st_new, ist, finfo = inflow(params, st, liquid(stepped), ist, dt)
        nb = neighbors.update(nb, st_new.position, st_new.active, force=finfo.injected > 0)
        return with_liquid(stepped, st_new), stepped, ist, nb, info, finfo
    return advance
