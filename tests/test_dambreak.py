"""dambreak2d against the Martin & Moyce (1952) experiment (issue 13) and the `front` probe.

The shipped scene is a column a x 2a (their n^2 = 2) with a = 0.2 m instead of their 2.25 in:
for an inviscid flow z/a against T = t sqrt(2 g / a) does not depend on a (Martin & Moyce's own
scaling), so the comparison is scale-free.  z is the surge front measured from the back wall
(the column stands on x in [0, a]), i.e. the `front` probe.
"""
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

import mpsjax
from mpsjax.scenes import SCENES
from mpsjax.state import FLUID

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "dambreak2d.yaml"

# Martin & Moyce (1952), Phil. Trans. R. Soc. A 244, 312-324, Fig. 3, n^2 = 2, a = 2.25 in:
# (T, z/a) as tabulated in PySPH, pysph/examples/db_exp_data.py (mm_data_2), first four points
MARTIN_MOYCE = [(0.832, 1.217), (1.219, 1.474), (1.997, 2.292), (2.547, 2.995)]
TOLERANCE = 0.10      # issue 13: within 10 %
T_END = 2.6           # compare up to a little past the last point

# the points the shipped physics does not meet yet (an expected failure, kept strict: the test
# fails once one of them comes within 10 %, so that it is taken off this list).  Measured with
# the shipped config (l0 = 10 mm, MPS-HS-HL-ECS-GC-BK-AC, float64) on 3cd0a14: +11.7 and
# +14.2 %; the surge runs ahead of the experiment, and finer particles run further ahead
# (l0 = 5 mm: +13.7, +16.1, +13.5, +11.4 %; 2.5 mm: +14.2, +17.7, +14.5, +12.1 %), as does the
# Gerris VOF reference (+18 % at T = 0.83); docs/method_notes.md, "Dam break against Martin &
# Moyce (1952)"
KNOWN_FAILING = (0, 1)


def _scales(cfg):
    """(a, g, column height, tank length) of a resolved dambreak2d config."""
    scene = SCENES[cfg["scene"]]
    geo = scene.geom(cfg)
    g = float(np.linalg.norm(scene.setting(cfg, "gravity")))
    return geo["column_width"], g, geo["column_height"], geo["tank_length"]


def test_shipped_geometry_is_their_n2_2_column():
    """Column a x 2a (n^2 = 2) and a tank at least 4a long (z/a up to 3 plus a margin)."""
    a, g, h, length = _scales(mpsjax.load_config(CONFIG))
    assert h == pytest.approx(2 * a)
    assert length >= 4 * a


@pytest.mark.heavy
def test_surge_front_against_martin_moyce():
    """The shipped dambreak2d (to its t_end, 0.5 s, T = 5): up to T = 2.6 z/a within 10 % of the
    experiment at its four points (one test, so that the run is made once also under
    pytest-xdist); the probe starts at the column's face x = a and the surge stays off the far
    wall until then (the tank is long enough).  The same run is the float64 case of
    tests/test_physics.py's stability suite: it completes past the impact on the far wall
    (x = 0.8 m) with |p| below 2e5 Pa (about 50 rho g H)."""
    cfg = mpsjax.load_config(CONFIG)
    a, g, _, length = _scales(cfg)
    scale = np.sqrt(2 * g / a)                # Martin & Moyce (1952): T = t sqrt(2 g / a)
    b = mpsjax.build(cfg)
    r = mpsjax.simulate(b)
    assert r.status == "completed", r.reason
    assert r.max_abs_pressure < 2e5 and r.rows["front"].max() > 0.79   # stability, impact
    l0 = b.model.spacing
    T, front = np.asarray(r.rows["time"]) * scale, np.asarray(r.rows["front"])
    early = T <= T_END
    T, front = T[early], front[early]
    assert front[0] == pytest.approx(a, abs=0.1 * l0)
    assert front.max() < length - 2 * l0
    assert T[-1] >= MARTIN_MOYCE[-1][0]

    z = np.array([np.interp(Te, T, front / a) for Te, _ in MARTIN_MOYCE])
    z_exp = np.array([ze for _, ze in MARTIN_MOYCE])
    err = z / z_exp - 1
    within = np.abs(err) <= TOLERANCE
    table = ", ".join(f"T = {Te}: z/a = {zi:.3f} vs {ze} ({100 * e:+.1f} %)"
                      for (Te, ze), zi, e in zip(MARTIN_MOYCE, z, err))
    missed = [i for i in range(len(MARTIN_MOYCE)) if not within[i] and i not in KNOWN_FAILING]
    assert not missed, f"beyond 10 % at T = {[MARTIN_MOYCE[i][0] for i in missed]}: {table}"
    met = [i for i in KNOWN_FAILING if within[i]]
    assert not met, f"now within 10 %, take {met} off KNOWN_FAILING: {table}"
    if KNOWN_FAILING:
        pytest.xfail(f"known beyond 10 % at T = {[MARTIN_MOYCE[i][0] for i in KNOWN_FAILING]}: "
                     f"{table}")


def test_front_ignores_particles_thrown_ahead():
    """The probe takes the farthest fluid particle with >= FRONT_NEIGHBOURS (2) fluid neighbours
    within r_e: a tongue one particle thick on the floor counts to its tip, a lone particle and
    a pair ahead of it do not."""
    b = mpsjax.build(mpsjax.load_config(CONFIG))
    a = _scales(b.config)[0]
    l0, n0 = b.model.spacing, b.model.lc_n.n0
    front = b.probes["front"]
    s = b.state
    assert float(front(s, n0, None)) == pytest.approx(a)           # x = a - l0/2 plus l0/2
    pos = np.asarray(s.position).copy()
    fluid = np.nonzero(np.asarray(s.kind) == FLUID)[0]
    inner = fluid[np.argsort(np.linalg.norm(pos[fluid] - [0.5 * a, a], axis=1))]  # middle first
    # a tongue of 5 particles on the floor ahead of the column, spacing l0
    tongue = a + 0.5 * l0 + l0 * np.arange(5)
    pos[inner[:5]] = np.stack([tongue, np.full(5, 0.5 * l0)], 1)
    # a lone particle on the floor and a pair in the air, well ahead
    pos[inner[5]] = [a + 20 * l0, 0.5 * l0]
    pos[inner[6:8]] = [[a + 30 * l0, 5 * l0], [a + 31 * l0, 5 * l0]]
    s2 = s.replace(position=jnp.asarray(pos, s.position.dtype))
    assert float(front(s2, n0, None)) == pytest.approx(tongue[-1] + 0.5 * l0)
    # the largest x of any fluid particle (the probe before issue 13) sees the pair
    assert float(jnp.max(jnp.where(s2.kind == FLUID, s2.position[:, 0], -jnp.inf))) == \
        pytest.approx(a + 31 * l0)
