"""The interFoam jet2d / jet3d references (scripts/vof/openfoam_jet.py,
mpsjax/data/jet{2,3}d_openfoam_*): the region counter and the MPS-vs-VOF comparison on synthetic
data, tiny generator runs when OpenFOAM is installed (skipped otherwise), and the shipped
references' physics: liquid enters at the inflow rate u w^(d-1), the tip travels at u, the jet's
sides stay at y (3D: y, z) = +-w/2."""
import os
import shutil
import sys
import types

import numpy as np
import pytest

from mpsjax import references

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "scripts", "vof"))
import openfoam_jet

HAVE_FOAM = all(shutil.which(e) for e in ("blockMesh", "postProcess", "interFoam"))
need_foam = pytest.mark.skipif(not HAVE_FOAM, reason="OpenFOAM not installed (apt-get install openfoam)")
JET = [n for n in references.names() if references.load(n).provenance["case"] in openfoam_jet.SCENES]
JET3D = os.path.join(os.path.dirname(__file__), "..", "configs", "jet3d.yaml")


def test_regions_counts_detached_liquid():
    """Two blobs away from the first column are detached (areas = sum alpha h^2, alpha-weighted
    centroids); the sheet touching the inlet column and a diagonal-only neighbour are not merged."""
    h, lo = 1e-5, np.array([0.5e-5, -9.5e-5])
    g = np.zeros((30, 20))
    g[:12, 8:12] = 1.0                       # the sheet, attached to column 0
    g[15:18, 9:11] = 0.8                     # blob of 6 cells
    g[20, 3] = 0.9                           # single cell
    g[21, 4] = 0.9                           # touches the previous one only at a corner
    g[25:27, 15:19] = 0.4                    # below the level: not liquid
    r = openfoam_jet.regions(g, lo, h)
    assert r.shape == (3, 3)
    assert r[0, 0] == pytest.approx(6 * 0.8 * h * h)
    assert r[0, 1:] == pytest.approx(lo + np.array([16.0, 9.5]) * h)
    assert r[1:, 0] == pytest.approx([0.9 * h * h] * 2)
    assert openfoam_jet.regions(g[:14], lo, h).shape == (0, 3)
    assert openfoam_jet.penetration(np.zeros((0, 2))) == 0.0


def test_rejects_cell_not_dividing_the_box():
    jet = openfoam_jet.jet_from_config()
    with pytest.raises(ValueError, match="whole number of cells"):
        openfoam_jet.mesh_layout(jet, 3e-5)
    assert openfoam_jet.mesh_layout(jet, 2.5e-5) == (120, (30, 20, 30))
    jet3 = openfoam_jet.jet_from_config(JET3D, box_length=1.5e-3)
    assert jet3.dim == 3 and openfoam_jet.mesh_layout(jet3, 5e-5) == (30, (15, 10, 15))
    with pytest.raises(ValueError, match="box_length"):
        openfoam_jet.jet_from_config(JET3D, box_length=1.0)


@pytest.mark.parametrize("dim,lateral,n_wall,n_outlet", [(2, "wall", 4, 3), (2, "outflow", 2, 5),
                                                       (3, "wall", 8 + 12, 9), (3, "outflow", 8, 9 + 12)])
def test_case_patches_follow_lateral_boundary(tmp_path, dim, lateral, n_wall, n_outlet):
    """The nozzle plate (x = 0 beside the opening) is always wall, the far end always outlet; the
    sides across the jet go with gas_boundaries; the opening is the inlet (2D: 3 blocks and the
    empty front/back, 3D: 3 x 3 blocks, 3 side faces on each of the 4 sides)."""
    import dataclasses
    import re
    cfg = openfoam_jet.CONFIG if dim == 2 else JET3D
    jet = dataclasses.replace(openfoam_jet.jet_from_config(cfg), lateral=lateral)
    openfoam_jet.write_case(str(tmp_path), jet, 5e-5, 1e-5, 1e-6, (2.5e-4, 0.0))
    txt = (tmp_path / "system" / "blockMeshDict").read_text()
    faces = {m[0]: len(re.findall(r"\(\d+ \d+ \d+ \d+\)", m[1]))
             for m in re.findall(r"(\w+) \{ type \w+; faces \((.*?)\); \}", txt)}
    assert faces == {"inlet": 1, "outlet": n_outlet, "walls": n_wall, **({"frontAndBack": 6} if dim == 2 else {})}
    assert txt.count("hex (") == (3 if dim == 2 else 9)
    assert ("frontAndBack" in (tmp_path / "0" / "U").read_text()) == (dim == 2)


