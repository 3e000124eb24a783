"""Particles and contacts as VTK files for ParaView (host-side, NumPy only).

VTK XML PolyData (``.vtp``), binary data inline (base64 with a UInt64 byte
count, the layout ParaView and the VTK readers expect), one file per frame,
and a ``.pvd`` collection that ParaView opens as a time series:

* particles: one vertex per particle at its centre; point data ``radius``
  (ParaView: Glyph filter, sphere glyph, scale array ``radius``, scale
  factor 2 for the unit-diameter sphere source), ``velocity``, ``angular_velocity``, ``displacement``
  (from the first frame), ``contacts`` (number), and the particle ``stress``
  tensor (compression positive) when forces are known;
* contacts: one line between the two centres per contact (each once, from
  the lower to the higher particle index); cell data ``normal_force``,
  ``force`` (see below), ``overlap`` and ``strong`` (1 for f_n > mean f_n).

2D samples are written in the z = 0 plane (vectors padded with zero z;
the spin about z becomes the vector (0, 0, w)). ``force`` is the force exerted
*by* the lower-index particle *on* the higher-index one (compression along the
line is positive ``normal_force``).
"""

from __future__ import annotations

import base64
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

_TYPES = {np.dtype("float64"): "Float64", np.dtype("float32"): "Float32", np.dtype("int64"): "Int64",
          np.dtype("int32"): "Int32", np.dtype("uint8"): "UInt8"}


def _encode(values: np.ndarray) -> str:
    raw = np.ascontiguousarray(values).tobytes()
    return base64.b64encode(np.uint64(len(raw)).tobytes() + raw).decode("ascii")


def _array(parent, name, values):
    values = np.asarray(values)
    if values.dtype == bool:
        values = values.astype(np.uint8)
    elif values.dtype.kind == "f":
        values = values.astype(np.float64)
    elif values.dtype.kind in "iu" and values.dtype != np.uint8:
        values = values.astype(np.int64)
    attrs = {"type": _TYPES[values.dtype], "format": "binary"}
    if name:
        attrs["Name"] = name
    if values.ndim == 2:
        attrs["NumberOfComponents"] = str(values.shape[1])
    ET.SubElement(parent, "DataArray", attrs).text = _encode(values)


def _xyz(values) -> np.ndarray:
    """(M, 1 | 2 | 3) -> (M, 3): a 2D vector in the z = 0 plane, a 2D spin as (0, 0, w)."""
    v = np.asarray(values, dtype=float)
    if v.ndim == 1 or v.shape[1] == 3:
        return v
    out = np.zeros((len(v), 3))
    if v.shape[1] == 2:
        out[:, :2] = v
    else:
        out[:, 2] = v[:, 0]
    return out


def _polydata(path, points, cells: str | None, connectivity, offsets, point_data: dict, cell_data: dict) -> Path:
    n = len(points)
    root = ET.Element("VTKFile", {"type": "PolyData", "version": "1.0", "byte_order": "LittleEndian", "header_type": "UInt64"})
    counts = {"NumberOfVerts": "0", "NumberOfLines": "0", "NumberOfStrips": "0", "NumberOfPolys": "0"}
    counts[{"Verts": "NumberOfVerts", "Lines": "NumberOfLines"}[cells]] = str(len(offsets))
    piece = ET.SubElement(ET.SubElement(root, "PolyData"), "Piece", {"NumberOfPoints": str(n), **counts})
    for tag, data in (("PointData", point_data), ("CellData", cell_data)):
        block = ET.SubElement(piece, tag)
        for name, values in data.items():
            values = np.asarray(values)
            _array(block, name, values.reshape(len(values), -1) if values.ndim > 2 else values)
    _array(ET.SubElement(piece, "Points"), "", _xyz(points))
    block = ET.SubElement(piece, cells)
    _array(block, "connectivity", connectivity)
    _array(block, "offsets", offsets)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ET.ElementTree(root).write(path, xml_declaration=True, encoding="utf-8")
    return path


def write_particles(path, position, radius, point_data: dict | None = None) -> Path:
    """One ``.vtp`` of particles: vertices at the centres with ``radius`` and any (N, ...) point data."""
    x = np.asarray(position, dtype=float)
    n = len(x)
    data = {"radius": np.asarray(radius, dtype=float)}
    for name, values in (point_data or {}).items():
        values = np.asarray(values)
        data[name] = _xyz(values) if values.ndim == 2 and values.shape[1] < 3 else values
    return _polydata(path, x, "Verts", np.arange(n), np.arange(1, n + 1), data, {})


