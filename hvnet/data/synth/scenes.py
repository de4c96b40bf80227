"""Scene synthesis: render posed objects into complete BOP datasets (`hvnet synth`).

One call of :func:`synthesize` (what `hvnet synth` runs, through
:func:`hvnet.apps.synth.run_synth`; its typed configuration:
:class:`~hvnet.data.synth.config.SynthConfig`) writes a BOP dataset
root: ``models/`` + ``models_info.json``, ``keypoints_3d.json``,
``camera.json`` and ``{split}/{scene_id:06d}/`` with ``rgb/``, ``depth/``,
``mask/``, ``mask_visib/``, ``scene_gt.json``, ``scene_camera.json`` and
``scene_gt_info.json`` (bbox and ``visib_fract`` as bop_toolkit computes them,
the silhouette beyond the image border included), plus ``preview.png`` (the
first images with masks, keypoints and projected 3D boxes drawn).

Per image: object poses from a view sphere (azimuth, elevation about the
object's view axis, distance, in-plane rotation, image-position jitter), a
list of poses, or the HVNet paper's (Information 2022) **sequence** (the camera
moving along its own Z toward the object, 10 mm a step, 40 positions, no
rotation); a background (procedural or from a folder); a lighting preset (the
L–V paper's (Sensors 2021) weak / normal / strong light, the HVNet paper's
halogen lamp with glare on reflective foil);
distractor primitives and occluders; sensor noise, blur and depth noise.

Deterministic: image ``i`` draws everything from ``Generator([seed, i])``, so
the output does not depend on the number of worker processes.  Workers are
separate processes (spawned, so no GL context crosses a fork); each writes its
own image files and returns its JSON entries to the parent.
"""

from __future__ import annotations

import json
import math
import multiprocessing as mp
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm.auto import tqdm

from hvnet.common.checks import check_rotation
from hvnet.data.io.bop import gt_entries_for_image, write_image_files, write_json_atomic, write_scene_json
from hvnet.data.io.bop_writer import depth_scale_for
from hvnet.data.io.mesh import MESH_SUFFIXES, UNITS_MM, Mesh, load_mesh, model_bbox_corners
from hvnet.data.render import Light, render_scene, silhouette_stats
from hvnet.data.synth.backgrounds import (
    FolderBackgrounds,
    add_blur,
    add_depth_noise,
    add_glare,
    add_sensor_noise,
    apply_exposure,
    procedural_background,
)
from hvnet.data.synth.config import (
    LIGHTING_PRESETS,
    BackgroundConfig,
    DistractorConfig,
    NoiseConfig,
    PoseConfig,
    SynthConfig,
)
from hvnet.data.synth.objects import BUILTIN_OBJECTS, PoseObject, box_mesh, load_object, revolve_profile
from hvnet.data.synth.output import OutputPlan, discard_scene, finish_output, locked_output, open_scene, plan_output
from hvnet.geometry import euler_to_matrix, orthonormalize, project, quaternion_to_matrix, rot_z
from hvnet.geometry.camera_model import Camera

__all__ = [
    "LIGHTING_PRESETS",
    "SynthConfig",
    "look_at_pose",
    "sample_view_pose",
    "sample_euler_pose",
    "sample_uniform_pose",
    "uniform_rotation",
    "read_pose_file",
    "jitter_poses",
    "sequence_poses",
    "distractor_mesh",
    "SynthJob",
    "render_synthetic_image",
    "synthesize",
    "check_object_size",
    "draw_overlay",
]


def look_at_pose(camera_pos_m, target_m, up_m) -> tuple[np.ndarray, np.ndarray]:
    """``R_m2c, t_m2c`` of a camera at ``camera_pos_m`` (model frame, mm) looking at
    ``target_m`` with model direction ``up_m`` pointing up in the image (−y)."""
    C, T, up = (np.asarray(v, np.float64) for v in (camera_pos_m, target_m, up_m))
    z = T - C
    dist = np.linalg.norm(z)
    if dist <= 0:
        raise ValueError("camera_pos_m: must differ from target_m")
    z /= dist
    y = -(up - np.dot(up, z) * z)  # image y points down: −up, made orthogonal to the view ray
    if np.linalg.norm(y) < 1e-9:  # looking along up: any perpendicular works
        alt = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        y = alt - np.dot(alt, z) * z
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    R = np.stack([x, y, z])
    return R, -R @ C


