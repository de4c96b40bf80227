"""Scene synthesis: render posed objects into complete BOP datasets (`hvnet synth`).

One call of :func:`synthesize` (what `hvnet synth` runs) writes a BOP dataset
root: ``models/`` + ``models_info.json``, ``keypoints_3d.json``,
``camera.json`` and ``{split}/{scene_id:06d}/`` with ``rgb/``, ``depth/``,
``mask/``, ``mask_visib/``, ``scene_gt.json``, ``scene_camera.json`` and
``scene_gt_info.json`` (bbox and ``visib_fract`` as bop_toolkit computes them,
the silhouette beyond the image border included), plus ``preview.png`` (the
first images with masks, keypoints and projected 3D boxes drawn).

Per image: object poses from a view sphere (azimuth, elevation about the
object's view axis, distance, in-plane rotation, image-position jitter), a
list of poses, or seed 001's **sequence** (the camera moving along its own Z
toward the object, 10 mm a step, 40 positions, no rotation); a background
(procedural or from a folder); a lighting preset (seed 000's weak / normal /
strong light, seed 001's halogen lamp with glare on reflective foil);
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

from hvnet.data.backgrounds import (
    FolderBackgrounds,
    add_blur,
    add_depth_noise,
    add_glare,
    add_sensor_noise,
    apply_exposure,
    procedural_background,
)
from hvnet.data.bop import gt_entries_for_image, write_image_files, write_json_atomic, write_models, write_scene_json
from hvnet.data.mesh import Mesh, model_bbox_corners
from hvnet.data.objects import PoseObject, box_mesh, load_object, revolve_profile
from hvnet.data.render import Light, render_scene, silhouette_stats
from hvnet.geometry import euler_to_matrix, project, rot_z

__all__ = [
    "LIGHTING_PRESETS",
    "look_at_pose",
    "sample_view_pose",
    "sequence_poses",
    "distractor_mesh",
    "SynthJob",
    "render_synthetic_image",
    "synthesize",
    "draw_overlay",
]

#: name → (light factory(rng), post-processing parameters).  Seed 000 §4.1 tests
#: beacon extraction under weak, normal and strong light; seed 001 §4 lights the
#: docking ring with a 2000 W halogen lamp among reflective wrapping material.
LIGHTING_PRESETS = {
    "normal": dict(ambient=0.35, diffuse=0.65, specular=0.25, shininess=32.0, gain=(0.9, 1.1), gamma=1.0,
                   noise=2.0, glare=False, backgrounds=None),
    "weak": dict(ambient=0.25, diffuse=0.45, specular=0.1, shininess=16.0, gain=(0.3, 0.5), gamma=1.0,
                 noise=4.0, glare=False, backgrounds=None),
    "strong": dict(ambient=0.45, diffuse=0.9, specular=0.6, shininess=48.0, gain=(1.3, 1.7), gamma=1.0,
                   noise=2.0, glare=False, backgrounds=None),
    "halogen": dict(ambient=0.12, diffuse=1.1, specular=1.6, shininess=80.0, gain=(1.2, 1.6), gamma=1.1,
                    noise=3.0, glare=True, backgrounds=("foil", "dark")),
}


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


def sample_view_pose(rng, K, width, height, center_m, view_axis, distance_mm, azimuth_deg=(0, 360),
                     elevation_deg=(10, 89), inplane_deg=(-180, 180), center_jitter=0.25):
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


def sample_euler_pose(rng, K, width, height, center_m, distance_mm, pitch_deg=(-30, 30), yaw_deg=(-30, 30),
                      roll_deg=(-180, 180), center_jitter=0.25):
    """A random pose from seed 001's Euler angles: ``R = Rz(roll) · Ry(yaw) · Rx(pitch)``.

    The model frame seen at identity is the built-in objects' face-on view (the docking
    ring's docking face towards the camera), so bounded angles describe an *approach
    corridor*: a chaser roughly aligned with the target, as on seed 001's platform, where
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


