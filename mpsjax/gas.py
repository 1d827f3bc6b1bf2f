"""The gas phase: an incompressible, single-density Navier-Stokes solver on a staggered (MAC) grid
built from jax-cfd 0.2.1 (Dresdner et al. / Kochkov et al. 2021, ``jax_cfd.base``).

One gas step (forward Euler, Chorin's projection method):
  u*  = u^n + dt [ -(u.grad)u + nu lap u + a ]          (jax-cfd explicit terms; a = forcing)
  u** = u* + chi (u_s - u*)                             (direct forcing, Fadlun et al. 2000)
  u^{n+1} = u** - grad q,  lap q = div u**               (fast diagonalisation: ``project``)
  (the last two repeated ib_iterations times with direct forcing: Luo et al. 2007)
  optional sponge layers damp u* -> u* / (1 + k dt) before the projection (absorbing layers)
  p^{n+1} = rho q / dt
Velocity components live on the cell faces (component i at offset 1 along axis i, 0.5 along the
others), q and p at the cell centres.  Boundaries per axis ``periodic``, or per side ``wall`` (no
slip, u = 0; homogeneous Neumann pressure), ``outflow`` (an open pressure outlet, Ferziger &
Peric 2002 sec. 7.1.5 / 8.10: q = p = 0 on the face, zero normal gradient of every velocity
component, the normal face velocity extrapolated before the projection and corrected by it) or
``inflow`` (a velocity inlet, Ferziger & Peric sec. 7.1.5 / 8.10: every component fixed to
``inflow_velocity`` on the face -- a co-flow or cross-flow; homogeneous Neumann pressure; the
box needs an outflow side to let the inflow out).
The explicit terms (jax-cfd) see outflow faces through GHOST zero-gradient ghost cells (the box
is extended by GHOST cells beyond each outflow face, the ghosts are edge copies, the result is
cropped), inflow faces through GHOST ghost cells holding the inflow velocity; the projection
is ours (``project``): jax-cfd's 1-D Laplacians per side (Neumann at walls and inflows,
Dirichlet at outflows) diagonalised by ``fast_diagonalization.pseudoinverse``.
Wall-bounded boxes need van Leer convection (``advect_van_leer``): jax-cfd's default
``advect_van_leer_using_limiters`` raises NotImplementedError there.

Limits (docs/two_phase.md): constant density (the liquid enters only as forcing), incompressible
(the jet's gas Mach number is ~0.06).
"""
from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp

from . import jaxcfd_compat, lazy
from .errors import ConfigError

# jax-cfd is imported when a gas scene first uses it; its shims are installed right then, on
# jax-cfd's modules only (jax itself is left as it is)
advection, array_utils, boundaries, equations, fast_diagonalization, grids = (
    lazy.module(f"jax_cfd.base.{m}", jaxcfd_compat.install)
    for m in ("advection", "array_utils", "boundaries", "equations", "fast_diagonalization",
              "grids"))

BOUNDARIES = ("periodic", "wall", "outflow")   # per axis; "wall"/"outflow" also per side
SIDES = ("wall", "outflow", "inflow")
CONVECTION = ("van_leer", "linear")
GHOST = 4   # ghost cells beyond an outflow face (van Leer reads 2 cells past a face)


