"""Output files: atomic writes, VTK PolyData particles (.vtp), VTK image data grids (.vti) and
the ParaView collection (.pvd) that lists them by time; a background writer for the files a run
writes while its next chunk computes.

VTK files are VTK's XML formats (``vtkXMLPolyDataReader`` / ``vtkXMLImageDataReader``, hence
ParaView, read them) written directly from NumPy: an XML header, then every array as raw
little-endian bytes in the ``AppendedData`` section, each block preceded by its byte count as
UInt64 (VTK file format, "XML File Formats", appended data).  Writing needs no VTK import;
``read_particles`` uses VTK's own reader.  The ``.pvd`` collection is built with
``xml.etree.ElementTree``.  Every file is written under a temporary name in the same folder and
renamed into place, so a killed run never leaves a half-written file under a final name.
"""
from __future__ import annotations

import contextlib
import os
import queue
import threading
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from .errors import OutputError

# the VTK XML type names of the NumPy dtypes written ("XML File Formats": DataArray type)
_VTK_TYPES = {"<f8": "Float64", "<f4": "Float32", "<i4": "Int32", "<i8": "Int64", "|u1": "UInt8"}


def _vtk():
    try:
        import vtk  # noqa: F401
        from vtk.util import numpy_support
    except ImportError:  # pragma: no cover - depends on the install
        raise RuntimeError("reading VTK files needs the vtk package (pip install 'mpsjax[io]')") \
            from None
    import vtk
    return vtk, numpy_support


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path beside ``path``; rename it onto ``path`` if the block succeeds,
    delete it otherwise."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}.{threading.get_ident()}")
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


def _raw(values):
    """A (M,) or (M, c) array as little-endian contiguous values of a VTK type (floats stay
    float32 or become float64)."""
    v = np.asarray(values)
    if v.dtype.kind == "f":
        v = v.astype("<f4" if v.dtype == np.float32 else "<f8")
    elif v.dtype.kind == "b":
        v = v.astype("|u1")
    else:
        v = v.astype("<i8" if v.dtype.itemsize > 4 else "<i4")
    return np.ascontiguousarray(v)


def _write_vtk_xml(path, kind, attrs, piece, sections):
    """One VTK XML file (``kind``: PolyData or ImageData) with appended raw data: ``attrs`` of
    the dataset element, ``piece`` of its Piece, ``sections`` {section: {name: array}} (e.g.
    PointData, Points, Verts, CellData); written atomically."""
    head, blocks, offset = [], [], 0
    for section, arrays in sections.items():
        head.append(f"      <{section}>")
        for name, values in arrays.items():
            v = _raw(values)
            comps = 1 if v.ndim == 1 else v.shape[1]
            head.append(f'        <DataArray type="{_VTK_TYPES[v.dtype.str]}" Name="{name}" '
                        f'NumberOfComponents="{comps}" format="appended" offset="{offset}"/>')
            blocks += [np.uint64(v.nbytes).astype("<u8").tobytes(), v.tobytes()]
            offset += 8 + v.nbytes
        head.append(f"      </{section}>")
    a = " ".join(f'{k}="{v}"' for k, v in attrs.items())
    p = " ".join(f'{k}="{v}"' for k, v in piece.items())
    text = ('<?xml version="1.0"?>\n<VTKFile type="' + kind + '" version="1.0" '
            'byte_order="LittleEndian" header_type="UInt64">\n'
            f"  <{kind} {a}>\n    <Piece {p}>\n" + "\n".join(head) + f"\n    </Piece>\n  </{kind}>\n"
            '  <AppendedData encoding="raw">\n   _')
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(text.encode())
            for b in blocks:
                f.write(b)
            f.write(b"\n  </AppendedData>\n</VTKFile>\n")


def write_particles(path, state):
    """Write the active particles of ``state`` as VTK PolyData (one vertex cell per particle)."""
    points, fields = particle_fields(state)
    m = len(points)
    _write_vtk_xml(path, "PolyData", {}, {"NumberOfPoints": m, "NumberOfVerts": m,
                                          "NumberOfLines": 0, "NumberOfStrips": 0,
                                          "NumberOfPolys": 0},
                   {"PointData": fields, "Points": {"points": points.astype(np.float64)},
                    # one vertex cell per particle: ids 0..m-1, cell ends 1..m
                    "Verts": {"connectivity": np.arange(m, dtype=np.int64),
                              "offsets": np.arange(1, m + 1, dtype=np.int64)}})