def sequence_poses(R_m2c, t0_m2c, steps: int = 40, step_mm: float = 10.0):
    """Seed 001 §4.2: the camera moves forward along its own Z by ``step_mm`` per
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
    """Everything a worker needs (picklable)."""

    objects: list  # [(obj_id, PoseObject)]
    K: np.ndarray
    width: int
    height: int
    scene_dir: str
    seed: int
    cfg: dict
    poses: dict | None = None  # im_id -> [(R, t) per object] for list / sequence modes


def _random_light(rng, preset: dict) -> Light:
    # A light from the camera's side of the scene, within ~40° of the optical axis.
    d = np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), 1.0])
    tint = 1.0 + rng.uniform(-0.05, 0.05, 3)
    return Light(direction=tuple(d), ambient=preset["ambient"], diffuse=preset["diffuse"],
                 specular=preset["specular"], shininess=preset["shininess"], color=tuple(tint))


def render_synthetic_image(job: SynthJob, im_id: int) -> tuple[dict, list, list]:
    """Render, post-process and write image ``im_id``; returns its three BOP JSON entries."""
    cfg = job.cfg
    rng = np.random.default_rng([int(job.seed), int(im_id)])
    W, H, K = job.width, job.height, job.K
    backend = cfg.get("render_backend", "auto")
    preset_name = cfg["lighting"] if cfg["lighting"] != "random" else str(
        rng.choice(["weak", "normal", "strong", "halogen"]))
    if preset_name not in LIGHTING_PRESETS:
        raise ValueError(f"lighting: unknown preset {preset_name!r}; choose from {sorted(LIGHTING_PRESETS)} or 'random'")
    preset = LIGHTING_PRESETS[preset_name]

    # Poses of the annotated objects.
    posed = []
    spheres = []  # (centre in the camera frame, radius) of the objects placed so far
    for k, (obj_id, obj) in enumerate(job.objects):
        center = 0.5 * (obj.mesh.vertices.min(0) + obj.mesh.vertices.max(0))
        radius = 0.5 * obj.info["diameter"]
        if job.poses is not None:
            R, t = job.poses[im_id][k]
        else:
            p = cfg["poses"]
            # Several objects: redraw (up to 20 times) until its bounding sphere is clear of the others'.
            jitter = p["center_jitter"] if not spheres else max(p["center_jitter"], 0.8)
            for _ in range(20):
                if p.get("mode", "sphere") == "euler":
                    e = p["euler_deg"]
                    R, t = sample_euler_pose(rng, K, W, H, center, obj.info["distance_range"], e["pitch"], e["yaw"],
                                             e["roll"], jitter)
                else:
                    R, t = sample_view_pose(
                        rng, K, W, H, center, obj.info.get("view_axis", p["view_axis"]), obj.info["distance_range"],
                        p["azimuth_deg"], p["elevation_deg"], p["inplane_deg"], jitter,
                    )
                c_cam = R @ center + t
                if all(np.linalg.norm(c_cam - c) > radius + r for c, r in spheres):
                    break
        R, t = np.asarray(R, np.float64), np.asarray(t, np.float64)
        spheres.append((R @ center + t, radius))
        posed.append((obj_id, obj, R, t))

    # Distractors and occluders (not annotated).
    extras = []
    dcfg = cfg["distractors"]
    n_distr = int(rng.integers(dcfg["count"][0], dcfg["count"][1] + 1))
    for _ in range(n_distr):
        ref = posed[int(rng.integers(len(posed)))]
        diam = ref[1].info["diameter"]
        z = float(ref[3][2]) * rng.uniform(0.8, 1.6)
        u, v = rng.uniform(0, W), rng.uniform(0, H)
        t = np.array([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z])
        R = euler_to_matrix(rng.uniform(-180, 180, 3))
        extras.append((distractor_mesh(rng, diam * rng.uniform(dcfg["size"][0], dcfg["size"][1])), R, t))
    if rng.random() < dcfg["occluder_prob"]:
        ref = posed[int(rng.integers(len(posed)))]
        c_img = project(ref[1].keypoints_3d[-1:], K, ref[2], ref[3])[0]
        z = float(ref[3][2]) * rng.uniform(0.55, 0.85)
        diam = ref[1].info["diameter"]
        r_px = diam * K[0, 0] / ref[3][2] / 2
        u = c_img[0] + rng.uniform(-1, 1) * r_px
        v = c_img[1] + rng.uniform(-1, 1) * r_px
        t = np.array([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z])
        R = euler_to_matrix(rng.uniform(-180, 180, 3))
        extras.append((distractor_mesh(rng, diam * z / ref[3][2] * rng.uniform(0.25, 0.45)), R, t))

    # Background.
    bcfg = cfg["background"]
    if bcfg["mode"] == "folder":
        background = FolderBackgrounds(bcfg["folder"]).sample(H, W, rng)
    elif bcfg["mode"] == "procedural":
        background = procedural_background(H, W, rng, preset["backgrounds"] or bcfg.get("kinds"))
    elif bcfg["mode"] == "none":
        background = np.zeros((H, W, 3), np.uint8)
    else:
        raise ValueError(f"background.mode: expected procedural | folder | none, got {bcfg['mode']!r}")

    light = _random_light(rng, preset)
    scene = [(o.mesh, R, t) for _, o, R, t in posed] + extras
    out = render_scene(scene, K, W, H, light=light, backend=backend, background=background)
    rgb, depth, instance = out["rgb"], out["depth"], out["instance"]

    # Lighting post-effects and sensor model.
    rgb = apply_exposure(rgb, gain=rng.uniform(*preset["gain"]), gamma=preset["gamma"])
    if preset["glare"]:
        rgb = add_glare(rgb, rng, threshold=225, strength=rng.uniform(0.5, 1.2))
    ncfg = cfg["noise"]
    if rng.random() < ncfg["blur_prob"]:
        rgb = add_blur(rgb, rng, sigma=rng.uniform(0.3, ncfg["blur_sigma_max"]),
                       motion_px=rng.uniform(0, ncfg["motion_px_max"]))
    rgb = add_sensor_noise(rgb, rng, sigma=preset["noise"] * ncfg["scale"], shot=ncfg["shot"])
    depth = add_depth_noise(depth, rng, sigma_at_1m=ncfg["depth_sigma_at_1m"], dropout=ncfg["depth_dropout"])

    objects = []
    for k, (obj_id, obj, R, t) in enumerate(posed):
        # Count and bbox of the whole silhouette, beyond the border too (BOP); the in-image mask
        # comes from the same render, so px_count_all >= its pixel count holds exactly.
        n_all, bbox, full = silhouette_stats(obj.mesh, K, R, t, W, H, backend=backend, return_mask=True)
        objects.append({"obj_id": obj_id, "R_m2c": R, "t_m2c": t, "mask_full": full,
                        "mask_visib": (instance == k) & full, "px_count_all": n_all, "bbox_obj": bbox})
    depth_scale = float(cfg["depth_scale"])
    entries = gt_entries_for_image(K, objects, depth, depth_scale)
    write_image_files(job.scene_dir, im_id, rgb, objects, depth, depth_scale)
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


def _distance_range(obj: PoseObject, K, width, cfg_poses) -> tuple[float, float]:
    """Distances (mm) at which the object's diameter spans ``image_fraction`` of the width."""
    if cfg_poses.get("distance_mm"):
        lo, hi = cfg_poses["distance_mm"]
        return float(lo), float(hi)
    f_lo, f_hi = cfg_poses["image_fraction"]
    d = obj.info["diameter"] * K[0, 0] / width
    return d / f_hi, d / f_lo


