"""Scene builders: initial particles, the effects a scene needs, its scales and its probes.

Each scene is a ``Scene`` record; ``SCENES[name].builder(cfg, scene)`` returns a ``SceneData``.
Geometry keys live in the config's ``geometry:`` section and are checked by ``Scene.check``.
Every probe is called ``f(view, n0, idx) -> scalar`` (jittable): ``view`` is the particle State
(the jet scenes: the ``coupling.CoupledState``), ``idx`` the neighbour indices of the step.
"""
from __future__ import annotations

import dataclasses
import difflib
import math
from typing import Callable, Dict, Optional, Tuple

import jax
import jax.numpy as jnp
from jax import lax
import numpy as np

from . import gas as gas_mod
from . import operators as op
from .coupling import CouplingConfig, droplet_diameter, liquid_fraction
from .effects import STRUCTURAL
from .errors import ConfigError
from .inflow import Nozzle
from .references import bessel_i, drop_oscillation_omega, elliptical_drop, laplace_jump
from .state import DUMMY, FLUID, WALL, State


@dataclasses.dataclass(frozen=True)
class JetSetup:
    """What a jet scene adds to its particles: the active mask (the inflow's inactive slots),
    the nozzle, the gas box and the coupling settings."""

    active: np.ndarray
    nozzle: Nozzle
    gas: gas_mod.GasConfig
    coupling: CouplingConfig


@dataclasses.dataclass
class SceneData:
    position: np.ndarray
    velocity: np.ndarray
    kind: np.ndarray
    velocity_scale: float           # U: divergence threshold, default c_s
    pressure_scale: float           # P: divergence threshold
    probes: Dict[str, Callable]     # name -> f(view, n0, idx) -> scalar (jittable)
    exact: Dict[str, float]         # exact/reference values the tests and reports use
    extra: Optional[JetSetup] = None   # jet scenes: active slots, nozzle, gas box, coupling
    period: Tuple[float, ...] = ()     # per axis a periodic box length or 0 (neighbors); () none

    @property
    def active(self):
        """The initial active mask (None: every particle)."""
        return None if self.extra is None else self.extra.active


# geometry keys that are speeds or rates (any sign), not lengths
VELOCITIES = ("omega", "strain_rate", "velocity")
# |omega| [1/s], |strain_rate| [1/s], |velocity| [m/s] at most this (the scales square them)
MAX_RATE = 1e6
# a geometry length may span at most this many particle spacings (Scene.size counts per axis)
MAX_SPACINGS = 1e6


@dataclasses.dataclass(frozen=True)
class SceneSize:
    particles: int                  # every slot the builder allocates
    inactive: int                   # of which inactive at the start (the inflow's slots)
    gas_cells: int
    velocity_scale: float           # U of SceneData (the expected-steps estimate)
    probe_bytes: float = 0.0        # bytes per particle of the probes' temporaries (float64)


@dataclasses.dataclass(frozen=True)
class Scene:
    name: str
    dim: int
    summary: str
    geometry: Dict[str, object]     # geometry key -> default
    defaults: Dict[str, object]     # dotted setting -> scene default (for None settings)
    effects: Tuple[str, ...]
    builder: Callable
    sizer: Callable                 # (cfg, scene) -> SceneSize, without building anything

    def size(self, cfg) -> "SceneSize":
        """Particles (inflow slots included), gas cells and the velocity scale of a checked
        config, counted from the geometry without building the particles (mpsjax.resources)."""
        return self.sizer(cfg, self)

    def check(self, cfg):
        for k, v in cfg["geometry"].items():
            if k not in self.geometry:
                m = difflib.get_close_matches(k, list(self.geometry), n=1)
                hint = f" (did you mean '{m[0]}'?)" if m else ""
                raise ConfigError(f"geometry.{k}: unknown key for scene {self.name}{hint}")
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ConfigError(f"geometry.{k}: expected a number, got {v!r}")
            if isinstance(v, int) and abs(v) > 1e300 or not math.isfinite(v):
                raise ConfigError(f"geometry.{k}: must be a finite number, got "
                                  f"{v if isinstance(v, float) else f'a {len(str(v))}-digit integer'}")
            if v <= 0 and k not in VELOCITIES:
                raise ConfigError(f"geometry.{k}: must be > 0, got {v!r}")
            if k in VELOCITIES and abs(v) > MAX_RATE:
                raise ConfigError(f"geometry.{k}: |{v!r}| is above {MAX_RATE:g}")
            s = self.setting(cfg, "particles.spacing")
            if k not in VELOCITIES and s is not None and v / s > MAX_SPACINGS:
                raise ConfigError(f"geometry.{k}: {v!r} is {v / s:.3g} particle spacings (at most "
                                  f"{MAX_SPACINGS:g})")
        g = cfg["gravity"]
        if g is not None and len(g) != self.dim:
            raise ConfigError(f"gravity: scene {self.name} is {self.dim}D, got {len(g)} components")
        effects = cfg["effects"] if cfg["effects"] is not None else list(self.effects)
        for e in STRUCTURAL:   # walls, gas, inflow: part of the scene's geometry
            if e in effects and e not in self.effects:
                raise ConfigError(f"effects: scene {self.name} is not built with {e!r}, so it cannot be used")
            if e in self.effects and e not in effects:
                raise ConfigError(f"effects: scene {self.name} is built with {e!r}; it cannot be removed")
        s = self.setting(cfg, "particles.spacing")
        if s is not None:
            size = min(v for k, v in self.geom(cfg).items() if k in ("length", "radius", "width",
                                                                      "column_width", "depth"))
            if s > size / 2:
                raise ConfigError(f"particles.spacing: {s} is too coarse for scene {self.name} "
                                  f"(at most {size / 2})")
            est = (size / s) ** self.dim
            if est > 5e6:
                raise ConfigError(f"particles.spacing: {s} gives ~{est:.0f} particles (limit 5e6)")

    def geom(self, cfg):
        g = dict(self.geometry)
        g.update(cfg["geometry"])
        return g

    def setting(self, cfg, dotted):
        sec, _, key = dotted.rpartition(".")
        node = cfg
        for part in sec.split(".") if sec else []:
            node = node[part]
        v = node[key]
        return self.defaults.get(dotted) if v is None else v


def lattice(lo, hi, l0):
    """Points lo + i l0 (i = 0 .. round((hi - lo)/l0)) along each axis, inclusive."""
    axes = [lo[a] + l0 * np.arange(int(round((hi[a] - lo[a]) / l0)) + 1) for a in range(len(lo))]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(lo))