def sample_view_pose(
    rng,
    K,
    width,
    height,
    center_m,
    view_axis,
    distance_mm,
    azimuth_deg=(0, 360),
    elevation_deg=(10, 89),
    inplane_deg=(-180, 180),
    center_jitter=0.25,
):
    """A random pose on a view sphere around ``center_m`` (the object's bbox centre).

    Elevation is measured from the plane perpendicular to ``view_axis`` (90° = the
    camera on the axis, looking back along it); azimuth about it.  After the look-at,
    an in-plane rotation about the optical axis and a shift of the object's image
    position by up to ``center_jitter`` × half the image size.
    Returns ``R_m2c``, ``t_m2c`` (mm).
    """
    a = np.asarray(view_axis, np.float64)
    a = a / np.linalg.norm(a)
    helper = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(a, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a, e1)
    az = np.deg2rad(rng.uniform(*azimuth_deg))
    el = np.deg2rad(rng.uniform(*elevation_deg))
    d = rng.uniform(*distance_mm)
    direction = np.cos(el) * (np.cos(az) * e1 + np.sin(az) * e2) + np.sin(el) * a
    C = np.asarray(center_m, np.float64) + d * direction
    # "Up" in the image: the axis component orthogonal to the view ray, or e1 near the pole.
    up = a if abs(np.sin(el)) < 0.99 else e1
    R, t = look_at_pose(C, center_m, up)
    Rz = rot_z(rng.uniform(*inplane_deg))
    R, t = Rz @ R, Rz @ t
    # Move the object in the image: shift the camera-frame translation laterally at its depth.
    z = float((R @ center_m + t)[2])
    du = rng.uniform(-1, 1) * center_jitter * width / 2
    dv = rng.uniform(-1, 1) * center_jitter * height / 2
    t = t + np.array([du * z / K[0, 0], dv * z / K[1, 1], 0.0])
    return R, t


def sample_euler_pose(
    rng,
    K,
    width,
    height,
    center_m,
    distance_mm,
    pitch_deg=(-30, 30),
    yaw_deg=(-30, 30),
    roll_deg=(-180, 180),
    center_jitter=0.25,
):
    """A random pose from the HVNet paper's (Information 2022) Euler angles: ``R = Rz(roll) · Ry(yaw) · Rx(pitch)``.

    The model frame seen at identity is the built-in objects' face-on view (the docking
    ring's docking face towards the camera), so bounded angles describe an *approach
    corridor*: a chaser roughly aligned with the target, as on the HVNet paper's platform, where
    roll stays within a known band instead of covering the full circle.  The object's
    bbox centre is placed on the optical axis at a uniform distance, then shifted in the
    image by up to ``center_jitter`` × half the image size.  Returns ``R_m2c``, ``t_m2c`` (mm).
    """
    angles = [rng.uniform(*pitch_deg), rng.uniform(*yaw_deg), rng.uniform(*roll_deg)]
    R = euler_to_matrix(angles)
    d = rng.uniform(*distance_mm)
    t = np.array([0.0, 0.0, d]) - R @ np.asarray(center_m, np.float64)
    du = rng.uniform(-1, 1) * center_jitter * width / 2
    dv = rng.uniform(-1, 1) * center_jitter * height / 2
    t = t + np.array([du * d / K[0, 0], dv * d / K[1, 1], 0.0])
    return R, t


def uniform_rotation(rng) -> np.ndarray:
    """(3, 3) a rotation drawn uniformly over SO(3) (the Haar measure): Shoemake's uniform unit
    quaternion from three uniform numbers (Shoemake, "Uniform random rotations", Graphics Gems III)."""
    u1, u2, u3 = rng.uniform(size=3)
    a, b = math.sqrt(1.0 - u1), math.sqrt(u1)
    w, z = b * math.cos(2 * math.pi * u3), b * math.sin(2 * math.pi * u3)
    q = np.array([w, a * math.sin(2 * math.pi * u2), a * math.cos(2 * math.pi * u2), z])
    return quaternion_to_matrix(q if q[0] >= 0 else -q)


def sample_uniform_pose(rng, K, width, height, center_m, distance_mm, center_jitter=0.25):
    """A pose from the full view sphere (a tumbling target): ``R_m2c`` uniform over SO(3)
    (:func:`uniform_rotation`), the object's bbox centre on the optical axis at a uniform distance
    in ``distance_mm``, then shifted in the image by up to ``center_jitter`` × half the image size.
    Returns ``R_m2c``, ``t_m2c`` (mm)."""
    R = uniform_rotation(rng)
    d = rng.uniform(*distance_mm)
    t = np.array([0.0, 0.0, d]) - R @ np.asarray(center_m, np.float64)
    du = rng.uniform(-1, 1) * center_jitter * width / 2
    dv = rng.uniform(-1, 1) * center_jitter * height / 2
    return R, t + np.array([du * d / K[0, 0], dv * d / K[1, 1], 0.0])


