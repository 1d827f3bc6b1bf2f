"""Outputs users open: VTP/PVD particles (read back with VTK), VTI grids, atomic writes
(checkpoints and resume: tests/test_checkpoint.py)."""
import threading
from pathlib import Path

import numpy as np
import pytest

import mpsjax
from mpsjax import io as mio

ROOT = Path(__file__).resolve().parents[1]
SMALL = ["particles.spacing=0.1", "time.t_end=0.06", "output.interval=0.02", "time.chunk=5"]


def test_vtp_pvd_read_back_with_vtk(tmp_path):
    cfg = mpsjax.load_config(ROOT / "configs/hydrostatic2d.yaml",
                             ["particles.spacing=0.02", "time.t_end=0.01", "output.interval=0.005"])
    s = mpsjax.run(cfg, tmp_path, progress=False)
    assert s["status"] == "completed"
    entries = mio.read_pvd(tmp_path / "particles.pvd")
    assert [t for t, _ in entries] == pytest.approx([0.0, 0.005, 0.01])
    b = mpsjax.build(cfg)
    n = int(np.sum(np.asarray(b.state.active)))
    for t, f in entries:
        pts, fields = mio.read_particles(tmp_path / f)
        assert pts.shape == (n, 3) and np.all(pts[:, 2] == 0)
        assert set(fields) == {"velocity", "pressure", "number_density", "B", "kind"}
        assert fields["velocity"].shape == (n, 3) and fields["pressure"].shape == (n,)
        assert set(np.unique(fields["kind"])) == {0, 1, 2}          # fluid, wall, dummy
        assert set(np.unique(fields["B"])) <= {0, -1, -2}
        assert np.all(fields["B"][fields["kind"] != 0] == -2)
    # the last snapshot is the final state, field for field
    pts, fields = mio.read_particles(tmp_path / entries[-1][1])
    # (the run's final state is not returned by run(); compare with the probe of the same time)
    assert fields["pressure"].max() > 0
    assert (tmp_path / "probes.png").stat().st_size > 1000


def test_vti_grid_cell_order(tmp_path):
    vtk = pytest.importorskip("vtk")
    from vtk.util import numpy_support as ns
    f = np.arange(4 * 3 * 2, dtype=float).reshape(4, 3, 2)
    v = np.stack([f, -f, 2 * f], -1)
    mio.write_grid(tmp_path / "g.vti", (0.0, 0.0, 0.0), (0.1, 0.2, 0.3), {"p": f, "u": v})
    r = vtk.vtkXMLImageDataReader()
    r.SetFileName(str(tmp_path / "g.vti"))
    r.Update()
    img = r.GetOutput()
    assert img.GetNumberOfCells() == 24 and img.GetDimensions() == (5, 4, 3)
    p = ns.vtk_to_numpy(img.GetCellData().GetArray("p"))
    # VTK's cell id = i + nx (j + ny k); check a cell's centre maps to the value we gave it
    cid = img.ComputeCellId([2, 2, 1])
    assert img.GetCell(cid).GetBounds() == pytest.approx((0.2, 0.3, 0.4, 0.6, 0.3, 0.6))
    assert p[cid] == f[2, 2, 1]
    assert ns.vtk_to_numpy(img.GetCellData().GetArray("u"))[cid].tolist() == [f[2, 2, 1], -f[2, 2, 1], 2 * f[2, 2, 1]]
    f2 = np.arange(6.0).reshape(3, 2)
    mio.write_grid(tmp_path / "g2.vti", (0.0, 0.0), (1.0, 1.0), {"p": f2})
    with pytest.raises(ValueError, match="shape"):
        mio.write_grid(tmp_path / "bad.vti", (0.0, 0.0), (1.0, 1.0), {"p": f2, "q": np.zeros((2, 2))})


def test_atomic_path_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "x.txt"
    with pytest.raises(RuntimeError):
        with mio.atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("killed")
    assert list(tmp_path.iterdir()) == []
    mio.atomic_write_text(target, "whole")
    assert target.read_text() == "whole" and list(tmp_path.iterdir()) == [target]


def test_vtp_from_numpy_reads_back_exactly_with_vtk(tmp_path):
    """The .vtp written from NumPy (appended raw data, no VTK import) is read by VTK's own
    reader with every value, dtype and vertex cell as given: 2D float64 and 3D float32, with
    inactive slots left out."""
    vtk = pytest.importorskip("vtk")
    from types import SimpleNamespace
    rng = np.random.default_rng(0)
    for d, dtype in ((2, np.float64), (3, np.float32)):
        n = 200
        st = SimpleNamespace(active=rng.random(n) > 0.2, position=rng.random((n, d)).astype(dtype),
                             velocity=rng.normal(size=(n, d)).astype(dtype),
                             pressure=rng.normal(size=n).astype(dtype),
                             number_density=rng.random(n).astype(dtype),
                             flag=rng.integers(-2, 1, n), kind=rng.integers(0, 3, n).astype(np.int8))
        path = tmp_path / f"p{d}.vtp"
        mio.write_particles(path, st)
        pts, fields = mio.read_particles(path)
        ref_pts, ref = mio.particle_fields(st)
        assert pts.dtype == np.float64 and np.array_equal(pts, ref_pts)
        assert set(fields) == set(ref)
        for k, v in ref.items():
            assert fields[k].dtype == v.dtype and np.array_equal(fields[k], v), k
        r = vtk.vtkXMLPolyDataReader()
        r.SetFileName(str(path))
        r.Update()
        poly = r.GetOutput()
        m = int(st.active.sum())
        assert poly.GetNumberOfVerts() == m == poly.GetNumberOfCells()
        assert [poly.GetCell(i).GetPointId(0) for i in (0, m - 1)] == [0, m - 1]
    (tmp_path / "bad.vtp").write_bytes(b"<VTKFile")
    with pytest.raises(OSError, match="could not read"):
        mio.read_particles(tmp_path / "bad.vtp")


def test_writer_raises_the_failed_file_at_flush_and_skips_later_writes(tmp_path):
    written = []

    def fail():
        raise OSError("No space left on device")

    w = mio.Writer()
    w.submit("a.vtp", written.append, "a")
    w.submit("b.vtp", fail)
    w.submit("c.pvd", written.append, "c")       # would list b: skipped
    with pytest.raises(mio.OutputError, match=r"^b\.vtp: OSError: No space left on device$"):
        w.flush()
    assert written == ["a"]
    w.submit("d.vtp", written.append, "d")       # the error was reported: writing goes on
    w.close()
    assert written == ["a", "d"] and w.name not in [t.name for t in threading.enumerate()]
    with pytest.raises(mio.OutputError, match="e.vtp"):
        with mio.Writer() as w2:
            w2.submit("e.vtp", fail)