def tank(interior, fluid_hi, l0, layers=3):
    """Fluid block [0, fluid_hi] in a tank [0, interior] open at the top (axis 1 is up):
    cell-centred particles ((i + 1/2) l0), one layer of wall particles and ``layers - 1`` of
    dummy particles outside the walls."""
    d = len(interior)
    fl = lattice([0.5 * l0] * d, [h - 0.5 * l0 for h in fluid_hi], l0)
    lo = [-(layers - 0.5) * l0] * d
    hi = [interior[a] + (layers - 0.5) * l0 for a in range(d)]
    hi[1] = interior[1] - 0.5 * l0
    pts = lattice(lo, hi, l0)
    depth = np.zeros(len(pts))
    for a in range(d):
        below = np.ceil(-pts[:, a] / l0 - 1e-9)
        above = np.ceil((pts[:, a] - interior[a]) / l0 - 1e-9) if a != 1 else np.zeros(len(pts))
        depth = np.maximum(depth, np.maximum(below, above))
    walls = pts[depth >= 1]
    kinds = np.where(depth[depth >= 1] == 1, WALL, DUMMY)
    pos = np.concatenate([fl, walls])
    kind = np.concatenate([np.full(len(fl), FLUID), kinds])
    return pos, kind


def _nearest(pos, point, kind=None, k=1):
    d = np.linalg.norm(pos - np.asarray(point), axis=1)
    if kind is not None:
        d = np.where(kind, d, np.inf)
    return np.argsort(d)[:k]


def _probe_particle(i):
    return (lambda s, n0, idx: s.pressure[i]), (lambda s, n0, idx: s.number_density[i] / n0)


def _semi_axes(s, n0):
    """Semi-axes of a 2D drop: the largest distance of a fluid particle from the centroid along
    each principal axis of the particles' second-moment matrix.  For the exact (affine) drop
    flow the particle starting at (R, 0) stays at the tip, so this is exact at t = 0 and for
    the exact solution at any t."""
    m = s.active & (s.kind == FLUID)
    w = m.astype(s.position.dtype)
    c = jnp.sum(s.position * w[:, None], 0) / jnp.sum(w)
    x = (s.position - c) * w[:, None]
    cov = x.T @ x / jnp.sum(w)
    theta = 0.5 * jnp.arctan2(2 * cov[0, 1], cov[0, 0] - cov[1, 1])  # major-axis angle
    e1 = jnp.stack([jnp.cos(theta), jnp.sin(theta)])
    e2 = jnp.stack([-jnp.sin(theta), jnp.cos(theta)])
    return jnp.max(jnp.abs(x @ e1) * w), jnp.max(jnp.abs(x @ e2) * w)


def build_patch(cfg, scene: Scene):
    """Swirling square (2D) / cube (3D) patch, eq. 19; or the extruding cube (sec. 4.2.2)."""
    g = scene.geom(cfg)
    d = scene.dim
    l0 = scene.setting(cfg, "particles.spacing")
    L = g["length"]
    pos = lattice([-L / 2] * d, [L / 2] * d, l0)
    vel = np.zeros_like(pos)
    if "omega" in g:
        om = g["omega"]
        vel[:, 0], vel[:, 1] = om * pos[:, 1], -om * pos[:, 0]
        U, P = om * L / math.sqrt(2), cfg["fluid"]["density"] * om**2 * L**2
        exact = {"p_centre_initial": (-0.14734 if d == 2 else -0.11243) * P}
    else:
        U = abs(g["velocity"])
        vel[pos[:, 2] > 1e-9 * L, 2] = -g["velocity"]
        P = cfg["fluid"]["density"] * U * L / scene.setting(cfg, "time.dt_max")
        exact = {}
    c = int(_nearest(pos, np.zeros(d))[0])
    pc, nc = _probe_particle(c)
    probes = {"p_centre": pc, "n_ratio_centre": nc}
    return SceneData(pos, vel, np.full(len(pos), FLUID), U, P, probes, exact)


def build_drop(cfg, scene: Scene):
    """Elliptical drop (Monaghan 1994): circle of radius R, u = A x, v = -A y."""
    g = scene.geom(cfg)
    l0 = scene.setting(cfg, "particles.spacing")
    R, A = g["radius"], g["strain_rate"]
    m = int(math.ceil(R / l0))
    pts = lattice([-m * l0] * 2, [m * l0] * 2, l0)
    pos = pts[np.linalg.norm(pts, axis=1) <= R * (1 + 1e-12)]
    vel = np.stack([A * pos[:, 0], -A * pos[:, 1]], 1)
    t_end = scene.setting(cfg, "time.t_end")
    a, b = elliptical_drop(t_end, R, A)
    probes = {"semi_major": lambda s, n0, idx: _semi_axes(s, n0)[0],
              "semi_minor": lambda s, n0, idx: _semi_axes(s, n0)[1]}
    return SceneData(pos, vel, np.full(len(pos), FLUID), A * R, cfg["fluid"]["density"] * (A * R) ** 2,
                     probes, {"semi_major_end": a, "semi_minor_end": b})


def _capillary(cfg, scene: Scene, n):
    """(sigma, rho, R, l0) of a capillary drop scene of n particles: R the radius of the circle /
    sphere of the drop's volume n l0^d (it keeps its volume as it relaxes)."""
    sigma, rho = cfg["fluid"]["surface_tension"], cfg["fluid"]["density"]
    if not sigma > 0:
        raise ConfigError(f"fluid.surface_tension: scene {scene.name} needs sigma > 0, got {sigma!r}")
    l0 = scene.setting(cfg, "particles.spacing")
    unit = math.pi if scene.dim == 2 else 4 * math.pi / 3
    return sigma, rho, (n / unit) ** (1 / scene.dim) * l0, l0


def _fluid_centroid(s):
    m = (s.active & (s.kind == FLUID)).astype(s.position.dtype)
    return jnp.sum(s.position * m[:, None], 0) / jnp.sum(m), m