def write_grid(path, origin, spacing, cell_fields: dict):
    """Write cell-centred grid fields, each (n_1, .., n_d) or (n_1, .., n_d, c), as VTK image
    data; ``origin`` is the grid's lower corner and ``spacing`` the cell size per axis (d = 2, 3)."""
    d = len(origin)
    shape, arrays = None, {}
    for name, v in cell_fields.items():
        v = np.asarray(v)
        if shape is None:
            shape = v.shape[:d]
        if v.shape[:d] != shape or v.ndim not in (d, d + 1):
            raise ValueError(f"write_grid: field {name!r} has shape {v.shape}, expected {shape}[+(c,)]")
        comps = 1 if v.ndim == d else v.shape[-1]
        v3 = v.reshape(*shape, *([1] * (3 - d)), comps)
        flat = v3.transpose(2, 1, 0, 3).reshape(-1, comps)      # VTK: x index fastest
        arrays[name] = flat[:, 0] if comps == 1 else flat
    cells = list(shape) + [1] * (3 - d)
    extent = " ".join(f"0 {n if k < d else 0}" for k, n in enumerate(cells))
    origin3 = list(map(float, origin)) + [0.0] * (3 - d)
    spacing3 = list(map(float, spacing)) + [1.0] * (3 - d)
    _write_vtk_xml(path, "ImageData", {"WholeExtent": extent,
                                       "Origin": " ".join(map(repr, origin3)),
                                       "Spacing": " ".join(map(repr, spacing3))},
                   {"Extent": extent}, {"CellData": arrays})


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
    if r.GetErrorCode() or poly.GetPoints() is None:
        raise OSError(f"VTK could not read {path}")
    pd = poly.GetPointData()
    fields = {pd.GetArrayName(i): ns.vtk_to_numpy(pd.GetArray(i)) for i in range(pd.GetNumberOfArrays())}
    return ns.vtk_to_numpy(poly.GetPoints().GetData()), fields


class Writer:
    """File writes run in order by one background thread while the caller goes on (a run's
    snapshots while its next chunk computes: a jitted chunk releases the GIL while XLA runs).

    ``submit(what, fn, *args)`` queues ``fn(*args)``; ``wait()`` waits until every queued write
    is done; ``flush()`` waits and raises ``OutputError`` naming the first one that failed
    (``what``); the writes queued after a failure (until that flush) are skipped, so a
    collection never lists a missing file.
    ``close()`` flushes and ends the thread; as a context manager it closes on exit (without
    raising over an exception already on its way)."""

    def __init__(self, name="mpsjax-writer"):
        self.name, self._queue, self._thread, self._error = name, queue.Queue(), None, None

    def submit(self, what: str, fn, *args):
        if self._thread is None:
            self._thread = threading.Thread(target=self._work, name=self.name, daemon=True)
            self._thread.start()
        self._queue.put((what, fn, args))

    def _work(self):
        while True:
            item = self._queue.get()
            try:
                if item is None:
                    return
                what, fn, args = item
                if self._error is None:
                    try:
                        fn(*args)
                    except Exception as e:      # surfaced by flush() in the caller's thread
                        self._error = (what, e)
            finally:
                self._queue.task_done()

    def wait(self):
        """Wait for every queued write (a failure is kept for ``flush``)."""
        if self._thread is not None:
            self._queue.join()

    def flush(self):
        """Wait for every queued write; raise ``OutputError`` if one failed."""
        self.wait()
        if self._error is not None:
            (what, e), self._error = self._error, None
            raise OutputError(f"{what}: {type(e).__name__}: {e}") from e

    def close(self):
        if self._thread is not None:
            self._queue.put(None)
            self._thread.join()
            self._thread = None
        self.flush()

    def __enter__(self):
        return self

    def __exit__(self, kind, value, tb):
        try:
            self.close()
        except OutputError:
            if kind is None:
                raise