def read_pose_file(path) -> list[tuple[np.ndarray, np.ndarray]]:
    """The ``[(R_m2c (3, 3), t_m2c (3,) mm)]`` of a ``poses.file``, in order (one image each).

    ``.json``: a list of ``{"R_m2c": 9 numbers, "t_m2c": 3 numbers}``, or a BOP ``scene_gt.json``
    (``{im_id: [{"cam_R_m2c", "cam_t_m2c", ...}, ...]}``: the first instance of each image, by image
    id).  ``.npz``: arrays ``R`` (N, 3, 3) and ``t`` (N, 3) mm.  ``ValueError`` naming the file and
    the entry for anything else (a file with no poses included)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(2, "poses.file: file not found", str(path))
    where = f"poses.file: {path}"
    if path.suffix.lower() == ".npz":
        with np.load(path) as z:
            if "R" not in z or "t" not in z:
                raise ValueError(f"{where}: expected arrays R (N, 3, 3) and t (N, 3) mm, got {sorted(z.files)}")
            Rs, ts = np.asarray(z["R"], np.float64), np.asarray(z["t"], np.float64)
        if Rs.ndim != 3 or Rs.shape[1:] != (3, 3) or ts.shape != (len(Rs), 3):
            raise ValueError(f"{where}: expected R (N, 3, 3) and t (N, 3), got {Rs.shape} and {ts.shape}")
        entries = list(zip(Rs, ts, strict=True))
    else:
        try:
            data = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ValueError(f"{where}: not valid JSON ({exc})") from None
        if isinstance(data, dict):  # BOP scene_gt.json
            try:
                order = sorted(data, key=int)
                entries = [(data[k][0]["cam_R_m2c"], data[k][0]["cam_t_m2c"]) for k in order]
            except (ValueError, TypeError, KeyError, IndexError):
                raise ValueError(f"{where}: not a BOP scene_gt.json ({{im_id: [{{cam_R_m2c, cam_t_m2c}}]}})") from None
        elif isinstance(data, list):
            try:
                entries = [(p["R_m2c"], p["t_m2c"]) for p in data]
            except (TypeError, KeyError):
                raise ValueError(f"{where}: expected a list of {{R_m2c: 9 numbers, t_m2c: 3 numbers}}") from None
        else:
            raise ValueError(f"{where}: expected a list of poses or a BOP scene_gt.json, got {type(data).__name__}")
    poses = []
    for i, (R, t) in enumerate(entries):
        try:
            R = np.asarray(R, np.float64).reshape(3, 3)
            t = np.asarray(t, np.float64).reshape(3)
        except (TypeError, ValueError):
            raise ValueError(f"{where}: pose {i} is not 9 + 3 numbers") from None
        if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
            raise ValueError(f"{where}: pose {i}: a value is not finite")
        try:  # the project's tolerance (BOP ground truth is stored to a few digits), then made exact
            R = check_rotation(R, f"{where}: pose {i}: R_m2c")
            if np.abs(R.T @ R - np.eye(3)).max() > 1e-12:  # an exact rotation is kept bit for bit
                R = orthonormalize(R)
        except ValueError as exc:
            raise ValueError(str(exc)) from None
        if not t[2] > 0:
            raise ValueError(f"{where}: pose {i}: t_m2c z = {t[2]:g} mm puts the object behind the camera")
        poses.append((R, t))
    if not poses:
        raise ValueError(f"{where}: holds no poses")
    return poses


def jitter_poses(poses, variants: int = 6, rot_deg: float = 15.0, dist_frac: float = 0.15, seed: int = 0) -> list:
    """Render poses around given ones (PVNet renders at poses drawn from its training set's).

    poses: ``[(R_m2c (3, 3), t_m2c (3,) mm), ...]``.  Each gives ``variants`` poses:
    ``R' = ΔR · R`` with ΔR a rotation by a uniform angle in ``[0, rot_deg]`` about a
    uniformly random camera-frame axis (the object turns about its own position), and
    ``t' = s · t`` with ``s`` uniform in ``1 ± dist_frac`` (same viewing ray: the
    object's origin keeps its image position).  Returns ``[(R', t'), ...]`` in order.
    """
    if int(variants) < 1:
        raise ValueError(f"variants: need at least 1, got {variants}")
    if not 0.0 <= float(rot_deg) <= 180.0:
        raise ValueError(f"rot_deg: expected an angle in [0, 180], got {rot_deg}")
    if not 0.0 <= float(dist_frac) < 1.0:
        raise ValueError(f"dist_frac: expected a fraction in [0, 1), got {dist_frac}")
    rng = np.random.default_rng(seed)
    out = []
    for R, t in poses:
        R, t = np.asarray(R, np.float64).reshape(3, 3), np.asarray(t, np.float64).reshape(3)
        for _ in range(int(variants)):
            axis = rng.normal(size=3)
            axis /= np.linalg.norm(axis)
            angle = np.deg2rad(rng.uniform(0.0, float(rot_deg)))
            dR = cv2.Rodrigues(axis * angle)[0]
            out.append((dR @ R, t * (1.0 + rng.uniform(-float(dist_frac), float(dist_frac)))))
    return out


def sequence_poses(R_m2c, t0_m2c, steps: int, step_mm: float):
    """The HVNet paper's (Information 2022) §4.2 sequence: the camera moves forward along its own Z by ``step_mm`` per
    position, no rotation: ``t_i = t_0 − (0, 0, i·step)``.  Returns lists of R, t
    and the true object offsets ``(0, 0, −i·step)`` (mm, camera frame)."""
    t0 = np.asarray(t0_m2c, np.float64)
    if t0[2] - (steps - 1) * step_mm <= 0:
        raise ValueError(f"sequence: start depth {t0[2]} mm is too close for {steps} steps of {step_mm} mm")
    offsets = np.array([[0.0, 0.0, -i * step_mm] for i in range(steps)])
    return [np.asarray(R_m2c, np.float64)] * steps, [t0 + o for o in offsets], offsets


def distractor_mesh(rng, size_mm: float) -> Mesh:
    """A random primitive (box, cylinder, cone or sphere-ish) with a random flat colour."""
    color = tuple(int(c) for c in rng.integers(20, 256, 3))
    kind = rng.integers(0, 4)
    s = size_mm * rng.uniform(0.5, 1.0, 3)
    if kind == 0:
        return box_mesh((0, 0, 0), s, color=color)
    if kind == 1:
        return revolve_profile([(0, -s[2] / 2), (s[0] / 2, -s[2] / 2), (s[0] / 2, s[2] / 2), (0, s[2] / 2)], 24, color)
    if kind == 2:
        return revolve_profile([(0, -s[2] / 2), (s[0] / 2, -s[2] / 2), (0, s[2] / 2)], 24, color)
    phi = np.linspace(-np.pi / 2, np.pi / 2, 10)
    return revolve_profile(np.stack([s[0] / 2 * np.cos(phi), s[0] / 2 * np.sin(phi)], 1), 20, color)


@dataclass
class SynthJob:
    """Everything a worker needs (picklable).

    objects: ``[(obj_id, PoseObject)]`` with ``info["distance_range"]`` (mm) set.  K: (3, 3).
    width, height: px.  scene_dir: the scene folder the images go to.  config: the run's
    :class:`SynthConfig`.  poses: ``{im_id: [(R_m2c, t_m2c) per object]}`` for the sequence
    and pose-file modes, None when poses are drawn per image.  distractor_meshes: the loaded
    ``distractors.meshes``, each centred on its bounding box.
    """

    objects: list
    K: np.ndarray
    width: int
    height: int
    scene_dir: str
    config: SynthConfig
    poses: dict | None = None
    distractor_meshes: tuple = ()


def load_distractor_meshes(config: SynthConfig) -> tuple[Mesh, ...]:
    """``distractors.meshes`` loaded in the run's ``units``, each centred on its bounding box (it
    turns about its middle); a missing file is a FileNotFoundError, another suffix a ValueError,
    both naming the entry."""
    meshes = []
    for i, name in enumerate(config.distractors.meshes):
        path = Path(name).expanduser()
        if path.suffix.lower() not in MESH_SUFFIXES:
            suffixes = ", ".join(MESH_SUFFIXES)
            raise ValueError(f"distractors.meshes[{i}]: expected a mesh file ({suffixes}), got {name!r}")
        if not path.is_file():
            raise FileNotFoundError(2, f"distractors.meshes[{i}]: mesh file not found", str(path))
        m = load_mesh(path, require_faces=True, units=config.units)
        middle = 0.5 * (m.vertices.min(0) + m.vertices.max(0))
        meshes.append(Mesh(m.vertices - middle, m.faces, m.colors, m.normals))
    return tuple(meshes)


def _random_light(rng, preset: dict) -> Light:
    # A light from the camera's side of the scene, within ~40° of the optical axis.
    d = np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), 1.0])
    tint = 1.0 + rng.uniform(-0.05, 0.05, 3)
    return Light(
        direction=tuple(d),
        ambient=preset["ambient"],
        diffuse=preset["diffuse"],
        specular=preset["specular"],
        shininess=preset["shininess"],
        color=tuple(tint),
    )


def _lighting_preset(lighting: str, rng) -> dict:
    """The image's :data:`LIGHTING_PRESETS` entry (``random``: one drawn from ``rng``)."""
    name = lighting if lighting != "random" else str(rng.choice(["weak", "normal", "strong", "halogen"]))
    return LIGHTING_PRESETS[name]