def draw_overlay(rgb, K, R, t, keypoints_3d, vertices, mask=None) -> np.ndarray:
    """Image with the visible mask tinted, the projected 3D bbox and the keypoints (centre in red)."""
    img = rgb.copy()
    if mask is not None:
        img[mask] = (0.6 * img[mask] + 0.4 * np.array([0, 200, 255])).astype(np.uint8)
    corners = project(model_bbox_corners(vertices), K, R, t)
    for a, b in [(0, 1), (1, 3), (3, 2), (2, 0), (4, 5), (5, 7), (7, 6), (6, 4), (0, 4), (1, 5), (2, 6), (3, 7)]:
        cv2.line(img, tuple(int(round(v)) for v in corners[a]), tuple(int(round(v)) for v in corners[b]),
                 (60, 255, 60), 1, cv2.LINE_AA)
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
    rows = [np.hstack(tiles[i:i + 4]) for i in range(0, len(tiles), 4)]
    path = root / "preview.png"
    cv2.imwrite(str(path), cv2.cvtColor(np.vstack(rows), cv2.COLOR_RGB2BGR))
    return path


def _as_list(value) -> list:
    if isinstance(value, (list, tuple)):
        return list(value)
    if hasattr(value, "__iter__") and not isinstance(value, str):
        return list(value)
    return [value]


