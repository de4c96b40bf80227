"""Object meshes and BOP ``models_info.json``: read, write, measure.

Conventions: docs/ARCHITECTURE.md §1 (3D units mm, model frame).  BOP / LINEMOD models are
stored in mm; a model stored in another unit is read with ``load_mesh(path, units="m")``
(:data:`UNITS_MM`).  :func:`load_mesh` is the one mesh reader: PLY through plyfile, OBJ,
STL and glTF / GLB through ``trimesh`` (imported only when such a file is read).

numpy + plyfile + scipy (no torch); trimesh lazily.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import plyfile
from scipy.spatial import ConvexHull, QhullError

from hvnet.common.checks import as_float_array, check_finite, check_points, check_shape
from hvnet.common.io import atomic_write

__all__ = [
    "Mesh",
    "MESH_SUFFIXES",
    "UNITS_MM",
    "units_factor",
    "load_mesh",
    "save_mesh",
    "mesh_diameter",
    "load_models_info",
    "model_bbox_corners",
    "bbox_center",
    "model_info_entry",
]

_TRIANGLE_LISTS = {"face": {"vertex_indices": 3, "vertex_index": 3}}

#: Length units of a mesh file → millimetres per unit.
UNITS_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0, "inch": 25.4}
#: The file suffixes :func:`load_mesh` reads (lower case).
MESH_SUFFIXES = (".ply", ".obj", ".stl", ".glb", ".gltf")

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


def units_factor(units) -> float:
    """Millimetres per unit of ``units`` (a :data:`UNITS_MM` name); ValueError listing the choices."""
    if not isinstance(units, str) or units not in UNITS_MM:
        raise ValueError(
            f"units: unknown unit {units!r}; choose one of {', '.join(UNITS_MM)} (the mesh file's length unit)"
        )
    return UNITS_MM[units]


def load_mesh(path, require_faces: bool = False, scale: float = 1.0, units: str = "mm") -> Mesh:
    """Read a mesh file into a :class:`Mesh` in mm: PLY, OBJ, STL, glTF / GLB (by the suffix).

    path: the file (:data:`MESH_SUFFIXES`).  require_faces: raise if the file has no faces.
    units: the file's length unit (:data:`UNITS_MM`: mm, cm, m, inch; BOP / LINEMOD models
      are mm; glTF files are metres by their specification, so give ``units="m"`` for them).
    scale: a further factor on the vertices (1.0: the unit alone; the vertices are
      multiplied by ``UNITS_MM[units] * scale``).
    PLY (binary or ascii; plyfile): vertices from ``x, y, z``; colours from
    ``red, green, blue`` (uchar, or float 0..1 scaled to 0..255); normals from
    ``nx, ny, nz``; without colours, BOP's per-vertex ``texture_u, texture_v`` with ``comment
    TextureFile`` sample that image; faces from ``vertex_indices`` (or ``vertex_index``), polygons
    with more than 3 vertices triangulated as a fan.
    OBJ / STL / glTF / GLB (trimesh, imported here only): :func:`_read_trimesh` — every
    triangle geometry of a scene merged with its node transform applied, colours from
    vertex colours, a sampled texture or the material's base colour.
    Raises FileNotFoundError (missing file), ValueError naming the file (an unsupported
    suffix, with the supported ones; not a readable mesh; bad indices; no faces with
    ``require_faces``) or naming ``units`` / ``scale``.
    """
    path = Path(path)
    scale = float(scale)
    if not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"scale: must be a finite number > 0, got {scale}")
    factor = units_factor(units) * scale
    if not path.is_file():
        raise FileNotFoundError(2, "mesh file not found", str(path))
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise ValueError(f"{path}: unsupported mesh file suffix {path.suffix!r}; supported: {', '.join(MESH_SUFFIXES)}")
    if suffix == ".ply":
        vertices, faces, colors, normals = _read_ply(path)
    else:
        vertices, faces, colors = _read_trimesh(path)
        normals = None
    if require_faces and (faces is None or faces.shape[0] == 0):
        raise ValueError(f"{path}: no faces (require_faces=True)")
    try:
        return Mesh(vertices=vertices * factor, faces=faces, colors=colors, normals=normals)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None


def _read_ply(path: Path):
    """(vertices in the file's unit, faces, colours, normals) of a PLY file (:func:`load_mesh`)."""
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
    vertices = np.stack([data["x"], data["y"], data["z"]], axis=1).astype(np.float64)
    colors = None
    if {"red", "green", "blue"} <= names:
        colors = np.stack([_colour_channel(data[c]) for c in ("red", "green", "blue")], axis=1)
    elif {"texture_u", "texture_v"} <= names:  # BOP's textured models (e.g. YCB-V): a texture per vertex
        colors = _ply_texture_colours(path, ply.comments, data["texture_u"], data["texture_v"])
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
    return vertices, faces, colors, normals


def _ply_texture_colours(path: Path, comments, u, v) -> np.ndarray | None:
    """Per-vertex RGB of a PLY whose vertices carry ``texture_u, texture_v`` and whose header names the
    image (``comment TextureFile NAME``, beside the PLY): the nearest texel at each vertex's UV (v up, as
    in OBJ / glTF: row ``(1 − v) · (H − 1)``).  None without a ``TextureFile`` comment; a named image that
    is missing or unreadable is a ValueError naming both files."""
    import cv2

    name = next((c.split(None, 1)[1].strip() for c in comments if c.lower().startswith("texturefile ")), None)
    if not name:
        return None
    tex_path = path.parent / name
    img = cv2.imread(str(tex_path), cv2.IMREAD_COLOR) if tex_path.is_file() else None
    if img is None:
        raise ValueError(f"{path}: its texture {tex_path} (comment TextureFile) is missing or not a readable image")
    h, w = img.shape[:2]
    uu = np.clip(np.asarray(u, np.float64), 0.0, 1.0)
    vv = np.clip(np.asarray(v, np.float64), 0.0, 1.0)
    cols = np.rint(uu * (w - 1)).astype(np.int64)
    rows = np.rint((1.0 - vv) * (h - 1)).astype(np.int64)
    return img[rows, cols, ::-1].astype(np.uint8)  # BGR → RGB


#: A textured face is split (midpoints, 4 faces) while one of its UV edges spans more than this
#: many texels, so that the per-vertex colours can carry the texture at about this spacing ...
TEXEL_SPACING = 2.0
#: ... for at most this many rounds ...
MAX_TEXTURE_SUBDIVISIONS = 4
#: ... and while a geometry keeps at most this many faces (the renderer's cost grows with them).
MAX_TEXTURED_FACES = 200_000
#: The colour of an uncoloured geometry merged with coloured ones (RGB).
DEFAULT_GREY = (180, 180, 180)


def _read_trimesh(path: Path):
    """(vertices in the file's unit, faces, colours or None) of an OBJ / STL / glTF / GLB file.

    trimesh reads the file without processing (no vertex merging or reordering: the file's
    vertices as they are).  A scene's triangle geometries are merged (in the order of their
    node names, numbers by value), each placed by its node transform (a mirroring transform
    keeps the faces' outward winding); points and lines are ignored.  Colours, per geometry:
    vertex colours; face colours (vertices split per face); a texture (UV + image) sampled
    onto the vertices by :func:`_texture_colours` after :func:`_subdivide_for_texture`; else
    the material's base colour (glTF ``baseColorFactor``, OBJ ``Kd``); none of these:
    uncoloured (:data:`DEFAULT_GREY` when merged with coloured geometries).

    What a texture loses on the way to per-vertex colours (the renderer shades per vertex and
    interpolates between vertices): detail finer than the vertex spacing after the bounded
    subdivision (faces still wider than :data:`TEXEL_SPACING` texels when the rounds or the
    face budget run out keep a blurred texture), sharp texel edges (blended across a face),
    the texture's alpha, filtering / mipmaps, and every other map (normal, metallic-roughness,
    emissive, occlusion).
    """
    try:
        import trimesh
    except ImportError:
        raise ValueError(
            f"{path}: reading {path.suffix} meshes needs the trimesh package (pip install trimesh); "
            "PLY files are read without it"
        ) from None
    try:
        loaded = trimesh.load(str(path), process=False)
    except Exception as exc:  # trimesh's loaders raise many types for malformed files
        raise ValueError(
            f"{path}: not a readable {path.suffix} mesh ({type(exc).__name__}: {exc}); "
            f"supported: {', '.join(MESH_SUFFIXES)}"
        ) from exc
    if isinstance(loaded, trimesh.Scene):
        parts = []
        for node in sorted(loaded.graph.nodes_geometry, key=_natural_key):
            T, name = loaded.graph[node]
            geom = loaded.geometry.get(name)
            if isinstance(geom, trimesh.Trimesh):
                parts.append((geom, np.asarray(T, dtype=np.float64)))
    else:
        parts = [(loaded, np.eye(4))] if isinstance(loaded, trimesh.Trimesh) else []
    parts = [(g, T) for g, T in parts if len(g.vertices)]
    if not parts:
        raise ValueError(f"{path}: no triangle mesh in the file (points or lines only, or empty)")
    pieces = [_trimesh_part(g, T) for g, T in parts]
    coloured = any(c is not None for _, _, c in pieces)
    verts, faces, colours, offset = [], [], [], 0
    for V, F, C in pieces:
        verts.append(V)
        faces.append(F + offset)
        offset += len(V)
        if coloured:
            colours.append(np.tile(np.asarray(DEFAULT_GREY, np.uint8), (len(V), 1)) if C is None else C)
    return np.concatenate(verts), np.concatenate(faces), np.concatenate(colours) if coloured else None


def _natural_key(name) -> list:
    """Sort key of a scene node's name, numbers by value (``"node2"`` before ``"node10"``)."""
    return [(0, int(p), "") if p.isdigit() else (1, 0, p) for p in re.split(r"(\d+)", str(name)) if p]


def _trimesh_part(geom, T: np.ndarray):
    """One trimesh geometry → (vertices placed by ``T``, faces, colours or None)."""
    V = np.asarray(geom.vertices, dtype=np.float64)
    F = np.asarray(geom.faces, dtype=np.int64).reshape(-1, 3)
    C = None
    visual = getattr(geom, "visual", None)
    kind = getattr(visual, "kind", None)
    if kind == "vertex":
        C = np.asarray(visual.vertex_colors)[:, :3].astype(np.uint8)
    elif kind == "face":
        fc = np.asarray(visual.face_colors)[:, :3].astype(np.uint8)
        V, F = V[F].reshape(-1, 3), np.arange(3 * len(F), dtype=np.int64).reshape(-1, 3)
        C = np.repeat(fc, 3, axis=0)
    elif kind == "texture" or hasattr(visual, "material"):
        V, F, C = _material_colours(V, F, visual)
    V = V @ T[:3, :3].T + T[:3, 3]
    if np.linalg.det(T[:3, :3]) < 0:
        F = F[:, ::-1]
    return V, F, C


def _material_colours(V, F, visual):
    """(vertices, faces, colours or None) of a geometry with a material: its texture sampled
    (faces split first where the texture is finer than the vertices), else its base colour."""
    material = getattr(visual, "material", None)
    image = getattr(material, "baseColorTexture", None)
    if image is None:
        image = getattr(material, "image", None)
    factor = getattr(material, "baseColorFactor", None)  # glTF (PBR); None on OBJ materials
    uv = getattr(visual, "uv", None)
    if image is not None and uv is not None and len(uv) == len(V):
        texture = np.asarray(image.convert("RGB"), dtype=np.uint8)
        V, F, uv = _subdivide_for_texture(V, F, np.asarray(uv, dtype=np.float64), texture.shape[:2])
        C = _texture_colours(uv, texture)
        if factor is not None:  # glTF: colour = texture × baseColorFactor
            C = np.clip(np.round(C * (np.asarray(factor, np.float64)[:3] / 255.0)), 0, 255).astype(np.uint8)
        return V, F, C
    if factor is None:
        factor = getattr(material, "diffuse", None)  # OBJ: Kd
    if factor is not None:
        return V, F, np.tile(np.asarray(factor)[:3].astype(np.uint8), (len(V), 1))
    return V, F, None


def _texture_colours(uv: np.ndarray, texture: np.ndarray) -> np.ndarray:
    """(N, 3) uint8: the texel under each UV (nearest texel, the texture repeated outside
    [0, 1]; trimesh's UV convention: ``v`` up, so row ``floor((1 − v)·H)``)."""
    h, w = texture.shape[:2]
    col = np.floor(uv[:, 0] * w).astype(np.int64) % w
    row = np.floor((1.0 - uv[:, 1]) * h).astype(np.int64) % h
    return texture[row, col]


def _subdivide_for_texture(V, F, uv, shape):
    """Split the faces a UV edge of which spans more than :data:`TEXEL_SPACING` texels
    (bounded by :data:`MAX_TEXTURE_SUBDIVISIONS` rounds and :data:`MAX_TEXTURED_FACES`)."""
    from trimesh.remesh import subdivide

    scale = np.array([shape[1], shape[0]], dtype=np.float64)
    for _ in range(MAX_TEXTURE_SUBDIVISIONS):
        t = uv[F] * scale  # (F, 3, 2) texel coordinates
        span = np.abs(t - np.roll(t, 1, axis=1)).max(axis=(1, 2))
        coarse = np.flatnonzero(span > TEXEL_SPACING)
        if not len(coarse) or len(F) + 3 * len(coarse) > MAX_TEXTURED_FACES:
            break
        V, F, attrs = subdivide(V, F, face_index=coarse, vertex_attributes={"uv": uv})
        uv = np.asarray(attrs["uv"], dtype=np.float64)
        F = np.asarray(F, dtype=np.int64)
    return V, F, uv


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
