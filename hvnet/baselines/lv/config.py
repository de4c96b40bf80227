"""The typed settings of the L–V paper's experiments (``configs/beacon.yaml``, ``hvnet beacon``).

:class:`BeaconConfig` mirrors the YAML key for key; its nodes are frozen dataclasses
(:class:`Table1Config` with its :class:`Motion`, :class:`StaticConfig`,
:class:`ExtensionConfig`, :class:`SuccessConfig`, :class:`BackgroundConfig`) and the
per-frame parameters the pipeline already takes (:class:`~hvnet.baselines.lv.sim.SensorParams`,
:class:`~hvnet.baselines.lv.pipeline.PipelineParams`).  :meth:`BeaconConfig.from_mapping`
builds it from a plain mapping with the YAML's keys (``smoke: true`` merges the YAML's
``smoke_sizes`` nodes first); a missing or unknown key, an unknown table or an invalid value
raises ``ValueError`` naming it.  The YAML is the one place for defaults.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hvnet.baselines.lv.detector import DETECTORS
from hvnet.baselines.lv.pipeline import PipelineParams
from hvnet.baselines.lv.sim import SensorParams
from hvnet.common.checks import check_int
from hvnet.common.plain import to_plain

__all__ = [
    "TABLES",
    "BeaconConfig",
    "Motion",
    "Table1Config",
    "StaticConfig",
    "ExtensionConfig",
    "SuccessConfig",
    "BackgroundConfig",
]

#: The tables the experiments can run (Table 5 comes with Table 4).
TABLES = ("table1", "table2", "table3", "table4", "extension")

#: Top-level keys of configs/beacon.yaml that are not :class:`BeaconConfig` fields.
_YAML_ONLY = ("extraction", "smoke_sizes")


def _check_keys(m: Mapping, keys, where: str) -> None:
    """``m`` has exactly ``keys``: unknown or missing ones raise ``ValueError`` naming ``where``."""
    unknown = sorted(str(k) for k in m if k not in keys)
    if unknown:
        raise ValueError(f"{where}: unknown keys {unknown} (known: {list(keys)}; configs/beacon.yaml)")
    missing = [k for k in keys if k not in m]
    if missing:
        raise ValueError(f"{where}: missing keys {missing} (configs/beacon.yaml sets every one)")


def _node(m: Mapping, key: str, where: str = "") -> Mapping:
    if key not in m:
        raise ValueError(f"{where}{key}: missing (configs/beacon.yaml)")
    value = m[key]
    if not isinstance(value, Mapping):
        raise ValueError(f"{where}{key}: expected a mapping, got {type(value).__name__}")
    return value


def _floats(value, name: str, n: int | None = None) -> tuple[float, ...]:
    try:
        out = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a list of numbers, got {value!r}") from None
    if n is not None and len(out) != n:
        raise ValueError(f"{name}: expected {n} numbers, got {len(out)}")
    return out


@dataclass(frozen=True)
class Motion:
    """Table 1's "shaken" plug: amplitudes (°, mm) and periods (frames at 30 frames/s)."""

    theta_deg: float
    theta_period: float
    phi_deg: float
    phi_period: float
    psi_deg: float
    psi_period: float
    xyz_mm: tuple[float, float, float]
    xyz_period: tuple[float, float, float]

    @classmethod
    def from_mapping(cls, m: Mapping) -> Motion:
        w = "table1.motion."
        _check_keys(m, cls.__dataclass_fields__, "table1.motion")
        return cls(
            **{k: float(m[k]) for k in ("theta_deg", "theta_period", "phi_deg", "phi_period", "psi_deg", "psi_period")},
            xyz_mm=_floats(m["xyz_mm"], w + "xyz_mm", 3),
            xyz_period=_floats(m["xyz_period"], w + "xyz_period", 3),
        )


@dataclass(frozen=True)
class Table1Config:
    """§4.1: ``frames`` per sequence, ``repetitions`` sequences per depth × light."""

    frames: int
    repetitions: int
    depths_mm: tuple[float, ...]
    lights: tuple[str, ...]
    offset_mm: tuple[float, float]
    motion: Motion

    @classmethod
    def from_mapping(cls, m: Mapping) -> Table1Config:
        _check_keys(m, cls.__dataclass_fields__, "table1")
        return cls(
            frames=check_int(m["frames"], "table1.frames", 1),
            repetitions=check_int(m["repetitions"], "table1.repetitions", 1),
            depths_mm=_floats(m["depths_mm"], "table1.depths_mm"),
            lights=tuple(str(v) for v in m["lights"]),
            offset_mm=_floats(m["offset_mm"], "table1.offset_mm", 2),
            motion=Motion.from_mapping(_node(m, "motion", "table1.")),
        )