def write_contacts(path, position, pairs, cell_data: dict | None = None) -> Path:
    """One ``.vtp`` of contacts: a line between the centres of each pair (C, 2), with (C, ...) cell data."""
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    data = {}
    for name, values in (cell_data or {}).items():
        values = np.asarray(values)
        data[name] = _xyz(values) if values.ndim == 2 and values.shape[1] < 3 else values
    return _polydata(path, np.asarray(position, dtype=float), "Lines", pairs.ravel(), 2 * np.arange(1, len(pairs) + 1), {}, data)


def write_collection(path, files, times) -> Path:
    """A ``.pvd`` time series of the given files (paths relative to the collection)."""
    path = Path(path)
    root = ET.Element("VTKFile", {"type": "Collection", "version": "0.1", "byte_order": "LittleEndian"})
    block = ET.SubElement(root, "Collection")
    for file, t in zip(files, times):
        ET.SubElement(block, "DataSet", {"timestep": repr(float(t)), "group": "", "part": "0", "file": Path(file).name})
    path.parent.mkdir(parents=True, exist_ok=True)
    ET.ElementTree(root).write(path, xml_declaration=True, encoding="utf-8")
    return path


def write_frames(folder, data, stress: bool = True) -> dict:
    """Every frame of ``data`` (anything :func:`jaxdem.analysis.frames` reads) as particle and
    contact files plus ``particles.pvd`` and ``contacts.pvd`` in ``folder``.

    Returns:
      ``{"particles": path of particles.pvd, "contacts": path of contacts.pvd or None}``.
    """
    from .analysis import frames as as_frames
    from .analysis import particle_stress
    from .analysis.network import network_mask

    f = as_frames(data)
    folder = Path(folder)
    has_contacts = f.contact_index is not None
    sigma = particle_stress(f).stress.values if (stress and has_contacts and f.contact_force is not None) else None
    if sigma is not None and f.single:
        sigma = sigma[None]
    particles, contacts = [], []
    for t in range(f.frames):
        point = {"displacement": f.position[t] - f.position[0]}
        if f.velocity is not None:
            point["velocity"] = f.velocity[t]
        if f.angular_velocity is not None:
            point["angular_velocity"] = f.angular_velocity[t]
        if has_contacts:
            point["contacts"] = f.in_contact[t].sum(axis=1)
        if sigma is not None:
            full = np.zeros((f.count, 3, 3))
            full[:, : f.dim, : f.dim] = sigma[t]
            point["stress"] = full.reshape(f.count, 9)
        particles.append(write_particles(folder / f"particles_{t:05d}.vtp", f.position[t], f.radius, point))
        if has_contacts:
            mask = f.unique[t]
            i = np.broadcast_to(np.arange(f.count)[:, None], mask.shape)[mask]
            cell = {"overlap": f.contact_overlap[t][mask]}
            if f.contact_force is not None:
                cell.update(normal_force=f.normal_force[t][mask], force=-f.contact_force[t][mask],
                            strong=network_mask(f, "strong")[t][mask])
            contacts.append(write_contacts(folder / f"contacts_{t:05d}.vtp", f.position[t], np.c_[i, f.contact_index[t][mask]], cell))
    out = {"particles": write_collection(folder / "particles.pvd", particles, f.time), "contacts": None}
    if contacts:
        out["contacts"] = write_collection(folder / "contacts.pvd", contacts, f.time)
    return out


def read(path) -> dict:
    """Read a ``.vtp`` written here back: ``points``, the cell ``connectivity``/``offsets`` and every named array."""
    root = ET.parse(path).getroot()
    piece = root.find("PolyData/Piece")
    out = {}
    types = {v: k for k, v in _TYPES.items()}
    for block in piece:
        for arr in block.iter("DataArray"):
            raw = base64.b64decode(arr.text)
            size = int(np.frombuffer(raw[:8], np.uint64)[0])
            values = np.frombuffer(raw[8 : 8 + size], types[arr.get("type")])
            comps = int(arr.get("NumberOfComponents", "1"))
            if comps > 1:
                values = values.reshape(-1, comps)
            out["points" if block.tag == "Points" else arr.get("Name")] = values
    return out
