"""Output files: atomic writes, VTK PolyData particles (.vtp), VTK image data grids (.vti) and
the ParaView collection (.pvd) that lists them by time.

VTK files are written with the VTK library's own XML writers (``vtk`` package,
``vtkXMLPolyDataWriter`` / ``vtkXMLImageDataWriter``); the ``.pvd`` collection, which VTK has
no writer for, is built with ``xml.etree.ElementTree``.  Every file is written under a
temporary name in the same folder and renamed into place, so a killed run never leaves a
half-written file under a final name.
"""
from __future__ import annotations

import contextlib
import os
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np



def _vtk():
    try:
        import vtk  # noqa: F401
        from vtk.util import numpy_support
    except ImportError:  # pragma: no cover - depends on the install
        raise RuntimeError("output.vtk: writing ParaView files needs the vtk package "
                           "(pip install 'mpsjax[io]'), or set output.vtk=false") from None
    import vtk
    return vtk, numpy_support


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path beside ``path``; rename it onto ``path`` if the block succeeds,
    delete it otherwise."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def atomic_write_text(path, text: str):
    with atomic_path(path) as tmp:
        with open(tmp, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())


def save_figure(fig, path, dpi=100):
    """Save a matplotlib figure as PNG atomically and close it."""
    import matplotlib.pyplot as plt
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")
    plt.close(fig)


def particle_fields(state) -> tuple:
    """(points (M, 3), {name: (M,) or (M, 3) array}) of the active particles of a State:
    velocity, pressure, number_density, B (free-surface flag: 0 surface, -1 inside, -2 wall)
    and kind (0 fluid, 1 wall, 2 dummy).  2D positions and velocities get z = 0."""
    act = np.asarray(state.active)
    pos = np.asarray(state.position)[act]
    vel = np.asarray(state.velocity)[act]
    pad = ((0, 0), (0, 3 - pos.shape[1]))
    fields = {
        "velocity": np.pad(vel, pad),
        "pressure": np.asarray(state.pressure)[act],
        "number_density": np.asarray(state.number_density)[act],
        "B": np.asarray(state.flag)[act].astype(np.int32),
        "kind": np.asarray(state.kind)[act].astype(np.int32),
    }
    return np.pad(pos, pad), fields


def _array(numpy_support, name, values):
    values = np.ascontiguousarray(values)
    if values.dtype.kind == "f":
        values = values.astype(np.float64 if values.dtype == np.float64 else np.float32)
    arr = numpy_support.numpy_to_vtk(values, deep=True)
    arr.SetName(name)
    return arr


def write_particles(path, state):
    """Write the active particles of ``state`` as VTK PolyData (one vertex cell per particle)."""
    vtk, ns = _vtk()
    points, fields = particle_fields(state)
    poly = vtk.vtkPolyData()
    pts = vtk.vtkPoints()
    pts.SetData(_array(ns, "points", points.astype(np.float64)))
    poly.SetPoints(pts)
    m = len(points)
    verts = vtk.vtkCellArray()       # one vertex cell per particle: offsets 0..m, ids 0..m-1
    verts.SetData(ns.numpy_to_vtkIdTypeArray(np.arange(m + 1, dtype=np.int64), deep=True),
                  ns.numpy_to_vtkIdTypeArray(np.arange(m, dtype=np.int64), deep=True))
    poly.SetVerts(verts)
    for name, v in fields.items():
        poly.GetPointData().AddArray(_array(ns, name, v))
    _write(vtk.vtkXMLPolyDataWriter(), poly, path)


def write_grid(path, origin, spacing, cell_fields: dict):
    """Write cell-centred grid fields, each (n_1, .., n_d) or (n_1, .., n_d, c), as VTK image
    data; ``origin`` is the grid's lower corner and ``spacing`` the cell size per axis (d = 2, 3)."""
    vtk, ns = _vtk()
    d = len(origin)
    img = vtk.vtkImageData()
    shape = None
    for name, v in cell_fields.items():
        v = np.asarray(v)
        if shape is None:
            shape = v.shape[:d]
        if v.shape[:d] != shape or v.ndim not in (d, d + 1):
            raise ValueError(f"write_grid: field {name!r} has shape {v.shape}, expected {shape}[+(c,)]")
        comps = 1 if v.ndim == d else v.shape[-1]
        v3 = v.reshape(*shape, *([1] * (3 - d)), comps)
        flat = v3.transpose(2, 1, 0, 3).reshape(-1, comps)      # VTK: x index fastest
        img.GetCellData().AddArray(_array(ns, name, flat[:, 0] if comps == 1 else flat))
    img.SetDimensions(*([n + 1 for n in shape] + [1] * (3 - d)))
    img.SetOrigin(*(list(map(float, origin)) + [0.0] * (3 - d)))
    img.SetSpacing(*(list(map(float, spacing)) + [1.0] * (3 - d)))
    _write(vtk.vtkXMLImageDataWriter(), img, path)


def _write(writer, data, path):
    path = Path(path)
    with atomic_path(path) as tmp:
        writer.SetFileName(str(tmp))
        writer.SetInputData(data)
        writer.SetDataModeToBinary()
        if not writer.Write():
            raise OSError(f"VTK could not write {path}")


def write_pvd(path, entries):
    """A ParaView collection: ``entries`` is a list of (time, file relative to the .pvd)."""
    root = ET.Element("VTKFile", type="Collection", version="0.1", byte_order="LittleEndian")
    coll = ET.SubElement(root, "Collection")
    for t, f in entries:
        ET.SubElement(coll, "DataSet", timestep=repr(float(t)), group="", part="0", file=str(f))
    ET.indent(root)
    atomic_write_text(path, ET.tostring(root, encoding="unicode", xml_declaration=True) + "\n")


def read_pvd(path):
    """The (time, file) entries of a .pvd collection."""
    root = ET.parse(path).getroot()
    return [(float(e.get("timestep")), e.get("file")) for e in root.iter("DataSet")]


def read_particles(path) -> tuple:
    """(points (M, 3), {name: array}) read back from a .vtp file with VTK's reader."""
    vtk, ns = _vtk()
    r = vtk.vtkXMLPolyDataReader()
    r.SetFileName(str(path))
    r.Update()
    poly = r.GetOutput()
    pd = poly.GetPointData()
    fields = {pd.GetArrayName(i): ns.vtk_to_numpy(pd.GetArray(i)) for i in range(pd.GetNumberOfArrays())}
    return ns.vtk_to_numpy(poly.GetPoints().GetData()), fields