def build_drop_relax(cfg, scene: Scene):
    """Resting capillary drop (``drop_relax2d``, ``drop_relax3d``): a square / cube of side L at
    rest relaxes to a circle / sphere.  Probes: ``p_centre``, the mean pressure of the fluid
    particles within R/2 of the centroid (the jump against p = 0 outside: Young-Laplace
    sigma (d - 1)/R, ``references.laplace_jump``), and ``u_spurious``, the largest particle
    speed in units of the capillary velocity sqrt(sigma/(rho R)) (the spurious currents)."""
    d, L = scene.dim, scene.geom(cfg)["length"]
    l0 = scene.setting(cfg, "particles.spacing")
    pos = lattice([-L / 2] * d, [L / 2] * d, l0)
    sigma, rho, R, l0 = _capillary(cfg, scene, len(pos))
    u_cap = math.sqrt(sigma / (rho * R))

    def p_centre(s, n0, idx):
        c, m = _fluid_centroid(s)
        near = m * (jnp.sum((s.position - c) ** 2, axis=1) < (R / 2) ** 2)
        return jnp.sum(s.pressure * near) / jnp.maximum(jnp.sum(near), 1.0)

    def u_spurious(s, n0, idx):
        _, m = _fluid_centroid(s)
        return jnp.sqrt(jnp.max(jnp.sum(s.velocity ** 2, axis=1) * m)) / u_cap

    exact = {"p_centre": laplace_jump(sigma, R, d), "radius": R, "capillary_velocity": u_cap}
    # divergence thresholds: the capillary speed and Laplace pressure at the particle scale
    return SceneData(pos, np.zeros_like(pos), np.full(len(pos), FLUID),
                     math.sqrt(sigma / (rho * l0)), sigma * (d - 1) / l0,
                     {"p_centre": p_centre, "u_spurious": u_spurious}, exact)


def build_oscillating_drop(cfg, scene: Scene):
    """Oscillating 2D drop (``oscillating_drop2d``): a lattice disc of radius ~R stretched, at
    rest, to the ellipse x (1 + eps), y/(1 + eps) of the same area (r = R (1 + eps cos 2 theta)
    + O(eps^2): a mode-2 deformation).  Probe ``semi_major``: the semi-axis along the initial
    major axis x from the second moment, 2 sqrt(<(x - x_c)^2>) (exact for a uniform ellipse)
    over the particles within 2 R of the centroid,
    which oscillates as R (1 + eps cos omega t) with omega of ``references.drop_oscillation_omega``."""
    g = scene.geom(cfg)
    l0 = scene.setting(cfg, "particles.spacing")
    m = int(math.ceil(g["radius"] / l0))
    pts = lattice([-m * l0] * 2, [m * l0] * 2, l0)
    # the lattice points within R - l0/2: their cells fill about the disc of radius R, and no
    # point sticks out with a single lattice neighbour (such nubs at (+-R, 0) of the disc r <= R
    # were thrown off)
    pos = pts[np.linalg.norm(pts, axis=1) <= g["radius"] - 0.5 * l0 + 1e-9 * l0]
    sigma, rho, R, l0 = _capillary(cfg, scene, len(pos))
    pos = pos * np.array([1 + g["amplitude"], 1 / (1 + g["amplitude"])])

    def semi_major(s, n0, idx):
        c, w = _fluid_centroid(s)
        # the drop's body: particles thrown off (beyond 2 R) would dominate the second moment
        w = w * (jnp.sum((s.position - c) ** 2, axis=1) < (2 * R) ** 2)
        c = jnp.sum(s.position[:, 0] * w) / jnp.sum(w)
        return 2 * jnp.sqrt(jnp.sum((s.position[:, 0] - c) ** 2 * w) / jnp.sum(w))

    omega = drop_oscillation_omega(sigma, rho, R, 2)
    exact = {"period": 2 * math.pi / omega, "radius": R, "semi_major_initial": R * (1 + g["amplitude"])}
    return SceneData(pos, np.zeros_like(pos), np.full(len(pos), FLUID),
                     math.sqrt(sigma / (rho * l0)), sigma / l0, {"semi_major": semi_major}, exact)


# dam-break `front` probe: fluid neighbours within r_e a particle needs to count as the body's
# front, and how many of the farthest particles are tested
FRONT_NEIGHBOURS, FRONT_CANDIDATES = 2, 256


def build_tank(cfg, scene: Scene):
    """Hydrostatic tank or dam break: fluid block in a walled tank, gravity along -y."""
    g = scene.geom(cfg)
    d = scene.dim
    l0 = scene.setting(cfg, "particles.spacing")
    layers = wall_layers(cfg)
    rho = cfg["fluid"]["density"]
    grav = scene.setting(cfg, "gravity")
    gmag = float(np.linalg.norm(grav))
    if "column_width" in g:   # dam break
        interior = [g["tank_length"], g["tank_height"]] + ([g["tank_depth"]] if d == 3 else [])
        fluid_hi = [g["column_width"], g["column_height"]] + ([g["tank_depth"]] if d == 3 else [])
        H = g["column_height"]
        pos, kind = tank(interior, fluid_hi, l0, layers)

        # surge front (docs/method_notes.md, "Probes"): the largest x of a fluid particle with at
        # least FRONT_NEIGHBOURS other fluid particles within r_e (the tip of a tongue one
        # particle thick has 2; a lone particle or a pair thrown ahead does not count), plus
        # l0/2; only the K particles farthest along x are tested (K x N distances a step)
        re2 = (cfg["particles"]["re_number_density"] * l0) ** 2
        k_cand = min(FRONT_CANDIDATES, len(pos))

        def front(s, n0, idx):
            m = s.active & (s.kind == FLUID)
            xs, ic = lax.top_k(jnp.where(m, s.position[:, 0], -jnp.inf), k_cand)
            p = lax.stop_gradient(s.position)
            r2 = jnp.sum((p[ic][:, None, :] - p[None, :, :]) ** 2, axis=-1)
            count = jnp.sum(m[None, :] & (r2 < re2), axis=1) - 1          # minus itself
            ok = count >= FRONT_NEIGHBOURS
            # none of the K qualifies (a spray of >= K particles): the K-th farthest, an upper bound
            last = jnp.min(jnp.where(xs > -jnp.inf, xs, jnp.inf))
            x = jnp.where(jnp.any(ok), jnp.max(jnp.where(ok, xs, -jnp.inf)), last)
            return x + 0.5 * l0

        probes = {"front": front}
        exact = {"column_width": g["column_width"]}
    else:                     # hydrostatic tank
        W, H = g["width"], g["depth"]
        interior = [W, H + 4 * l0] + ([W] if d == 3 else [])
        fluid_hi = [W, H] + ([W] if d == 3 else [])
        pos, kind = tank(interior, fluid_hi, l0, layers)
        centre = [W / 2, 0.0] + ([W / 2] if d == 3 else [])
        near = np.nonzero((np.linalg.norm(pos - np.asarray(centre), axis=1) < 1.0 * l0)
                          & (kind != DUMMY))[0]
        near = jnp.asarray(near)

        def p_bottom(s, n0, idx):
            return jnp.mean(s.pressure[near])

        probes = {"p_bottom": p_bottom}
        exact = {"p_bottom": rho * gmag * H}
    vel = np.zeros_like(pos)
    U = math.sqrt(2 * gmag * H) if gmag > 0 else 1.0
    return SceneData(pos, vel, kind, U, rho * max(gmag, 1e-12) * H, probes, exact)