def _sample_object_pose(
    rng, obj: PoseObject, center, p: PoseConfig, K, width: int, height: int, jitter: float
) -> tuple[np.ndarray, np.ndarray]:
    """One random pose of ``obj`` (bbox centre ``center``, model frame) as ``poses`` says."""
    if p.mode == "uniform":
        return sample_uniform_pose(rng, K, width, height, center, obj.info["distance_range"], jitter)
    if p.mode == "euler":
        e = p.euler_deg
        return sample_euler_pose(
            rng, K, width, height, center, obj.info["distance_range"], e.pitch, e.yaw, e.roll, jitter
        )
    return sample_view_pose(
        rng,
        K,
        width,
        height,
        center,
        obj.info.get("view_axis", p.view_axis),
        obj.info["distance_range"],
        p.azimuth_deg,
        p.elevation_deg,
        p.inplane_deg,
        jitter,
    )


def _place_objects(job: SynthJob, im_id: int, rng) -> list[tuple]:
    """``[(obj_id, PoseObject, R_m2c, t_m2c mm)]`` of the annotated objects of image ``im_id``.

    Given poses (sequence, pose file) are used as they are; drawn ones are redrawn (up to
    20 times) until the object's bounding sphere is clear of those placed before it.
    """
    p = job.config.poses
    posed, spheres = [], []  # spheres: (centre in the camera frame, radius) of the objects placed so far
    for k, (obj_id, obj) in enumerate(job.objects):
        center = 0.5 * (obj.mesh.vertices.min(0) + obj.mesh.vertices.max(0))
        radius = 0.5 * obj.info["diameter"]
        if job.poses is not None:
            R, t = job.poses[im_id][k]
        else:
            jitter = p.center_jitter if not spheres else max(p.center_jitter, 0.8)
            for _ in range(20):
                R, t = _sample_object_pose(rng, obj, center, p, job.K, job.width, job.height, jitter)
                c_cam = R @ center + t
                if all(np.linalg.norm(c_cam - c) > radius + r for c, r in spheres):
                    break
        R, t = np.asarray(R, np.float64), np.asarray(t, np.float64)
        spheres.append((R @ center + t, radius))
        posed.append((obj_id, obj, R, t))
    return posed


