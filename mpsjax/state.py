"""The particle state pytree (pure data; every step function maps State -> State)."""
from __future__ import annotations

import dataclasses

import jax
import numpy as np

# Particle kinds (paper: fluid; wall particles take part in the PPE; dummy particles only
# complete the number density of wall particles).
FLUID, WALL, DUMMY = 0, 1, 2

# Free-surface flags as in the paper's figures: B = 0 free surface, -1 internal, -2 wall/dummy.
B_SURFACE, B_INTERNAL, B_WALL = 0, -1, -2


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class State:
    """Particle state.  Arrays have a leading particle axis of length N (including inactive slots).

    position, velocity: (N, d); pressure, number_density, n_init: (N,); kind: (N,) int32 in
    {FLUID, WALL, DUMMY}; active: (N,) bool (inactive slots are ignored everywhere, so particle
    counts can grow without recompiling); flag: (N,) int32 free-surface flag B; time, dt: scalars.
    """

    position: jax.Array
    velocity: jax.Array
    pressure: jax.Array
    number_density: jax.Array
    n_init: jax.Array
    kind: jax.Array
    active: jax.Array
    flag: jax.Array
    time: jax.Array
    dt: jax.Array

    @property
    def n(self) -> int:
        return self.position.shape[0]

    def replace(self, **kw) -> "State":
        return dataclasses.replace(self, **kw)

    @property
    def fluid(self):
        return self.active & (self.kind == FLUID)


def make_state(position, velocity, kind, dtype, active=None) -> State:
    """Build a State from numpy arrays (pressure zero, number density filled by the scene); the
    arrays are made on the host and put on the device (no op-by-op jax work)."""
    position = np.asarray(position)
    n = position.shape[0]
    kind = np.asarray(kind, np.int32)
    active = np.ones(n, bool) if active is None else np.asarray(active, bool)
    flag = np.where(kind == FLUID, B_INTERNAL, B_WALL).astype(np.int32)
    zeros = np.zeros(n, dtype)
    return jax.device_put(State(
        position=position.astype(dtype),
        velocity=np.asarray(velocity).astype(dtype),
        pressure=zeros,
        number_density=zeros,
        n_init=zeros,
        kind=kind,
        active=active,
        flag=flag,
        time=np.zeros((), dtype),
        dt=np.zeros((), dtype),
    ))
