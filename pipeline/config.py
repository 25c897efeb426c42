"""Typed configs loaded from TOML, with one-line errors that name the field.

Every config is a frozen dataclass. Field metadata declares what is allowed:
``range=(lo, hi)`` for numbers (each element, for tuples), ``choices=(...)`` for strings
and ``keys=(...)`` for dict keys; ``hash_if_set=True`` keeps a field added after datasets
were made out of ``config_hash`` while it is at its default. ``from_dict`` rejects unknown
fields, wrong types and out-of-range values with a ``ConfigError`` such as
``drive.speed_mps: 30 is outside the allowed range [5, 25]``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import tomllib
import typing
from pathlib import Path
from typing import Any

from sim.drive import SimConfig
from sim.gps import GpsConfig
from sim.imaging import ImagingConfig
from sim.road import RoadConfig
from sim.scene import SceneConfig
from sim.variety import DriveVariety
from sim.vehicle import VEHICLES, Camera
from sim.video import CODECS, DEFAULT_CODEC


class ConfigError(ValueError):
    """A config value is missing, unknown, of the wrong type or out of range."""


@dataclasses.dataclass(frozen=True)
class DriveConfig:
    """Drive length (s). With ``[variety] enabled = false`` each drive draws one of the preset
    ``vehicles`` and a speed (m/s) uniformly from ``speed_mps`` (the presets' camera is
    ``[camera]``); with variety on, ``[variety]`` draws the car, camera and speed instead."""

    # At least 6 s: the fidelity comparison needs 4 s after trimming the filter edges.
    duration_s: float = dataclasses.field(default=30.0, metadata={"range": (6.0, 3600.0)})
    speed_mps: tuple[float, float] = dataclasses.field(default=(8.0, 20.0), metadata={"range": (3.0, 35.0)})
    vehicles: tuple[str, ...] = dataclasses.field(
        default=("sedan", "suv", "compact"), metadata={"choices": tuple(sorted(VEHICLES))})


@dataclasses.dataclass(frozen=True)
class VideoConfig:
    """The codec of drives that ``[imaging]`` leaves lossless, and the most pixels a frame is
    rendered at (larger outputs are rendered at this many and resized: render cost stays flat)."""

    codec: str = dataclasses.field(default=DEFAULT_CODEC, metadata={"choices": tuple(CODECS)})
    max_render_pixels: int = dataclasses.field(default=640 * 360, metadata={"range": (64 * 48, 3840 * 2160)})


@dataclasses.dataclass(frozen=True)
class SplitConfig:
    """Fractions of drives held out; splits are assigned per drive, never per window."""

    val_fraction: float = dataclasses.field(default=0.15, metadata={"range": (0.0, 0.5)})
    test_fraction: float = dataclasses.field(default=0.15, metadata={"range": (0.0, 0.5)})


@dataclasses.dataclass(frozen=True)
class GenerateConfig:
    drive: DriveConfig = dataclasses.field(default_factory=DriveConfig)
    camera: Camera = dataclasses.field(default_factory=Camera)
    sim: SimConfig = dataclasses.field(default_factory=SimConfig)
    road: RoadConfig = dataclasses.field(default_factory=RoadConfig)
    scene: SceneConfig = dataclasses.field(default_factory=SceneConfig)
    video: VideoConfig = dataclasses.field(default_factory=VideoConfig)
    split: SplitConfig = dataclasses.field(default_factory=SplitConfig)
    variety: DriveVariety = dataclasses.field(default_factory=DriveVariety)
    imaging: ImagingConfig = dataclasses.field(default_factory=ImagingConfig)
    gps: GpsConfig = dataclasses.field(default_factory=GpsConfig)

    def check(self) -> GenerateConfig:
        """Cross-field rules that no single field can express."""
        imu, phys = self.sim.imu_hz, self.sim.physics_hz
        rates = [self.camera.fps]
        if self.variety.enabled:
            rates = [int(k) for k, w in self.variety.camera.fps_weights.items() if w > 0]
            try:
                self.variety.check()
            except ValueError as exc:
                raise ConfigError(str(exc)) from None
        for fps in rates:
            if phys % fps or phys % imu:
                raise ConfigError(
                    f"sim.physics_hz: {phys} must be a multiple of every camera frame rate ({fps}) and of "
                    f"sim.imu_hz ({imu})")
        lossy = self.imaging.enabled and self.imaging.lossy_prob > 0
        if lossy and not self.variety.enabled and (self.camera.width % 2 or self.camera.height % 2):
            raise ConfigError(f"camera.width: {self.camera.width}x{self.camera.height} px is odd; lossy H.264 "
                              "([imaging] lossy_prob > 0) needs even sizes")
        if lossy and CODECS[self.video.codec][0] != ".mp4":
            raise ConfigError(f"video.codec: {self.video.codec} writes {CODECS[self.video.codec][0]} files, but "
                              "[imaging] encodes some drives as lossy H.264 (.mp4); choose an .mp4 codec or set "
                              "imaging.lossy_prob = 0")
        return self


def _fmt(v: Any) -> str:
    return f"{v:g}" if isinstance(v, float) else repr(v) if isinstance(v, str) else str(v)


def _check_scalar(value: Any, meta: dict, where: str) -> None:
    if "range" in meta and isinstance(value, (int, float)):
        lo, hi = meta["range"]
        if not lo <= value <= hi:
            raise ConfigError(f"{where}: {_fmt(value)} is outside the allowed range [{_fmt(lo)}, {_fmt(hi)}]")
    if "choices" in meta and value not in meta["choices"]:
        raise ConfigError(f"{where}: unknown value {_fmt(value)}; allowed: {', '.join(meta['choices'])}")


def _coerce(tp: Any, value: Any, meta: dict, where: str) -> Any:
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a table of fields, got {_fmt(value)}")
        return from_dict(tp, value, where)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {_fmt(value)}")
        return value
    if tp in (int, float):
        ok = isinstance(value, int) if tp is int else isinstance(value, (int, float))
        if isinstance(value, bool) or not ok or (tp is float and value != value):
            raise ConfigError(f"{where}: expected {'an integer' if tp is int else 'a number'}, got {_fmt(value)}")
        _check_scalar(tp(value), meta, where)
        return tp(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {_fmt(value)}")
        _check_scalar(value, meta, where)
        return value
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {_fmt(value)}")
        if args[-1] is Ellipsis:
            items = [_coerce(args[0], v, meta, f"{where}[{i}]") for i, v in enumerate(value)]
            if not items:
                raise ConfigError(f"{where}: must not be empty")
        else:
            if len(value) != len(args):
                raise ConfigError(f"{where}: expected {len(args)} values, got {len(value)}")
            items = [_coerce(a, v, meta, f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, value, strict=True))]
            if len(items) == 2 and all(isinstance(v, (int, float)) for v in items) and items[0] > items[1]:
                raise ConfigError(f"{where}: [low, high] must have low <= high, got {list(value)}")
        return tuple(items)
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a table, got {_fmt(value)}")
        out = {}
        for k, v in value.items():
            if "keys" in meta and k not in meta["keys"]:
                raise ConfigError(f"{where}.{k}: unknown key; allowed: {', '.join(meta['keys'])}")
            out[k] = _coerce(float, v, {"range": (0.0, 1e9)}, f"{where}.{k}")
        return out
    raise ConfigError(f"{where}: unsupported field type {tp}")


def from_dict(cls: type, data: dict, where: str = "") -> Any:
    """Build dataclass ``cls`` from a plain dict, validating every field."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where or '--config'}: expected a table of fields, got {_fmt(data)}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    prefix = f"{where}." if where else ""
    for key in data:
        if key not in fields:
            raise ConfigError(f"{prefix}{key}: unknown field; allowed: {', '.join(fields)}")
    kwargs = {}
    for name, f in fields.items():
        if name in data:
            kwargs[name] = _coerce(hints[name], data[name], dict(f.metadata), prefix + name)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(f"{prefix}{name}: missing required field")
    return cls(**kwargs)