@dataclass(frozen=True)
class StaticConfig:
    """§4.2: ``valid_frames`` averaged per row, given up after ``max_frames``; the plug's rest
    depth and offset ranges (mm), drawn per row."""

    valid_frames: int
    max_frames: int
    light: str
    depth_mm: tuple[float, float]
    offset_mm: tuple[float, float]

    @classmethod
    def from_mapping(cls, m: Mapping) -> StaticConfig:
        _check_keys(m, cls.__dataclass_fields__, "static")
        return cls(
            valid_frames=check_int(m["valid_frames"], "static.valid_frames", 1),
            max_frames=check_int(m["max_frames"], "static.max_frames", 1),
            light=str(m["light"]),
            depth_mm=_floats(m["depth_mm"], "static.depth_mm", 2),
            offset_mm=_floats(m["offset_mm"], "static.offset_mm", 2),
        )


@dataclass(frozen=True)
class ExtensionConfig:
    """Ours (§6): ψ about X_C at ``psi_deg``, the plug at θ = ``theta_deg``, φ = ``phi_deg``."""

    psi_deg: tuple[float, ...]
    theta_deg: float
    phi_deg: float
    valid_frames: int

    @classmethod
    def from_mapping(cls, m: Mapping) -> ExtensionConfig:
        _check_keys(m, cls.__dataclass_fields__, "extension")
        return cls(
            psi_deg=_floats(m["psi_deg"], "extension.psi_deg"),
            theta_deg=float(m["theta_deg"]),
            phi_deg=float(m["phi_deg"]),
            valid_frames=check_int(m["valid_frames"], "extension.valid_frames", 1),
        )


@dataclass(frozen=True)
class SuccessConfig:
    """Table 1: when a frame's line lies on the beacon (module docstring of :mod:`~hvnet.baselines.lv.experiments`)."""

    max_angle_deg: float
    band_frac: float
    min_offset_px: float

    @classmethod
    def from_mapping(cls, m: Mapping) -> SuccessConfig:
        _check_keys(m, cls.__dataclass_fields__, "success")
        return cls(
            max_angle_deg=float(m["max_angle_deg"]),
            band_frac=float(m["band_frac"]),
            min_offset_px=float(m["min_offset_px"]),
        )


@dataclass(frozen=True)
class BackgroundConfig:
    """Procedural background ``kinds``; ``beacon_colours``: keep surfaces of the beacon's hue band."""

    kinds: tuple[str, ...]
    beacon_colours: bool

    @classmethod
    def from_mapping(cls, m: Mapping) -> BackgroundConfig:
        _check_keys(m, cls.__dataclass_fields__, "background")
        return cls(kinds=tuple(str(k) for k in m["kinds"]), beacon_colours=bool(m["beacon_colours"]))


def _row_list(c: Mapping, table: str, key: str):
    """``c[table][key]``, the table's one key (the rows)."""
    node = _node(c, table)
    _check_keys(node, (key,), table)
    return node[key]


def _detector(detector, ckpt) -> tuple[str, str | None]:
    """``detector`` checked; ``detector_ckpt`` must name an existing file for ``localizer``."""
    if detector not in DETECTORS:
        raise ValueError(f"detector: expected one of {list(DETECTORS)}, got {detector!r} (configs/beacon.yaml)")
    if detector == "gt":
        return detector, None if ckpt is None else str(ckpt)
    if ckpt is None or str(ckpt) == "":
        raise ValueError("detector_ckpt: detector=localizer needs a checkpoint path (detector_ckpt=PATH)")
    if not Path(str(ckpt)).is_file():
        raise FileNotFoundError(2, "detector_ckpt: checkpoint not found", str(ckpt))
    return detector, str(ckpt)


def _camera(m: Mapping) -> dict:
    _check_keys(m, ("fx", "fy", "cx", "cy"), "camera")
    cam = {k: float(m[k]) for k in ("fx", "fy", "cx", "cy")}
    if abs(cam["fx"] - cam["fy"]) > 1e-6 * cam["fx"]:
        raise ValueError(f"camera: L–V assumes one focal length (fx = fy), got fx={m['fx']}, fy={m['fy']}")
    return cam


