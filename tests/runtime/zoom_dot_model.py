"""A hand-made zoom-in ONNX "model" for runtime tests: tests/runtime/dot_model.py's dot graph on
the crop (input ``image``) plus a localiser on the frame (input ``frame``): ``loc_logits`` is
+8 where a pixel's brightest channel exceeds 20, −8 elsewhere, so the localised box is the
box of the dots and the dark body between them.  ``variant="pvnet"`` outputs the mask and the
unit vectors towards each dot's centroid instead of keypoints (the runtime's numpy RANSAC finds
the centroids again).

:func:`zoom_frame` draws a frame of the dots under a pose (radius-4 discs in a 192×256 frame,
the training camera :data:`K_FRAME`), so the whole zoom-in pipeline — localise, crop, the crop's
keypoints back in the frame, PnP with the frame's K — runs on an onnxruntime session.
"""

from __future__ import annotations

import numpy as np
from dot_model import CODES, KEYPOINTS_3D, dot_graph, dot_image, scale_camera
from dot_model import K0 as K_SMALL

FRAME = (192, 256)  # (H, W) the "training" frames
K_FRAME = scale_camera(K_SMALL, 2.0)  # their camera
CROP = 64  # zoom.size
PADDING = 0.5
LOC_SIZE = (48, 64)  # the localiser's input (frame / 4)
R1 = np.array([[0.96, -0.28, 0.0], [0.28, 0.96, 0.0], [0.0, 0.0, 1.0]])
T1 = np.array([30.0, -20.0, 600.0])  # mm: the dots cover about 95×70 px of the frame


BODY = (30, 30, 30)  # the object's body: above the localiser's cut, no dot's colour


def zoom_frame(R=R1, t=T1, size=FRAME, K=K_FRAME, radius: int = 4) -> np.ndarray:
    """(H, W, 3) uint8: the dots of :data:`~dot_model.KEYPOINTS_3D` under (R, t) seen with K, on a
    dark-grey body (the convex hull of their projections) that makes the object one component
    for the localiser."""
    import cv2

    from hvnet.geometry import project

    img = dot_image(size, K, R, t, radius)
    hull = cv2.convexHull(np.round(project(KEYPOINTS_3D, K, R, t)).astype(np.int32))
    body = np.zeros_like(img)
    cv2.fillConvexPoly(body, hull, BODY)
    return np.where(img.any(axis=2, keepdims=True), img, body)


def _add_localizer(graph, input_format: str, empty_batch: bool = True) -> None:
    """Append the frame branch (input ``frame``, output ``loc_logits``) to a dot graph;
    ``empty_batch=False``: a Reshape that fails on an empty batch (as some graphs / providers do)."""
    from onnx import TensorProto, helper, numpy_helper

    f = TensorProto.FLOAT
    in_type = TensorProto.UINT8 if input_format == "uint8" else TensorProto.FLOAT
    consts = {
        "loc_scale": np.float32(255.0 if input_format == "float32" else 1.0),
        "loc_cut": np.float32(20.0),
        "loc_gain": np.float32(16.0),
        "loc_off": np.float32(8.0),
        "loc_same": np.array([0, -1, 0, 0], np.int64),  # Reshape: copy the dims, −1 fails on 0 elements
    }
    graph.initializer.extend(numpy_helper.from_array(np.asarray(v), k) for k, v in consts.items())
    N = helper.make_node
    graph.node.extend(
        [
            N("Cast", ["frame"], ["fr_f"], to=f),
            N("Mul", ["fr_f", "loc_scale"], ["fr"]),
            N("ReduceMax", ["fr"], ["fr_peak"], axes=[1], keepdims=1),
            N("Greater", ["fr_peak", "loc_cut"], ["fr_fg"]),
            N("Cast", ["fr_fg"], ["fr_fgf"], to=f),
            N("Mul", ["fr_fgf", "loc_gain"], ["fr_g0"]),
            N("Reshape", ["fr_g0", "loc_same"], ["fr_g"]) if not empty_batch else N("Identity", ["fr_g0"], ["fr_g"]),
            N("Sub", ["fr_g", "loc_off"], ["loc_logits"]),
        ]
    )
    V = helper.make_tensor_value_info
    graph.input.append(V("frame", in_type, [1, 3, "FH", "FW"]))
    graph.output.append(V("loc_logits", f, [1, 1, "FH", "FW"]))