def _ray_point(K, u: float, v: float, z: float) -> np.ndarray:
    """The camera-frame point (mm) at depth ``z`` on the ray of pixel ``(u, v)``."""
    return np.array([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z])


def _extras(rng, d: DistractorConfig, posed: list[tuple], K, width: int, height: int, meshes=()) -> list[tuple]:
    """Unannotated ``(mesh, R, t)``: random distractors around the objects' depth (primitives, or one of
    ``meshes`` each at its own size), then (with probability ``occluder_prob``) one occluder primitive
    between the camera and an object."""
    extras = []
    for _ in range(int(rng.integers(d.count[0], d.count[1] + 1))):
        ref = posed[int(rng.integers(len(posed)))]
        diam = ref[1].info["diameter"]
        z = float(ref[3][2]) * rng.uniform(0.8, 1.6)
        t = _ray_point(K, rng.uniform(0, width), rng.uniform(0, height), z)
        R = euler_to_matrix(rng.uniform(-180, 180, 3))
        if meshes:
            extras.append((meshes[int(rng.integers(len(meshes)))], R, t))
        else:
            extras.append((distractor_mesh(rng, diam * rng.uniform(d.size[0], d.size[1])), R, t))
    if rng.random() < d.occluder_prob:
        ref = posed[int(rng.integers(len(posed)))]
        c_img = project(ref[1].keypoints_3d[-1:], K, ref[2], ref[3])[0]
        z = float(ref[3][2]) * rng.uniform(0.55, 0.85)
        diam = ref[1].info["diameter"]
        r_px = diam * K[0, 0] / ref[3][2] / 2
        u = c_img[0] + rng.uniform(-1, 1) * r_px
        v = c_img[1] + rng.uniform(-1, 1) * r_px
        t = _ray_point(K, u, v, z)
        R = euler_to_matrix(rng.uniform(-180, 180, 3))
        extras.append((distractor_mesh(rng, diam * z / ref[3][2] * rng.uniform(0.25, 0.45)), R, t))
    return extras


def _background(rng, b: BackgroundConfig, preset: dict, width: int, height: int) -> np.ndarray:
    """(H, W, 3) uint8 background: folder crops, procedural (the preset's kinds first), or black."""
    if b.mode == "folder":
        return FolderBackgrounds(b.folder).sample(height, width, rng)
    if b.mode == "procedural":
        return procedural_background(height, width, rng, preset["backgrounds"] or b.kinds)
    return np.zeros((height, width, 3), np.uint8)


def _sensor_effects(rng, rgb, depth, preset: dict, n: NoiseConfig) -> tuple[np.ndarray, np.ndarray]:
    """The preset's exposure and glare, then blur, read / shot noise and depth noise."""
    rgb = apply_exposure(rgb, gain=rng.uniform(*preset["gain"]), gamma=preset["gamma"])
    if preset["glare"]:
        rgb = add_glare(rgb, rng, threshold=225, strength=rng.uniform(0.5, 1.2))
    if rng.random() < n.blur_prob:
        rgb = add_blur(rgb, rng, sigma=rng.uniform(0.3, n.blur_sigma_max), motion_px=rng.uniform(0, n.motion_px_max))
    rgb = add_sensor_noise(rgb, rng, sigma=preset["noise"] * n.scale, shot=n.shot)
    depth = add_depth_noise(depth, rng, sigma_at_1m=n.depth_sigma_at_1m, dropout=n.depth_dropout)
    return rgb, depth


def _annotations(posed: list[tuple], instance, K, width: int, height: int, backend: str) -> list[dict]:
    """Per annotated object: pose, full and visible masks, whole-silhouette count and bbox.

    Count and bbox cover the whole silhouette, beyond the border too (BOP); the in-image
    mask comes from the same render, so ``px_count_all >=`` its pixel count holds exactly.
    """
    objects = []
    for k, (obj_id, obj, R, t) in enumerate(posed):
        n_all, bbox, full = silhouette_stats(obj.mesh, K, R, t, width, height, backend=backend, return_mask=True)
        objects.append(
            {
                "obj_id": obj_id,
                "R_m2c": R,
                "t_m2c": t,
                "mask_full": full,
                "mask_visib": (instance == k) & full,
                "px_count_all": n_all,
                "bbox_obj": bbox,
            }
        )
    return objects


def _lens(dist_coeffs, K) -> Camera | None:
    """The config's lens (``dist_coeffs``), or None for a pinhole camera."""
    lens = None if dist_coeffs is None else Camera(K, np.asarray(dist_coeffs, np.float64))
    return lens if lens is not None and lens.has_distortion else None


def _distorted_masks(obj: dict, lens: Camera) -> dict:
    """An instance's pinhole masks through the lens (nearest neighbour); its counts and box then come from
    the distorted silhouette (the part outside the frame is not counted)."""
    full = lens.distort_image(obj["mask_full"].astype(np.uint8), cv2.INTER_NEAREST) > 0
    visib = lens.distort_image(obj["mask_visib"].astype(np.uint8), cv2.INTER_NEAREST) > 0
    return {**obj, "mask_full": full, "mask_visib": visib & full, "px_count_all": None, "bbox_obj": None}