def wall_layers(cfg) -> int:
    """Wall + dummy layers of a scene's walls: one WALL layer and enough DUMMY layers that
    every wall particle sees a full kernel support (r_e = the larger re ratio times l0)."""
    return 1 + int(math.ceil(max(cfg["particles"]["re_number_density"],
                                 cfg["particles"]["re_laplacian"]) - 1e-9))


def _axis_count(lo, hi, l0):
    """Points of ``lattice`` along one axis."""
    return int(round((hi - lo) / l0)) + 1


def size_patch(cfg, scene: Scene) -> SceneSize:
    """``build_patch``'s particles: (round(L/l0) + 1)^d."""
    g, l0 = scene.geom(cfg), scene.setting(cfg, "particles.spacing")
    n = _axis_count(-g["length"] / 2, g["length"] / 2, l0) ** scene.dim
    U = g["omega"] * g["length"] / math.sqrt(2) if "omega" in g else g["velocity"]
    return SceneSize(n, 0, 0, abs(U))


def _disc_count(radius, cut, l0):
    """Points of the lattice [-m l0, m l0]^2 (m = ceil(radius / l0)) with |x| <= cut, counted
    row by row (no (N, 2) array)."""
    m = int(math.ceil(radius / l0))
    ax = -m * l0 + l0 * np.arange(_axis_count(-m * l0, m * l0, l0))
    return sum(int(np.count_nonzero(np.hypot(x, ax) <= cut)) for x in ax)


def size_drop(cfg, scene: Scene) -> SceneSize:
    """``build_drop``'s particles: lattice points within R."""
    g, l0 = scene.geom(cfg), scene.setting(cfg, "particles.spacing")
    R = g["radius"]
    return SceneSize(_disc_count(R, R * (1 + 1e-12), l0), 0, 0, abs(g["strain_rate"]) * R)


def size_capillary(cfg, scene: Scene) -> SceneSize:
    """``build_drop_relax`` / ``build_oscillating_drop``'s particles: the square / cube
    lattice, or the disc lattice within R - l0/2; speed scale sqrt(sigma / (rho l0))."""
    g, l0 = scene.geom(cfg), scene.setting(cfg, "particles.spacing")
    if "length" in g:
        n = _axis_count(-g["length"] / 2, g["length"] / 2, l0) ** scene.dim
    else:
        n = _disc_count(g["radius"], g["radius"] - 0.5 * l0 + 1e-9 * l0, l0)
    sigma, rho = cfg["fluid"]["surface_tension"], cfg["fluid"]["density"]
    return SceneSize(n, 0, 0, math.sqrt(max(sigma, 1e-12) / (rho * l0)))


def size_tank(cfg, scene: Scene) -> SceneSize:
    """``build_tank``'s particles: the fluid block and the wall/dummy layers of ``tank``,
    counted per axis (walls: every lattice point minus those of depth 0)."""
    g, d = scene.geom(cfg), scene.dim
    l0, layers = scene.setting(cfg, "particles.spacing"), wall_layers(cfg)
    if "column_width" in g:
        interior = [g["tank_length"], g["tank_height"]] + ([g["tank_depth"]] if d == 3 else [])
        fluid_hi = [g["column_width"], g["column_height"]] + ([g["tank_depth"]] if d == 3 else [])
        H = g["column_height"]
    else:
        W, H = g["width"], g["depth"]
        interior = [W, H + 4 * l0] + ([W] if d == 3 else [])
        fluid_hi = [W, H] + ([W] if d == 3 else [])
    fluid = math.prod(_axis_count(0.5 * l0, h - 0.5 * l0, l0) for h in fluid_hi)
    total, inner = 1, 1
    for a in range(d):
        lo = -(layers - 0.5) * l0
        hi = interior[a] - 0.5 * l0 if a == 1 else interior[a] + (layers - 0.5) * l0
        x = lo + l0 * np.arange(_axis_count(lo, hi, l0))
        deep = np.ceil(-x / l0 - 1e-9) >= 1
        if a != 1:
            deep |= np.ceil((x - interior[a]) / l0 - 1e-9) >= 1
        total, inner = total * len(x), inner * int(np.count_nonzero(~deep))
    gmag = float(np.linalg.norm(scene.setting(cfg, "gravity")))
    n = fluid + total - inner
    # the dam break's front probe: K x N offsets (d floats), squared distances and the mask
    probe = 8.0 * min(FRONT_CANDIDATES, n) * (d + 2) if "column_width" in g else 0.0
    return SceneSize(n, 0, 0, math.sqrt(2 * gmag * H) if gmag > 0 else 1.0, probe)


def size_jet(cfg, scene: Scene) -> SceneSize:
    """``build_jet``'s particles (the channel's fluid, its walls, the inflow's inactive slots
    up to t_end) and gas cells, counted from the nozzle (``inflow.Nozzle``) and the box."""
    nz = _nozzle(cfg, scene)
    d, m, layers = scene.dim, nz.across, nz.layers
    half = 0.5 * m * nz.spacing
    n_lat = m + 2 * layers
    offs = (np.arange(n_lat) + 0.5 - 0.5 * n_lat) * nz.spacing
    open_ = int(np.count_nonzero(np.ceil((np.abs(offs) - half) / nz.spacing - 1e-9) < 1))
    walls = (n_lat ** (d - 1) - open_ ** (d - 1)) * (nz.channel_layers + layers)
    t_end = float(scene.setting(cfg, "time.t_end"))
    slots = math.ceil(nz.slots_for(t_end) / nz.per_layer) * nz.per_layer
    fluid = nz.channel_layers * nz.per_layer
    shape = _jet_gas_shape(cfg["gas"], scene.geom(cfg), d, nz.inlet - layers * nz.spacing - 2e-4)
    return SceneSize(fluid + walls + slots, slots, math.prod(shape), nz.velocity)