def synthesize(cfg) -> dict:
    """Write a synthetic BOP dataset as configured (``configs/synth.yaml``); returns a summary.

    cfg keys: ``object`` (a built-in name, a .ply path, or a list of them → obj ids 1, 2, …),
    ``num_images``, ``out_dir``, ``split``, ``scene_id``, ``seed``, ``workers``,
    ``width``/``height``/``camera``, ``poses``, ``sequence`` (+ ``sequence_cfg``),
    ``background``, ``lighting``, ``distractors``, ``noise``, ``depth_scale``, ``render_backend``.
    """
    from omegaconf import DictConfig, OmegaConf

    c = OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else dict(cfg)
    root = Path(c["out_dir"])
    W, H = int(c["width"]), int(c["height"])
    cam = c["camera"]
    K = np.array([[cam["fx"], 0.0, cam["cx"]], [0.0, cam["fy"], cam["cy"]], [0.0, 0.0, 1.0]])
    names = _as_list(c["object"])
    objects = []
    for i, name in enumerate(names):
        obj = load_object(name)
        obj.info["distance_range"] = _distance_range(obj, K, W, c["poses"])
        if obj.name.startswith(("docking_ring", "shore_plug")):
            obj.info["view_axis"] = [0.0, 0.0, -1.0]  # face-on: the ring's docking face / the beacon side
        objects.append((i + 1, obj))

    mode = c["poses"].get("mode", "sphere")
    if mode not in ("sphere", "euler"):
        raise ValueError(f"poses.mode: expected 'sphere' or 'euler', got {mode!r}")
    if mode == "euler":
        e = c["poses"].get("euler_deg") or {}
        for key in ("pitch", "yaw", "roll"):
            rng_ = e.get(key)
            if rng_ is None or len(rng_) != 2 or not float(rng_[0]) <= float(rng_[1]):
                raise ValueError(f"poses.euler_deg.{key}: expected [low, high] degrees with low <= high, got {rng_!r}")
    poses = None
    n = int(c["num_images"])
    seq = None
    if c.get("sequence"):
        s = c["sequence_cfg"]
        R0 = euler_to_matrix(s["euler_deg"])
        Rs, ts, offsets = sequence_poses(R0, s["start_t_mm"], int(s["steps"]), float(s["step_mm"]))
        n = len(Rs)
        poses = {i: [(Rs[i], ts[i])] * len(objects) for i in range(n)}
        seq = {"step_mm": float(s["step_mm"]), "offsets_real_mm": offsets.tolist(),
               "euler_deg": list(map(float, s["euler_deg"]))}
    elif c["poses"].get("file"):
        data = json.loads(Path(c["poses"]["file"]).read_text())
        poses = {i: [(np.asarray(p["R_m2c"], float).reshape(3, 3), np.asarray(p["t_m2c"], float))] * len(objects)
                 for i, p in enumerate(data)}
        n = len(poses)
    if n < 1:
        raise ValueError(f"num_images: need at least 1, got {n}")

    scene_dir = root / str(c["split"]) / f"{int(c['scene_id']):06d}"
    scene_dir.mkdir(parents=True, exist_ok=True)
    write_models(root, {i: o.mesh for i, o in objects}, {i: o.keypoints_3d for i, o in objects},
                 {i: {k: o.info[k] for k in ("symmetries_continuous", "symmetries_discrete") if k in o.info}
                  for i, o in objects})
    write_json_atomic(root / "camera.json", {"fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]),
                                             "cy": float(K[1, 2]), "width": W, "height": H,
                                             "depth_scale": float(c["depth_scale"])})
    job = SynthJob(objects=objects, K=K, width=W, height=H, scene_dir=str(scene_dir), seed=int(c["seed"]),
                   cfg=c, poses=poses)

    camera, gt, gt_info = {}, {}, {}
    workers = int(c.get("workers") or 0)
    workers = min(workers if workers > 0 else (os.cpu_count() or 1), n)
    bar = tqdm(total=n, desc="hvnet synth", unit="img", disable=not c.get("progress", True))
    if workers <= 1:
        for im_id in range(n):
            camera[im_id], gt[im_id], gt_info[im_id] = render_synthetic_image(job, im_id)
            bar.update()
    else:
        with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_worker_init,
                                 initargs=(job,)) as pool:
            for im_id, (cam_e, gt_e, info_e) in pool.map(_worker_run, range(n), chunksize=max(1, n // (8 * workers))):
                camera[im_id], gt[im_id], gt_info[im_id] = cam_e, gt_e, info_e
                bar.update()
    bar.close()
    write_scene_json(scene_dir, camera, gt, gt_info)
    if seq is not None:
        write_json_atomic(scene_dir / "sequence.json", seq)
    preview = _preview(root, scene_dir, objects, K, gt)
    visib = [e["visib_fract"] for v in gt_info.values() for e in v]
    summary = {"out_dir": str(root), "scene_dir": str(scene_dir), "num_images": n,
               "objects": {i: o.name for i, o in objects}, "preview": str(preview),
               "visib_fract_mean": float(np.mean(visib)) if visib else math.nan}
    return summary


def run_synth(cfg) -> dict:
    """`hvnet synth` entry point (Hydra)."""
    summary = synthesize(cfg)
    print(f"hvnet synth: {summary['num_images']} images of {list(summary['objects'].values())} → {summary['out_dir']}"
          f" (mean visib_fract {summary['visib_fract_mean']:.2f}); preview {summary['preview']}")
    return summary