@need_foam
def test_generator_tiny_run(tmp_path):
    """50 um cells to 1e-5 s (~2 s): the inflow adds u w t of liquid (the inlet face carries
    alpha = 1 at u), the tip moves at ~u, nothing detaches; t = 0 has no liquid."""
    out = tmp_path / "jet"
    prov = openfoam_jet.run(5e-5, str(out), t_end=1e-5, write_every=1e-6, contour_every=5e-6,
                            work=str(tmp_path / "w"), nice=0)
    r = references.load_path(str(out))
    jet = openfoam_jet.Jet(**prov["setup"])
    assert sorted(r.contours) == pytest.approx([5e-6, 1e-5])
    assert prov["contour_times_empty"] == [0.0]
    t, v = r.volume.T
    assert v[-1] == pytest.approx(jet.velocity * jet.width * t[-1], rel=1e-3)
    s = r.series["penetration"]
    late = s[s[:, 0] >= 5e-6]
    assert np.all(np.abs(late[:, 1] / (jet.velocity * late[:, 0]) - 1) < 0.1)
    assert r.series["n_droplets"][:, 1].max() == 0 and r.regions.shape == (0, 4)
    assert r.pressure_centre[-1, 0] == pytest.approx(1e-5)


@need_foam
def test_generator_tiny_run_3d(tmp_path):
    """jet3d, 125 um cells (12 x 16 x 16), box cut to 1.5 mm, to 2e-5 s: the liquid volume grows
    by u w^2 t (the square inlet patch), the tip is near u t, the sides stay at max(|y|, |z|) =
    w / 2, no detached region."""
    out = tmp_path / "jet"
    prov = openfoam_jet.run(1.25e-4, str(out), t_end=2e-5, write_every=1e-5, contour_every=1e-5,
                            config=JET3D, work=str(tmp_path / "w"), nice=0, box_length=1.5e-3)
    r = references.load_path(str(out))
    jet = openfoam_jet.Jet(**prov["setup"])
    assert prov["dimension"] == 3 and r.dim == 3 and prov["box"][0] == [0.0, 1.5e-3]
    t, v = r.volume.T
    assert v[-1] == pytest.approx(jet.velocity * jet.width ** 2 * t[-1], rel=1e-3)
    pen = r.series["penetration"][-1, 1]
    assert abs(pen / (jet.velocity * 2e-5) - 1) < 0.15
    c = r.contour(2e-5)
    side = c[(c[:, 0] > 1.25e-4) & (c[:, 0] < 0.5 * pen)]
    assert len(side) and np.all(np.abs(np.abs(side[:, 1:]).max(1) - jet.width / 2) < 0.2 * 1.25e-4)
    assert r.regions.shape == (0, 5)


@pytest.mark.parametrize("name", JET)
def test_shipped_jet_reference(name):
    r = references.load(name)
    prov, h = r.provenance, r.provenance["cell_size_m"]
    jet = openfoam_jet.Jet(**prov["setup"])
    u, w = jet.velocity, jet.width
    d = jet.dim
    # liquid area (3D: volume) grows at the inflow rate u w^(d-1), from 0 at t = 0
    t, v = r.volume.T
    assert v[0] == 0.0
    m = t >= 5e-6
    assert np.polyfit(t[m], v[m], 1)[0] == pytest.approx(u * w ** (d - 1), rel=0.02)
    # penetration ~ u t: within 10 % early (t <= 10 us, once the tip is 3 cells out), 3 % after
    s = r.series["penetration"]
    ratio = s[:, 1] / np.maximum(u * s[:, 0], 1e-300)
    early = (s[:, 0] >= 3 * h / u) & (s[:, 0] <= 1e-5)
    assert early.any() and np.all(np.abs(ratio[early] - 1) < 0.1)
    assert np.all(np.abs(ratio[s[:, 0] > 1e-5] - 1) < 0.03)
    # contours at every output time, inside the box, the sheet's sides on y = +-w/2
    expected = np.round(np.arange(prov["contour_every_s"], prov["t_end"] + 1e-12, prov["contour_every_s"]), 9)
    assert set(expected) <= set(np.round(list(r.contours), 9))
    box = np.array(prov["box"])
    for tc, c in r.contours.items():
        assert c.shape[1] == d and np.all((c >= box[:, 0]) & (c <= box[:, 1]))
        pen = np.interp(tc, *s.T)
        assert c[:, 0].max() == pytest.approx(pen, rel=1e-5)      # contours.csv keeps 6 digits
        side = np.abs(c[(c[:, 0] > h) & (c[:, 0] < 0.5 * pen), 1:])
        lat = side.max(1)                                     # 3D: square section, max(|y|, |z|)
        face = side.min(1) < w / 2 - h if d == 3 else np.ones(len(side), bool)
        assert face.sum() >= 2 and np.all(np.abs(lat[face] - w / 2) < 0.1 * h)
        # 3D: capillarity rounds the edges of the square inwards, by less than a cell by 50 us
        assert np.all((lat[~face] > w / 2 - h) & (lat[~face] < w / 2 + 0.1 * h))
    # droplet series consistent with the listed regions
    nd = r.series["n_droplets"]
    for tk, n in nd:
        assert np.sum(np.isclose(r.regions[:, 0], tk, atol=1e-12)) == n