def to_dict(cfg: Any) -> dict:
    """Plain JSON-able dict of a config (tuples become lists)."""
    return json.loads(json.dumps(dataclasses.asdict(cfg)))


def _default(f: dataclasses.Field) -> Any:
    return f.default_factory() if f.default is dataclasses.MISSING else f.default


def _hashed(cfg: Any) -> Any:
    """``cfg`` as plain JSON-able data, without the ``hash_if_set`` fields left at their default."""
    if dataclasses.is_dataclass(cfg):
        return {f.name: _hashed(getattr(cfg, f.name)) for f in dataclasses.fields(cfg)
                if not (f.metadata.get("hash_if_set") and getattr(cfg, f.name) == _default(f))}
    if isinstance(cfg, dict):
        return {k: _hashed(v) for k, v in cfg.items()}
    if isinstance(cfg, list | tuple):
        return [_hashed(v) for v in cfg]
    return cfg


def config_hash(cfg: Any) -> str:
    """Stable short hash of a config's canonical JSON. A field marked ``hash_if_set`` (one
    added after datasets were made with the config) enters it only away from its default,
    so those datasets keep their identity and resume."""
    text = json.dumps(_hashed(cfg), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def read_toml(path: str | Path) -> dict:
    """The tables of a TOML file, or a ConfigError naming --config."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"--config: no such file {path}") from None
    except OSError as exc:
        raise ConfigError(f"--config: cannot read {path} ({exc.strerror or exc})") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"--config: {path} is not valid TOML ({exc})") from None


def load_generate_config(path: str | Path | None) -> GenerateConfig:
    """The scenario config from a TOML file (missing fields keep their defaults)."""
    if path is None:
        return GenerateConfig().check()
    return from_dict(GenerateConfig, read_toml(path)).check()


def check_int(name: str, value: int, lo: int, hi: int) -> int:
    """Validate a command-line integer the same way as a config field."""
    _check_scalar(value, {"range": (lo, hi)}, name)
    return value


def check_float(name: str, value: float, lo: float, hi: float) -> float:
    """Validate a command-line number the same way as a config field."""
    _check_scalar(value, {"range": (lo, hi)}, name)
    return value
