"""The typed settings of the L–V paper's experiments (``configs/beacon.yaml``, ``hvnet beacon``).

:class:`BeaconConfig` mirrors the YAML key for key; its nodes are frozen dataclasses
(:class:`Table1Config` with its :class:`Motion`, :class:`StaticConfig`,
:class:`ExtensionConfig`, :class:`SuccessConfig`, :class:`BackgroundConfig`) and the
per-frame parameters the pipeline already takes (:class:`~hvnet.baselines.lv.sim.SensorParams`,
:class:`~hvnet.baselines.lv.pipeline.PipelineParams`).  :meth:`BeaconConfig.from_mapping`
builds it from a plain mapping with the YAML's keys (``smoke: true`` applies the smallest
sizes first); a missing key, an unknown table or an invalid value raises ``ValueError``
naming it.  The YAML is the one place for defaults.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from hvnet.baselines.lv.extraction import ExtractionParams
from hvnet.baselines.lv.pipeline import PipelineParams
from hvnet.baselines.lv.sim import SensorParams
from hvnet.common.checks import check_int
from hvnet.common.plain import to_plain
from hvnet.data.objects import PLUG_BEACON_RADIUS_MM, PLUG_DIAMETER_MM

__all__ = [
    "TABLES",
    "BeaconConfig",
    "Motion",
    "Table1Config",
    "StaticConfig",
    "ExtensionConfig",
    "SuccessConfig",
    "BackgroundConfig",
    "beacon_config",
]

#: The tables the experiments can run (Table 5 comes with Table 4).
TABLES = ("table1", "table2", "table3", "table4", "extension")

#: ``smoke: true``: the smallest setting, merged over the YAML's nodes.
SMOKE = {
    "table1": {"frames": 6, "repetitions": 1, "depths_mm": [790], "lights": ["normal"]},
    "static": {"valid_frames": 4, "max_frames": 12},
    "table2": {"theta_deg": [20, -20]},
    "table3": {"phi_deg": [10, -10]},
    "table4": {"theta_phi_deg": [[0, 0], [20, -20]]},
    "extension": {"psi_deg": [-10, 10], "valid_frames": 4},
}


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
        return cls(kinds=tuple(str(k) for k in m["kinds"]), beacon_colours=bool(m.get("beacon_colours")))


def _pipeline_params(p: Mapping, extraction: Mapping) -> PipelineParams:
    return PipelineParams(
        extraction=ExtractionParams.from_config(extraction),
        radius_mm=float(p["radius_mm"] if p.get("radius_mm") is not None else PLUG_BEACON_RADIUS_MM),
        center_mode=str(p["center_mode"]),
        center_window=int(p["center_window"]),
        axis_offset_mm=float(p["axis_offset_mm"] if p.get("axis_offset_mm") is not None else PLUG_DIAMETER_MM / 2),
        roi_margin_frac=float(p["roi_margin_frac"]),
        roi_margin_px=int(p["roi_margin_px"]),
        region=str(p.get("region", "box")),
    )


def _camera(m: Mapping) -> dict:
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
        }

    @classmethod
    def from_mapping(cls, cfg: Mapping) -> BeaconConfig:
        """From a mapping with ``configs/beacon.yaml``'s keys (a composed config or plain values)."""
        if not isinstance(cfg, Mapping):
            raise ValueError(f"cfg: expected a mapping with configs/beacon.yaml's keys, got {type(cfg).__name__}")
        c = to_plain(cfg, "cfg", strict=True)
        if c.get("smoke"):
            for key, sub in SMOKE.items():
                c[key] = {**_node(c, key), **sub}
        try:
            return cls._build(c)
        except KeyError as exc:
            raise ValueError(f"cfg: missing key {exc.args[0]!r} (configs/beacon.yaml)") from None

    @classmethod
    def _build(cls, c: dict) -> BeaconConfig:
        tables = tuple(str(t) for t in c["tables"])
        unknown = [t for t in tables if t not in TABLES]
        if unknown:
            raise ValueError(f"tables: unknown {unknown}; choose from {list(TABLES)} (table5 comes with table4)")
        return cls(
            seed=check_int(c["seed"], "seed", 0),
            workers=check_int(c.get("workers") or 0, "workers", 0),
            progress=bool(c.get("progress", True)),
            smoke=bool(c.get("smoke", False)),
            tables=tables,
            out_dir=str(c["out_dir"]),
            render_backend=str(c.get("render_backend", "auto")),
            plots=bool(c.get("plots", True)),
            width=check_int(c["width"], "width", 1),
            height=check_int(c["height"], "height", 1),
            camera=_camera(_node(c, "camera")),
            background=BackgroundConfig.from_mapping(_node(c, "background")),
            sensor=SensorParams.from_config(_node(c, "sensor")),
            pipeline=_pipeline_params(_node(c, "pipeline"), _node(c, "extraction")),
            success=SuccessConfig.from_mapping(_node(c, "success")),
            table1=Table1Config.from_mapping(_node(c, "table1")),
            static=StaticConfig.from_mapping(_node(c, "static")),
            table2=_floats(_node(c, "table2")["theta_deg"], "table2.theta_deg"),
            table3=_floats(_node(c, "table3")["phi_deg"], "table3.phi_deg"),
            table4=tuple(_floats(p, "table4.theta_phi_deg", 2) for p in _node(c, "table4")["theta_phi_deg"]),
            extension=ExtensionConfig.from_mapping(_node(c, "extension")),
        )


def beacon_config(cfg: Mapping) -> BeaconConfig:
    """:meth:`BeaconConfig.from_mapping`."""
    return BeaconConfig.from_mapping(cfg)
