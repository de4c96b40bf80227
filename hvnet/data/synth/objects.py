"""The objects of the HVNet paper (Information 2022) and the L–V paper (Sensors 2021) as meshes with
keypoints, plus any mesh file (PLY, OBJ, STL, glTF / GLB: :func:`~hvnet.data.io.mesh.load_mesh`)
with FPS keypoints.

* **Docking ring** (the HVNet paper: Zhang, Xiao, Li, "Satellite Pose Estimation via Only a
  Single Spatial Circle", Information 2022): 469 mm outer
  diameter.  Cross-section: an L-shaped ring — a 10 mm thick base flange
  30 mm wide (radii 204.5 … 234.5 mm) and an 8 mm wall rising to 40 mm — the
  usual Marman-ring shape of a launch-adapter interface.  Model frame: ring
  plane ``z = 0`` (the flange's bottom face), ring axis ``+z``, so the 8 sparse
  keypoints (``hvnet.keypoints.DOCKING_RING_ANGLES`` on the 469 mm circle) lie
  exactly on the outer bottom edge, centre last.  ``"docking_ring"`` carries a
  latch tab at 0° (model +x) so roll is visible in the image (§4.1: an ideal
  circle leaves roll unobservable): a 60 mm inward extension of the flange,
  80 mm wide and as thick as the flange (10 mm), so it shows as a bump of the
  ring's inner contour from both faces.  (A lug on the wall's outer face, above
  the flange, would be hidden by the flange from every approach-side view, so no
  ring model could read roll from it: docs/RESULTS.md §0b.)
  ``"docking_ring_ideal"`` is the bare ring, declared continuously symmetric
  about ``z`` in its models_info.
* **Shore power plug** (the L–V paper: Cao, Peng, Liu, "State Estimation of Axisymmetric Target
  Based on Beacon Linear Features and View Relation", Sensors 2021): a near-cylinder
  176 mm high, 86 mm diameter (4 mm chamfers at both ends), axis along model
  ``+y`` (the paper's target lies with its axis along the camera's ``Y_C``), a
  yellow rectangular beacon 12 mm wide and 120 mm long along the side at
  model ``−z`` (facing the camera at identity rotation), standing 1.5 mm proud
  of the surface (its outer face at radius :data:`PLUG_BEACON_RADIUS_MM`).
  Keypoints: the 4 beacon corners, 4 FPS surface points, the bbox centre (last).

Every builder returns a :class:`PoseObject`: mesh (mm, per-vertex colours),
keypoints_3d (K, 3) mm with the centre last, and its BOP ``models_info`` entry.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hvnet.data.io.mesh import MESH_SUFFIXES, Mesh, bbox_center, load_mesh, model_info_entry
from hvnet.geometry.rotations import rot_x
from hvnet.keypoints import DOCKING_RING_ANGLES, DOCKING_RING_DIAMETER_MM, circle_keypoints, farthest_point_sampling

__all__ = [
    "PoseObject",
    "BUILTIN_OBJECTS",
    "builtin_object",
    "load_object",
    "revolve_profile",
    "box_mesh",
    "merge_meshes",
    "docking_ring",
    "shore_plug",
    "model_info_entry",
    "PLUG_HEIGHT_MM",
    "PLUG_DIAMETER_MM",
    "PLUG_BEACON_RADIUS_MM",
    "BEACON_YELLOW",
    "shore_plug_beacon_corners",
]

PLUG_HEIGHT_MM = 176.0
PLUG_DIAMETER_MM = 86.0
PLUG_BEACON_WIDTH_MM = 12.0
PLUG_BEACON_LENGTH_MM = 120.0
PLUG_BEACON_PROUD_MM = 1.5
#: Distance of the beacon's outer face from the plug axis (the paper's r).
PLUG_BEACON_RADIUS_MM = PLUG_DIAMETER_MM / 2 + PLUG_BEACON_PROUD_MM
BEACON_YELLOW = (250, 205, 20)


@dataclass
class PoseObject:
    """An object to render and train on.

    name: identifier; mesh: :class:`Mesh` (mm, model frame, with faces);
    keypoints_3d: (K, 3) mm, centre last; info: BOP models_info entry (diameter,
    bbox, symmetries).
    """

    name: str
    mesh: Mesh
    keypoints_3d: np.ndarray
    info: dict = field(default_factory=dict)


def revolve_profile(profile_rz, segments: int = 128, color=(180, 180, 180)) -> Mesh:
    """Surface of revolution about model ``z`` of a closed polygon in the (r, z) half-plane.

    profile_rz: (P, 2) mm, the cross-section outline (r ≥ 0), in order; the
    polygon is closed (last → first).  Edges on the axis (r = 0 at both ends)
    are skipped, so a profile touching the axis gives a closed solid.
    Returns a mesh with ``segments`` × edges quads as triangles and one flat colour.
    Vertices are duplicated per edge so the shading normals stay crisp.
    """
    prof = np.asarray(profile_rz, dtype=np.float64)
    if prof.ndim != 2 or prof.shape[1] != 2 or prof.shape[0] < 3 or np.any(prof[:, 0] < 0):
        raise ValueError(f"profile_rz: expected (P >= 3, 2) with r >= 0, got {prof.shape}")
    if segments < 3:
        raise ValueError(f"segments: need at least 3, got {segments}")
    phi = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    c, s = np.cos(phi), np.sin(phi)
    verts, faces = [], []
    base = 0
    for a, b in zip(prof, np.roll(prof, -1, axis=0), strict=True):
        if a[0] == 0 and b[0] == 0:
            continue
        ring_a = np.stack([a[0] * c, a[0] * s, np.full(segments, a[1])], axis=1)
        ring_b = np.stack([b[0] * c, b[0] * s, np.full(segments, b[1])], axis=1)
        verts += [ring_a, ring_b]
        i = np.arange(segments)
        j = (i + 1) % segments
        ia, ib = base + i, base + segments + i
        ja, jb = base + j, base + segments + j
        # An end on the axis (r = 0) collapses its ring to a point: keep the non-degenerate triangle.
        if a[0] > 0:
            faces.append(np.stack([ia, ja, jb], 1))
        if b[0] > 0:
            faces.append(np.stack([ia, jb, ib], 1))
        base += 2 * segments
    V = np.concatenate(verts)
    F = np.concatenate(faces)
    return Mesh(vertices=V, faces=F, colors=np.tile(np.asarray(color, np.uint8), (len(V), 1)))


def box_mesh(center, size, R=None, color=(128, 128, 128)) -> Mesh:
    """A box (12 triangles, 24 vertices so each face shades flat).

    center: (3,) mm; size: (3,) edge lengths mm along the box axes; R: (3, 3)
    box-to-model rotation (identity by default).
    """
    size = np.asarray(size, dtype=np.float64) / 2
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64) * size
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    V, F = [], []
    for q in quads:
        b = len(V)
        V += [corners[i] for i in q]
        F += [(b, b + 1, b + 2), (b, b + 2, b + 3)]
    V = np.asarray(V)
    if R is not None:
        V = V @ np.asarray(R, dtype=np.float64).T
    V = V + np.asarray(center, dtype=np.float64)
    return Mesh(vertices=V, faces=np.asarray(F), colors=np.tile(np.asarray(color, np.uint8), (len(V), 1)))


def merge_meshes(meshes) -> Mesh:
    """Concatenate meshes (vertices, faces re-indexed, colours kept; all must have colours or none)."""
    meshes = list(meshes)
    if not meshes:
        raise ValueError("meshes: need at least one mesh")
    offsets = np.cumsum([0] + [m.num_vertices for m in meshes[:-1]])
    V = np.concatenate([m.vertices for m in meshes])
    F = np.concatenate([m.faces + o for m, o in zip(meshes, offsets, strict=True)])
    colored = [m.colors is not None for m in meshes]
    if any(colored) and not all(colored):
        raise ValueError("meshes: either all meshes have vertex colours or none")
    C = np.concatenate([m.colors for m in meshes]) if all(colored) else None
    return Mesh(vertices=V, faces=F, colors=C)


#: The docking ring's roll feature (module docstring): inward depth, width, thickness (mm).
LATCH_TAB_MM = (60.0, 80.0, 10.0)


def docking_ring(feature: bool = True, segments: int = 192) -> PoseObject:
    """The HVNet paper's (Information 2022) docking ring (module docstring); ``feature=False`` is the ideal ring."""
    r_out = DOCKING_RING_DIAMETER_MM / 2
    profile = [  # (r, z) mm, L-shaped cross-section, counter-clockwise
        (r_out - 30.0, 0.0),
        (r_out, 0.0),
        (r_out, 10.0),
        (r_out - 22.0, 10.0),
        (r_out - 22.0, 40.0),
        (r_out - 30.0, 40.0),
    ]
    ring = revolve_profile(profile, segments=segments, color=(190, 192, 198))
    parts = [ring]
    if feature:
        # The latch tab at 0° (model +x): the flange's inner edge (r 204.5) extended inwards by
        # LATCH_TAB_MM[0], LATCH_TAB_MM[1] wide, flush with both faces of the flange; it reaches 6 mm
        # into the flange so that no gap is left where the 192-gon's inner face curves away.
        r_in = r_out - 30.0
        depth, width, thick = LATCH_TAB_MM
        parts.append(
            box_mesh(
                center=(r_in - depth / 2 + 3.0, 0.0, thick / 2), size=(depth + 6.0, width, thick), color=(190, 192, 198)
            )
        )
    mesh = merge_meshes(parts)
    kp = circle_keypoints(r_out, DOCKING_RING_ANGLES)
    sym = None if feature else [{"axis": [0.0, 0.0, 1.0], "offset": [0.0, 0.0, 0.0]}]
    name = "docking_ring" if feature else "docking_ring_ideal"
    return PoseObject(name=name, mesh=mesh, keypoints_3d=kp, info=model_info_entry(mesh.vertices, sym))


