"""The jet2d scene run by the driver with the coupled system (mpsjax.coupling.coupled_system
via mpsjax.simulate): completed to a short t_end, penetration ~ u t, gas entrained along the jet,
probes in probes.csv; the droplet counter on a synthetic state."""
import csv
import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mpsjax
from mpsjax import coupling, driver, gas, inflow, neighbors, rollout, scenes
from mpsjax.config import ConfigError
from mpsjax.state import FLUID, make_state

PROBES = ["penetration", "breakup_length", "n_droplets", "n_satellites", "droplet_diameter_mean",
          "droplet_diameter_max", "gas_speed_max", "momentum_liquid", "momentum_gas"]


def test_jet2d_runs_entrains_gas_and_penetrates_at_u_t(tmp_path):
    cfg = mpsjax.load_config("configs/jet2d.yaml", overrides=[
        "time.t_end=2e-5", "time.chunk=20", "output.plots=false", "output.vtk=false"])
    b = mpsjax.build(cfg)
    assert tuple(b.probes) == tuple(PROBES)
    n_active0 = int(jnp.sum(b.state.active))
    assert n_active0 < b.state.n                       # slots preallocated, inactive
    res = mpsjax.simulate(b)
    assert res.status == "completed", res.reason
    u = b.scene.exact["velocity"]
    t, pen = res.rows["time"], res.rows["penetration"]
    assert abs(float(t[-1]) - 2e-5) < 1e-12 and res.steps == len(t)
    early = t >= 5e-6
    assert np.all(np.abs(pen[early] / (u * t[early]) - 1) < 0.10), pen[early] / (u * t[early])
    # particles injected at u width / l0^2 per second
    grown = int(jnp.sum(res.state.active)) - n_active0
    assert abs(grown / (b.scene.exact["injection_rate"] * 2e-5) - 1) < 0.1
    # entrainment: the gas at the sheet's surface (the faces within one cell outside it) and
    # ahead of the tip moves along the jet, and, with the open (pressure-outflow) box, so does
    # the next cell out on average (2.4 m/s measured; -0.56 m/s in the former periodic box,
    # where every cross-section carried exactly the jet's volume flux -- docs/two_phase.md);
    # the gas gained momentum along x.
    cs = res.run.carry.aux     # the final gas (and inflow) state
    gcfg = b.scene.extra.gas
    h = gcfg.step[1]
    x, y = (np.asarray(a) for a in gas.face_coordinates(gcfg, 0))
    ux_all = np.asarray(cs.gas.velocity[0])
    half = 0.5 * b.scene.extra.nozzle.width
    tip = float(pen[-1])
    beside = (np.abs(y) > half) & (np.abs(y) < half + h) & (x > h) & (x < tip - h)
    ahead = (np.abs(y) < half) & (x > tip + h) & (x < tip + 4 * h)
    assert beside.sum() >= 8 and ahead.sum() >= 8
    assert ux_all[beside].min() > 0.25 * u, ux_all[beside]
    next_out = (np.abs(y) > half + h) & (np.abs(y) < half + 2 * h) & (x > h) & (x < tip - h)
    assert gcfg.sides[1] == ("outflow", "outflow") and next_out.sum() >= 8
    assert ux_all[next_out].mean() > 0.05 * u, ux_all[next_out]
    assert ux_all[ahead].min() > 0.05 * u, ux_all[ahead]
    assert float(res.rows["momentum_gas"][-1]) > 0 and np.all(res.rows["gas_speed_max"] > 0)
    assert np.all(res.rows["n_droplets"] >= 0)
    # outputs of `mpsjax run` unchanged: summary.json and probes.csv with the jet probes
    mpsjax.write_outputs(tmp_path, b, res)
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["status"] == "completed" and s["steps"] == res.steps
    with open(tmp_path / "probes.csv") as f:
        header = next(csv.reader(f))
    assert all(p in header for p in PROBES)


