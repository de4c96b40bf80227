"""`hvnet infer`: onboard inference with an exported model — plain argparse, no torch, no Hydra.

    hvnet infer --model model.onnx --image frame.png [--camera camera.json] [--out overlay.png]

Prints the pose as JSON on stdout (``status``, ``R_m2c``, ``t_m2c`` mm, keypoints,
confidences, timings).  Exit code 0: a pose; 1: no pose (the status says why:
``no_object``, ``too_few_keypoints``, ``pnp_failed``); 2: a usage problem — a missing file or
a directory in its place, an unreadable model / image / camera, an image the model cannot
take, an ``--out`` extension OpenCV cannot write, an output path that is a directory or whose
parent is a file — said in one line on stderr, checked before the model runs where it can be;
3: an unexpected internal error (a traceback, on stderr).
``--camera``: a JSON file with ``fx, fy, cx, cy`` (BOP ``camera.json``), ``K`` (3×3 or
9 numbers) or ``cam_K`` (BOP ``scene_camera.json`` entry); without it the camera stored
in the model is used.
"""

from __future__ import annotations

import argparse
import errno
import json
import sys
import traceback
from pathlib import Path

import numpy as np

__all__ = [
    "main",
    "read_camera",
    "read_image",
    "check_output_path",
    "EXIT_OK",
    "EXIT_NO_POSE",
    "EXIT_USAGE",
    "EXIT_INTERNAL",
]

EXIT_OK, EXIT_NO_POSE, EXIT_USAGE, EXIT_INTERNAL = 0, 1, 2, 3


def _input_file(path, what: str) -> Path:
    """``path`` as an existing regular file, else FileNotFoundError / IsADirectoryError naming it."""
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(errno.EISDIR, f"{what} is a directory, not a file", str(path))
    if not path.is_file():
        raise FileNotFoundError(errno.ENOENT, f"{what} not found", str(path))
    return path