def shore_plug_beacon_corners() -> np.ndarray:
    """The beacon's outer-face corners (4, 3) mm, model frame (axis +y, beacon at −z):
    order (−x, −y), (+x, −y), (+x, +y), (−x, +y)."""
    w, L, z = PLUG_BEACON_WIDTH_MM / 2, PLUG_BEACON_LENGTH_MM / 2, -PLUG_BEACON_RADIUS_MM
    return np.array([[-w, -L, z], [w, -L, z], [w, L, z], [-w, L, z]], dtype=np.float64)


def shore_plug(segments: int = 96) -> PoseObject:
    """The L–V paper's (Sensors 2021) shore power plug with its yellow beacon (module docstring)."""
    r, h, ch = PLUG_DIAMETER_MM / 2, PLUG_HEIGHT_MM, 4.0
    profile = [(0.0, 0.0), (r - ch, 0.0), (r, ch), (r, h - ch), (r - ch, h), (0.0, h)]
    body = revolve_profile(profile, segments=segments, color=(45, 47, 52))
    # Revolved about z with z in [0, h]: centre it and turn the axis onto +y (Rx(−90°): z → y).
    R_axis = rot_x(-90.0)
    body = Mesh(vertices=(body.vertices - [0.0, 0.0, h / 2]) @ R_axis.T, faces=body.faces, colors=body.colors)
    depth = PLUG_BEACON_PROUD_MM + 1.0  # 1 mm sunk into the body so no gap shows at its edges
    beacon = box_mesh(
        center=(0.0, 0.0, -(PLUG_BEACON_RADIUS_MM - depth / 2)),
        size=(PLUG_BEACON_WIDTH_MM, PLUG_BEACON_LENGTH_MM, depth),
        color=BEACON_YELLOW,
    )
    mesh = merge_meshes([body, beacon])
    fps = farthest_point_sampling(body.vertices, 4, init="center")
    kp = np.vstack([shore_plug_beacon_corners(), fps, bbox_center(mesh.vertices)[None]])
    return PoseObject(name="shore_plug", mesh=mesh, keypoints_3d=kp, info=model_info_entry(mesh.vertices))