def test_droplet_count():
    """A cut jet: a column touching the nozzle (x < 0) to x = 6.5 l0, a detached 3 x 2 blob (at
    least one nozzle layer of 3 particles: a droplet), a detached pair and a lone particle
    (satellites), and a trail of 3 spray particles (n < free_ratio n0) closer than r_e to each
    other, the column and the blob, which must not bridge the gap.  n_droplets = 1,
    n_satellites = 5, the droplet's equal-area disc diameter sqrt(4 * 6 l0^2 / pi),
    breakup_length = the attached column's end, penetration the lone particle's."""
    l0 = 1e-3
    g = np.stack(np.meshgrid(np.arange(10), np.arange(3), indexing="ij"), -1).reshape(-1, 2)
    column = (g + [-3, 0]) * l0
    g2 = np.stack(np.meshgrid(np.arange(3), np.arange(2), indexing="ij"), -1).reshape(-1, 2)
    blob = (g2 + [12, 0]) * l0
    pair = np.array([[20.0, 5.0], [21.0, 5.0]]) * l0
    lone = np.array([[26.0, 0.0]]) * l0
    trail = np.array([[8.0, 1.0], [9.8, 1.0], [11.6, 1.0]]) * l0
    x = np.concatenate([column, blob, pair, lone, trail])
    nd = np.where(np.arange(len(x)) < len(x) - len(trail), 1.0, 0.1)     # n / n0
    st = make_state(x, 0 * x, np.full(len(x), FLUID), jnp.float64).replace(
        number_density=jnp.asarray(nd))
    nb = neighbors.allocate(st.position, st.active, 2.1 * l0, 0.0)
    _, root = jax.jit(scenes.clusters, static_argnums=(2, 3))(st, nb.idx, 2.1 * l0, 1.0)
    assert int(jnp.sum(root)) == 3                     # the trail links column, blob and itself
    nz = inflow.Nozzle(dim=2, axis=0, exit=0.0, centre=(0.0,), width=3 * l0,
                       length=3 * l0, velocity=1.0, spacing=l0)
    gcfg = gas.GasConfig(shape=(8, 8), domain=((-0.01, 0.03), (-0.01, 0.01)),
                         boundaries=("periodic", "wall"))
    probes = scenes.jet_probes(nz, gcfg, l0, 2.1 * l0, 1000.0)
    cs = coupling.CoupledState(liquid=st, gas=gas.make_gas_state(gcfg))
    names = ("n_droplets", "n_satellites", "droplet_diameter_mean", "droplet_diameter_max",
             "breakup_length", "penetration")
    vals = jax.jit(lambda c, i: [probes[k](c, 1.0, i) for k in names])(cs, nb.idx)
    got = dict(zip(names, map(float, vals)))
    d = np.sqrt(4 * 6 * l0 ** 2 / np.pi)
    assert (got["n_droplets"], got["n_satellites"]) == (1.0, 5.0), got
    assert abs(got["droplet_diameter_mean"] - d) < 1e-12 and abs(got["droplet_diameter_max"] - d) < 1e-12
    assert abs(got["breakup_length"] - 6.5 * l0) < 1e-12
    assert abs(got["penetration"] - 26.5 * l0) < 1e-12


def test_gas_effects_only_in_gas_scenes():
    with pytest.raises(ConfigError, match="not built with 'gas'"):
        mpsjax.load_config(data={"scene": "swirl2d"}, overrides=["effects=[gas]"])
    with pytest.raises(ConfigError, match="'inflow'; it cannot be removed"):
        mpsjax.load_config("configs/jet2d.yaml",
                           overrides=["effects=[viscosity, surface_tension, walls, gas]"])


