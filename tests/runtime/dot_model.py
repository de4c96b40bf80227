"""A tiny hand-made ONNX "model" for runtime tests that need a real file but no training:
its keypoints are the centroids of coloured dots in the image.

Keypoint k is the centroid of the pixels whose red value is ``CODES[k]`` and whose green value
is 255 (resampled edge pixels, blends with the background, are not; ``valid`` where there are
any), ``confidence`` is 1 where valid, ``covariance`` is 1 px² · I and ``mask`` is every
non-black pixel.  :func:`dot_image` draws such an image of :data:`KEYPOINTS_3D` under a
pose, so the runtime's pipeline (checks, resizing, PnP, statuses) runs end to end on an
onnxruntime session, and a frame shrunk to the network gives exactly that frame's dots.
"""

from __future__ import annotations

import numpy as np

#: (9, 3) mm, not coplanar (8 box-like points + the centre)
KEYPOINTS_3D = np.array(
    [
        [-60.0, -40.0, -30.0],
        [60.0, -40.0, 25.0],
        [55.0, 45.0, -30.0],
        [-50.0, 40.0, 30.0],
        [0.0, -45.0, 35.0],
        [-65.0, 0.0, -20.0],
        [20.0, 50.0, 30.0],
        [65.0, 5.0, -10.0],
        [0.0, 0.0, 0.0],
    ]
)
CODES = np.arange(1, 10, dtype=np.float32) * 25.0  # red value of keypoint k's dot
SIZE = (96, 128)  # (H, W) the "training" size
K0 = np.array([[110.0, 0.0, 63.5], [0.0, 110.0, 47.5], [0.0, 0.0, 1.0]])  # its camera (principal point centred)
R0 = np.array([[0.96, -0.28, 0.0], [0.28, 0.96, 0.0], [0.0, 0.0, 1.0]])
T0 = np.array([8.0, -5.0, 600.0])


def dot_image(size=SIZE, K=K0, R=R0, t=T0, radius: int = 3) -> np.ndarray:
    """(H, W, 3) uint8: a disc per keypoint (red = its code, green 255) at its projection."""
    import cv2

    from hvnet.geometry import project

    img = np.zeros((*size, 3), np.uint8)
    for k, p in enumerate(project(KEYPOINTS_3D, K, R, t)):
        cv2.circle(img, (int(round(p[0])), int(round(p[1]))), radius, (int(CODES[k]), 255, 90), -1)
    return img


def scale_camera(K, s: float) -> np.ndarray:
    """K of a frame resized by ``s`` (pixel centres stay pixel centres)."""
    K = np.array(K, dtype=np.float64)
    K[:2, :2] *= s
    K[:2, 2] = (K[:2, 2] + 0.5) * s - 0.5
    return K