def check_output_path(path, what: str, image: bool = False) -> Path:
    """``path`` as a file that can be written: not a directory, no parent that is a file, and
    (``image``) an extension ``cv2.imwrite`` has a writer for.  ValueError naming it otherwise."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{what}: {path} is a directory; give a file name")
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise ValueError(f"{what}: {path}: {parent} is a file, not a directory")
            break
    if image:
        import cv2

        if not path.suffix or not cv2.haveImageWriter(str(path)):
            raise ValueError(
                f"{what}: OpenCV cannot write {path.suffix or 'files without an extension'} images "
                f"({path}); use e.g. .png or .jpg"
            )
    return path


def _message(exc: Exception) -> str:
    """One line for an error: ``strerror: filename`` for OS errors, else the message."""
    if isinstance(exc, OSError) and exc.strerror and exc.filename:
        return f"{exc.strerror}: {exc.filename}"
    return str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__


def read_camera(path) -> np.ndarray:
    """K (3, 3) from a camera JSON file (module docstring); ValueError / FileNotFoundError /
    IsADirectoryError naming the file."""
    from hvnet.common.checks import check_camera_matrix

    path = _input_file(path, "camera file")
    text = path.read_bytes().decode("utf-8", errors="replace")
    try:
        raw = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"camera: {path} is not valid JSON ({exc})") from None
    raw = raw if isinstance(raw, dict) else {"(not an object)": raw}
    if all(k in raw for k in ("fx", "fy", "cx", "cy")):
        K = [[raw["fx"], 0.0, raw["cx"]], [0.0, raw["fy"], raw["cy"]], [0.0, 0.0, 1.0]]
    elif "K" in raw or "cam_K" in raw:
        K = np.asarray(raw.get("K", raw.get("cam_K")), dtype=np.float64)
        if K.size != 9:
            raise ValueError(f"camera: {path}: K must have 9 numbers, got {K.size}")
        K = K.reshape(3, 3)
    else:
        raise ValueError(
            f"camera: {path} needs a JSON object with fx, fy, cx, cy or K (3x3) or cam_K, got {sorted(raw)}"
        )
    return check_camera_matrix(K, f"camera {path}")


def read_image(path) -> np.ndarray:
    """(H, W, 3) uint8 RGB from an image file (a grayscale file is expanded to 3 channels);
    ValueError / FileNotFoundError / IsADirectoryError naming the file."""
    import cv2

    path = _input_file(path, "image")
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError(f"image: {path} cannot be decoded by OpenCV (not an image file?)")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def _parser() -> argparse.ArgumentParser:
    from hvnet.pose.postprocess import PNP_VARIANTS

    ap = argparse.ArgumentParser(
        prog="hvnet infer", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--model", required=True, type=Path, help="an `hvnet export` .onnx file")
    ap.add_argument("--image", required=True, type=Path, help="RGB image file (PNG, JPEG, …)")
    ap.add_argument("--camera", type=Path, default=None, help="camera JSON (default: the model's training camera)")
    ap.add_argument("--out", type=Path, default=None, help="write an overlay image (keypoints + 3D box) here")
    ap.add_argument("--json", type=Path, default=None, help="also write the JSON result to this file")
    ap.add_argument("--threads", type=int, default=None, help="onnxruntime intra-op threads (default: all cores)")
    ap.add_argument("--providers", nargs="+", default=None, help="onnxruntime execution providers")
    ap.add_argument("--min-confidence", type=float, default=0.0, help="keypoints below this are not used for PnP")
    ap.add_argument(
        "--pnp",
        choices=sorted(PNP_VARIANTS),
        default="weighted",
        help="the PnP variant (as `hvnet eval pnp=`; default: weighted, EPnP weighted by the voting covariances)",
    )
    ap.add_argument("--no-weights", action="store_true", help="the variant without the covariance weights")
    ap.add_argument("--refine", action="store_true", help="the variant with LM refinement (with --no-weights)")
    ap.add_argument("--ransac", action="store_true", help="the variant with RANSAC PnP over the keypoints")
    return ap


def _estimate(args):
    """The model, the camera, the image and the result; usage problems raise (OSError, ValueError)."""
    from hvnet.runtime.estimator import PoseEstimator

    if args.out is not None:
        check_output_path(args.out, "--out", image=True)
    if args.json is not None:
        check_output_path(args.json, "--json")
    image = read_image(args.image)
    K = read_camera(args.camera) if args.camera is not None else None
    est = PoseEstimator(
        args.model,
        providers=args.providers,
        threads=args.threads,
        min_confidence=args.min_confidence,
        pnp=args.pnp,
        weighted=False if args.no_weights else None,
        refine=True if args.refine else None,
        ransac=True if args.ransac else None,
    )
    K = est.camera(K, image.shape[:2])
    return est, K, image, est.estimate(image, K)


def _write_outputs(args, est, K, image, result, payload: dict) -> str:
    """The overlay (``--out``) and the JSON file (``--json``); returns the JSON text."""
    if args.out is not None:
        import cv2

        from hvnet.runtime.overlay import draw_pose_overlay

        info = est.info
        over = draw_pose_overlay(image, result, K, info.bbox_3d, info.keypoints_3d)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        if not cv2.imwrite(str(args.out), cv2.cvtColor(over, cv2.COLOR_RGB2BGR)):
            raise ValueError(f"--out: cannot write the overlay {args.out}")
        payload["overlay"] = str(args.out)
    text = json.dumps(payload, indent=2)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(text + "\n")
    return text


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    try:
        est, K, image, result = _estimate(args)
        info = est.info
        payload = {
            "model": str(args.model),
            "image": str(args.image),
            "K": K.tolist(),
            "object": {
                "obj_id": info.obj_id,
                "name": info.object_name,
                "diameter_mm": info.diameter_mm,
                "symmetric": info.symmetric,
            },
            "variant": info.variant,
            "precision": info.precision,
            **result.to_dict(),
        }
        text = _write_outputs(args, est, K, image, result, payload)
    except (OSError, ValueError) as exc:
        print(f"hvnet infer: error: {_message(exc)}", file=sys.stderr)
        return EXIT_USAGE
    except Exception:  # a bug, not a usage problem: keep the traceback, never the "no pose" code
        traceback.print_exc()
        print("hvnet infer: internal error (the traceback above); please report it", file=sys.stderr)
        return EXIT_INTERNAL
    print(text)
    return EXIT_OK if result.success else EXIT_NO_POSE


if __name__ == "__main__":
    raise SystemExit(main())