def _fake_run(folder, ref, t):
    """An mpsjax-like run directory: fluid particles on the l0 lattice filling the VOF jet at time
    t (centres l0/2 inside its sides; 3D: the square ny x ny section), surface flag B = 0 on the
    outer ring (3D: shell) downstream of the first layer.  Returns (nx, ny, l0, n_surface)."""
    from mpsjax import io as mio
    jet = openfoam_jet.Jet(**ref.provenance["setup"])
    d, l0 = jet.dim, jet.l0
    pen = float(np.interp(t, *ref.series["penetration"].T))
    nx, ny = round(pen / l0), round(jet.width / l0)
    ijk = np.stack(np.meshgrid(np.arange(-3, nx), *[np.arange(ny)] * (d - 1), indexing="ij"), -1).reshape(-1, d)
    pos = (ijk + 0.5) * l0 - np.r_[0.0, [jet.width / 2] * (d - 1)]
    edge = (ijk[:, 0] == nx - 1) | np.any((ijk[:, 1:] == 0) | (ijk[:, 1:] == ny - 1), axis=1)
    n = len(pos)
    st = types.SimpleNamespace(active=np.ones(n, bool), position=pos, velocity=np.zeros((n, d)),
                               pressure=np.zeros(n), number_density=np.zeros(n),
                               flag=np.where(edge, 0, -1), kind=np.zeros(n, int))
    os.makedirs(folder / "particles")
    mio.write_particles(folder / "particles" / "p0.vtp", st)
    mio.write_pvd(folder / "particles.pvd", [(t, "particles/p0.vtp")])
    (folder / "probes.csv").write_text(f"time,penetration,n_droplets\n{t},{pen},0\n")
    return nx, ny, l0, int((edge & (ijk[:, 0] >= 0)).sum())


@pytest.mark.parametrize("name", sorted({references.load(n).provenance["case"]: n for n in JET}.values()))
def test_compare_on_a_lattice_sheet(tmp_path, name):
    """compare(): particles filling the VOF sheet (3D: square jet) on the l0 lattice sit l0/2
    inside its sides and tip, so the surface distance is ~0.5 l0; only particles downstream of
    the exit count."""
    ref = references.load(name)
    d = ref.provenance["dimension"]
    t = 3e-5
    nx, ny, l0, n_surf = _fake_run(tmp_path, ref, t)
    (row,) = openfoam_jet.compare(name, str(tmp_path))
    assert row["t"] == t and row["n_surface"] == n_surf
    if d == 2:
        assert n_surf == 2 * nx + ny - 2
    assert row["surf_mean_l0"] == pytest.approx(0.5, abs=0.1)
    assert row["area_mps"] == pytest.approx(nx * ny ** (d - 1) * l0 ** d)
    assert row["area_mps"] == pytest.approx(row["area_vof"], rel=0.05)
    assert row["pen_mps"] == row["pen_vof"] and row["drops_mps"] == row["drops_vof"] == 0
    assert row["half_width_mps"] == pytest.approx(ny * l0 / 2)
    assert ny * l0 / 2 <= row["half_width_vof"] < ny * l0 / 2 + l0