def _nozzle(cfg, scene: Scene) -> Nozzle:
    """The jet scenes' nozzle: exit at x = 0, opening geometry.width, speed geometry.velocity."""
    g, d = scene.geom(cfg), scene.dim
    l0 = float(scene.setting(cfg, "particles.spacing"))
    re = max(cfg["particles"]["re_number_density"], cfg["particles"]["re_laplacian"]) * l0
    return Nozzle(dim=d, axis=0, exit=0.0, centre=(0.0,) * (d - 1), width=g["width"],
                  length=max(g["channel_length"], re), velocity=g["velocity"], spacing=l0,
                  layers=wall_layers(cfg))


def build_jet(cfg, scene: Scene):
    """Liquid jet into still gas (paper sec. 4.3; ``jet2d``, ``jet3d``): a nozzle channel along
    +x (exit at x = 0, opening ``geometry.width``, fluid moving at ``geometry.velocity``), the
    preallocated inactive slots for the inflow and the gas box (``SceneData.extra``: a
    JetSetup).  The probes see the ``coupling.CoupledState``: see ``jet_probes``."""
    g = scene.geom(cfg)
    d = scene.dim
    l0 = float(scene.setting(cfg, "particles.spacing"))
    t_end = float(scene.setting(cfg, "time.t_end"))
    re = max(cfg["particles"]["re_number_density"], cfg["particles"]["re_laplacian"]) * l0
    layers = wall_layers(cfg)
    nz = _nozzle(cfg, scene)
    pos, vel, kind, active = nz.particles(nz.slots_for(t_end))
    gcfg = _jet_gas(cfg["gas"], g, d, nz.inlet - layers * l0 - 2e-4)
    rho = cfg["fluid"]["density"]
    probes = jet_probes(nz, gcfg, l0, re, rho, cfg["coupling"]["free_ratio"])
    return SceneData(pos, vel, kind, nz.velocity, rho * nz.velocity ** 2, probes,
                     {"velocity": nz.velocity, "injection_rate": nz.rate()},
                     extra=JetSetup(active, nz, gcfg, CouplingConfig(**cfg["coupling"])))