def render_synthetic_image(job: SynthJob, im_id: int) -> tuple[dict, list, list]:
    """Render, post-process and write image ``im_id``; returns its three BOP JSON entries.

    Every random draw comes from ``Generator([seed, im_id])`` in a fixed order (lighting,
    poses, distractors, background, light, sensor effects), so the image does not depend
    on which worker renders it.
    """
    c = job.config
    rng = np.random.default_rng([c.seed, int(im_id)])
    W, H, K = job.width, job.height, job.K
    preset = _lighting_preset(c.lighting, rng)
    posed = _place_objects(job, im_id, rng)
    extras = _extras(rng, c.distractors, posed, K, W, H, job.distractor_meshes)
    background = _background(rng, c.background, preset, W, H)
    light = _random_light(rng, preset)
    scene = [(o.mesh, R, t) for _, o, R, t in posed] + extras
    znear, zfar = CLIP_MM
    out = render_scene(
        scene, K, W, H, light=light, backend=c.render_backend, background=background, znear=znear, zfar=zfar
    )
    lens = _lens(c.dist_coeffs, K)
    if lens is not None:
        out = {
            **out,
            "rgb": lens.distort_image(out["rgb"]),
            "depth": lens.distort_image(out["depth"], cv2.INTER_NEAREST),
        }
    rgb, depth = _sensor_effects(rng, out["rgb"], out["depth"], preset, c.noise)
    objects = _annotations(posed, out["instance"], K, W, H, c.render_backend)
    if lens is not None:
        objects = [_distorted_masks(o, lens) for o in objects]
    scale = depth_scale_for(depth) if c.depth_scale == "auto" else c.depth_scale
    entries = gt_entries_for_image(K, objects, depth, scale)
    if lens is not None:
        entries[0]["dist_coeffs"] = [float(v) for v in lens.dist]
    write_image_files(job.scene_dir, im_id, rgb, objects, depth, scale)
    return entries


_WORKER_JOB: SynthJob | None = None


def _worker_init(job: SynthJob) -> None:
    global _WORKER_JOB
    _WORKER_JOB = job
    try:  # one core per worker: the workers are the parallelism
        cv2.setNumThreads(1)
    except Exception:  # pragma: no cover - cv2 builds without threading
        pass


def _worker_run(im_id: int):
    return im_id, render_synthetic_image(_WORKER_JOB, im_id)


def _distance_range(obj: PoseObject, K, width: int, p: PoseConfig) -> tuple[float, float]:
    """``poses.distance_mm``, else the distances (mm) at which the object's diameter spans
    ``poses.image_fraction`` of the image width."""
    if p.distance_mm is not None:
        return p.distance_mm
    f_lo, f_hi = p.image_fraction
    d = obj.info["diameter"] * K[0, 0] / width
    return d / f_hi, d / f_lo


def draw_overlay(rgb, K, R, t, keypoints_3d, vertices, mask=None) -> np.ndarray:
    """Image with the visible mask tinted, the projected 3D bbox and the keypoints (centre in red)."""
    img = rgb.copy()
    if mask is not None:
        img[mask] = (0.6 * img[mask] + 0.4 * np.array([0, 200, 255])).astype(np.uint8)
    corners = project(model_bbox_corners(vertices), K, R, t)
    for a, b in [(0, 1), (1, 3), (3, 2), (2, 0), (4, 5), (5, 7), (7, 6), (6, 4), (0, 4), (1, 5), (2, 6), (3, 7)]:
        cv2.line(
            img,
            tuple(int(round(v)) for v in corners[a]),
            tuple(int(round(v)) for v in corners[b]),
            (60, 255, 60),
            1,
            cv2.LINE_AA,
        )
    kp = project(keypoints_3d, K, R, t)
    for i, p in enumerate(kp):
        color = (255, 40, 40) if i == len(kp) - 1 else (255, 230, 0)
        cv2.circle(img, (int(round(p[0])), int(round(p[1]))), 3, color, -1, cv2.LINE_AA)
    return img


