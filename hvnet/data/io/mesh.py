"""Object meshes and BOP ``models_info.json``: read, write, measure.

Conventions: docs/ARCHITECTURE.md §1 (3D units mm, model frame).  BOP / LINEMOD models are
stored in mm; a model stored in metres is read with ``load_mesh(path, scale=1000.0)``.

numpy + plyfile + scipy (no torch).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import plyfile
from scipy.spatial import ConvexHull, QhullError

from hvnet.common.checks import as_float_array, check_finite, check_points, check_shape
from hvnet.common.io import atomic_write

__all__ = [
    "Mesh",
    "load_mesh",
    "save_mesh",
    "mesh_diameter",
    "load_models_info",
    "model_bbox_corners",
    "bbox_center",
    "model_info_entry",
]

_TRIANGLE_LISTS = {"face": {"vertex_indices": 3, "vertex_index": 3}}

# Bytes of float64 differences one chunk of the pairwise-distance search may hold.
_PAIRWISE_CHUNK_BYTES = 32 * 2**20


@dataclass
class Mesh:
    """A triangle mesh (or a point cloud when ``faces`` is None).

    vertices: (N, 3) float64 mm, model frame, finite, N >= 1.
    faces: (F, 3) int64 vertex indices in [0, N), or None.
    colors: (N, 3) uint8 RGB per vertex, or None.
    normals: (N, 3) float64 per vertex, or None.
    Inputs are converted to these dtypes and checked in ``__post_init__``.
    """

    vertices: np.ndarray
    faces: np.ndarray | None = None
    colors: np.ndarray | None = None
    normals: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.vertices = check_points(self.vertices, 3, "vertices", min_count=1)
        n = self.vertices.shape[0]
        if self.faces is not None:
            faces = np.asarray(self.faces)
            if faces.size == 0:
                faces = np.zeros((0, 3), dtype=np.int64)
            if faces.dtype.kind not in "iu":
                raise ValueError(f"faces: expected integer vertex indices, got dtype {faces.dtype}")
            faces = check_shape(faces.astype(np.int64), (None, 3), "faces")
            if faces.size and (faces.min() < 0 or faces.max() >= n):
                raise ValueError(f"faces: vertex indices must be in [0, {n}), got range [{faces.min()}, {faces.max()}]")
            self.faces = faces
        if self.colors is not None:
            colors = np.asarray(self.colors)
            check_shape(colors, (n, 3), "colors")
            if colors.dtype.kind not in "iu":
                raise ValueError(f"colors: expected integers 0..255 (uint8), got dtype {colors.dtype}")
            if colors.size and (colors.min() < 0 or colors.max() > 255):
                raise ValueError(f"colors: values must be in 0..255, got [{colors.min()}, {colors.max()}]")
            self.colors = colors.astype(np.uint8)
        if self.normals is not None:
            self.normals = check_finite(
                check_shape(as_float_array(self.normals, "normals"), (n, 3), "normals"), "normals"
            )

    @property
    def num_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def num_faces(self) -> int:
        return 0 if self.faces is None else int(self.faces.shape[0])


# --------------------------------------------------------------------------- PLY I/O


def _fan(poly: np.ndarray) -> np.ndarray:
    """(m, n) polygons, n >= 3 -> (m, n - 2, 3) triangles (v0, v_i, v_{i+1}), i = 1 .. n-2."""
    n = poly.shape[1]
    return np.stack([np.repeat(poly[:, :1], n - 2, axis=1), poly[:, 1:-1], poly[:, 2:]], axis=2)


def _triangulate(face_lists) -> np.ndarray:
    """Polygon index lists -> (F, 3) int64 triangles (fan from each polygon's first vertex).

    face_lists: an (m, n) integer array (fixed-length lists, memory-mapped read) or a
    sequence of index arrays.  Polygons with fewer than 3 vertices are dropped."""
    if isinstance(face_lists, np.ndarray) and face_lists.dtype != object and face_lists.ndim == 2:
        poly = face_lists.astype(np.int64)
        if poly.shape[1] < 3:
            return np.zeros((0, 3), dtype=np.int64)
        return _fan(poly).reshape(-1, 3)
    face_lists = list(face_lists)
    if not face_lists:
        return np.zeros((0, 3), dtype=np.int64)
    lengths = np.fromiter((len(f) for f in face_lists), dtype=np.int64, count=len(face_lists))
    tris = []
    for n in np.unique(lengths):
        if n < 3:
            continue
        sel = np.flatnonzero(lengths == n)
        poly = np.stack([np.asarray(face_lists[i], dtype=np.int64) for i in sel])  # (m, n)
        tris.append((sel, _fan(poly)))
    if not tris:
        return np.zeros((0, 3), dtype=np.int64)
    if len(tris) == 1:
        return tris[0][1].reshape(-1, 3)
    # Restore file order of polygons when several polygon sizes are mixed.
    order = np.concatenate([np.repeat(sel, fan.shape[1]) for sel, fan in tris])
    allf = np.concatenate([fan.reshape(-1, 3) for _, fan in tris])
    return allf[np.argsort(order, kind="stable")]


def _colour_channel(values: np.ndarray) -> np.ndarray:
    if values.dtype.kind == "f":  # float colours are 0..1
        return np.clip(np.round(values.astype(np.float64) * 255.0), 0, 255).astype(np.uint8)
    return np.clip(values, 0, 255).astype(np.uint8)


def load_mesh(path, require_faces: bool = False, scale: float = 1.0) -> Mesh:
    """Read a PLY mesh (binary or ascii; BOP / LINEMOD models).

    path: the .ply file.  require_faces: raise if the file has no faces.
    scale: multiplies the vertices (1.0 keeps the stored units, mm for BOP / LINEMOD;
      1000.0 for a model stored in metres).
    Returns a :class:`Mesh`: vertices from ``x, y, z``; colours from
    ``red, green, blue`` (uchar, or float 0..1 scaled to 0..255); normals from
    ``nx, ny, nz``; faces from ``vertex_indices`` (or ``vertex_index``), polygons
    with more than 3 vertices triangulated as a fan.
    Raises FileNotFoundError (missing file), ValueError naming the file (not a
    readable PLY, no ``vertex`` element, bad indices, no faces with ``require_faces``).
    """
    path = Path(path)
    scale = float(scale)
    if not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"scale: must be a finite number > 0, got {scale}")
    if not path.is_file():
        raise FileNotFoundError(2, "mesh file not found", str(path))
    try:
        try:
            # Fast path: triangle lists of fixed length 3 are memory-mapped (binary files);
            # plyfile raises "unexpected list length" for polygon meshes, read those generally.
            ply = plyfile.PlyData.read(str(path), known_list_len=_TRIANGLE_LISTS)
        except plyfile.PlyParseError:
            ply = plyfile.PlyData.read(str(path), mmap=False)
    except Exception as exc:  # plyfile raises several types for malformed files
        raise ValueError(f"{path}: not a readable PLY file ({type(exc).__name__}: {exc})") from exc
    try:
        vert = ply["vertex"]
    except KeyError:
        raise ValueError(f"{path}: PLY file has no 'vertex' element") from None
    names = set(vert.data.dtype.names or ())
    if not {"x", "y", "z"} <= names:
        raise ValueError(f"{path}: 'vertex' element lacks x/y/z properties (has {sorted(names)})")
    if vert.count == 0:
        raise ValueError(f"{path}: PLY file has no vertices")
    data = vert.data
    vertices = np.stack([data["x"], data["y"], data["z"]], axis=1).astype(np.float64) * scale
    colors = None
    if {"red", "green", "blue"} <= names:
        colors = np.stack([_colour_channel(data[c]) for c in ("red", "green", "blue")], axis=1)
    normals = None
    if {"nx", "ny", "nz"} <= names:
        normals = np.stack([data["nx"], data["ny"], data["nz"]], axis=1).astype(np.float64)

    faces = None
    if "face" in ply:
        fel = ply["face"]
        fnames = fel.data.dtype.names or ()
        key = next((k for k in ("vertex_indices", "vertex_index") if k in fnames), None)
        if key is not None:
            faces = _triangulate(fel.data[key])
    del ply, vert, data  # release the memory map
    if require_faces and (faces is None or faces.shape[0] == 0):
        raise ValueError(f"{path}: no faces (require_faces=True)")
    try:
        return Mesh(vertices=vertices, faces=faces, colors=colors, normals=normals)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None


def save_mesh(path, mesh: Mesh, binary: bool = True) -> None:
    """Write ``mesh`` as PLY (plyfile), atomically (temp file + ``os.replace``).

    Vertices as float32 ``x, y, z``; normals float32 ``nx, ny, nz`` and colours uchar
    ``red, green, blue`` when present; faces as ``list uchar int vertex_indices``.
    The parent directory must exist (FileNotFoundError otherwise).
    """
    if not isinstance(mesh, Mesh):
        raise TypeError(f"mesh: expected a Mesh, got {type(mesh).__name__}")
    path = Path(path)
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise FileNotFoundError(2, "directory does not exist", str(parent))

    n = mesh.num_vertices
    fields = [("x", "f4"), ("y", "f4"), ("z", "f4")]
    if mesh.normals is not None:
        fields += [("nx", "f4"), ("ny", "f4"), ("nz", "f4")]
    if mesh.colors is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    vdata = np.empty(n, dtype=fields)
    for i, c in enumerate("xyz"):
        vdata[c] = mesh.vertices[:, i]
    if mesh.normals is not None:
        for i, c in enumerate(("nx", "ny", "nz")):
            vdata[c] = mesh.normals[:, i]
    if mesh.colors is not None:
        for i, c in enumerate(("red", "green", "blue")):
            vdata[c] = mesh.colors[:, i]
    elements = [plyfile.PlyElement.describe(vdata, "vertex")]
    if mesh.faces is not None:
        fdata = np.empty(mesh.num_faces, dtype=[("vertex_indices", "i4", (3,))])
        fdata["vertex_indices"] = mesh.faces
        elements.append(
            plyfile.PlyElement.describe(
                fdata, "face", len_types={"vertex_indices": "u1"}, val_types={"vertex_indices": "i4"}
            )
        )
    ply = plyfile.PlyData(elements, text=not binary)

    atomic_write(path, ply.write)


# --------------------------------------------------------------------------- measures


def _max_pairwise_distance(P: np.ndarray) -> float:
    """Exact max ‖p_i − p_j‖ over all pairs, in row chunks (bounded memory)."""
    m = P.shape[0]
    rows = max(1, _PAIRWISE_CHUNK_BYTES // (24 * m))
    best = 0.0
    for i in range(0, m, rows):
        diff = P[i : i + rows, None, :] - P[None, i:, :]  # (rows, m - i, 3): upper triangle incl. block
        best = max(best, float(np.einsum("ijk,ijk->ij", diff, diff).max()))
    return float(np.sqrt(best))


def mesh_diameter(vertices) -> float:
    """Exact diameter (max pairwise distance) of a point set, e.g. model vertices (mm).

    vertices: (N, 3), N >= 2, finite.  The farthest pair lies on the convex hull,
    so the search runs over hull vertices (scipy ``ConvexHull``); when the hull is
    degenerate (coplanar / collinear / too few points: ``QhullError``) it runs
    over all distinct points instead (O(N²) time, bounded memory).
    """
    V = check_points(vertices, 3, "vertices", min_count=2)
    try:
        candidates = V[ConvexHull(V).vertices]
    except (QhullError, ValueError):
        candidates = np.unique(V, axis=0)
    if candidates.shape[0] < 2:
        return 0.0
    return _max_pairwise_distance(candidates)


def model_bbox_corners(vertices) -> np.ndarray:
    """Corners (8, 3) of the axis-aligned 3D bounding box of ``vertices`` (N, 3) mm.

    Order (PVNet's ``get_model_corners``): corner ``i`` takes max x if bit 2 of ``i``
    is set, max y if bit 1, max z if bit 0, otherwise the min — i.e.
    (x0,y0,z0), (x0,y0,z1), (x0,y1,z0), (x0,y1,z1), (x1,y0,z0), (x1,y0,z1), (x1,y1,z0), (x1,y1,z1).
    """
    V = check_points(vertices, 3, "vertices", min_count=1)
    lo, hi = V.min(axis=0), V.max(axis=0)
    bits = (np.arange(8)[:, None] >> np.array([2, 1, 0])[None, :]) & 1  # (8, 3)
    return np.where(bits == 1, hi[None, :], lo[None, :])


def bbox_center(vertices) -> np.ndarray:
    """Centre (3,) mm of the axis-aligned 3D bounding box of ``vertices`` (N, 3)."""
    V = check_points(vertices, 3, "vertices", min_count=1)
    return 0.5 * (V.min(axis=0) + V.max(axis=0))


# --------------------------------------------------------------------------- models_info.json


def model_info_entry(vertices, symmetries_continuous=None, symmetries_discrete=None) -> dict:
    """A BOP ``models_info.json`` entry: exact diameter and the axis-aligned bbox (mm)."""
    V = check_points(vertices, 3, "vertices", min_count=2)
    lo, hi = V.min(axis=0), V.max(axis=0)
    info = {"diameter": mesh_diameter(V)}
    for i, a in enumerate("xyz"):
        info[f"min_{a}"] = float(lo[i])
        info[f"size_{a}"] = float(hi[i] - lo[i])
    if symmetries_continuous:
        info["symmetries_continuous"] = [
            {"axis": [float(v) for v in s["axis"]], "offset": [float(v) for v in s["offset"]]}
            for s in symmetries_continuous
        ]
    if symmetries_discrete:
        info["symmetries_discrete"] = [[float(v) for v in np.asarray(s).ravel()] for s in symmetries_discrete]
    return info


_INFO_FLOAT_FIELDS = ("diameter", "min_x", "min_y", "min_z", "size_x", "size_y", "size_z")


def _parse_model_info(entry, where: str) -> dict:
    if not isinstance(entry, dict):
        raise ValueError(f"{where}: expected an object, got {type(entry).__name__}")
    if "diameter" not in entry:
        raise ValueError(f"{where}: no 'diameter'")
    out = dict(entry)
    for key in _INFO_FLOAT_FIELDS:
        if key in out:
            try:
                out[key] = float(out[key])
            except (TypeError, ValueError):
                raise ValueError(f"{where}: '{key}' must be a number, got {out[key]!r}") from None
            if not np.isfinite(out[key]):
                raise ValueError(f"{where}: '{key}' must be finite, got {out[key]}")
    if not out["diameter"] > 0:
        raise ValueError(f"{where}: 'diameter' must be > 0, got {out['diameter']}")
    if "symmetries_discrete" in out:
        syms = []
        for i, s in enumerate(out["symmetries_discrete"]):
            try:
                arr = np.asarray(s, dtype=np.float64)
            except (TypeError, ValueError):
                raise ValueError(f"{where}: symmetries_discrete[{i}] is not numeric") from None
            if arr.size != 16:
                raise ValueError(f"{where}: symmetries_discrete[{i}] must have 16 numbers (4x4), got {arr.size}")
            arr = arr.reshape(4, 4)
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"{where}: symmetries_discrete[{i}] must be finite")
            syms.append(arr)
        out["symmetries_discrete"] = syms
    if "symmetries_continuous" in out:
        syms = []
        for i, s in enumerate(out["symmetries_continuous"]):
            if not isinstance(s, dict) or "axis" not in s or "offset" not in s:
                raise ValueError(f"{where}: symmetries_continuous[{i}] must be an object with 'axis' and 'offset'")
            sym = dict(s)
            for key in ("axis", "offset"):
                try:
                    arr = np.asarray(s[key], dtype=np.float64).reshape(-1)
                except (TypeError, ValueError):
                    raise ValueError(f"{where}: symmetries_continuous[{i}].{key} is not numeric") from None
                if arr.size != 3 or not np.all(np.isfinite(arr)):
                    raise ValueError(
                        f"{where}: symmetries_continuous[{i}].{key} must be 3 finite numbers, got {s[key]!r}"
                    )
                sym[key] = arr
            if not np.linalg.norm(sym["axis"]) > 0:
                raise ValueError(f"{where}: symmetries_continuous[{i}].axis must be non-zero")
            syms.append(sym)
        out["symmetries_continuous"] = syms
    return out


def load_models_info(path) -> dict[int, dict]:
    """Read BOP ``models_info.json``: {obj_id (int): info}.

    Each info keeps the JSON fields; ``diameter``, ``min_x`` … ``size_z`` become floats
    (mm); ``symmetries_discrete`` becomes a list of (4, 4) float64 transforms
    (translation in mm); ``symmetries_continuous`` a list of
    ``{"axis": (3,), "offset": (3,) mm}`` arrays.
    Raises FileNotFoundError (missing file) or ValueError naming the file and
    the object id (invalid JSON, non-integer key, no diameter, bad symmetry).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(2, "models_info file not found", str(path))
    try:
        raw = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(raw, dict):
        raise ValueError(f"{path}: expected a JSON object keyed by object id, got {type(raw).__name__}")
    info: dict[int, dict] = {}
    for key, entry in raw.items():
        try:
            obj_id = int(key)
        except ValueError:
            raise ValueError(f"{path}: object id {key!r} is not an integer") from None
        info[obj_id] = _parse_model_info(entry, f"{path}: object {obj_id}")
    return info
