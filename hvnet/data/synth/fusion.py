"""Cut-and-paste "fusion" samples from real annotated frames (PVNet's fusion images).

PVNet (Peng et al., CVPR 2019) trains on real images, renders, and *fusions*: real object
instances cut out with their masks and pasted into other real frames.  :class:`FusionSource`
is that, as a :class:`~hvnet.data.io.records.SampleSource` over a set of real frames
(:class:`BopFrames`: the images of a :class:`~hvnet.data.io.bop.BopReader`; :class:`FrameList`:
frames in memory).

Sample ``i`` (everything drawn from ``numpy.random.default_rng([seed, i])``, so a sample
is the same in any process and any order):

1. an instance of the target object in frame *a* (uniform over the target's instances);
   with probability ``real_prob`` the sample is frame *a* as it is (the real frames weigh
   more in a mix with many fusions);
2. a background frame *b* ≠ *a*; every instance of the target object in *b* is **removed**
   first (:func:`remove_object`), so the fused frame has no unannotated copy of the object;
3. *a*'s visible pixels are copied into *b* shifted by an integer ``(dx, dy)``, uniform over
   the shifts that keep the instance's visible box inside *b*;
4. with probability ``occluder_prob``, 1 … ``max_occluders`` instances of *other* objects
   (their visible pixels, from random frames, unannotated) are pasted over the target, each
   hiding at most what keeps the target's hidden fraction ≤ ``max_occluded_fraction``.

**Why the pose is exact.**  A pure image translation of the object's pixels by (dx, dy) is
exactly a principal-point shift: ``u = fx·X/Z + cx`` becomes ``u + dx = fx·X/Z + (cx + dx)``
for every point.  So the fused sample keeps *a*'s ``R_m2c``, ``t_m2c`` and gets
``K' = K`` with ``(cx, cy) + (dx, dy)`` (:func:`shift_camera`): projecting the model with
``K'`` lands exactly on the pasted pixels (integer shifts: a pixel copy, no resampling).  What
is not exact is only what a translation cannot change: the perspective the object is seen
with belongs to its old image position (an effect of the viewing-ray angle, small for
objects far from the camera), and the light and shadows are frame *a*'s.

**Why the object is removed by a patch.**  The target is in every frame of a BOP scene
(LM-O's scene 2 has the driller in all of them), so *b* cannot be chosen without it.  Its
region (the visible mask dilated by ``margin_px``, to cover the rendered mask's
misalignment with the real pixels) is filled with the *same pixels of another frame* whose
own instance of the object is clear of that region (``fill="patch"``, feathered over
``feather_px``): real texture, real sensor noise and real clutter at the object's scale.
OpenCV's inpainting (``fill="inpaint"``, Telea; also the fallback when no frame is clear of
the region) smears a region of LM-O's size (~100 px) into a smooth blob that real frames
never contain.  Pasting the new instance over the old one instead would leave parts of the
old one visible around it (another viewpoint has another silhouette).

Masks: ``mask`` is the pasted visible mask minus the occluders; ``mask_full`` is *a*'s full
silhouette shifted (pixels shifted out of the image are dropped).  Frames of different sizes
may be fused (the shift is drawn for *b*'s size).  numpy + OpenCV; no torch.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
from tqdm.auto import tqdm

from hvnet.common.checks import check_camera_matrix, check_int
from hvnet.data.io.bop_reader import read_mask
from hvnet.data.io.records import Sample

__all__ = [
    "FILL_MODES",
    "Instance",
    "Frame",
    "FrameList",
    "BopFrames",
    "FusionSource",
    "shift_camera",
    "shift_mask",
    "remove_object",
]

#: How :func:`remove_object` fills the removed object's region.
FILL_MODES = ("patch", "inpaint")
#: Frames tried for a patch (or an occluder, a target) before giving up.
MAX_TRIES = 20
#: Placements tried for one occluder (each must leave the target visible enough).
OCCLUDER_TRIES = 5
#: Visible pixels an instance needs to be pasted (as the target or as an occluder).
MIN_PASTE_PIXELS = 64


@dataclass(frozen=True)
class Instance:
    """One annotated object instance of a frame.

    obj_id: BOP id.  R_m2c (3, 3), t_m2c (3,) mm.  mask: (H, W) bool, its visible pixels.
    mask_full: (H, W) bool full silhouette, or None (not needed for occluders)."""

    obj_id: int
    R_m2c: np.ndarray
    t_m2c: np.ndarray
    mask: np.ndarray
    mask_full: np.ndarray | None = None


@dataclass(frozen=True)
class Frame:
    """One real image: rgb (H, W, 3) uint8, K (3, 3), its annotated instances, key
    ``(scene_id, im_id)`` and ``source`` (a file name, for messages)."""

    rgb: np.ndarray
    K: np.ndarray
    instances: tuple[Instance, ...]
    key: tuple[int, int] = (0, 0)
    source: str = ""


class FrameList:
    """Frames held in memory (tests, small sets): ``frame(i)``, ``instances(i)`` (the frame's
    instances without its image), ``catalog()``, ``keypoints_3d``.

    keypoints: ``{obj_id: (K, 3) mm}`` (what :meth:`keypoints_3d` returns)."""

    def __init__(self, frames: Sequence[Frame], keypoints: dict | None = None):
        self.frames = list(frames)
        if not self.frames:
            raise ValueError("frames: at least one frame is required")
        self._keypoints = {int(k): np.asarray(v, np.float64) for k, v in (keypoints or {}).items()}

    def __len__(self) -> int:
        return len(self.frames)

    def frame(self, index: int) -> Frame:
        return self.frames[int(index)]

    def instances(self, index: int) -> tuple[Instance, ...]:
        return self.frames[int(index)].instances

    def catalog(self) -> list[tuple[int, int, int]]:
        """``(frame index, instance index, obj_id)`` of every instance."""
        return [(f, j, inst.obj_id) for f, fr in enumerate(self.frames) for j, inst in enumerate(fr.instances)]

    def keypoints_3d(self, obj_id: int) -> np.ndarray:
        if int(obj_id) not in self._keypoints:
            raise KeyError(f"keypoints_3d: no keypoints for obj_id {obj_id} (have {sorted(self._keypoints)})")
        return self._keypoints[int(obj_id)].copy()


def _crop(mask: np.ndarray) -> tuple:
    """A bool mask as ``(shape, y0, x0, crop)`` (its bounding box only; empty: crop None)."""
    ys, xs = np.nonzero(mask)
    if len(ys) == 0:
        return mask.shape, 0, 0, None
    y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
    return mask.shape, int(y0), int(x0), np.ascontiguousarray(mask[y0:y1, x0:x1])


def _uncrop(packed: tuple) -> np.ndarray:
    shape, y0, x0, crop = packed
    out = np.zeros(shape, bool)
    if crop is not None:
        out[y0 : y0 + crop.shape[0], x0 : x0 + crop.shape[1]] = crop
    return out


class BopFrames:
    """The images of a :class:`~hvnet.data.io.bop.BopReader` as fusion frames.

    reader: its ``images`` are the frames, with all their annotated instances whatever the
    reader's ``obj_ids``; masks come from the reader's mask files or its renders (its
    ``mask_source``), computed once per frame and process and kept as bounding-box crops (a
    few kB each).  Full silhouettes are kept for the reader's objects (``obj_ids``, the fusion
    targets); the other instances (occluders) need their visible pixels only.
    :meth:`catalog` lists the reader's kept samples (its ``obj_ids``, ``min_visib_fract``) and
    every instance of another object that has visible pixels (BOP's ``px_count_visib`` when
    known).  cache_images: decoded images kept (the most recently used; a fusion sample reads
    three or four frames)."""

    def __init__(self, reader, cache_images: int = 4):
        self.reader = reader
        self.cache_images = check_int(cache_images, "cache_images", 1)
        self._masks: dict[int, list[tuple]] = {}
        self._rgb: OrderedDict[int, np.ndarray] = OrderedDict()
        if not reader.images:
            raise ValueError(f"reader: no images in {getattr(reader, 'split_root', reader)}")

    def _is_target(self, obj_id: int) -> bool:
        return self.reader.obj_ids is None or int(obj_id) in self.reader.obj_ids

    def __len__(self) -> int:
        return len(self.reader.images)

    def catalog(self) -> list[tuple[int, int, int]]:
        kept = set(self.reader.samples)
        out = []
        for f, im in enumerate(self.reader.images):
            for j, ann in enumerate(im.annotations):
                seen = ann.px_count_visib is None or ann.px_count_visib > 0
                if (f, j) in kept or (not self._is_target(ann.obj_id) and seen):
                    out.append((f, j, int(ann.obj_id)))
        return out

    def _instance_masks(self, index: int) -> list[tuple]:
        """``[(visible, full or None)]`` packed, per annotation of image ``index`` (cached)."""
        if index not in self._masks:
            im = self.reader.images[index]
            shape = (im.height, im.width)
            packed = []
            for ann in im.annotations:
                if self._is_target(ann.obj_id):
                    full, visib = self.reader.masks(im, ann)
                    packed.append((_crop(visib), _crop(full)))
                    continue
                _, visib_path = self.reader.mask_paths(im, ann)
                use_file = self.reader.mask_source == "files" or (
                    self.reader.mask_source == "auto" and visib_path.is_file()
                )
                visib = read_mask(visib_path, shape) if use_file else self.reader.render_visible_mask(im, ann)
                packed.append((_crop(visib), None))
            self._masks[index] = packed
        return self._masks[index]

    def precompute(self, progress: bool = False) -> None:
        """Compute every frame's masks now and decode the first ``cache_images`` images (a tqdm bar
        with ``progress``): DataLoader workers forked afterwards inherit them instead of each
        computing its own."""
        for index in tqdm(range(len(self)), desc="fusion frames", unit="img", disable=not progress):
            self._instance_masks(index)
            if index < self.cache_images:
                self._image(index)

    def _image(self, index: int) -> np.ndarray:
        if index not in self._rgb:
            self._rgb[index] = self.reader.load_rgb(self.reader.images[index])
            while len(self._rgb) > self.cache_images:
                self._rgb.popitem(last=False)
        self._rgb.move_to_end(index)
        return self._rgb[index]

    def instances(self, index: int) -> tuple[Instance, ...]:
        """The annotated instances of image ``index`` (masks as full-size arrays), no image read."""
        im = self.reader.images[int(index)]
        return tuple(
            Instance(
                obj_id=int(ann.obj_id),
                R_m2c=np.asarray(ann.R_m2c, np.float64),
                t_m2c=np.asarray(ann.t_m2c, np.float64),
                mask=_uncrop(vis),
                mask_full=None if full is None else _uncrop(full),
            )
            for ann, (vis, full) in zip(im.annotations, self._instance_masks(int(index)), strict=True)
        )

    def frame(self, index: int) -> Frame:
        index = int(index)
        im = self.reader.images[index]
        return Frame(
            self._image(index), im.K, self.instances(index), (int(im.scene_id), int(im.im_id)), str(im.rgb_path)
        )

    def keypoints_3d(self, obj_id: int) -> np.ndarray:
        return self.reader.keypoints_3d(obj_id)


# --------------------------------------------------------------------------- pixel operations


def shift_camera(K, dx: float, dy: float) -> np.ndarray:
    """(3, 3) ``K`` with its principal point moved by ``(dx, dy)`` px: the camera of an image
    translated by (dx, dy) (module docstring: exact for every point)."""
    K2 = check_camera_matrix(K, "K").astype(np.float64, copy=True)
    K2[0, 2] += float(dx)
    K2[1, 2] += float(dy)
    return K2


def _slices(n_src: int, n_dst: int, d: int) -> tuple[slice, slice]:
    """Source and destination slices of a 1D integer shift by ``d`` (clipped to both sizes)."""
    lo, hi = max(0, -d), min(n_src, n_dst - d)
    if hi <= lo:
        return slice(0, 0), slice(0, 0)
    return slice(lo, hi), slice(lo + d, hi + d)


def shift_mask(mask: np.ndarray, dx: int, dy: int, shape: tuple[int, int] | None = None) -> np.ndarray:
    """(H', W') bool: ``mask`` (H, W) translated by integer ``(dx, dy)`` px into a canvas of
    ``shape`` (None: the same size); what leaves the canvas is dropped."""
    mask = np.asarray(mask, bool)
    h, w = mask.shape if shape is None else shape
    out = np.zeros((h, w), bool)
    sy, ty = _slices(mask.shape[0], h, int(dy))
    sx, tx = _slices(mask.shape[1], w, int(dx))
    out[ty, tx] = mask[sy, sx]
    return out


def _paste(canvas: np.ndarray, rgb: np.ndarray, mask: np.ndarray, dx: int, dy: int) -> np.ndarray:
    """Copy ``rgb``'s pixels under ``mask`` into ``canvas`` (in place) shifted by (dx, dy);
    returns the pasted mask in canvas coordinates."""
    h, w = canvas.shape[:2]
    sy, ty = _slices(rgb.shape[0], h, int(dy))
    sx, tx = _slices(rgb.shape[1], w, int(dx))
    m = np.zeros((h, w), bool)
    m[ty, tx] = mask[sy, sx]
    region = canvas[ty, tx]
    region[m[ty, tx]] = rgb[sy, sx][mask[sy, sx]]
    return m


def _box(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    ys, xs = np.nonzero(mask)
    if len(ys) == 0:
        return None
    return int(xs.min()), int(ys.min()), int(xs.max()), int(ys.max())


def _dilate(mask: np.ndarray, r: int) -> np.ndarray:
    if r <= 0:
        return mask.copy()
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    return cv2.dilate(mask.astype(np.uint8), k) > 0


def _blend(rgb: np.ndarray, donor: np.ndarray, region: np.ndarray, feather_px: float) -> np.ndarray:
    """``donor`` inside ``region`` (weight 1 there), fading into ``rgb`` over ``feather_px`` outside."""
    out = rgb.copy()
    x0, y0, x1, y1 = _box(region)
    pad = int(np.ceil(3 * feather_px)) + 1
    ys = slice(max(y0 - pad, 0), y1 + pad + 1)
    xs = slice(max(x0 - pad, 0), x1 + pad + 1)
    alpha = region[ys, xs].astype(np.float32)
    if feather_px > 0:
        alpha = np.maximum(alpha, cv2.GaussianBlur(alpha, (0, 0), float(feather_px)) * 2.0).clip(0, 1)
    a = alpha[..., None]
    mixed = rgb[ys, xs].astype(np.float32) * (1 - a) + donor[ys, xs].astype(np.float32) * a + 0.5
    out[ys, xs] = np.clip(mixed, 0, 255).astype(np.uint8)
    return out


def remove_object(
    frames,
    index: int,
    obj_id: int,
    rng: np.random.Generator,
    *,
    fill: str = "patch",
    margin_px: int = 5,
    feather_px: float = 2.0,
    frame: Frame | None = None,
) -> tuple[np.ndarray, dict]:
    """Frame ``index`` of ``frames`` with every instance of ``obj_id`` removed: ``(rgb, info)``.

    The region (the instances' visible masks dilated by ``margin_px``) gets the same pixels of
    another frame of the same size whose own ``obj_id`` instances (dilated likewise) are clear of
    it (``fill="patch"``, blended over ``feather_px``; up to :data:`MAX_TRIES` random frames),
    else OpenCV's Telea inpainting (``fill="inpaint"``, or no clear frame).  info: ``fill``
    (``none`` | ``patch`` | ``inpaint``), ``donor`` (its key or None), ``pixels`` (the region's).
    The module docstring says why a patch."""
    if fill not in FILL_MODES:
        raise ValueError(f"fill: expected one of {FILL_MODES}, got {fill!r}")
    fr = frames.frame(index) if frame is None else frame
    rgb = np.asarray(fr.rgb)
    region = np.zeros(rgb.shape[:2], bool)
    for inst in fr.instances:
        if inst.obj_id == int(obj_id):
            region |= _dilate(inst.mask, int(margin_px))
    info = {"fill": "none", "donor": None, "pixels": int(region.sum())}
    if not region.any():
        return rgb.copy(), info
    if fill == "patch" and len(frames) > 1:
        # the donor's own instances, dilated like ours, must be clear of the region and its feather
        reach = _dilate(region, int(margin_px) + int(np.ceil(2 * feather_px)))
        for _ in range(MAX_TRIES):
            j = int(rng.integers(len(frames) - 1))
            j += j >= int(index)
            theirs = [inst.mask for inst in frames.instances(j) if inst.obj_id == int(obj_id)]
            if any(m.shape != region.shape or (m & reach).any() for m in theirs):
                continue
            donor = frames.frame(j)
            if donor.rgb.shape == rgb.shape:
                info.update(fill="patch", donor=list(donor.key))
                return _blend(rgb, donor.rgb, region, feather_px), info
    info["fill"] = "inpaint"
    return cv2.inpaint(np.ascontiguousarray(rgb), region.astype(np.uint8), 5, cv2.INPAINT_TELEA), info


# --------------------------------------------------------------------------- the source


@dataclass
class _Draw:
    """What one fusion sample was made of (its ``meta["fusion"]``)."""

    frame: list
    background: list | None = None
    shift: list = field(default_factory=lambda: [0, 0])
    fill: dict | None = None
    occluders: list = field(default_factory=list)


class FusionSource:
    """``num_samples`` fusion samples of object ``obj_id`` from ``frames`` (module docstring).

    frames: :class:`BopFrames` | :class:`FrameList` (anything with ``len``, ``frame(i)``,
    ``instances(i)``, ``catalog()``, ``keypoints_3d``).  seed: sample ``i`` draws from ``default_rng([seed, i])``.
    real_prob: probability that a sample is the real frame itself.  occluder_prob,
    max_occluders: other objects' instances pasted over the target.  max_occluded_fraction: of the
    target's pasted visible pixels hidden at most.  fill, margin_px, feather_px:
    :func:`remove_object`.  ``meta["fusion"]`` of each sample records its frames, shift, fill and
    occluders; :attr:`image_ids` are the sample indices (one "image" per sample)."""

    def __init__(
        self,
        frames,
        obj_id: int,
        num_samples: int,
        *,
        seed: int = 0,
        real_prob: float = 0.0,
        occluder_prob: float = 0.5,
        max_occluders: int = 2,
        max_occluded_fraction: float = 0.5,
        fill: str = "patch",
        margin_px: int = 5,
        feather_px: float = 2.0,
    ):
        self.frames = frames
        self.obj_id = check_int(obj_id, "obj_id", 0)
        self.num_samples = check_int(num_samples, "num_samples", 1)
        self.seed = check_int(seed, "seed", 0)
        for name, v in (
            ("real_prob", real_prob),
            ("occluder_prob", occluder_prob),
            ("max_occluded_fraction", max_occluded_fraction),
        ):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= float(v) <= 1.0:
                raise ValueError(f"{name}: expected a probability / fraction in [0, 1], got {v!r}")
        self.real_prob, self.occluder_prob = float(real_prob), float(occluder_prob)
        self.max_occluded_fraction = float(max_occluded_fraction)
        self.max_occluders = check_int(max_occluders, "max_occluders", 0)
        if fill not in FILL_MODES:
            raise ValueError(f"fill: expected one of {FILL_MODES}, got {fill!r}")
        self.fill = fill
        self.margin_px = check_int(margin_px, "margin_px", 0)
        if isinstance(feather_px, bool) or not isinstance(feather_px, (int, float)) or not feather_px >= 0:
            raise ValueError(f"feather_px: expected a number >= 0, got {feather_px!r}")
        self.feather_px = float(feather_px)
        catalog = list(frames.catalog())
        self._targets = [(f, j) for f, j, o in catalog if o == self.obj_id]
        self._occluders = [(f, j) for f, j, o in catalog if o != self.obj_id]
        if not self._targets:
            raise ValueError(f"obj_id: object {self.obj_id} has no instance in the {len(frames)} frames")
        self.image_ids = list(range(self.num_samples))

    def __len__(self) -> int:
        return self.num_samples

    def keypoints_3d(self, obj_id: int) -> np.ndarray:
        return self.frames.keypoints_3d(obj_id)

    def _target(self, rng) -> tuple[int, Frame, Instance]:
        """A target instance with at least :data:`MIN_PASTE_PIXELS` visible pixels (the first
        drawn if none of :data:`MAX_TRIES` has them)."""
        first = None
        for _ in range(MAX_TRIES):
            f, j = self._targets[int(rng.integers(len(self._targets)))]
            if first is None:
                first = (f, j)
            if self.frames.instances(f)[j].mask.sum() >= MIN_PASTE_PIXELS:
                break
        else:
            f, j = first
        fr = self.frames.frame(f)
        return f, fr, fr.instances[j]

    def _occlude(self, rng, canvas: np.ndarray, visible: np.ndarray, draw: _Draw) -> np.ndarray:
        """Paste other objects' instances over the target; returns its remaining visible mask."""
        if not self._occluders or self.max_occluders == 0 or rng.random() >= self.occluder_prob:
            return visible
        n0 = int(visible.sum())
        ys, xs = np.nonzero(visible)
        for _ in range(int(rng.integers(1, self.max_occluders + 1))):
            f, j = self._occluders[int(rng.integers(len(self._occluders)))]
            occ = self.frames.instances(f)[j].mask
            box = _box(occ)
            if box is None or occ.sum() < MIN_PASTE_PIXELS:
                continue
            cx, cy = (box[0] + box[2]) / 2.0, (box[1] + box[3]) / 2.0
            w, h = box[2] - box[0] + 1, box[3] - box[1] + 1
            for _ in range(OCCLUDER_TRIES):  # its box centre near a target pixel, hiding not too much
                k = int(rng.integers(len(ys)))
                dx = int(round(xs[k] - cx + rng.uniform(-0.5, 0.5) * w))
                dy = int(round(ys[k] - cy + rng.uniform(-0.5, 0.5) * h))
                left = visible & ~shift_mask(occ, dx, dy, canvas.shape[:2])
                if n0 - int(left.sum()) <= self.max_occluded_fraction * n0 and left.sum() >= MIN_PASTE_PIXELS:
                    break
            else:
                continue
            fr = self.frames.frame(f)
            _paste(canvas, fr.rgb, occ, dx, dy)
            visible = left
            draw.occluders.append({"frame": list(fr.key), "obj_id": fr.instances[j].obj_id, "shift": [dx, dy]})
        return visible

    def get_sample(self, index: int) -> Sample:
        """Fusion sample ``index`` (module docstring)."""
        n = len(self)
        if not 0 <= int(index) < n:
            raise IndexError(f"index {index} out of range for {n} fusion samples")
        rng = np.random.default_rng([self.seed, int(index)])
        fa, A, inst = self._target(rng)
        draw = _Draw(frame=list(A.key))
        if len(self.frames) < 2 or rng.random() < self.real_prob:
            return self._sample(index, A.rgb.copy(), inst.mask, A.K, inst, inst.mask_full, draw, A.source)
        fb = int(rng.integers(len(self.frames) - 1))
        fb += fb >= fa
        B = self.frames.frame(fb)
        canvas, draw.fill = remove_object(
            self.frames,
            fb,
            self.obj_id,
            rng,
            fill=self.fill,
            margin_px=self.margin_px,
            feather_px=self.feather_px,
            frame=B,
        )
        h, w = canvas.shape[:2]
        x0, y0, x1, y1 = _box(inst.mask) or (0, 0, 0, 0)
        dx = int(rng.integers(-x0, max(w - 1 - x1, -x0) + 1))
        dy = int(rng.integers(-y0, max(h - 1 - y1, -y0) + 1))
        draw.background, draw.shift = list(B.key), [dx, dy]
        pasted = _paste(canvas, A.rgb, inst.mask, dx, dy)
        visible = self._occlude(rng, canvas, pasted, draw)
        full = None if inst.mask_full is None else shift_mask(inst.mask_full, dx, dy, (h, w)) | pasted
        where = f"{A.source} pasted into {B.source} at ({dx:+d}, {dy:+d})"
        return self._sample(index, canvas, visible, shift_camera(A.K, dx, dy), inst, full, draw, where)

    def _sample(self, index, rgb, mask, K, inst: Instance, full, draw: _Draw, where: str) -> Sample:
        return Sample(
            rgb=rgb,
            mask=mask,
            K=K,
            R_m2c=inst.R_m2c,
            t_m2c=inst.t_m2c,
            obj_id=self.obj_id,
            mask_full=full,
            source=f"fusion {index}: {where}",
            meta={"fusion": vars(draw)},
        )