@dataclasses.dataclass(frozen=True)
class GasConfig:
    """Static description of the gas box.

    shape: cells per axis; domain: ((lo, hi), ...) [m]; boundaries: per axis one of BOUNDARIES
    or a (lower, upper) pair of SIDES, e.g. (("wall", "outflow"), "wall");
    density rho_g [kg/m3]; viscosity: kinematic nu_g [m2/s]; courant: dt <= courant dx / |u|max;
    viscous_number: dt <= viscous_number dx^2 / nu (explicit diffusion; jax-cfd's bound is
    dx^2 / (2^d nu)); max_substeps: static bound on gas steps per liquid step; convection: one of
    CONVECTION ('linear' = second-order central, periodic boxes only); ib_iterations:
    forcing/projection passes of the direct forcing per step; sponge: absorbing layers
    (axis, side, cells, rate [1/s]) (docs/two_phase.md; the periodic jet box's outlet);
    reference_pressure: the absolute pressure the incompressible gas's gauge pressure is
    offset by in the outputs (the paper's 50 kPa; it changes nothing in the dynamics);
    inflow_velocity: the gas velocity (d components [m/s]) on every ``inflow`` side, and the
    initial gas velocity of a box with one (() = at rest).
    """

    shape: tuple[int, ...]
    domain: tuple[tuple[float, float], ...]
    boundaries: tuple[str, ...]
    density: float = 1.2
    viscosity: float = 1.5e-5
    courant: float = 0.5
    viscous_number: float = 0.2
    max_substeps: int = 16
    convection: str = "van_leer"
    ib_iterations: int = 3
    sponge: tuple[tuple[int, str, int, float], ...] = ()
    reference_pressure: float = 0.0   # [Pa] added to the written pressure (api.write_gas)
    inflow_velocity: tuple[float, ...] = ()   # [m/s] on the inflow sides; () = 0

    def __post_init__(self):
        d = len(self.shape)
        if d not in (2, 3):
            raise ConfigError(f"gas.shape: expected 2 or 3 axes, got {self.shape!r}")
        if any(int(n) != n or n < 4 for n in self.shape):
            raise ConfigError(f"gas.shape: need at least 4 cells per axis, got {self.shape!r}")
        if len(self.domain) != d or any(hi <= lo for lo, hi in self.domain):
            raise ConfigError(f"gas.domain: expected {d} pairs (lo < hi), got {self.domain!r}")
        def valid(b):
            if isinstance(b, str):
                return b in BOUNDARIES
            return (isinstance(b, (tuple, list)) and len(b) == 2
                    and all(isinstance(s, str) and s in SIDES for s in b))
        if (isinstance(self.boundaries, str) or len(self.boundaries) != d
                or not all(valid(b) for b in self.boundaries)):
            raise ConfigError(f"gas.boundaries: expected {d} entries, each one of {BOUNDARIES} or "
                              f"a (lower, upper) pair of {SIDES}, got {self.boundaries!r}")
        object.__setattr__(self, "boundaries", tuple(b if isinstance(b, str) else tuple(b)
                                                     for b in self.boundaries))
        if self.convection not in CONVECTION:
            raise ConfigError(f"gas.convection: one of {CONVECTION}, got {self.convection!r}")
        if self.convection == "linear" and any(b != "periodic" for b in self.boundaries):
            raise ConfigError("gas.convection: 'linear' needs a periodic box; walls need "
                                 "'van_leer'")
        for key in ("density", "courant", "viscous_number"):
            if not getattr(self, key) > 0:
                raise ConfigError(f"gas.{key}: must be > 0, got {getattr(self, key)!r}")
        if not self.viscosity >= 0:
            raise ConfigError(f"gas.viscosity: must be >= 0, got {self.viscosity!r}")
        for entry in self.sponge:
            ok = (isinstance(entry, (tuple, list)) and len(entry) == 4 and entry[0] in range(d)
                  and entry[1] in ("lower", "upper") and int(entry[2]) == entry[2]
                  and 1 <= entry[2] <= self.shape[entry[0]] // 2 and entry[3] > 0)
            if not ok:
                raise ConfigError(f"gas.sponge: entries are (axis, 'lower'|'upper', cells <= "
                                  f"half the axis, rate > 0), got {entry!r}")
        for key in ("max_substeps", "ib_iterations"):
            v = getattr(self, key)
            if isinstance(v, bool) or int(v) != v or v < 1:
                raise ConfigError(f"gas.{key}: a positive integer, got {v!r}")
        self._check_inflow()

    def _check_inflow(self):
        d = len(self.shape)
        u = tuple(float(c) for c in self.inflow_velocity) or (0.0,) * d
        if len(u) != d or not all(math.isfinite(c) for c in u):
            raise ConfigError(f"gas.inflow_velocity: expected {d} finite components [m/s], got "
                              f"{self.inflow_velocity!r}")
        object.__setattr__(self, "inflow_velocity", u)
        check_inflow([k for lu in self.sides for k in lu], u)

    @property
    def dim(self) -> int:
        return len(self.shape)

    @property
    def grid(self) -> grids.Grid:
        return grids.Grid(tuple(int(n) for n in self.shape), domain=tuple(self.domain))

    @property
    def step(self) -> tuple[float, ...]:
        return tuple((hi - lo) / n for (lo, hi), n in zip(self.domain, self.shape))

    @property
    def cell_volume(self) -> float:
        return math.prod(self.step)

    @property
    def offsets(self) -> tuple[tuple[float, ...], ...]:
        """Staggered offsets (in cells) of the velocity components: the MAC faces."""
        return self.grid.cell_faces

    @property
    def sides(self) -> tuple[tuple[str, str], ...]:
        """(lower, upper) kind per axis: 'periodic', 'wall' or 'outflow'."""
        return tuple((b, b) if isinstance(b, str) else tuple(b) for b in self.boundaries)

    @property
    def ghosts(self) -> tuple[tuple[int, int], ...]:
        """Ghost cells (lower, upper) per axis of the extended box of the explicit terms."""
        return tuple(tuple(GHOST if s in ("outflow", "inflow") else 0 for s in lu)
                     for lu in self.sides)

    @property
    def extended_grid(self) -> grids.Grid:
        """The grid extended by ``ghosts`` cells beyond every outflow and inflow face."""
        shape = tuple(int(n) + gl + gu for n, (gl, gu) in zip(self.shape, self.ghosts))
        domain = tuple((lo - gl * h, hi + gu * h) for (lo, hi), (gl, gu), h
                       in zip(self.domain, self.ghosts, self.step))
        return grids.Grid(shape, domain=domain)

    @property
    def bc(self):
        """jax-cfd velocity conditions: periodic, else homogeneous Dirichlet (no slip; on the
        extended grid an outflow side ends in such a wall GHOST cells beyond the face)."""
        types = tuple((boundaries.BCType.PERIODIC,) * 2 if b == "periodic"
                      else (boundaries.BCType.DIRICHLET,) * 2 for b in self.boundaries)
        return boundaries.HomogeneousBoundaryConditions(types)


def check_inflow(sides, velocity):
    """ConfigError unless the inflow velocity and the box's sides (every side's kind) agree: a
    velocity other than 0 needs an 'inflow' side, an 'inflow' side an 'outflow' one."""
    if any(float(c) != 0 for c in velocity) and "inflow" not in sides:
        raise ConfigError(f"gas.inflow_velocity: {list(velocity)} is set but no side of "
                          "gas.boundaries is 'inflow' (it would be ignored)")
    if "inflow" in sides and "outflow" not in sides:
        raise ConfigError("gas.boundaries: an 'inflow' side needs an 'outflow' side (the "
                          "incompressible gas must leave the box)")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class GasState:
    """velocity: tuple of d face arrays (shape = config.shape, component i on the faces normal
    to axis i); pressure: cell-centred (shape); time: scalar."""

    velocity: tuple[jax.Array, ...]
    pressure: jax.Array
    time: jax.Array

    def replace(self, **kw) -> GasState:
        return dataclasses.replace(self, **kw)


def face_coordinates(config: GasConfig, component: int):
    """Mesh (tuple of d arrays of config.shape) of the faces carrying velocity ``component``."""
    return config.grid.mesh(config.offsets[component])


def cell_coordinates(config: GasConfig):
    return config.grid.mesh(config.grid.cell_center)


def make_gas_state(config: GasConfig, velocity=None, dtype=jnp.float64) -> GasState:
    """Gas at rest (a box with an inflow side: the uniform inflow velocity), or with
    ``velocity`` (tuple of d face arrays), imposing the wall and inflow conditions."""
    if velocity is None:
        velocity = tuple(jnp.full(config.shape, c, dtype) for c in config.inflow_velocity)
    v = impose_walls(config, tuple(jnp.asarray(u, dtype) for u in velocity))
    return GasState(velocity=v, pressure=jnp.zeros(config.shape, dtype),
                    time=jnp.zeros((), dtype))


def impose_walls(config: GasConfig, velocity):
    """No penetration: the stored upper face of component a is zero where axis a's upper side is
    a wall, the inflow velocity's component a where it is an inflow (the lower face is not
    stored: jax-cfd's MAC layout stores faces 1..n; ``lower_faces``)."""
    fixed = {"wall": lambda a: 0.0, "inflow": lambda a: config.inflow_velocity[a]}
    return tuple(u.at[(slice(None),) * a + (-1,)].set(fixed[config.sides[a][1]](a))
                 if config.sides[a][1] in fixed else u for a, u in enumerate(velocity))


def _edge(u, axis, index):
    """The slab ``index`` of u along ``axis``, keeping the axis (size 1)."""
    return jnp.take(u, jnp.array([index]), axis=axis)


def lower_faces(config: GasConfig, velocity):
    """Normal velocity on the lower boundary face of every axis, shape with that axis of size 1:
    the periodic image (the last face), 0 at a wall, the inflow velocity at an inflow, and at an
    outflow the zero-gradient value u_n(0) = u_n(dx) (Ferziger & Peric sec. 7.1.5: the outlet
    velocity extrapolated)."""
    out = []
    for a, u in enumerate(velocity):
        kind = config.sides[a][0]
        out.append(_edge(u, a, -1) if kind == "periodic"
                   else _edge(u, a, 0) if kind == "outflow"
                   else jnp.full_like(_edge(u, a, 0), config.inflow_velocity[a] if kind == "inflow"
                                      else 0.0))
    return tuple(out)


def _extrapolate_outflow(config: GasConfig, velocity):
    """Zero normal gradient of the normal velocity on the upper outflow faces (the stored last
    face gets the last interior face's value), before a projection."""
    return tuple(jnp.concatenate([jax.lax.slice_in_dim(u, 0, -1, axis=a), _edge(u, a, -2)], a)
                 if config.sides[a][1] == "outflow" else u for a, u in enumerate(velocity))


def cell_velocity(config: GasConfig, state: GasState) -> jax.Array:
    """Cell-centred gas velocity (shape + (d,)): each component averaged over the two faces of
    its axis (the lower face of the first cell from ``lower_faces``)."""
    low = lower_faces(config, state.velocity)
    return jnp.stack([0.5 * (u + jnp.concatenate([lo, jax.lax.slice_in_dim(u, 0, -1, axis=i)], i))
                      for i, (u, lo) in enumerate(zip(state.velocity, low))], -1)


def momentum(config: GasConfig, state: GasState) -> jax.Array:
    """Total gas momentum rho_g sum_faces u dV (d,) [kg m/s] (per unit depth in 2D)."""
    return config.density * config.cell_volume * jnp.stack([jnp.sum(u) for u in state.velocity])


def total(faces) -> jax.Array:
    """(d,) sums of a tuple of face arrays (e.g. the direct-forcing momentum j_ib)."""
    return jnp.stack([jnp.sum(f) for f in faces])


def divergence(config: GasConfig, velocity, lower=None) -> jax.Array:
    """Cell-centred discrete divergence sum_a (u_a[k] - u_a[k-1]) / dx_a of a face field (the
    projection drives it to zero); the lower boundary faces from ``lower_faces`` unless given
    (``project(..., with_lower=True)`` returns those it produced)."""
    low = lower_faces(config, velocity) if lower is None else lower
    out = 0.0
    for a, (u, lo, h) in enumerate(zip(velocity, low, config.step)):
        prev = jnp.concatenate([lo, jax.lax.slice_in_dim(u, 0, -1, axis=a)], axis=a)
        out = out + (u - prev) / h
    return out


def stable_dt(config: GasConfig, state: GasState) -> jax.Array:
    """Courant and explicit-viscous limits: min(C dx/|u|max, V dx^2/nu)."""
    dx = min(config.step)
    umax = jnp.max(jnp.stack([jnp.max(jnp.abs(u)) for u in state.velocity]))
    dt_c = config.courant * dx / jnp.maximum(umax, jnp.finfo(umax.dtype).tiny)
    if config.viscosity > 0:
        dt_c = jnp.minimum(dt_c, config.viscous_number * dx ** 2 / config.viscosity)
    return dt_c


def _pressure_inverse(config: GasConfig, dtype):
    """(pinv, singular): the inverse of the cell-centred Laplacian with homogeneous Neumann
    pressure at walls, Dirichlet q = 0 on outflow faces (ghost q = -q, jax-cfd's
    ``laplacian_matrix_w_boundaries`` per side), periodic axes circulant; fast diagonalisation
    (Lynch, Rice & Thomas 1964; eigenvectors computed once, so the solve is a jittable,
    differentiable matmul/FFT).  singular: no Dirichlet side (the constant null space)."""
    kind = {"periodic": boundaries.BCType.PERIODIC, "wall": boundaries.BCType.NEUMANN,
            "inflow": boundaries.BCType.NEUMANN, "outflow": boundaries.BCType.DIRICHLET}
    types = tuple(tuple(kind[s] for s in lu) for lu in config.sides)
    bc = boundaries.ConstantBoundaryConditions(types, ((0.0, 0.0),) * config.dim)
    grid = config.grid
    laplacians = array_utils.laplacian_matrix_w_boundaries(grid, grid.cell_center, bc)
    circulant = all(lu == ("periodic", "periodic") for lu in config.sides)
    pinv = fast_diagonalization.pseudoinverse(
        laplacians, dtype, hermitian=True, circulant=circulant,
        implementation=None if circulant else "matmul")
    singular = not any("outflow" in lu for lu in config.sides)
    return pinv, singular


def project(config: GasConfig, velocity, with_lower=False):
    """Pressure projection (Chorin 1968): u - grad q with lap q = div u, returning (u, q), or
    (u, lower, q) with the lower boundary-face velocities it produced (``with_lower``).

    Before the solve the outflow faces get the zero-gradient normal velocity; q = 0 on them
    (the gauge p = 0 of an open outlet), homogeneous Neumann at walls.  The face correction is
    the forward difference of q with the ghost value of each side (periodic image; -q beyond an
    outflow face; none at a wall, whose face stays 0), so div(u - grad q) = 0 to rounding."""
    u0 = impose_walls(config, _extrapolate_outflow(config, tuple(velocity)))
    low = lower_faces(config, u0)
    rhs = divergence(config, u0, low)
    pinv, singular = _pressure_inverse(config, rhs.dtype)
    if singular:                       # consistency with the constant null space
        rhs = rhs - jnp.mean(rhs)
    q = pinv(rhs)
    out, low_new = [], []
    for a, (u, lo, h) in enumerate(zip(u0, low, config.step)):
        kind_lo, kind_hi = config.sides[a]
        nxt = {"periodic": _edge(q, a, 0), "outflow": -_edge(q, a, -1),
               "wall": _edge(q, a, -1), "inflow": _edge(q, a, -1)}[kind_hi]
        q_up = jnp.concatenate([jax.lax.slice_in_dim(q, 1, None, axis=a), nxt], axis=a)
        out.append(u - (q_up - q) / h)
        low_new.append(lo - 2.0 * _edge(q, a, 0) / h if kind_lo == "outflow"
                       else _edge(out[-1], a, -1) if kind_lo == "periodic" else lo)
    out = impose_walls(config, tuple(out))
    return (out, tuple(low_new), q) if with_lower else (out, q)


def _extend(config: GasConfig, arrays, mode="edge"):
    """Pad face arrays by the ghost cells of the outflow and inflow sides: at an outflow
    ``edge`` copies give the zero normal gradient of every component (the lower normal face is
    its zero-gradient value), at an inflow the ghosts hold the inflow velocity's component
    (``mode="constant"``: zeros on every side, for a forcing)."""
    pads = tuple(config.ghosts)
    if not any(gl or gu for gl, gu in pads):
        return tuple(arrays)
    if mode == "constant" or not any("inflow" in lu for lu in config.sides):
        return tuple(jnp.pad(a, pads, mode=mode) for a in arrays)
    out = []
    for c, arr in enumerate(arrays):
        for a, (lu, (gl, gu)) in enumerate(zip(config.sides, pads)):
            for side, g in ((0, gl), (1, gu)):
                if not g:
                    continue
                width = [(0, 0)] * arr.ndim
                width[a] = (g, 0) if side == 0 else (0, g)
                arr = (jnp.pad(arr, width, mode="edge") if lu[side] == "outflow" else
                       jnp.pad(arr, width, constant_values=config.inflow_velocity[c]))
        out.append(arr)
    return tuple(out)


def _crop(config: GasConfig, arrays):
    idx = tuple(slice(gl, gl + int(n)) for n, (gl, _) in zip(config.shape, config.ghosts))
    return tuple(a[idx] for a in arrays)


def sponge_rate(config: GasConfig):
    """Damping rate k [1/s] on the faces of each velocity component (tuple of d arrays): in a
    layer of w cells at a face of the box, k = rate s^2 with s the depth into the layer in
    [0, 1] (a quadratic ramp, so the layer reflects little; Israeli & Orszag 1981)."""
    out = []
    for comp in range(config.dim):
        mesh = face_coordinates(config, comp)
        k = jnp.zeros(config.shape)
        for axis, side, cells, rate in config.sponge:
            lo, hi = config.domain[axis]
            width = cells * config.step[axis]
            x = mesh[axis]
            depth = (x - (hi - width)) if side == "upper" else ((lo + width) - x)
            s = jnp.clip(depth / width, 0.0, 1.0)
            k = k + rate * s ** 2
        out.append(k)
    return tuple(out)


def make_gas_step(config: GasConfig):
    """Return ``step(state, dt, accel=None, ib_mask=None, ib_velocity=None) -> (state, j_ib)``.

    accel: tuple of d face arrays, an acceleration [m/s2] added to the explicit terms (a force
    density divided by rho_g); ib_mask / ib_velocity: tuples of d face arrays, the direct-forcing
    weight chi in [0, 1] and target velocity u_s.  j_ib: tuple of d face arrays, the momentum
    the direct forcing gave the gas on each face, rho_g dV (u** - u*) (zeros without direct
    forcing); its reaction goes to the liquid (mpsjax.coupling)."""
    rho, nu = config.density, config.viscosity
    dv = config.cell_volume
    sponge = sponge_rate(config) if config.sponge else None

    ext_grid, bc = config.extended_grid, config.bc

    def step(state: GasState, dt, accel=None, ib_mask=None, ib_velocity=None):
        # explicit terms on the box extended by zero-gradient ghosts beyond the outflow faces
        # (jax-cfd's walls close the extension GHOST cells out, beyond the stencils' reach)
        v = tuple(bc.impose_bc(grids.GridArray(a, o, ext_grid))
                  for a, o in zip(_extend(config, state.velocity), config.offsets))
        if config.convection == "van_leer":
            def convect(vv):
                return tuple(advection.advect_van_leer(u, vv, dt) for u in vv)
        else:
            def convect(vv):
                return tuple(advection.advect_linear(u, vv) for u in vv)
        forcing = None
        if accel is not None:
            acc = _extend(config, accel, mode="constant")

            def forcing(vv):  # jax-cfd divides the forcing by the density
                return tuple(grids.GridArray(rho * a, o, ext_grid)
                             for a, o in zip(acc, config.offsets))
        explicit = equations.navier_stokes_explicit_terms(
            density=rho, viscosity=nu if nu > 0 else None, dt=dt, grid=ext_grid, convect=convect,
            forcing=forcing)
        k = explicit(v)
        u_star = _crop(config, tuple(u.data + dt * kk.data for u, kk in zip(v, k)))
        if config.sponge:   # implicit damping du/dt = -k u (unconditionally stable)
            u_star = tuple(u / (1.0 + dt * kr.astype(u.dtype)) for u, kr in zip(u_star, sponge))
        j_ib = tuple(jnp.zeros_like(u) for u in u_star)
        if ib_mask is None:
            u_new, q = project(config, u_star)
        else:
            # multi-direct forcing (Luo et al. 2007): alternate forcing and projection so the
            # projected field meets the target where chi = 1 (one pass leaves ~20% off)
            u_new, q = u_star, jnp.zeros(config.shape, u_star[0].dtype)
            for _ in range(config.ib_iterations):
                u_ib = tuple(u + c * (us - u) for u, c, us in zip(u_new, ib_mask, ib_velocity))
                j_ib = tuple(j + rho * dv * (a - b) for j, a, b in zip(j_ib, u_ib, u_new))
                u_new, dq = project(config, u_ib)
                q = q + dq
        new = state.replace(velocity=u_new, pressure=rho * q / dt, time=state.time + dt)
        return new, j_ib

    return step


def make_gas_advance(config: GasConfig):
    """Return ``advance(state, dt, accel=None, ib_mask=None, ib_velocity=None)
    -> (state, j_ib, substeps)``: sub-cycles the gas over one liquid step ``dt`` with
    n = ceil(dt / stable_dt) equal steps (forcing held fixed).  The loop is a ``lax.scan`` over
    ``config.max_substeps`` slots whose unused slots are skipped by ``lax.cond`` (reverse-mode
    differentiable); j_ib is summed over the sub-steps; ``substeps`` is the n that was
    needed -- n > max_substeps means the gas ran above its Courant limit, which the caller
    must treat as an error."""
    step = make_gas_step(config)
    nmax = int(config.max_substeps)

    def advance(state: GasState, dt, accel=None, ib_mask=None, ib_velocity=None):
        need = jnp.ceil(dt / stable_dt(config, state))
        n = jnp.clip(need, 1, nmax)
        h = dt / n

        def body(carry, k):
            s, m = carry

            def go(c):
                s1, dm = step(c[0], h, accel, ib_mask, ib_velocity)
                return s1, tuple(a + b for a, b in zip(c[1], dm))

            return jax.lax.cond(k < n, go, lambda c: c, (s, m)), None

        m0 = tuple(jnp.zeros_like(u) for u in state.velocity)
        (state, m), _ = jax.lax.scan(body, (state, m0), jnp.arange(nmax))
        return state, m, need.astype(jnp.int32)

    return advance


def taylor_green(config: GasConfig, amplitude=1.0, dtype=jnp.float64):
    """2D Taylor-Green vortex on [0, 2 pi]^2 (periodic): u = A sin x cos y, v = -A cos x sin y;
    exact decay u(t) = u(0) exp(-2 nu t) (Taylor & Green 1937)."""
    x0, y0 = face_coordinates(config, 0)
    x1, y1 = face_coordinates(config, 1)
    u = amplitude * jnp.sin(x0) * jnp.cos(y0)
    v = -amplitude * jnp.cos(x1) * jnp.sin(y1)
    return make_gas_state(config, (u, v), dtype)


__all__ = [
    "GasConfig",
    "GasState",
    "cell_coordinates",
    "divergence",
    "face_coordinates",
    "make_gas_advance",
    "make_gas_state",
    "make_gas_step",
    "momentum",
    "project",
    "sponge_rate",
    "stable_dt",
    "taylor_green",
    "total",
]