def _jet_gas(gs, g, d, upstream) -> gas_mod.GasConfig:
    """The jet's gas box from the config's ``gas:`` section: from ``upstream`` (behind the
    nozzle's inlet) to geometry.box_length along the jet, box_height across."""
    shape = _jet_gas_shape(gs, g, d, upstream)
    domain = ((upstream, g["box_length"]),) + ((-0.5 * g["box_height"], 0.5 * g["box_height"]),) * (d - 1)
    # gas.boundaries: gas.GasConfig boundaries per axis (the jet yamls open every side,
    # pressure outflow: docs/two_phase.md); default a periodic jet axis and walls across, with
    # the sponge (gas.sponge_cells, gas.sponge_rate) at the far end, which only a periodic axis gets
    bnd = gs["boundaries"] or ["periodic"] + ["wall"] * (d - 1)
    bnd = tuple(tuple(b) if isinstance(b, list) else b for b in bnd)
    sponge_cells = min(int(gs["sponge_cells"]), shape[0] // 2)
    sponge = bnd[0] == "periodic" and sponge_cells > 0 and gs["sponge_rate"] > 0
    return gas_mod.GasConfig(shape=shape, domain=domain, boundaries=bnd,
                             density=gs["density"], viscosity=gs["viscosity"],
                             courant=gs["courant"], viscous_number=gs["viscous_number"],
                             max_substeps=int(gs["max_substeps"]),
                             ib_iterations=int(gs["ib_iterations"]),
                             reference_pressure=float(gs["reference_pressure"]),
                             inflow_velocity=_gas_inflow(gs["inflow_velocity"], d),
                             sponge=((0, "upper", sponge_cells, gs["sponge_rate"]),)
                             if sponge else ())


def _gas_inflow(u, d):
    """gas.inflow_velocity as d components: a number is the speed along the jet axis (x)."""
    return tuple(float(c) for c in u) if isinstance(u, list) else (float(u),) + (0.0,) * (d - 1)


def _jet_gas_shape(gs, g, d, upstream):
    """Cells of the jet's gas box along each axis: gas.cells_per_mm per mm, at least 8."""
    lengths = [g["box_length"] - upstream] + [g["box_height"]] * (d - 1)
    return tuple(max(8, round(L * 1e3 * gs["cells_per_mm"])) for L in lengths)


def clusters(state: State, idx, radius, far, period=(), linked=None):
    """(label, root) of the connected components of the fluid particles, two particles linked
    when closer than ``radius`` (minimum image along periodic axes) and both in ``linked``
    (default: every fluid particle; the jets leave spray out, ``jet_probes``): label
    propagation (each label the minimum over the linked neighbours, with pointer jumping) until
    nothing changes."""
    n = state.position.shape[0]
    fluid = state.active & (state.kind == FLUID)
    ok = fluid if linked is None else fluid & linked
    pr = op.pairs(state.position, idx, state.active, far, period)
    link = pr.valid & (pr.r < radius) & ok[:, None] & ok[pr.j]
    ids = jnp.arange(n)
    lab0 = jnp.where(fluid, ids, n)

    def body(c):
        lab, _ = c
        m = jnp.minimum(lab, jnp.min(jnp.where(link, lab[pr.j], n), axis=1))
        m = jnp.where(fluid, m[jnp.minimum(m, n - 1)], n)          # pointer jumping
        return m, jnp.any(m != lab)

    lab, _ = jax.lax.while_loop(lambda c: c[1], body, (lab0, jnp.asarray(True)))
    return lab, fluid & (lab == ids)


def body_sizes(lab, fluid):
    """Fluid particles per cluster, indexed by the cluster's root (``clusters``' labels)."""
    n = lab.shape[0]
    return jnp.zeros(n + 1, jnp.int32).at[lab].add(fluid.astype(jnp.int32))[:n]


def split_bodies(root, detached, size, big):
    """(droplets, satellites): masks over the cluster roots of the detached bodies with at least
    ``big`` particles, and of the smaller ones (the one size rule of the column and the jets)."""
    body = root & detached
    return body & (size >= big), body & (size < big)


def _jet_reach(nozzle, l0):
    """reach(state, mask): max (x - x_exit) + l0/2 over ``mask`` (0 if empty or upstream)."""
    def reach(st, mask):
        return jnp.maximum(jnp.max(jnp.where(mask, st.position[:, nozzle.axis], -jnp.inf))
                           - nozzle.exit + 0.5 * l0, 0.0)
    return reach


def jet_droplet_probes(nozzle, l0, re, free_ratio=CouplingConfig.free_ratio):
    """The jets' break-up probes, each f(CoupledState, n0, idx) -> scalar (``jet_probes``):
    n_droplets / n_satellites: connected liquid clusters (links closer than r_e between
    particles of n >= free_ratio n0: a spray particle, the coupling's free particle, links to
    nothing, so a trail of spray does not bridge a gap) not attached to the nozzle (no particle
    inside the channel) with at least / fewer than one nozzle layer of particles
    (``Nozzle.per_layer``: the volume w^(d-1) l0; ``split_bodies``);
    droplet_diameter_mean / droplet_diameter_max: the equal-volume sphere (3D) / equal-area disc
    (2D) diameter of the droplets' volumes N l0^d (``coupling.droplet_diameter``; 0 without
    droplets); breakup_length: the intact length, max (x - x_exit) + l0/2 over the liquid still
    attached to the nozzle (= penetration until the first detachment).  The clusters are
    computed once per row (the probes of a row see the same traced state and list)."""
    ax, far, vp, big = nozzle.axis, 10.0 * re, l0 ** nozzle.dim, nozzle.per_layer
    reach = _jet_reach(nozzle, l0)
    last = []    # the latest call's (state, idx, result), of the trace being built

    def bodies(cs, n0, idx):
        """(attached per particle, droplet roots, satellite roots, sizes)."""
        if last and last[0] is cs.liquid and last[1] is idx:
            return last[2]
        st = cs.liquid
        lab, root = clusters(st, idx, re, far, linked=st.number_density >= free_ratio * n0)
        n = st.position.shape[0]
        fluid = st.active & (st.kind == FLUID)
        inside = fluid & (st.position[:, ax] < nozzle.exit)
        attached = jnp.zeros(n + 1, bool).at[lab].max(inside)
        size = body_sizes(lab, fluid)
        drops, sats = split_bodies(root, ~attached[:n], size, big)
        last[:] = [cs.liquid, idx, (fluid & attached[jnp.minimum(lab, n)], drops, sats, size)]
        return last[2]

    def count(which):
        return lambda cs, n0, idx: jnp.sum(bodies(cs, n0, idx)[which]).astype(
            cs.liquid.position.dtype)

    def diameters(cs, n0, idx):
        _, drops, _, size = bodies(cs, n0, idx)
        d = droplet_diameter(size.astype(cs.liquid.position.dtype) * vp, nozzle.dim)
        return jnp.where(drops, d, 0.0), jnp.sum(drops)

    def diameter_mean(cs, n0, idx):
        d, k = diameters(cs, n0, idx)
        return jnp.sum(d) / jnp.maximum(k, 1)

    return {"breakup_length": lambda cs, n0, idx: reach(cs.liquid, bodies(cs, n0, idx)[0]),
            "n_droplets": count(1), "n_satellites": count(2),
            "droplet_diameter_mean": diameter_mean,
            "droplet_diameter_max": lambda cs, n0, idx: jnp.max(diameters(cs, n0, idx)[0])}


def jet_probes(nozzle, gcfg, l0, re, rho_l, free_ratio=CouplingConfig.free_ratio):
    """The jet probes, each f(CoupledState, n0, idx) -> scalar:
    penetration: furthest liquid from the exit along the jet, max (x - x_exit) + l0/2 (0 at
    t = 0); the break-up probes of ``jet_droplet_probes`` (breakup_length, n_droplets,
    n_satellites, droplet_diameter_mean, droplet_diameter_max);
    gas_speed_max: largest gas speed at the centres of the gas cells (liquid volume fraction
    < 0.5, outside the nozzle opening upstream of the exit; face values averaged to the
    centres); momentum_liquid, momentum_gas: along the jet axis (``total_momentum``)."""
    ax = nozzle.axis
    vp = l0 ** nozzle.dim
    reach = _jet_reach(nozzle, l0)

    def penetration(cs, n0, idx):
        st = cs.liquid
        return reach(st, st.active & (st.kind == FLUID))

    centres = gas_mod.cell_coordinates(gcfg)
    in_nozzle = centres[ax] < nozzle.exit    # upstream of the exit plane: nozzle body and
    for a in nozzle.lateral_axes:            # channel, where the grid gas is fictitious
        in_nozzle = in_nozzle & (jnp.abs(centres[a]) < 0.5 * nozzle.width)

    def gas_speed_max(cs, n0, idx):
        # over the gas outside the liquid: not where the liquid covers a cell (volume fraction
        # >= 0.5) and not inside the nozzle opening upstream of the exit
        frac = liquid_fraction(gcfg, cs.liquid, vp)
        speed2 = jnp.sum(gas_mod.cell_velocity(gcfg, cs.gas) ** 2, axis=-1)
        gas = (frac < 0.5) & ~in_nozzle
        return jnp.sqrt(jnp.max(jnp.where(gas, speed2, 0.0)))

    def momentum_liquid(cs, n0, idx):
        st = cs.liquid
        f = st.active & (st.kind == FLUID)
        return rho_l * vp * jnp.sum(jnp.where(f, st.velocity[:, ax], 0.0))

    def momentum_gas(cs, n0, idx):
        return gas_mod.momentum(gcfg, cs.gas)[ax]

    return {"penetration": penetration, **jet_droplet_probes(nozzle, l0, re, free_ratio),
            "gas_speed_max": gas_speed_max,
            "momentum_liquid": momentum_liquid, "momentum_gas": momentum_gas}


# rayleigh_plateau3d: a detached body smaller than this fraction of one wavelength's liquid is a
# satellite (counted by n_satellites, not n_droplets)
SATELLITE_FRACTION = 0.25


def _column_lattice(g, l0):
    """The column's cross-section lattice points (|(x, y)| < a), its layer count along z, its
    periodic length (``wavelengths`` x 2 pi a / ka) and the whole number of wavelengths."""
    a, ka = float(g["radius"]), float(g["wavenumber"])
    waves = g["wavelengths"]
    if isinstance(waves, float) and not waves.is_integer():
        raise ConfigError(f"geometry.wavelengths: must be a whole number, got {waves!r}")
    length = int(waves) * 2 * math.pi * a / ka
    m = int(math.ceil(a / l0))
    xy = lattice([(0.5 - m) * l0] * 2, [(m - 0.5) * l0] * 2, l0)
    return xy[np.linalg.norm(xy, axis=1) < a], int(round(length / l0)), length, int(waves)


def size_column(cfg, scene: Scene) -> SceneSize:
    """``build_column``'s particles: the cross-section's lattice points times the layers."""
    g = scene.geom(cfg)
    xy, nz, _, _ = _column_lattice(g, float(scene.setting(cfg, "particles.spacing")))
    rho, sigma = cfg["fluid"]["density"], cfg["fluid"]["surface_tension"]
    return SceneSize(len(xy) * nz, 0, 0, math.sqrt(max(sigma, 1e-12) / (rho * float(g["radius"]))))


def build_column(cfg, scene: Scene):
    """Rayleigh-Plateau column (``rayleigh_plateau3d``): a liquid cylinder of radius a along z,
    periodic over ``wavelengths`` wavelengths 2 pi/k (k a = ``geometry.wavenumber``), at rest,
    its cell-centred lattice (|(x, y)| < a; z spacing L/round(L/l0)) displaced by Rayleigh's
    (1878) linear mode xi = A grad(I0(kr) cos kz), A k I1(ka) = eps a: divergence-free, with
    surface r = a (1 + eps cos kz) to first order.  Probes in ``column_probes``."""
    g = scene.geom(cfg)
    l0 = float(scene.setting(cfg, "particles.spacing"))
    a, ka, eps = float(g["radius"]), float(g["wavenumber"]), float(g["amplitude"])
    xy, nz, length, waves = _column_lattice(g, l0)
    k = ka / a
    z = (np.arange(nz) + 0.5) * length / nz
    pos = np.concatenate([np.column_stack([xy, np.full(len(xy), zz)]) for zz in z])
    r = np.linalg.norm(pos[:, :2], axis=1)
    i1a = float(bessel_i(1, ka))
    xi_r = eps * a * bessel_i(1, k * r) / i1a * np.cos(k * pos[:, 2])
    xi_z = -eps * a * bessel_i(0, k * r) / i1a * np.sin(k * pos[:, 2])
    pos[:, :2] += (xi_r / np.maximum(r, 1e-30))[:, None] * pos[:, :2]
    pos[:, 2] += xi_z
    rho, sigma = cfg["fluid"]["density"], cfg["fluid"]["surface_tension"]
    u = math.sqrt(max(sigma, 1e-12) / (rho * a))          # capillary velocity sqrt(sigma/(rho a))
    probes = column_probes(a, k, int(waves), length, length / nz, l0 * l0 * length / nz, len(pos),
                           cfg["particles"]["re_number_density"] * l0)
    exact = {"capillary_time": math.sqrt(rho * a ** 3 / max(sigma, 1e-12)), "period_length": length}
    return SceneData(pos, np.zeros_like(pos), np.full(len(pos), FLUID), u, max(sigma, 1e-12) / a,
                     probes, exact, period=(0.0, 0.0, length))


def column_probes(a, k, waves, length, hz, vp, n_fluid, re):
    """The probes of ``rayleigh_plateau3d``, each f(State, n0, idx) -> scalar (``hz``: the
    lattice's z spacing, ``vp`` the volume per particle, ``re`` the link length r_e):
    r_neck / r_bulge: the area-equivalent radius sqrt(vp sum_i h(z_i - z_p) / (pi hz)) of the
    liquid at the neck planes z_p = (j + 1/2) 2 pi/k (the smallest) and bulge planes j 2 pi/k
    (the largest), h the hat 1 - |dz|/hz (a partition of unity over evenly spaced layers, so
    exact for an undeformed lattice column; 0 once the neck has pinched off);
    amplitude: the cos kz moment eps = vp sum r^2 cos kz / (pi a^4 L) (for r = a(1 + eps cos kz),
    int r^2 cos kz dV = pi a^4 eps L to first order), smooth in the positions;
    n_droplets: detached bodies of at least SATELLITE_FRACTION of one wavelength's particles,
    n_satellites the smaller ones, a body being a cluster linked closer than r_e that leaves an
    axial gap > 0.9 r_e somewhere (the intact periodic column leaves none);
    volume: vp sum_i n0/n*_i over the fluid with n*_i >= 0.97 n0 plus vp per particle below
    (free surface): the liquid volume as the particles' number density sees it."""
    period = (0.0, 0.0, length)
    lam = 2 * math.pi / k
    big = max(1, int(math.ceil(SATELLITE_FRACTION * n_fluid / waves)))

    def planes(s, offset):
        f = s.active & (s.kind == FLUID)
        r2 = jnp.sum(s.position[:, :2] ** 2, axis=-1)
        out = []
        for j in range(waves):
            dz = s.position[:, 2] - (j + offset) * lam
            hat = jnp.maximum(1.0 - jnp.abs(dz - length * jnp.round(dz / length)) / hz, 0.0)
            area = vp * jnp.sum(jnp.where(f, hat, 0.0)) / hz
            out.append(jnp.sqrt(jnp.maximum(area, 1e-300) / math.pi) * (area > 0))
        return jnp.stack(out)

    def amplitude(s, n0, idx):
        f = s.active & (s.kind == FLUID)
        r2 = jnp.sum(s.position[:, :2] ** 2, axis=-1)
        return vp * jnp.sum(jnp.where(f, r2 * jnp.cos(k * s.position[:, 2]), 0.0)) / (
            math.pi * a ** 4 * length)

    def bodies(s, idx):
        """(main, satellites): detached bodies of >= ``big`` particles, and smaller ones."""
        n = s.position.shape[0]
        lab, root = clusters(s, idx, re, 10.0 * re, period)
        f = s.active & (s.kind == FLUID)
        z = jnp.where(f, jnp.mod(s.position[:, 2], length), length)
        order = jnp.lexsort((z, lab))                    # by body, then z
        ls, zs = lab[order], z[order]
        same = ls[1:] == ls[:-1]
        gap = jnp.zeros(n + 1, z.dtype).at[ls[1:]].max(jnp.where(same, zs[1:] - zs[:-1], 0.0))
        first = jnp.full(n + 1, length, z.dtype).at[ls].min(zs)
        last = jnp.zeros(n + 1, z.dtype).at[ls].max(zs)
        gap = jnp.maximum(gap, first + length - last)[:n]     # the gap across z = 0
        drops, sats = split_bodies(root, gap > 0.9 * re, body_sizes(lab, f), big)
        return jnp.sum(drops), jnp.sum(sats)

    def volume(s, n0, idx):
        f = s.active & (s.kind == FLUID)
        nd = s.number_density
        inner = f & (nd >= 0.97 * n0)
        return vp * (jnp.sum(jnp.where(inner, n0 / jnp.where(inner, nd, 1.0), 0.0))
                     + jnp.sum(f & ~inner))

    return {"r_neck": lambda s, n0, idx: jnp.min(planes(s, 0.5)),
            "r_bulge": lambda s, n0, idx: jnp.max(planes(s, 0.0)),
            "amplitude": amplitude,
            "n_droplets": lambda s, n0, idx: bodies(s, idx)[0].astype(s.position.dtype),
            "n_satellites": lambda s, n0, idx: bodies(s, idx)[1].astype(s.position.dtype),
            "volume": volume}


_SIZERS = {build_patch: size_patch, build_drop: size_drop, build_tank: size_tank,
           build_jet: size_jet, build_column: size_column, build_drop_relax: size_capillary,
           build_oscillating_drop: size_capillary}


def _scene(name, dim, summary, builder, geometry, effects=(), *, spacing, t_end, dt_max):
    """A SCENES entry: the defaults are the spacing, end time and dt cap given; gravity is g = 9.8
    m/s^2 along -y for scenes with the gravity effect, zero otherwise."""
    g = [0.0] * dim
    if "gravity" in effects:
        g[1] = -9.8
    defaults = {"particles.spacing": spacing, "time.t_end": t_end, "time.dt_max": dt_max,
                "gravity": g}
    return Scene(name, dim, summary, geometry, defaults, tuple(effects), builder, _SIZERS[builder])


# the jet nozzle and gas box of the paper's sec. 4.3 (jet2d: a sheet; jet3d: a square jet); the
# gas itself is the config's gas: section
_JET_GEOMETRY = {"width": 5e-4, "velocity": 20.0, "channel_length": 2e-4, "box_length": 3e-3,
                 "box_height": 2e-3}
_JET_EFFECTS = ["viscosity", "surface_tension", "walls", "gas", "inflow"]
_TANK = ["gravity", "walls"]
_CAPILLARY = ["viscosity", "surface_tension"]
_DAMBREAK = {"column_width": 0.2, "column_height": 0.4, "tank_length": 0.8, "tank_height": 0.6}

SCENES = {
    s.name: s for s in [
        _scene("swirl2d", 2, "swirling square patch, L = 1 m, omega = 10/s (paper sec. 4.1)",
               build_patch, {"length": 1.0, "omega": 10.0}, spacing=0.025, t_end=0.5, dt_max=1e-2),
        _scene("swirl3d", 3, "swirling cube, L = 1 m, omega = 10/s about z (paper sec. 4.2.1)",
               build_patch, {"length": 1.0, "omega": 10.0}, spacing=0.05, t_end=0.5, dt_max=1e-2),
        _scene("extrude3d", 3, "cube whose z > 0 half moves at -0.1 m/s along z (paper sec. 4.2.2)",
               build_patch, {"length": 1.0, "velocity": 0.1}, spacing=0.05, t_end=1.0,
               dt_max=5e-3),
        _scene("elliptical_drop2d", 2, "elliptical drop, R = 1 m, A = 100/s (Monaghan 1994)",
               build_drop, {"radius": 1.0, "strain_rate": 100.0}, spacing=0.025, t_end=0.0076,
               dt_max=1e-4),
        _scene("drop_relax2d", 2, "square of water, L = 12 mm, relaxing to a circle under surface tension",
               build_drop_relax, {"length": 0.012}, _CAPILLARY, spacing=1e-3, t_end=0.2, dt_max=2e-4),
        _scene("drop_relax3d", 3, "cube of water, L = 8 mm, relaxing to a sphere under surface tension",
               build_drop_relax, {"length": 0.008}, _CAPILLARY, spacing=1e-3, t_end=0.2, dt_max=2e-4),
        _scene("oscillating_drop2d", 2, "2D water drop, R = 8 mm, mode-2 shape oscillation (Rayleigh)",
               build_oscillating_drop, {"radius": 0.008, "amplitude": 0.05}, _CAPILLARY,
               spacing=1e-3, t_end=0.45, dt_max=4e-4),
        _scene("hydrostatic2d", 2, "still water in a tank, H = 0.2 m (paper sec. 4.1.3)",
               build_tank, {"width": 0.2, "depth": 0.2}, _TANK, spacing=0.005, t_end=1.0,
               dt_max=1e-3),
        _scene("hydrostatic3d", 3, "still water in a square tank, H = 0.2 m",
               build_tank, {"width": 0.1, "depth": 0.2}, _TANK, spacing=0.01, t_end=0.5,
               dt_max=1e-3),
        _scene("dambreak2d", 2, "collapsing water column 0.2 x 0.4 m in a 0.8 m tank",
               build_tank, dict(_DAMBREAK), ["gravity", "viscosity", "walls"], spacing=0.01,
               t_end=0.5, dt_max=1e-3),
        _scene("dambreak3d", 3, "collapsing water column 0.2 x 0.4 x 0.1 m in a 0.8 m tank",
               build_tank, dict(_DAMBREAK, tank_depth=0.1), ["gravity", "viscosity", "walls"],
               spacing=0.02, t_end=0.5, dt_max=1e-3),
        _scene("jet2d", 2, "2D liquid sheet jet, 0.5 mm nozzle, 20 m/s, into still air (sec. 4.3)",
               build_jet, dict(_JET_GEOMETRY), _JET_EFFECTS, spacing=5e-5, t_end=5e-5,
               dt_max=5e-7),
        _scene("jet3d", 3, "square liquid jet, 0.5 x 0.5 mm nozzle, 20 m/s, into still air (sec. 4.3)",
               build_jet, dict(_JET_GEOMETRY), _JET_EFFECTS, spacing=5e-5, t_end=5e-5,
               dt_max=5e-7),
        _scene("rayleigh_plateau3d", 3, "water column a = 0.25 mm, periodic along z, perturbed "
               "r = a(1 + eps cos kz): Rayleigh-Plateau break-up", build_column,
               {"radius": 2.5e-4, "wavenumber": 0.7, "amplitude": 0.05, "wavelengths": 1},
               ["surface_tension"], spacing=3.125e-5, t_end=4e-3, dt_max=5e-6),
    ]
}