def dot_graph(input_format: str, static: bool = False):
    """The dot model's graph: input ``image`` (1, 3, H, W), outputs keypoints / confidence /
    covariance / valid / mask (module docstring); ``static``: fixed to :data:`SIZE`."""
    from onnx import TensorProto, helper, numpy_helper

    n = len(CODES)
    f = TensorProto.FLOAT
    in_type = TensorProto.UINT8 if input_format == "uint8" else TensorProto.FLOAT
    c = {
        name: numpy_helper.from_array(np.asarray(v), name)
        for name, v in {
            "codes": CODES.reshape(1, n, 1, 1),
            "half": np.float32(0.5),
            "zero": np.float32(0.0),
            "tiny": np.float32(1e-6),
            "g_min": np.float32(254.5),
            "scale": np.float32(255.0 if input_format == "float32" else 1.0),
            "axes_hw": np.array([2, 3], np.int64),
            "axes_c": np.array([1], np.int64),
            "ax2": np.array([2], np.int64),
            "i0": np.array(0, np.int64),
            "i1": np.array(1, np.int64),
            "i2": np.array(2, np.int64),
            "i3": np.array(3, np.int64),
            "s0": np.array([0], np.int64),
            "s1": np.array([1], np.int64),
            "i2_1": np.array([2], np.int64),
            "shape_x": np.array([1, 1, 1, -1], np.int64),
            "shape_y": np.array([1, 1, -1, 1], np.int64),
            "cov": np.tile(np.eye(2, dtype=np.float32), (1, n, 1, 1)),
        }.items()
    }
    N = helper.make_node
    nodes = [
        N("Cast", ["image"], ["imgc"], to=f),
        N("Mul", ["imgc", "scale"], ["img"]),
        N("Slice", ["img", "s0", "s1", "s1"], ["red"]),
        N("Slice", ["img", "s1", "i2_1", "s1"], ["green"]),
        N("Greater", ["green", "g_min"], ["full"]),
        N("Sub", ["red", "codes"], ["d"]),
        N("Abs", ["d"], ["ad"]),
        N("Less", ["ad", "half"], ["code"]),
        N("And", ["code", "full"], ["m"]),
        N("Cast", ["m"], ["mf"], to=f),
        N("Shape", ["image"], ["shape"]),
        N("Gather", ["shape", "i2"], ["H"]),
        N("Gather", ["shape", "i3"], ["W"]),
        N("Range", ["i0", "W", "i1"], ["xr"]),
        N("Cast", ["xr"], ["xf"], to=f),
        N("Reshape", ["xf", "shape_x"], ["xs"]),
        N("Range", ["i0", "H", "i1"], ["yr"]),
        N("Cast", ["yr"], ["yf"], to=f),
        N("Reshape", ["yf", "shape_y"], ["ys"]),
        N("ReduceSum", ["mf", "axes_hw"], ["cnt"], keepdims=0),
        N("Mul", ["mf", "xs"], ["mx"]),
        N("ReduceSum", ["mx", "axes_hw"], ["sx"], keepdims=0),
        N("Mul", ["mf", "ys"], ["my"]),
        N("ReduceSum", ["my", "axes_hw"], ["sy"], keepdims=0),
        N("Max", ["cnt", "tiny"], ["den"]),
        N("Div", ["sx", "den"], ["kx"]),
        N("Div", ["sy", "den"], ["ky"]),
        N("Unsqueeze", ["kx", "ax2"], ["kx3"]),
        N("Unsqueeze", ["ky", "ax2"], ["ky3"]),
        N("Concat", ["kx3", "ky3"], ["keypoints"], axis=2),
        N("Greater", ["cnt", "zero"], ["valid"]),
        N("Cast", ["valid"], ["confidence"], to=f),
        N("Identity", ["cov"], ["covariance"]),
        N("ReduceMax", ["img"], ["peak"], axes=[1], keepdims=1),
        N("Greater", ["peak", "zero"], ["fg"]),
        N("Cast", ["fg"], ["mask"], to=f),
    ]
    V = helper.make_tensor_value_info
    h, w = SIZE if static else ("H", "W")
    return helper.make_graph(
        nodes,
        "dots",
        [V("image", in_type, [1, 3, h, w])],
        [
            V("keypoints", f, [1, n, 2]),
            V("confidence", f, [1, n]),
            V("covariance", f, [1, n, 2, 2]),
            V("valid", TensorProto.BOOL, [1, n]),
            V("mask", f, [1, 1, h, w]),
        ],
        list(c.values()),
    )


def write_dot_model(
    path, *, input_format: str = "uint8", graph_input_format: str | None = None, static: bool = False, **metadata
) -> str:
    """Write the dot model to ``path`` with hvnet metadata (``metadata`` entries override the
    defaults: ``camera_K`` = :data:`K0`, ``input_size`` = :data:`SIZE`, no ``camera_size``).
    graph_input_format: the graph's input type when it should contradict the metadata.
    static: the graph takes :data:`SIZE` only (as a ``dynamic=False`` export)."""
    import onnx
    from onnx import helper

    from hvnet.runtime.metadata import FORMAT, FORMAT_VERSION, encode_metadata

    entries = {
        "hvnet_format": FORMAT,
        "hvnet_format_version": FORMAT_VERSION,
        "model_name": "HVNet",
        "variant": "hvnet",
        "precision": "fp32",
        "num_keypoints": len(CODES),
        "keypoints_3d": KEYPOINTS_3D,
        "obj_id": 1,
        "object_name": "dots",
        "diameter_mm": 160.0,
        "symmetric": False,
        "input_size": list(SIZE),
        "input_format": input_format,
        "normalize": {"mean": [0.0, 0.0, 0.0], "std": [1.0, 1.0, 1.0]},
        "outputs": ["keypoints", "confidence", "covariance", "valid", "mask"],
        "output_stride": 8,
        "min_size": 16,
        "camera_K": K0,
        "bbox_3d": [[-65.0, -45.0, -30.0], [65.0, 50.0, 35.0]],
    }
    entries.update(metadata)
    model = helper.make_model(
        dot_graph(graph_input_format or input_format, static), opset_imports=[helper.make_opsetid("", 17)]
    )
    model.ir_version = 8
    for key, value in encode_metadata({k: v for k, v in entries.items() if v is not None}).items():
        model.metadata_props.add(key=key, value=value)
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return str(path)