@dataclass(frozen=True)
class BeaconConfig:
    """``configs/beacon.yaml`` (module docstring).  seed: every job's random stream;
    workers: processes (0: one per core; 1: in this process); tables: which of :data:`TABLES`;
    camera: ``{fx, fy, cx, cy}`` px with fx = fy (L–V uses one focal length); table2 /
    table3: θ / φ per row (°); table4: (θ, φ) per row."""

    seed: int
    workers: int
    progress: bool
    smoke: bool
    tables: tuple[str, ...]
    out_dir: str
    render_backend: str
    plots: bool
    detector: str
    detector_ckpt: str | None
    width: int
    height: int
    camera: dict
    background: BackgroundConfig
    sensor: SensorParams
    pipeline: PipelineParams
    success: SuccessConfig
    table1: Table1Config
    static: StaticConfig
    table2: tuple[float, ...]
    table3: tuple[float, ...]
    table4: tuple[tuple[float, float], ...]
    extension: ExtensionConfig

    @property
    def K(self) -> np.ndarray:
        """The (3, 3) camera matrix."""
        c = self.camera
        return np.array([[c["fx"], 0.0, c["cx"]], [0.0, c["fy"], c["cy"]], [0.0, 0.0, 1.0]], dtype=np.float64)

    def summary(self) -> dict:
        """What ``results.json`` records of the run's settings."""
        return {
            "seed": self.seed,
            "smoke": self.smoke,
            "tables": list(self.tables),
            "camera": dict(self.camera),
            "width": self.width,
            "height": self.height,
            "detector": self.detector,
            "detector_ckpt": self.detector_ckpt,
        }

    @classmethod
    def from_mapping(cls, cfg: Mapping) -> BeaconConfig:
        """From a mapping with ``configs/beacon.yaml``'s keys (a composed config or plain values)."""
        if not isinstance(cfg, Mapping):
            raise ValueError(f"cfg: expected a mapping with configs/beacon.yaml's keys, got {type(cfg).__name__}")
        c = to_plain(cfg, "cfg", strict=True)
        if "smoke" not in c:
            raise ValueError("cfg: missing key 'smoke' (configs/beacon.yaml)")
        if c["smoke"]:
            for key in _node(c, "smoke_sizes"):
                c[key] = {**_node(c, key), **_node(c["smoke_sizes"], key, "smoke_sizes.")}
        try:
            return cls._build(c)
        except KeyError as exc:
            raise ValueError(f"cfg: missing key {exc.args[0]!r} (configs/beacon.yaml)") from None

    @classmethod
    def _build(cls, c: dict) -> BeaconConfig:
        _check_keys(c, (*cls.__dataclass_fields__, *_YAML_ONLY), "cfg")
        tables = tuple(str(t) for t in c["tables"])
        unknown = [t for t in tables if t not in TABLES]
        if unknown:
            raise ValueError(f"tables: unknown {unknown}; choose from {list(TABLES)} (table5 comes with table4)")
        detector, detector_ckpt = _detector(c["detector"], c["detector_ckpt"])
        return cls(
            seed=check_int(c["seed"], "seed", 0),
            workers=check_int(c["workers"], "workers", 0),
            progress=bool(c["progress"]),
            smoke=bool(c["smoke"]),
            tables=tables,
            out_dir=str(c["out_dir"]),
            render_backend=str(c["render_backend"]),
            plots=bool(c["plots"]),
            detector=detector,
            detector_ckpt=detector_ckpt,
            width=check_int(c["width"], "width", 1),
            height=check_int(c["height"], "height", 1),
            camera=_camera(_node(c, "camera")),
            background=BackgroundConfig.from_mapping(_node(c, "background")),
            sensor=SensorParams.from_config(_node(c, "sensor")),
            pipeline=PipelineParams.from_config(_node(c, "pipeline"), _node(c, "extraction")),
            success=SuccessConfig.from_mapping(_node(c, "success")),
            table1=Table1Config.from_mapping(_node(c, "table1")),
            static=StaticConfig.from_mapping(_node(c, "static")),
            table2=_floats(_row_list(c, "table2", "theta_deg"), "table2.theta_deg"),
            table3=_floats(_row_list(c, "table3", "phi_deg"), "table3.phi_deg"),
            table4=tuple(_floats(p, "table4.theta_phi_deg", 2) for p in _row_list(c, "table4", "theta_phi_deg")),
            extension=ExtensionConfig.from_mapping(_node(c, "extension")),
        )