BUILTIN_OBJECTS = {
    "docking_ring": lambda: docking_ring(feature=True),
    "docking_ring_ideal": lambda: docking_ring(feature=False),
    "shore_plug": shore_plug,
}


def builtin_object(name: str) -> PoseObject:
    """One of :data:`BUILTIN_OBJECTS` by name."""
    if name not in BUILTIN_OBJECTS:
        raise ValueError(
            f"object: unknown built-in {name!r}; choose one of {sorted(BUILTIN_OBJECTS)} or a mesh file "
            f"({', '.join(MESH_SUFFIXES)})"
        )
    return BUILTIN_OBJECTS[name]()


def load_object(name_or_path, num_fps: int = 8, scale: float = 1.0, units: str = "mm") -> PoseObject:
    """A built-in object by name, or any mesh file (:data:`~hvnet.data.io.mesh.MESH_SUFFIXES`)
    with PVNet keypoints (``num_fps`` FPS surface points + bbox centre, last).

    units: the file's length unit (mm, cm, m, inch); scale: a further factor (both only for a
    file: the built-in objects are built in mm).  Name: the file's stem.
    """
    from hvnet.keypoints import fps_keypoints

    key = str(name_or_path)
    if key in BUILTIN_OBJECTS:
        return builtin_object(key)
    path = Path(key)
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise ValueError(
            f"object: expected a built-in name ({sorted(BUILTIN_OBJECTS)}) or a mesh file "
            f"({', '.join(MESH_SUFFIXES)}), got {key!r}"
        )
    mesh = load_mesh(path, require_faces=True, scale=scale, units=units)
    return PoseObject(
        name=path.stem,
        mesh=mesh,
        keypoints_3d=fps_keypoints(mesh.vertices, num_fps),
        info=model_info_entry(mesh.vertices),
    )
