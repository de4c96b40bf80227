"""The target detector of the L–V chain: the ground-truth mask's box or a trained localiser's.

The L–V paper finds the shore plug with YOLOv3 and segments the beacon inside its box.
``detector: gt`` (``configs/beacon.yaml``) stands in for it with the ground-truth mask's
bounding box; ``detector: localizer`` runs the zoom-in's pass-1 network of an ``hvnet train``
checkpoint (``model.localizer``, :mod:`hvnet.models.localizer`) on the whole rendered frame:
the frame resized with ``cv2.resize(INTER_AREA)`` to the localiser's ``input_size``, /255 then
``(x − mean) / std`` with the checkpoint's ``input.normalize``, sigmoid, then
:func:`hvnet.pose.localize.localize_frame` (the rule ``hvnet eval`` and the runtime use) → the
box in frame pixels.  Either box is then grown the same way
(:func:`~hvnet.baselines.lv.pipeline.grow_box`: ``roi_margin_frac`` × its size +
``roi_margin_px``); everything after the box is unchanged.

A detection is *successful* when the localiser returns a box whose IoU with the ground-truth
mask's box is at least :data:`DETECTION_IOU`; a frame without a box, or with a box on
something else, is a detection failure (Table 1, :mod:`~hvnet.baselines.lv.experiments`).

:func:`detector_training_poses` draws the poses a localiser of the shore plug is trained on
(the experiments' pose ranges, for ``hvnet synth poses.file=…``).

torch is imported only when a localiser is loaded (the ``gt`` path and the rest of
:mod:`hvnet.baselines.lv` stay numpy + OpenCV).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from hvnet.baselines.lv.sim import plug_rotation
from hvnet.pose.localize import LOCALIZER_MIN_PIXELS, LOCALIZER_THRESHOLD, Localization, localize_frame, localizer_input

__all__ = [
    "DETECTORS",
    "DETECTION_IOU",
    "LocalizerDetector",
    "load_detector",
    "detector_training_poses",
]

#: ``detector`` values of configs/beacon.yaml.
DETECTORS = ("gt", "localizer")
#: A localiser box counts as a successful detection at this IoU with the ground-truth mask box.
DETECTION_IOU = 0.5


class LocalizerDetector:
    """The pass-1 localiser of an ``hvnet train`` checkpoint as the L–V chain's detector (module docstring).

    ckpt_path: the checkpoint (``model.localizer`` present, e.g. trained with
    ``model.localizer.enabled=true``).  threads: torch intra-op threads (None: leave torch's).
    Raises ``FileNotFoundError`` (no file) or ``ValueError`` (not an hvnet checkpoint, or one
    without a localiser), both naming ``detector_ckpt`` and the file.
    ``detect(rgb (H, W, 3) uint8 RGB)`` → :class:`~hvnet.pose.localize.Localization` (box in
    frame pixels, inclusive) or None.
    """

    def __init__(
        self,
        ckpt_path,
        threads: int | None = None,
        threshold: float = LOCALIZER_THRESHOLD,
        min_pixels: int = LOCALIZER_MIN_PIXELS,
    ):
        if ckpt_path is None or str(ckpt_path) == "":
            raise ValueError("detector_ckpt: detector=localizer needs a checkpoint path (detector_ckpt=PATH)")
        path = Path(ckpt_path)
        if not path.is_file():
            raise FileNotFoundError(2, "detector_ckpt: checkpoint not found", str(path))
        import torch

        from hvnet.checkpoint import build_model, load_checkpoint

        if threads is not None:
            torch.set_num_threads(int(threads))
        try:
            ckpt = load_checkpoint(path)
        except ValueError as exc:  # CheckpointError
            raise ValueError(f"detector_ckpt: {path}: {exc}") from None
        model = build_model(ckpt)
        localizer = getattr(model, "localizer", None)
        if localizer is None:
            raise ValueError(
                f"detector_ckpt: {path} has no localiser (model.localizer is None); train one with "
                "model.localizer.enabled=true"
            )
        norm = ckpt["input"]["normalize"]
        self.path = path
        self.localizer = localizer.eval()
        self.input_size = tuple(int(v) for v in localizer.input_size)  # (h, w)
        self.mean = np.asarray(norm["mean"], dtype=np.float32).reshape(1, 1, 3)
        self.std = np.asarray(norm["std"], dtype=np.float32).reshape(1, 1, 3)
        self.threshold = float(threshold)
        self.min_pixels = int(min_pixels)
        self._torch = torch

    def probability(self, rgb) -> np.ndarray:
        """The localiser's object probability (h, w) at its ``input_size`` for one RGB frame."""
        img = np.asarray(rgb)
        if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
            raise ValueError(f"rgb: expected an (H, W, 3) uint8 RGB frame, got {img.shape} {img.dtype}")
        small = localizer_input(img, self.input_size)
        x = (small.astype(np.float32) / 255.0 - self.mean) / self.std
        t = self._torch.from_numpy(np.ascontiguousarray(x.transpose(2, 0, 1)))[None]
        with self._torch.inference_mode():
            logits = self.localizer(t)["loc_logits"]
        return self._torch.sigmoid(logits)[0, 0].numpy()

    def detect(self, rgb) -> Localization | None:
        """The plug's box in the frame (:func:`~hvnet.pose.localize.localize_frame`) or None."""
        prob = self.probability(rgb)
        return localize_frame(prob, np.shape(rgb)[:2], self.threshold, self.min_pixels)


def load_detector(detector: str, detector_ckpt=None, threads: int | None = None) -> LocalizerDetector | None:
    """``detector`` (one of :data:`DETECTORS`) → None for ``gt`` (the mask box) or a
    :class:`LocalizerDetector` of ``detector_ckpt``."""
    if detector not in DETECTORS:
        raise ValueError(f"detector: expected one of {list(DETECTORS)}, got {detector!r}")
    if detector == "gt":
        return None
    return LocalizerDetector(detector_ckpt, threads=threads)


def detector_training_poses(
    n: int,
    seed: int = 0,
    theta_deg: float = 90.0,
    phi_deg: float = 35.0,
    psi_deg: float = 30.0,
    x_mm: float = 110.0,
    y_mm: float = 70.0,
    depth_mm=(430.0, 1150.0),
) -> list[dict]:
    """``n`` shore-plug poses covering the experiments' ranges, as ``hvnet synth``'s
    ``poses.file`` entries ``{"R_m2c": 9 numbers, "t_m2c": 3 numbers (mm)}``.

    ``R_m2c = plug_rotation(θ, φ, ψ)`` with θ, φ, ψ uniform in ± the given amplitudes
    (configs/beacon.yaml: Table 1 shakes θ ± 60°, φ ± 15°, ψ ± 5°; Tables 2–4 reach θ ± 50°,
    φ ± 30°; the extension ψ ± 30°); ``t`` uniform in ± ``x_mm``, ± ``y_mm`` and ``depth_mm``
    (Table 1: rest offsets ± (60, 40) mm plus swings of (40, 20, 30) mm at 480 … 1100 mm).
    """
    if int(n) < 1:
        raise ValueError(f"n: expected at least 1 pose, got {n!r}")
    z0, z1 = (float(v) for v in depth_mm)
    if not 0 < z0 <= z1 or not math.isfinite(z1):
        raise ValueError(f"depth_mm: expected 0 < near <= far, got {depth_mm!r}")
    rng = np.random.default_rng([int(seed), 13008])
    out = []
    for _ in range(int(n)):
        th, ph, ps = (float(rng.uniform(-a, a)) for a in (theta_deg, phi_deg, psi_deg))
        t = [float(rng.uniform(-x_mm, x_mm)), float(rng.uniform(-y_mm, y_mm)), float(rng.uniform(z0, z1))]
        out.append({"R_m2c": plug_rotation(th, ph, ps).ravel().tolist(), "t_m2c": t})
    return out