def test_gas_section_configures_the_gas_and_coupling():
    """gas: and coupling: reach the gas box and the coupled step's regions; the former
    geometry.gas_* names still load (with a warning naming the new key) and give the same box;
    gas settings on a scene without gas, and bad values, are errors naming the key."""
    base = mpsjax.build(mpsjax.load_config("configs/jet2d.yaml")).scene.extra
    b = mpsjax.build(mpsjax.load_config("configs/jet2d.yaml", overrides=[
        "gas.cells_per_mm=8", "gas.density=2.4", "gas.courant=0.3",
        "gas.boundaries=[periodic, wall]", "coupling.alpha_large=0.7", "coupling.free_ratio=0.2"]))
    g0, g = base.gas, b.scene.extra.gas
    assert all(abs(2 * n - n0) <= 1 for n, n0 in zip(g.shape, g0.shape)), (g.shape, g0.shape)
    assert (g.density, g.courant, g.boundaries) == (2.4, 0.3, ("periodic", "wall"))
    assert g.sponge and not g0.sponge            # the sponge goes with a periodic jet axis
    assert b.scene.extra.coupling == coupling.CouplingConfig(alpha_large=0.7, free_ratio=0.2)
    with pytest.warns(FutureWarning, match="geometry.gas_density is deprecated: use gas.density"):
        cfg = mpsjax.load_config("configs/jet2d.yaml", overrides=["geometry.gas_density=2.4"])
    assert mpsjax.build(cfg).scene.extra.gas == dataclasses.replace(g0, density=2.4)
    for ov, msg in ((["gas.density=3", "geometry.gas_density=2.4"], "conflicts with gas.density"),
                    (["gas.boundaries=[outflow]"], "gas.boundaries: expected a list of 2"),
                    (["gas.boundaries=[outflow, sideways]"], "gas.boundaries"),
                    (["coupling.free_ratio=0"], "coupling.free_ratio: must be > 0"),
                    (["gas.max_substeps=1.5"], "gas.max_substeps: expected an integer"),
                    (["gas.cells_per_mm=-1"], "gas.cells_per_mm: must be > 0")):
        with pytest.raises(ConfigError, match=msg):
            mpsjax.build(mpsjax.load_config("configs/jet2d.yaml", overrides=ov))
    with pytest.raises(ConfigError, match="gas.density: is set but scene swirl2d has no 'gas'"):
        mpsjax.load_config(data={"scene": "swirl2d", "gas": {"density": 2.0}})


def test_jet3d_builds_square_nozzle():
    """jet3d (the paper's set-up) builds: a 10 x 10 particle square opening, walls on both
    lateral axes around it, inactive slots for the inflow to t_end, a 3D gas box."""
    b = mpsjax.build(mpsjax.load_config("configs/jet3d.yaml"))
    nz = b.scene.extra.nozzle
    assert nz.per_layer == 100 and b.scene.extra.gas.dim == 3
    x = np.asarray(b.state.position)
    kind, act = np.asarray(b.state.kind), np.asarray(b.state.active)
    fluid = act & (kind == FLUID)
    assert np.all(np.abs(x[fluid][:, 1:]) < 0.5 * nz.width)
    walls = act & (kind != FLUID)
    assert np.all(np.max(np.abs(x[walls][:, 1:]), axis=1) > 0.5 * nz.width)
    assert (~act).sum() >= nz.velocity * 5e-5 / nz.spacing * 100


def test_gas_fields_written_for_paraview(tmp_path):
    """write_gas: gas.vti (cell pressure and velocity) reads back with VTK on the gas grid."""
    vtk = pytest.importorskip("vtk")
    from vtk.util import numpy_support as ns
    cfg = mpsjax.load_config("configs/jet2d.yaml")
    b = mpsjax.build(cfg)
    gcfg = b.scene.extra.gas
    rng = np.random.default_rng(0)
    vel = tuple(rng.normal(size=gcfg.shape) for _ in range(gcfg.dim))
    gs = gas.make_gas_state(gcfg, vel).replace(pressure=jnp.asarray(rng.normal(size=gcfg.shape)))
    gcfg = dataclasses.replace(gcfg, reference_pressure=5e4)   # written as absolute pressure
    mpsjax.api.write_gas(tmp_path, gcfg, gs, b.state, b.model.spacing)   # with the particles
    r = vtk.vtkXMLImageDataReader()
    r.SetFileName(str(tmp_path / "gas.vti"))
    r.Update()
    img = r.GetOutput()
    assert img.GetNumberOfCells() == int(np.prod(gcfg.shape))
    p = ns.vtk_to_numpy(img.GetCellData().GetArray("pressure"))
    u = ns.vtk_to_numpy(img.GetCellData().GetArray("velocity"))
    assert u.shape == (np.prod(gcfg.shape), gcfg.dim)
    # x index fastest in VTK: cell (i, j) is p[i + nx j]
    nx = gcfg.shape[0]
    assert p[3 + nx * 2] == pytest.approx(5e4 + float(gs.pressure[3, 2]))
    assert u[3 + nx * 2, 0] == pytest.approx(0.5 * float(gs.velocity[0][3, 2] + gs.velocity[0][2, 2]))
    assert (tmp_path / "gas_slice.png").stat().st_size > 1000


