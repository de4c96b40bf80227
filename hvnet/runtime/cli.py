"""`hvnet infer`: onboard inference with an exported model — plain argparse, no torch, no Hydra.

    hvnet infer --model model.onnx --image frame.png [--camera camera.json] [--out overlay.png]
    hvnet infer --model model.onnx --images DIR [--track] [--overlay-video out.avi] [--overlay-dir DIR]
    hvnet infer --model model.onnx --video clip.mp4 [--track] [--overlay-video out.avi]
    hvnet infer --model model.onnx --video 0 --camera webcam.json --track   (a webcam; Ctrl-C ends it)

One image: prints the pose as JSON on stdout (``status``, ``R_m2c``, ``q_m2c`` (w, x, y, z),
``t_m2c`` in ``--units`` (mm; m), ``pose_covariance`` 6×6 (``[rx, ry, rz, tx, ty, tz]``, rad and those
units: docs/ARCHITECTURE.md §1), keypoints, confidences, timings; a zoom-in model adds ``box``, the
frame box its crop was made of, and ``box_source``).  Exit code 0: a pose; 1: no pose (the status says why:
``no_object``, ``too_few_keypoints``, ``pnp_failed``); 2: a usage problem — a missing file or
a directory in its place, an unreadable model / image / camera, a damaged image (one OpenCV
cannot decode, a truncated JPEG), an image the model cannot take (its size is checked before
the camera), a camera for another image size, an ``--out`` extension OpenCV cannot write, an
output path that is a directory or whose parent is a file, an output the disk refuses (full,
read-only; the message names the file) — said in one line on stderr, checked before the model
runs where it can be; 3: an unexpected internal error (a traceback, on stderr).  The pose is
printed before ``--json`` is written, so a refused ``--json`` (exit 2) does not lose it.
``--camera``: a JSON file with ``fx, fy, cx, cy`` (BOP ``camera.json``), ``K`` (3×3 or
9 numbers), ``cam_K`` (BOP ``scene_camera.json`` entry) or ``cameraMatrix`` + ``distCoeffs``
(SPEED+'s ``camera.json``), an OpenCV ``FileStorage`` YAML / XML or a ROS ``camera_info`` YAML
(:func:`hvnet.geometry.camera_model.load_camera`: OpenCV's distortion with 4, 5, 8, 12 or 14
coefficients; fisheye models are refused).  A lens with distortion is handled by the estimator
(:class:`~hvnet.runtime.PoseEstimator`'s ``undistort``; ``--undistort keypoints|frame``): frames need
not be undistorted first.  Its principal point must lie on the
image (one outside is a camera of another image size: refused, naming both sizes).  Without it
the camera stored in the model is used (for images of that camera's size only).

Streams — ``--images DIR`` (its image files, :data:`IMAGE_EXTENSIONS`, in sorted name order) or
``--video SOURCE`` (:func:`video_source`: a file OpenCV's ``VideoCapture`` reads, or a live source:
a camera index ``0``, a device path ``/dev/video0``, a URL ``rtsp://…`` / ``http(s)://…``) — print
one JSON object per line per frame, in frame order, flushed as each frame is done: ``index`` (0, 1,
…), ``frame`` (the file name, or the video's frame index), ``timestamp_s`` (the frame's time in
seconds: a video file's stream position, ``CAP_PROP_POS_MSEC`` / 1000; a live source's time since
it opened on a monotonic clock, taken as the frame is read; null for ``--images``), the result's
fields as above, ``box`` (null for whole-frame models) and ``tracked``.  A source that cannot be
opened is one line naming it and what was tried (exit 2; a URL's password is not printed).  A
stream ends cleanly at its end and on Ctrl-C (SIGINT: the frame in hand is finished first; a
second one stops at once): every line printed and written, ``--overlay-video`` finalised, the exit
code as below.  ``--track`` follows the object (:meth:`PoseEstimator.track
<hvnet.runtime.PoseEstimator.track>`: a zoom-in model crops the previous pose's box and runs
its localiser only when lost).  A stream's exit code: 0 when at least one frame gave a pose, 1
when none did, 2 for a usage problem — before the first frame (a video with no frames), or a
frame that cannot be read or taken (the lines of the frames before it stay valid; the stream
stops there) —, 3 as above, 130 for Ctrl-C before the first frame.  Every frame is checked as
one ``--image`` is; with ``--camera``
every frame must also have the first frame's size (one K is for one image size).  A video that
ends before the frame count its header promises (a truncated file) says so in a warning line on
stderr.  ``--json``'s lines are written as the frames are done (a disk that refuses one: exit
2, the file cut back to its whole lines).  ``--overlay-video`` is read back when the stream ends:
a video that does not hold every frame (OpenCV's writer does not report a full disk) is removed
and the stream exits 2 saying so.
A progress bar goes to stderr when stderr is a terminal (never to stdout; ``--no-progress``).
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import json
import math
import os
import re
import signal
import sys
import threading
import time
import traceback
from pathlib import Path

import numpy as np

from hvnet.geometry.camera_model import UNDISTORT_MODES, Camera
from hvnet.geometry.zoom import RECENTRE_PASSES, ROLL_PASSES
from hvnet.runtime.session import execution_providers, parse_providers
from hvnet.runtime.tracking import MOTIONS, RELOCALIZE_EVERY

__all__ = [
    "main",
    "IMAGE_EXTENSIONS",
    "VIDEO_FOURCC",
    "list_images",
    "video_source",
    "read_camera",
    "read_image",
    "jpeg_truncated",
    "check_output_path",
    "EXIT_OK",
    "EXIT_NO_POSE",
    "EXIT_USAGE",
    "EXIT_INTERNAL",
    "EXIT_INTERRUPTED",
]

EXIT_OK, EXIT_NO_POSE, EXIT_USAGE, EXIT_INTERNAL = 0, 1, 2, 3
#: Ctrl-C before a stream's first frame (or during one --image): the shell's code for SIGINT.
EXIT_INTERRUPTED = 130
#: The files of ``--images DIR`` that are frames (case-insensitive).
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm", ".pgm", ".webp")
#: ``--overlay-video``'s codec by extension (what opencv-python-headless writes).
VIDEO_FOURCC = {".avi": "MJPG", ".mp4": "mp4v", ".mkv": "FFV1"}
#: Frame rate of an ``--overlay-video`` made from ``--images`` (a video keeps its own).
IMAGES_FPS = 10.0
#: The clock of a live source's ``timestamp_s`` (seconds, monotonic).
_clock = time.monotonic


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


def read_camera(path) -> Camera:
    """The :class:`~hvnet.geometry.camera_model.Camera` (K and lens distortion) of a camera file (module
    docstring; :func:`hvnet.geometry.camera_model.load_camera`); ValueError / FileNotFoundError /
    IsADirectoryError naming the file."""
    from hvnet.geometry.camera_model import load_camera

    return load_camera(_input_file(path, "camera file"))


#: The first bytes of the image formats :func:`read_image` names when OpenCV cannot decode a file.
_SIGNATURES = {b"\x89PNG": "PNG", b"\xff\xd8": "JPEG", b"BM": "BMP", b"II*\x00": "TIFF", b"MM\x00*": "TIFF"}
#: JPEG markers without a length field (TEM, RST0–7, SOI, EOI).
_STANDALONE_MARKERS = frozenset([0x01, *range(0xD0, 0xDA)])


def jpeg_truncated(data: bytes) -> bool:
    """Whether JPEG bytes stop before the end-of-image marker (``FF D9``) of their image data.

    The header segments are walked by their lengths up to the first start-of-scan (so an EXIF
    thumbnail's own end marker does not count); in the compressed data that follows, ``FF`` is
    never followed by ``D9`` except at the end of the image, so its absence means the file was cut
    short (libjpeg decodes the rest as grey and only warns).  Bytes after the end marker (a phone's
    appended video, say) are allowed; headers that cannot be walked are left to the decoder."""
    n, i = len(data), 2
    while i < n:
        if data[i] != 0xFF:
            return False  # not a marker where one must be: malformed, not known to be cut short
        while i < n and data[i] == 0xFF:  # fill bytes
            i += 1
        if i >= n:
            return True
        marker = data[i]
        i += 1
        if marker == 0xDA:
            return data.find(b"\xff\xd9", i) < 0
        if marker in _STANDALONE_MARKERS:
            continue
        if i + 2 > n:
            return True
        i += int.from_bytes(data[i : i + 2], "big")
    return True  # the file ends inside its headers


def read_image(path) -> np.ndarray:
    """(H, W, 3) uint8 RGB from an image file (a grayscale file is expanded to 3 channels);
    ValueError / FileNotFoundError / IsADirectoryError naming the file.  A damaged file is
    refused, not analysed: one OpenCV cannot decode, and a truncated JPEG
    (:func:`jpeg_truncated`), which OpenCV would decode with its missing part grey."""
    import cv2

    path = _input_file(path, "image")
    data = path.read_bytes()
    kind = next((name for sig, name in _SIGNATURES.items() if data.startswith(sig)), None)
    if kind == "JPEG" and jpeg_truncated(data):
        raise ValueError(
            f"image: {path} is damaged: its JPEG data stops before the end-of-image marker (a truncated "
            "file); copy it again or leave it out"
        )
    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR) if data else None
    if bgr is None:
        if kind is not None:
            raise ValueError(f"image: {path} is damaged: OpenCV cannot decode this {kind} file (truncated or corrupt)")
        raise ValueError(f"image: {path} cannot be decoded by OpenCV (not an image file?)")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def list_images(folder) -> list[Path]:
    """The frames of ``--images``: the files of ``folder`` with an :data:`IMAGE_EXTENSIONS`
    extension, sorted by name; ValueError / FileNotFoundError naming the folder otherwise."""
    folder = Path(folder)
    if not folder.is_dir():
        if folder.exists():
            raise ValueError(f"--images: {folder} is a file; give a folder of images (or use --image)")
        raise FileNotFoundError(errno.ENOENT, "image folder not found", str(folder))
    files = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_EXTENSIONS)
    if not files:
        raise ValueError(f"--images: no image files ({', '.join(IMAGE_EXTENSIONS)}) in {folder}")
    return files


def _parser() -> argparse.ArgumentParser:
    from hvnet.pose.postprocess import PNP_VARIANTS

    ap = argparse.ArgumentParser(
        prog="hvnet infer", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--model", required=True, type=Path, help="an `hvnet export` .onnx file")
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--image", type=Path, help="RGB image file (PNG, JPEG, …)")
    src.add_argument("--images", type=Path, help="a folder of frames (sorted by name): one JSON line each")
    src.add_argument(
        "--video",
        help="a video file, a camera index (0), a device (/dev/video0) or a URL (rtsp://, http(s)://), "
        "through OpenCV's VideoCapture: one JSON line per frame",
    )
    ap.add_argument(
        "--camera",
        type=Path,
        default=None,
        help="camera file: JSON, OpenCV FileStorage YAML/XML or ROS camera_info YAML, with lens distortion "
        "(default: the model's training camera)",
    )
    ap.add_argument(
        "--undistort",
        choices=UNDISTORT_MODES,
        default=UNDISTORT_MODES[0],
        help="a --camera with distortion: undistort the keypoints before PnP (default) or the whole frame first",
    )
    ap.add_argument("--out", type=Path, default=None, help="--image: write an overlay image (keypoints + 3D box) here")
    ap.add_argument("--json", type=Path, default=None, help="also write the JSON result (streams: its lines) here")
    ap.add_argument(
        "--track",
        action="store_true",
        help="streams: follow the object (zoom-in: the last pose's box, re-localise when lost)",
    )
    ap.add_argument(
        "--overlay-video", type=Path, default=None, help="streams: the overlays as a video (.avi MJPG, .mp4, .mkv FFV1)"
    )
    ap.add_argument("--overlay-dir", type=Path, default=None, help="streams: one overlay PNG per frame in this folder")
    ap.add_argument("--max-frames", type=int, default=None, help="streams: stop after this many frames")
    ap.add_argument("--no-progress", action="store_true", help="streams: no progress bar on stderr")
    ap.add_argument("--threads", type=int, default=None, help="onnxruntime intra-op threads (default: all cores)")
    ap.add_argument(
        "--providers",
        nargs="+",
        default=None,
        help="onnxruntime execution providers in order: names (CUDAExecutionProvider CPUExecutionProvider, or cuda "
        'cpu) or one JSON list with options, e.g. \'[["TensorrtExecutionProvider", {"trt_fp16_enable": true}], '
        '"CPUExecutionProvider"]\' (default: TensorRT, CUDA, OpenVINO where installed, then CPU)',
    )
    ap.add_argument("--min-confidence", type=float, default=0.0, help="keypoints below this are not used for PnP")
    ap.add_argument(
        "--pnp",
        choices=sorted(PNP_VARIANTS),
        default=None,
        help="the PnP variant (as `hvnet eval pnp=`; default: the one the file names, its training recipe's choice, "
        "else weighted, EPnP weighted by the voting covariances)",
    )
    ap.add_argument("--no-weights", action="store_true", help="the variant without the covariance weights")
    ap.add_argument("--refine", action="store_true", help="the variant with LM refinement (with --no-weights)")
    ap.add_argument("--ransac", action="store_true", help="the variant with RANSAC PnP over the keypoints")
    ap.add_argument(
        "--units",
        choices=["mm", "m"],
        default="mm",
        help="of t_m2c and pose_covariance's translation rows and columns in the JSON (default: mm)",
    )
    ap.add_argument(
        "--roll-passes",
        type=int,
        default=ROLL_PASSES,
        help=f"a roll-normalised zoom-in model: at most this many turned passes (default {ROLL_PASSES}; 1: one)",
    )
    ap.add_argument(
        "--recentre-passes",
        type=int,
        default=RECENTRE_PASSES,
        help="a zoom-in model: pass 2 again on the crop of the box its pose projects, at most this many times "
        f"(default {RECENTRE_PASSES}: none)",
    )
    ap.add_argument(
        "--relocalize-every",
        type=int,
        default=RELOCALIZE_EVERY,
        help=f"--track: run the localiser after this many tracked frames in a row (default {RELOCALIZE_EVERY}; "
        "0: only when lost or when a tracked pose disagrees with its box)",
    )
    ap.add_argument(
        "--no-track-filter",
        action="store_true",
        help="--track: each frame's own PnP pose (default: the poses are filtered over the stream, "
        "hvnet.runtime.tracking.PoseFilter)",
    )
    ap.add_argument(
        "--track-motion",
        choices=MOTIONS,
        default=MOTIONS[0],
        help="--track: the pose filter's motion model: a random walk of the pose (default) or constant velocity "
        "(hvnet.runtime.tracking.VelocityPoseFilter)",
    )
    ap.add_argument(
        "--no-track-prior",
        action="store_true",
        help="--track: no temporal prior for the PnP (default: the filter's prediction chooses between the "
        "frame's pose and the PnP minimum nearest the prediction, hvnet.runtime.tracking.Tracker)",
    )
    return ap


def _check_stream_outputs(args) -> None:
    """The outputs a stream takes (and refuses), checked before the model runs."""
    stream = args.image is None
    if not stream:
        for flag, value in (("--overlay-video", args.overlay_video), ("--overlay-dir", args.overlay_dir)):
            if value is not None:
                raise ValueError(f"{flag}: for --images / --video; one --image takes --out")
        return
    if args.out is not None:
        raise ValueError("--out: for one --image; a stream takes --overlay-video FILE or --overlay-dir DIR")
    if args.max_frames is not None and args.max_frames < 1:
        raise ValueError(f"--max-frames: expected a positive number of frames, got {args.max_frames}")
    if args.overlay_video is not None:
        check_output_path(args.overlay_video, "--overlay-video")
        if args.overlay_video.suffix.lower() not in VIDEO_FOURCC:
            raise ValueError(
                f"--overlay-video: {args.overlay_video}: expected one of {', '.join(VIDEO_FOURCC)} "
                "(the codec follows the extension)"
            )
    if args.overlay_dir is not None and args.overlay_dir.exists() and not args.overlay_dir.is_dir():
        raise ValueError(f"--overlay-dir: {args.overlay_dir} is a file, not a directory")


def _check_outputs(args) -> None:
    """Every output path, checked before anything is read (usage problems raise ValueError)."""
    if args.out is not None:
        check_output_path(args.out, "--out", image=True)
    if args.json is not None:
        check_output_path(args.json, "--json")
    _check_stream_outputs(args)


def _open_estimator(args):
    """The model with the command line's post-processing settings."""
    from hvnet.runtime.estimator import PoseEstimator

    providers = parse_providers(args.providers)
    if providers is not None:
        try:
            execution_providers(providers)
        except ValueError as exc:  # its messages start with "providers"
            raise ValueError(f"--{exc}") from None
    return PoseEstimator(
        args.model,
        providers=providers,
        threads=args.threads,
        min_confidence=args.min_confidence,
        pnp=args.pnp,
        weighted=False if args.no_weights else None,
        refine=True if args.refine else None,
        ransac=True if args.ransac else None,
        roll_passes=args.roll_passes,
        recentre_passes=args.recentre_passes,
        track_relocalize_every=args.relocalize_every,
        track_filter=not args.no_track_filter,
        track_prior=not args.no_track_prior,
        track_motion=args.track_motion,
        undistort=args.undistort,
    )


def _frame_camera(est, args, K_given, image) -> np.ndarray:
    """The camera of one checked frame: ``--camera``'s K (its principal point on the frame, else a
    ValueError naming the file and both sizes) or the model's stored one (:meth:`PoseEstimator.camera
    <hvnet.runtime.PoseEstimator.camera>`)."""
    try:
        return est.camera(K_given, image.shape[:2])
    except ValueError as exc:
        if K_given is None:
            raise
        raise ValueError(f"--camera {args.camera}: {exc}") from None


def _estimate(args):
    """The model, the camera, the image and the result; usage problems raise (OSError, ValueError)."""
    _check_outputs(args)
    image = read_image(args.image)
    K = read_camera(args.camera) if args.camera is not None else None
    est = _open_estimator(args)
    image = est.check_image(image)  # its size first: a camera cannot help an image the model cannot take
    K = _frame_camera(est, args, K, image)
    return est, K, image, est.estimate(image, K)


def _overlay(est, image, result, K) -> np.ndarray:
    from hvnet.runtime.overlay import draw_pose_overlay

    info = est.info
    return draw_pose_overlay(image, result, K, info.bbox_3d, info.keypoints_3d)


def _write_overlay(args, est, K, image, result, payload: dict) -> None:
    """The overlay image (``--out``)."""
    if args.out is not None:
        import cv2

        over = _overlay(est, image, result, K)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        if not cv2.imwrite(str(args.out), cv2.cvtColor(over, cv2.COLOR_RGB2BGR)):
            raise ValueError(f"--out: cannot write the overlay {args.out}")
        payload["overlay"] = str(args.out)


def _named(exc: OSError, flag: str, path) -> OSError:
    """``exc`` (a refused write: a full or read-only disk) as an OSError naming ``flag`` and ``path``."""
    return OSError(exc.errno, f"{flag}: {exc.strerror or exc}", str(path))


def _write_json(path: Path, text: str) -> None:
    """``--json`` of one image, written atomically (a refused write leaves no file and an earlier one as it was)."""
    from hvnet.common.io import atomic_write

    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(path, lambda f: f.write(text + "\n"), binary=False)
    except OSError as exc:
        raise _named(exc, "--json", path) from None


def _single(args) -> int:
    est, K, image, result = _estimate(args)
    info = est.info
    payload = {
        "model": str(args.model),
        "image": str(args.image),
        "K": np.asarray(K).tolist(),
        **({"dist_coeffs": K.dist.tolist()} if isinstance(K, Camera) and K.has_distortion else {}),
        "object": {
            "obj_id": info.obj_id,
            "name": info.object_name,
            "diameter_mm": info.diameter_mm,
            "symmetric": info.symmetric,
        },
        "variant": info.variant,
        "precision": info.precision,
        **result.to_dict(units=args.units),
    }
    _write_overlay(args, est, K, image, result, payload)
    text = json.dumps(payload, indent=2)
    print(text, flush=True)  # the result first: a --json the disk refuses does not lose it
    if args.json is not None:
        _write_json(args.json, text)
    return EXIT_OK if result.success else EXIT_NO_POSE


# ----------------------------------------------------------------------------- streams


_URL = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*://")


def video_source(text: str) -> tuple[str, int | str]:
    """``--video``'s argument as ``(kind, what VideoCapture opens)``: ``("camera", index)`` for a
    non-negative integer (``0``; a file named so is ``./0``), ``("url", text)`` for ``scheme://…``
    (rtsp, http, https, …), ``("device", text)`` for a path under ``/dev/`` or a character device,
    else ``("file", text)``.  The first three are live sources."""
    text = str(text)
    if text.isdigit():
        return "camera", int(text)
    if _URL.match(text):
        return "url", text
    if text.startswith("/dev/") or Path(text).is_char_device():
        return "device", text
    return "file", text


def _shown(source) -> str:
    """A source for messages: a URL without its password."""
    return re.sub(r"^([A-Za-z][A-Za-z0-9+.-]*://[^/@:]*):[^/@]*@", r"\1:***@", str(source))


def _backends(camera: bool) -> str:
    """The VideoCapture backends of this OpenCV build (cameras', or files' and streams'), for messages."""
    import cv2

    try:
        reg = cv2.videoio_registry
        ids = reg.getCameraBackends() if camera else reg.getStreamBackends()
        return ", ".join(reg.getBackendName(b) for b in ids) or "none"
    except (AttributeError, cv2.error):
        return "unknown"


def _open_capture(kind: str, source):
    """``cv2.VideoCapture(source)``, opened, or ValueError naming the source and what was tried
    (OpenCV's own warnings are held back while it tries: this line says it)."""
    import cv2

    logging = getattr(getattr(cv2, "utils", None), "logging", None)
    level = None
    if logging is not None:
        level = logging.getLogLevel()
        logging.setLogLevel(logging.LOG_LEVEL_ERROR)
    try:
        cap = cv2.VideoCapture(source)
    finally:
        if level is not None:
            logging.setLogLevel(level)
    if cap.isOpened():
        return cap
    cap.release()
    shown = _shown(source)
    if kind == "file":
        raise ValueError(f"--video: OpenCV cannot open {shown} (not a video, or no decoder for it)")
    tried = f"cv2.VideoCapture({source!r})" if kind == "camera" else f"cv2.VideoCapture('{shown}')"
    hint = {
        "camera": f"no camera {source}, or it is in use; a device path (/dev/video{source}) or a file also work",
        "device": "not a camera, in use by another program, or no permission (the video group?)",
        "url": "check the address, the network and the stream's credentials",
    }[kind]
    raise ValueError(
        f"--video {shown}: OpenCV cannot open this {kind} (tried {tried}, backends {_backends(kind != 'url')}): {hint}"
    )


def _stream_frames(args):
    """``(count or None, iterator of (frame id, timestamp_s, loader), fps)``: a loader returns the
    (H, W, 3) RGB frame; timestamp_s as in the module docstring."""
    import cv2

    if args.images is not None:
        files = list_images(args.images)
        return len(files), ((p.name, None, lambda p=p: read_image(p)) for p in files), IMAGES_FPS
    kind, source = video_source(args.video)
    if kind == "file":
        source = str(_input_file(source, "video"))
    elif kind == "device" and not Path(source).exists():
        raise ValueError(f"--video {source}: no such device (is the camera connected? `v4l2-ctl --list-devices`)")
    live = kind != "file"
    cap = _open_capture(kind, source)
    opened = _clock()
    count = -1 if live else int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    fps = float(cap.get(cv2.CAP_PROP_FPS))
    fps = fps if math.isfinite(fps) and fps > 0 else IMAGES_FPS
    shown = _shown(source)

    def timestamp(i: int) -> float:
        if live:
            return _clock() - opened
        ms = float(cap.get(cv2.CAP_PROP_POS_MSEC))
        if not math.isfinite(ms) or (i > 0 and ms <= 0):  # a backend without positions: the frame rate's
            return i / fps
        return ms / 1000.0

    def frames():
        i = 0
        try:
            while True:
                ok, bgr = cap.read()
                if not ok:
                    break
                yield i, timestamp(i), lambda bgr=bgr: cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
                i += 1
        finally:
            cap.release()
        if i == 0:
            if live:
                raise ValueError(f"--video {shown}: the {kind} opens but gives no frame")
            raise ValueError(f"--video: no frames in {shown} (OpenCV opens it but reads none)")
        if live:
            print(
                f"hvnet infer: --video {shown}: the stream ended after {i} frames (OpenCV read no further frame)",
                file=sys.stderr,
                flush=True,
            )
        elif 0 < i < count:
            print(
                f"hvnet infer: warning: --video {shown}: the stream ended after frame {i - 1} ({i} frames read), "
                f"but its header promises {count} frames: the file is truncated or damaged",
                file=sys.stderr,
                flush=True,
            )

    return (count if count > 0 else None), frames(), fps


def _count_frames(path: Path) -> int:
    """The frames OpenCV reads back from a video file (0: none, or it does not open)."""
    import cv2

    cap = cv2.VideoCapture(str(path))
    n = 0
    try:
        while cap.isOpened() and cap.grab():
            n += 1
    finally:
        cap.release()
    return n


def _free_space(path: Path) -> str:
    """The free space of the disk holding ``path`` (its nearest existing folder), for messages."""
    import shutil

    folder = next((p for p in (path, *path.parents) if p.is_dir()), Path("."))
    try:
        return f"{shutil.disk_usage(folder).free / 2**20:.1f} MB free"
    except OSError:
        return "free space unknown"


class _OverlaySink:
    """``--overlay-video`` (opened on the first frame, at its size; later frames of another size are
    resized to it) and ``--overlay-dir`` (one PNG per frame).

    OpenCV's video writer does not report a refused write (a full disk leaves a file it cannot read
    back), so the video is written to a temp file beside ``--overlay-video`` and :meth:`close`
    reads it back: only a file that holds every frame written is moved to the name asked for; else
    the temp file is removed and :meth:`close` raises ``ValueError`` saying how many frames were
    lost and the disk's free space (an earlier file of that name is left as it was)."""

    def __init__(self, args, fps: float):
        self.video_path, self.dir, self.fps = args.overlay_video, args.overlay_dir, fps
        self.writer = None
        self.frames = 0
        if self.dir is not None:
            self.dir.mkdir(parents=True, exist_ok=True)

    @property
    def active(self) -> bool:
        return self.video_path is not None or self.dir is not None

    def add(self, index: int, frame_id, over_rgb: np.ndarray) -> None:
        import cv2

        bgr = cv2.cvtColor(over_rgb, cv2.COLOR_RGB2BGR)
        if self.dir is not None:
            name = self.dir / f"{index:06d}_{Path(str(frame_id)).stem}.png"
            if not cv2.imwrite(str(name), bgr):
                raise ValueError(f"--overlay-dir: cannot write {name}")
        if self.video_path is None:
            return
        if self.writer is None:
            self.size = (bgr.shape[1], bgr.shape[0])
            self.video_path.parent.mkdir(parents=True, exist_ok=True)
            # the container follows the extension: the temp name keeps it
            self.tmp = self.video_path.with_name(f".{self.video_path.stem}.writing{self.video_path.suffix}")
            fourcc = cv2.VideoWriter_fourcc(*VIDEO_FOURCC[self.video_path.suffix.lower()])
            self.writer = cv2.VideoWriter(str(self.tmp), fourcc, self.fps, self.size)
            if not self.writer.isOpened():
                self.writer = None
                self.tmp.unlink(missing_ok=True)
                raise ValueError(f"--overlay-video: OpenCV cannot write {self.video_path}")
        if (bgr.shape[1], bgr.shape[0]) != self.size:
            bgr = cv2.resize(bgr, self.size, interpolation=cv2.INTER_AREA)
        self.writer.write(bgr)
        self.frames += 1

    def close(self) -> None:
        """Finish the video (class docstring): ``--overlay-video`` holds every frame written, or ValueError."""
        if self.writer is None:
            return
        self.writer.release()
        self.writer = None
        try:
            read = _count_frames(self.tmp)
            if read != self.frames:
                raise ValueError(
                    f"--overlay-video: {self.video_path}: only {read} of its {self.frames} frames could be written "
                    f"and read back ({_free_space(self.video_path)} on its disk: full?); no video was kept"
                )
            self.tmp.replace(self.video_path)
        finally:
            self.tmp.unlink(missing_ok=True)


class _JsonLines:
    """``--json`` of a stream: each frame's line written as it is done, unbuffered; a write the disk
    refuses (full, read-only) is an OSError naming the file, which is cut back to its last whole line."""

    def __init__(self, path: Path):
        self.path = path
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            self.fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        except OSError as exc:
            raise _named(exc, "--json", path) from None
        self.size = 0  # bytes of whole lines

    def write(self, line: str) -> None:
        data = memoryview((line + "\n").encode())
        try:
            while data:
                data = data[os.write(self.fd, data) :]
        except BaseException as exc:  # a refused write, or Ctrl-C inside one: only whole lines stay
            with contextlib.suppress(OSError):
                os.ftruncate(self.fd, self.size)
            if isinstance(exc, OSError):
                raise _named(exc, "--json", self.path) from None
            raise
        self.size += len(line.encode()) + 1

    def close(self) -> None:
        os.close(self.fd)


def _progress(total, disable: bool):
    """A tqdm bar on stderr (None without tqdm — it is not a runtime requirement — or when disabled)."""
    if disable:
        return None
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm(total=total, desc="hvnet infer", unit="frame", file=sys.stderr)


class _StopOnSigint:
    """SIGINT (Ctrl-C) during a stream asks it to stop after the frame in hand (:attr:`requested`);
    a second one raises KeyboardInterrupt there and then, unless the outputs are being finished
    (:attr:`armed` False).  Only the main thread can own SIGINT; elsewhere Python's
    KeyboardInterrupt is left as it is (the stream catches it too)."""

    def __enter__(self):
        self.requested, self.armed, self.previous = False, True, None
        if threading.current_thread() is threading.main_thread():
            self.previous = signal.signal(signal.SIGINT, self._handler)
        return self

    def _handler(self, signum, frame):
        if self.requested and self.armed:
            raise KeyboardInterrupt
        self.requested = True

    def __exit__(self, *exc):
        if self.previous is not None:
            signal.signal(signal.SIGINT, self.previous)
        return False


def _stream(args) -> int:
    """``--images`` / ``--video``: one JSON line per frame (module docstring)."""
    _check_outputs(args)
    count, frames, fps = _stream_frames(args)
    K_given = read_camera(args.camera) if args.camera is not None else None
    est = _open_estimator(args)
    if args.max_frames is not None:
        count = args.max_frames if count is None else min(count, args.max_frames)
    sink = _OverlaySink(args, fps)
    bar = _progress(count, args.no_progress or not sys.stderr.isatty())
    lines = None if args.json is None else _JsonLines(args.json)
    poses = written = 0
    first_size = None  # one --camera is for frames of one size
    done = interrupted = False
    with _StopOnSigint() as sigint:
        try:
            try:
                for index, (frame_id, timestamp_s, load) in enumerate(frames):
                    if args.max_frames is not None and index >= args.max_frames:
                        break
                    try:
                        image = est.check_image(load())  # its size first, then the camera
                        size = image.shape[:2]
                        first_size = size if first_size is None else first_size
                        if K_given is not None and size != first_size:
                            raise ValueError(
                                f"--camera {args.camera}: this frame is {size[0]}x{size[1]}, the first was "
                                f"{first_size[0]}x{first_size[1]}; one camera's K is for one image size (give "
                                "frames of another size their own --camera, in another run)"
                            )
                        K = _frame_camera(est, args, K_given, image)
                        result = est.track(image, K) if args.track else est.estimate(image, K)
                    except (OSError, ValueError) as exc:
                        raise ValueError(f"frame {index} ({frame_id}): {_message(exc)}") from None
                    poses += result.success
                    line = json.dumps(
                        {
                            "index": index,
                            "frame": frame_id,
                            "timestamp_s": timestamp_s,
                            **result.to_dict(units=args.units),
                            "box": None if result.box is None else result.box.tolist(),
                            "tracked": result.tracked,
                        }
                    )
                    print(line, flush=True)
                    if lines is not None:
                        lines.write(line)
                    if sink.active:
                        sink.add(index, frame_id, _overlay(est, image, result, K))
                    written += 1
                    if bar is not None:
                        bar.update()
                    if sigint.requested:
                        break
            except KeyboardInterrupt:  # a second Ctrl-C, or one raised as Python does: the lines so far stand
                interrupted = True
            interrupted = interrupted or sigint.requested
            done = True
        finally:
            sigint.armed = False  # Ctrl-C now waits: the outputs are being finished
            frames.close()  # the capture is released now, not when the generator is collected
            if lines is not None:
                lines.close()
            if bar is not None:
                bar.close()
            if done:
                sink.close()
            else:  # the stream stopped on an error: keep the overlays of the frames before it, or say why not
                try:
                    sink.close()
                except (OSError, ValueError) as exc:
                    print(f"hvnet infer: error: {_message(exc)}", file=sys.stderr)
    if interrupted:
        print(
            f"hvnet infer: interrupted (Ctrl-C) after {written} frames; their lines and overlays are written",
            file=sys.stderr,
            flush=True,
        )
    return EXIT_OK if poses else EXIT_NO_POSE


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    try:
        return _single(args) if args.image is not None else _stream(args)
    except (OSError, ValueError) as exc:
        print(f"hvnet infer: error: {_message(exc)}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:  # before a stream's first frame (a stream itself ends cleanly)
        print("hvnet infer: interrupted (Ctrl-C)", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception:  # a bug, not a usage problem: keep the traceback, never the "no pose" code
        traceback.print_exc()
        print("hvnet infer: internal error (the traceback above); please report it", file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":
    raise SystemExit(main())