def _preview(root: Path, scene_dir: Path, objects, K, gt, n: int = 8) -> Path:
    tiles = []
    for im_id in sorted(gt)[:n]:
        rgb = cv2.cvtColor(cv2.imread(str(scene_dir / "rgb" / f"{im_id:06d}.png")), cv2.COLOR_BGR2RGB)
        by_id = dict(objects)
        for g, entry in enumerate(gt[im_id]):
            obj = by_id[entry["obj_id"]]
            mask = cv2.imread(str(scene_dir / "mask_visib" / f"{im_id:06d}_{g:06d}.png"), cv2.IMREAD_GRAYSCALE) > 0
            R = np.asarray(entry["cam_R_m2c"]).reshape(3, 3)
            t = np.asarray(entry["cam_t_m2c"])
            rgb = draw_overlay(rgb, K, R, t, obj.keypoints_3d, obj.mesh.vertices, mask)
        tiles.append(cv2.resize(rgb, (rgb.shape[1] // 2, rgb.shape[0] // 2), interpolation=cv2.INTER_AREA))
    while len(tiles) % 4:
        tiles.append(np.zeros_like(tiles[0]))
    rows = [np.hstack(tiles[i : i + 4]) for i in range(0, len(tiles), 4)]
    path = root / "preview.png"
    cv2.imwrite(str(path), cv2.cvtColor(np.vstack(rows), cv2.COLOR_RGB2BGR))
    return path


#: The renderer's clipping planes (mm, camera z) for every synthetic image.
CLIP_MM = (10.0, 10000.0)
#: A mesh file's object is refused before rendering when it is smaller than this (mm) ...
MIN_DIAMETER_MM = 1.0
#: ... or when its diameter would span fewer pixels than this at the far distance ...
MIN_SPAN_PX = 3.0
#: ... or more than this many times the image's larger side at the near distance.
MAX_SPAN_IMAGES = 20.0


def _mm(x: float) -> str:
    """A length in mm for a message: 4 significant digits, whole millimetres from 1000 on."""
    return f"{x:.0f}" if abs(x) >= 1000 else f"{x:.4g}"


def _size_problem(diameter: float, near: float, far: float, fx: float, side: int) -> str | None:
    """Why an object ``diameter`` mm across cannot be rendered at distances ``near``…``far``
    mm (focal length ``fx`` px, the image's larger side ``side`` px), or None."""
    if diameter < MIN_DIAMETER_MM:
        return f"smaller than {MIN_DIAMETER_MM:g} mm"
    span_far, span_near = diameter * fx / far, diameter * fx / near
    if span_far < MIN_SPAN_PX:
        return f"{span_far:.3g} px across at the far distance {_mm(far)} mm"
    if span_near > MAX_SPAN_IMAGES * side:
        return f"{span_near:.4g} px across at the near distance {_mm(near)} mm, {span_near / side:.3g}x the image"
    if near - diameter / 2 < CLIP_MM[0]:
        return f"closer than the renderer's near plane ({CLIP_MM[0]:g} mm) at the near distance {_mm(near)} mm"
    if far + diameter / 2 > CLIP_MM[1]:
        return f"beyond the renderer's far plane ({CLIP_MM[1]:g} mm) at the far distance {_mm(far)} mm"
    return None


def check_object_size(obj: PoseObject, path: str, K, config: SynthConfig) -> None:
    """ValueError, before anything is rendered, when the mesh file ``path``'s object is too
    small or too large to be seen at the configured distances (``poses.distance_mm``, or those
    ``poses.image_fraction`` gives): its unit is then the likely mistake, and the message names
    ``units`` (the one that would fit, where one does) and the file."""
    diameter = float(obj.info["diameter"])
    side = max(config.width, config.height)
    near, far = _distance_range(obj, K, config.width, config.poses)
    problem = _size_problem(diameter, near, far, K[0, 0], side)
    if problem is None:
        return
    fits = []
    for unit, mm in UNITS_MM.items():
        if unit == config.units:
            continue
        ratio = mm / UNITS_MM[config.units]
        d = diameter * ratio
        n, f = (near, far) if config.poses.distance_mm is not None else (near * ratio, far * ratio)
        if _size_problem(d, n, f, K[0, 0], side) is None:
            fits.append(unit)
    words = {"mm": "millimetres", "cm": "centimetres", "m": "metres", "inch": "inches"}
    hint = (
        "; ".join(f"if it is stored in {words.get(u, u)} pass units={u}" for u in fits)
        if fits
        else "give units (mm | cm | m | inch) as the file's unit"
    )
    raise ValueError(
        f"the mesh {path} is {_mm(diameter)} mm across with units={config.units}: {problem}; {hint} "
        "(or poses.distance_mm / poses.image_fraction: the distances it is seen at)"
    )


def _load_objects(config: SynthConfig, K) -> list[PoseObject]:
    """The run's objects (``config.object`` order) with their distance range, the declared
    ``symmetries`` and, for the built-in objects, the face-on view axis; a mesh file's object of an
    implausible size for the distances is a ValueError naming ``units`` (:func:`check_object_size`)."""
    objects = []
    for name in config.object:
        obj = load_object(name, units=config.units)
        if name not in BUILTIN_OBJECTS:
            check_object_size(obj, name, K, config)
        if config.symmetries.declared:  # the declared ones replace the object's own
            for key in ("symmetries_discrete", "symmetries_continuous"):
                obj.info.pop(key, None)
            obj.info.update(config.symmetries.models_info())
        obj.info["distance_range"] = _distance_range(obj, K, config.width, config.poses)
        if obj.name.startswith(("docking_ring", "shore_plug")):
            obj.info["view_axis"] = [0.0, 0.0, -1.0]  # face-on: the ring's docking face / the beacon side
        objects.append(obj)
    return objects


def _given_poses(config: SynthConfig, num_objects: int) -> tuple[list | None, dict | None]:
    """``(poses, sequence record)``: the sequence's or the pose file's poses per image
    (``[[(R, t)] * num_objects, ...]``), or ``(None, None)`` when poses are drawn."""
    if config.sequence:
        s = config.sequence_cfg
        Rs, ts, offsets = sequence_poses(euler_to_matrix(s.euler_deg), s.start_t_mm, s.steps, s.step_mm)
        poses = [[(Rs[i], ts[i])] * num_objects for i in range(len(Rs))]
        return poses, {"step_mm": s.step_mm, "offsets_real_mm": offsets.tolist(), "euler_deg": list(s.euler_deg)}
    if config.poses.file:
        return [[pose] * num_objects for pose in read_pose_file(config.poses.file)], None
    return None, None


def _render_all(job: SynthJob, im_ids: list[int]) -> tuple[dict, dict, dict]:
    """Images ``im_ids`` (in ``config.workers`` spawned processes, or here); returns the
    ``{im_id: entry}`` dicts of scene_camera, scene_gt and scene_gt_info."""
    c = job.config
    n = len(im_ids)
    camera, gt, gt_info = {}, {}, {}
    workers = min(c.workers if c.workers > 0 else (os.cpu_count() or 1), n)
    bar = tqdm(total=n, desc="hvnet synth", unit="img", disable=not c.progress)
    if workers <= 1:
        for im_id in im_ids:
            camera[im_id], gt[im_id], gt_info[im_id] = render_synthetic_image(job, im_id)
            bar.update()
    else:
        with ProcessPoolExecutor(
            workers, mp_context=mp.get_context("spawn"), initializer=_worker_init, initargs=(job,)
        ) as pool:
            for im_id, (cam_e, gt_e, info_e) in pool.map(_worker_run, im_ids, chunksize=max(1, n // (8 * workers))):
                camera[im_id], gt[im_id], gt_info[im_id] = cam_e, gt_e, info_e
                bar.update()
    bar.close()
    return camera, gt, gt_info


def _check_visible(gt_info: dict, out_dir: str) -> None:
    """ValueError when no object is visible in any image (nothing to train or test on)."""
    if not any(e["px_count_visib"] > 0 for entries in gt_info.values() for e in entries):
        raise ValueError(
            f"no object is visible in any of the {len(gt_info)} images; nothing was kept "
            f"in {out_dir}: check camera (its principal point and focal length for width x height), "
            "poses.distance_mm / poses.image_fraction and the occluders"
        )


def synthesize(config: SynthConfig) -> dict:
    """Write the synthetic BOP dataset ``config`` describes; returns a summary.

    config: a :class:`~hvnet.data.synth.config.SynthConfig` (``SynthConfig.from_mapping``
    of ``configs/synth.yaml``'s keys, or :func:`~hvnet.data.synth.config.synth_config`).
    What ``out_dir`` may hold and what the run does with it (new dataset, a scene added or
    replaced, images appended, an identical rerun left unchanged, or a ValueError before
    anything is written), and the lock that keeps a second run out of the folder:
    :mod:`hvnet.data.synth.output`.  A run in which no object is visible in any image is
    a ValueError; a failed run removes what it wrote, nothing else.
    Summary: ``out_dir``, ``scene_dir``, ``num_images``, ``im_ids`` (first, last),
    ``mode`` (``new`` | ``add`` | ``replace`` | ``append`` | ``unchanged``), ``objects``
    ``{obj_id: name}``, ``preview`` (path), ``visib_fract_mean`` and ``depth_scale`` (the
    largest used).
    """
    if not isinstance(config, SynthConfig):
        raise TypeError(
            f"config: expected a SynthConfig (SynthConfig.from_mapping builds one from "
            f"configs/synth.yaml's keys), got {type(config).__name__}"
        )
    config.check_camera()
    K = config.camera.matrix()
    loaded = _load_objects(config, K)
    distractor_meshes = load_distractor_meshes(config)
    given, seq = _given_poses(config, len(loaded))
    num_images = config.num_images if given is None else len(given)
    with locked_output(config.out_dir):
        plan = plan_output(config, loaded, num_images)
        objects = list(zip(plan.obj_ids, loaded, strict=True))
        if plan.mode == "unchanged":
            return _summary(plan, objects, plan.camera, plan.gt_info, plan.root / "preview.png")
        im_ids = list(range(plan.first_im_id, plan.first_im_id + num_images))
        open_scene(plan)
        job = SynthJob(
            objects=objects,
            K=K,
            width=config.width,
            height=config.height,
            scene_dir=str(plan.render_dir),
            config=config,
            poses=None if given is None else dict(zip(im_ids, given, strict=True)),
            distractor_meshes=distractor_meshes,
        )
        try:
            camera, gt, gt_info = _render_all(job, im_ids)
            _check_visible(gt_info, config.out_dir)
        except BaseException:
            discard_scene(plan, im_ids, len(objects))
            raise
        write_scene_json(plan.render_dir, {**plan.camera, **camera}, {**plan.gt, **gt}, {**plan.gt_info, **gt_info})
        if seq is not None:
            write_json_atomic(plan.render_dir / "sequence.json", seq)
        depth_scale = max(e["depth_scale"] for e in camera.values())
        finish_output(plan, config, objects, K, depth_scale)
        preview = _preview(plan.root, plan.scene_dir, objects, K, gt)
        return _summary(plan, objects, camera, gt_info, preview)


def _summary(plan: OutputPlan, objects, camera: dict, gt_info: dict, preview: Path) -> dict:
    """:func:`synthesize`'s summary of the images ``camera`` / ``gt_info`` (``{im_id: entry}``)."""
    visib = [e["visib_fract"] for v in gt_info.values() for e in v]
    im_ids = sorted(camera)
    return {
        "out_dir": str(plan.root),
        "scene_dir": str(plan.scene_dir),
        "num_images": len(im_ids),
        "im_ids": (im_ids[0], im_ids[-1]),
        "mode": plan.mode,
        "objects": {i: o.name for i, o in objects},
        "preview": str(preview),
        "visib_fract_mean": float(np.mean(visib)) if visib else math.nan,
        "depth_scale": max(float(e["depth_scale"]) for e in camera.values()),
    }