def _pvnet_outputs(graph) -> None:
    """Replace the keypoint outputs by ``vectors`` (1, 2K, H, W): unit vectors towards each dot's
    centroid, channels [x_0, y_0, x_1, y_1, …] (docs/ARCHITECTURE.md §1)."""
    from onnx import TensorProto, helper, numpy_helper

    n = len(CODES)
    consts = {
        "v_ax23": np.array([2, 3], np.int64),
        "v_ax2": np.array([2], np.int64),
        "v_eps": np.float32(1e-9),
        "v_zero": np.float32(0.0),
        "v_head": np.array([1, 2 * n], np.int64),
    }
    graph.initializer.extend(numpy_helper.from_array(np.asarray(v), k) for k, v in consts.items())
    N = helper.make_node
    graph.node.extend(
        [
            N("Unsqueeze", ["kx", "v_ax23"], ["kx4"]),  # (1, K, 1, 1)
            N("Unsqueeze", ["ky", "v_ax23"], ["ky4"]),
            N("Mul", ["ys", "v_zero"], ["y0"]),  # (1, 1, H, 1) zeros: broadcast to H
            N("Mul", ["xs", "v_zero"], ["x0"]),
            N("Sub", ["kx4", "xs"], ["dx1"]),
            N("Add", ["dx1", "y0"], ["dx"]),  # (1, K, H, W)
            N("Sub", ["ky4", "ys"], ["dy1"]),
            N("Add", ["dy1", "x0"], ["dy"]),
            N("Mul", ["dx", "dx"], ["dx2"]),
            N("Mul", ["dy", "dy"], ["dy2"]),
            N("Add", ["dx2", "dy2"], ["d2"]),
            N("Sqrt", ["d2"], ["d1"]),
            N("Add", ["d1", "v_eps"], ["dn"]),
            N("Div", ["dx", "dn"], ["ux"]),
            N("Div", ["dy", "dn"], ["uy"]),
            N("Unsqueeze", ["ux", "v_ax2"], ["ux5"]),
            N("Unsqueeze", ["uy", "v_ax2"], ["uy5"]),
            N("Concat", ["ux5", "uy5"], ["uv"], axis=2),  # (1, K, 2, H, W)
            N("Unsqueeze", ["H", "s0"], ["H1"]),
            N("Unsqueeze", ["W", "s0"], ["W1"]),
            N("Concat", ["v_head", "H1", "W1"], ["v_shape"], axis=0),
            N("Reshape", ["uv", "v_shape"], ["vectors"]),
        ]
    )
    keep = [o for o in graph.output if o.name == "mask"]
    del graph.output[:]
    graph.output.extend(keep)
    graph.output.append(helper.make_tensor_value_info("vectors", TensorProto.FLOAT, [1, 2 * n, "H", "W"]))


def write_zoom_dot_model(
    path, *, variant: str = "hvnet", input_format: str = "uint8", empty_batch: bool = True, **metadata
) -> str:
    """Write the zoom-in dot model to ``path`` with hvnet metadata (``metadata`` entries override
    the defaults: a zoom-in file, crop :data:`CROP`, localiser :data:`LOC_SIZE`, camera
    :data:`K_FRAME` of :data:`FRAME` frames, the keypoints' box as the tracking points).  empty_batch:
    False makes the localiser branch refuse an empty batch (the runtime's dummy falls back)."""
    import onnx
    from onnx import helper

    from hvnet.runtime.metadata import FORMAT, FORMAT_VERSION, encode_metadata

    graph = dot_graph(input_format)
    if variant == "pvnet":
        _pvnet_outputs(graph)
    _add_localizer(graph, input_format, empty_batch)
    for value in (*graph.input, *graph.output):  # a symbolic batch, as an export's
        value.type.tensor_type.shape.dim[0].dim_param = "batch"
    lo, hi = KEYPOINTS_3D.min(0), KEYPOINTS_3D.max(0)
    outputs = [o.name for o in graph.output]
    entries = {
        "hvnet_format": FORMAT,
        "hvnet_format_version": FORMAT_VERSION,
        "model_name": "HVNet" if variant == "hvnet" else "PVNet",
        "variant": variant,
        "precision": "fp32",
        "num_keypoints": len(CODES),
        "keypoints_3d": KEYPOINTS_3D,
        "obj_id": 1,
        "object_name": "dots",
        "diameter_mm": 160.0,
        "symmetric": False,
        "input_size": [CROP, CROP],
        "input_format": input_format,
        "normalize": {"mean": [0.0, 0.0, 0.0], "std": [1.0, 1.0, 1.0]},
        "outputs": outputs,
        "output_stride": 8,
        "min_size": 16,
        "camera_K": K_FRAME,
        "camera_size": list(FRAME),
        "bbox_3d": [lo.tolist(), hi.tolist()],
        "voting": {} if variant == "hvnet" else {"num_hypotheses": 64, "seed": 0},
        "zoom": {"size": CROP, "padding": PADDING},
        "localizer": {
            "input_size": list(LOC_SIZE),
            "channels": [1, 1, 1],
            "threshold": 0.5,
            "min_pixels": 4,
            "input": "frame",
            "output": "loc_logits",
        },
        "track_points_3d": KEYPOINTS_3D,
        "track_points_source": "keypoints",
    }
    entries.update(metadata)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    for key, value in encode_metadata({k: v for k, v in entries.items() if v is not None}).items():
        model.metadata_props.add(key=key, value=value)
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return str(path)