@pytest.mark.heavy
def test_gradient_with_inflow_matches_finite_differences():
    """jax.grad of a jet metric (liquid + gas kinetic energy after 8 coupled steps that inject
    a nozzle layer into preallocated slots) with respect to the anti-clustering alpha matches
    central differences (issue 5), through the one driver's differentiable rollout
    (``rollout.make_rollout`` of ``coupling.coupled_system``).  The jet first runs 24 steps out
    of the nozzle; the free sheet's velocities are then perturbed so that approaching pairs
    closer than 0.99 l0 occur and the anti-clustering force acts."""
    cfg = mpsjax.load_config("configs/jet2d.yaml", overrides=[
        "time.t_end=2e-5", "geometry.box_length=1e-3", "geometry.box_height=1e-3",
        "geometry.width=2.5e-4", "geometry.channel_length=1.5e-4", "pressure.tolerance=1e-12"])
    b = mpsjax.build(cfg)
    model, jet = b.model, b.scene.extra
    system = coupling.coupled_system(model, jet, {})
    st = b.state.replace(active=jnp.asarray(jet.active) & b.state.active)
    st, aux = system.initial(st)
    nb = neighbors.allocate(st.position, st.active, model.r_search,
                            cfg["neighbors"]["skin"] * model.spacing, capacity_factor=2.5)
    run = rollout.make_rollout(system, {}, chunk=8)
    dts = jnp.full(8, 5e-7)   # u dt = 0.2 l0: a layer every 5 steps

    def loss(alpha, c):
        out, _ = run(dict(b.params, alpha=alpha), c, dts)
        e = (jnp.sum(jnp.where(out.state.active[:, None], out.state.velocity ** 2, 0.0))
             + sum(jnp.sum(v ** 2) for v in out.aux.gas.velocity))
        return e, out

    # one compiled program for every run of the test (the warm-up chunks too): compiling the
    # gradient is most of the test's time, a forward program beside it would double that
    value_and_grad = jax.jit(jax.value_and_grad(loss, has_aux=True))
    a = jnp.asarray(float(b.params["alpha"]))
    c = driver.init_carry(st, nb, aux)
    for _ in range(3):
        (_, c), _ = value_and_grad(a, c)
        rollout.check(c)
        assert int(c.code) == driver.RUNNING     # no overflow, r* in the skin, no inflow error
    lq = c.state
    free = np.asarray(lq.active & (lq.kind == FLUID) & (lq.position[:, 0] > 0))
    assert free.sum() > 10
    rng = np.random.default_rng(1)
    kick = np.where(free[:, None], 3.0 * rng.standard_normal(lq.velocity.shape), 0.0)
    c = dataclasses.replace(c, state=lq.replace(velocity=lq.velocity + jnp.asarray(kick, lq.velocity.dtype)))

    (e, out), g = value_and_grad(a, c)
    assert int(out.code) == driver.RUNNING      # converged, no overflow, no inflow error
    injected = int(jnp.sum(out.state.active)) - int(jnp.sum(c.state.active))
    assert injected >= jet.nozzle.per_layer       # a layer was injected
    eps = 1e-4 * float(a)
    fd = (float(value_and_grad(a + eps, c)[0][0]) - float(value_and_grad(a - eps, c)[0][0])) / (2 * eps)
    assert abs(fd) * float(a) > 1e-6 * float(e), (fd, float(e))   # alpha matters here
    assert abs(float(g) / fd - 1) < 1e-4, (float(g), fd)
