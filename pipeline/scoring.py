"""Scoring one video with a trained model: the core of `pipeline score` and `pipeline evaluate`.

The model's card says how training turned videos into step sequences; the video is
streamed once through exactly that estimator. Steps whose optical flow is unusable (no
texture, incoherent motion) are ``unknown``, never guessed. The acceleration, per-step
class probabilities, the events (bumps and potholes at their front-axle time with their
size, rough stretches with their IRI) and a PNG report are written to OUT as one result set.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import pandas as pd

from features.codec import Quantizers, frame_quantizers
from features.extract import (
    get_method,
    intrinsics_for,
    uneven_clock,
    video_motion,
    working_frames,
    working_intrinsics,
)
from features.horizon import TiltEstimate, estimate_tilt
from features.motion import Intrinsics, Mount, acceleration, scale_translation
from features.quality import mask_unusable, quality_summary
from features.steps import FRONT_HALF_S, MIN_USABLE, STEP_HZ, camera_steps, step_times, to_steps
from features.timing import MAX_BRIDGE
from features.video import VideoError, VideoInfo, focal_length_35mm, probe
from models.events import EventRules, defect_events, relative_sd, rough_stretches
from models.prediction import StepPrediction
from pipeline import layout
from pipeline.camera_setup import (
    GIVEN,
    CameraChoice,
    CameraOptions,
    choose_camera,
    height_factor,
    known_camera,
    with_height,
    with_tilt,
)
from pipeline.card import ModelCard
from pipeline.geojson import write_geojson
from pipeline.gps import Alignment, Track, align, coverage, positions_at, read_track, receiver_speed_at, video_start_utc
from pipeline.io import InputError, atomic_write_text, file_sha256
from pipeline.mapping import draw_map, event_positions, events_collection, track_collection, track_pieces
from pipeline.outputs import ResultSet


def file_name(a: layout.Artifact) -> str:
    """The file name of a result-folder artifact (its path's last part)."""
    return Path(a.path).name


OUTPUTS = tuple(file_name(a) for a in layout.SCORE_FILES)
GPS_OUTPUTS = tuple(file_name(a) for a in layout.SCORE_GPS_FILES)


@dataclasses.dataclass(frozen=True)
class CameraSpec:
    """A known camera for a video: its intrinsics (px) and mount, used instead of the model
    card's training camera (``pipeline evaluate`` knows each drive's)."""

    intrinsics: Intrinsics
    mount: Mount


#: How `score` runs the net: torch on the checkpoint, or onnxruntime on its export (no torch).
RUNTIMES = ("torch", "onnx")


@dataclasses.dataclass
class LoadedModel:
    net: object  # torch: the StepNet or Ensemble; onnx: a models.onnx_runtime.OnnxStepNet
    normaliser: object
    card: ModelCard
    path: Path  # the checkpoint, or the .onnx file
    runtime: str = "torch"

    def predict(self, steps: pd.DataFrame) -> StepPrediction:
        """Per-step class probabilities, severity and IRI of a step table, by either runtime."""
        if self.runtime == "onnx":
            return self.net.predict(steps)
        from models.train import predict_steps

        return predict_steps(self.net, self.normaliser, steps)


def load_model(model_dir: Path | None, runtime: str = "torch") -> LoadedModel:
    """The camera model of ``model_dir`` (None: the bundled default) and its checked card,
    or one InputError line. ``runtime`` "onnx": ``model_dir`` is the exported .onnx file or a
    folder holding model.onnx (pipeline.export.open_onnx), run without torch."""
    if runtime not in RUNTIMES:
        raise InputError(f"--runtime {runtime}: choose one of {', '.join(RUNTIMES)}")
    if runtime == "onnx":
        from pipeline.export import open_onnx

        net, payload, path = open_onnx(model_dir)
        norm = net.normaliser
    else:
        if model_dir is None:
            model_dir = layout.BUNDLED_MODEL_DIR
            if not layout.MODEL.at(model_dir).is_file():
                raise InputError(f"{model_dir}: this install has no bundled model; build it with `pipeline bundle` "
                                 "or pass --model")
        path = layout.MODEL.at(Path(model_dir))
        net, norm, payload = load_checkpoint(path)
    return LoadedModel(net, norm, camera_card(payload, norm, path), path, runtime)


def load_checkpoint(path: Path) -> tuple:
    """(net, normaliser, payload) of a torch checkpoint, or one InputError line."""
    from models import checkpoint

    try:
        return checkpoint.load(path)
    except checkpoint.CheckpointError as exc:
        raise InputError(str(exc)) from None


def camera_card(payload: dict, norm, path: Path) -> ModelCard:
    """The checked card of a model's metadata: a camera model whose inputs are its normaliser's."""
    card = ModelCard.from_dict(payload.get("card"), path)
    if card.inputs_from != "camera":
        raise InputError(f"{path}: a model of {card.inputs_from} features cannot score a video; "
                         "use the camera model (model.pt)")
    if list(norm.channels) != list(card.channels):
        raise InputError(f"{path}: the card's input columns differ from the network's; retrain with `pipeline train`")
    return card


#: s: the shortest video a score reads (the network needs some context around a step).
MIN_SCORE_S = 2.0


def _check_length(video: Path, info: VideoInfo) -> None:
    if info.n_frames and info.n_frames / info.fps < MIN_SCORE_S + 1 / info.fps:
        raise VideoError(f"{video}: {info.n_frames} frames at {info.fps:g} Hz is shorter than the "
                         f"{MIN_SCORE_S:g} s a score needs")


def estimate(video: Path, info: VideoInfo, card: ModelCard, progress: bool, camera: CameraChoice,
             true_times: bool = True) -> tuple[pd.DataFrame, VideoInfo, Intrinsics, list[str]]:
    """(motion, video info, intrinsics used, warnings) of the video, by the card's estimator;
    with ``true_times`` on the clock of the container's frame times (the returned info's
    fps), else at info.fps."""
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=max(info.n_frames - 1, 0) or None, unit="frame", desc="score")
    try:
        motion, info, k = video_motion(video, get_method(card.method), intrinsics=camera.intrinsics,
                                       mount=camera.mount, fps=info.fps, cfg=card.motion, strict_intrinsics=False,
                                       info=info, complete=False, progress=bar.update if bar is not None else None,
                                       true_times=true_times)
    finally:
        if bar is not None:
            bar.close()
    warnings = []
    if info.n_frames and len(motion) + 1 < info.n_frames:
        warnings.append(f"{video}: only {len(motion) + 1} of the {info.n_frames} frames the container lists "
                        "decode (truncated?); scored what decodes")
    if info.dropped_frames or info.duplicate_frames:
        warnings.append(f"{video}: its frame times leave {info.dropped_frames} frame(s) missing from a "
                        f"{info.fps:.3g} Hz clock and repeat {info.duplicate_frames}; scored on the frames' true "
                        f"times (a gap of more than {MAX_BRIDGE - 1} missing frames is unknown)")
    return motion, info, k, warnings


def read_quantizers(video: Path, info: VideoInfo, progress: bool, true_times: bool = True) -> Quantizers:
    """The video's quantizer per frame (features.codec), read in a decode of its own, with a
    progress bar of its own; its frames timed as ``estimate`` times them (with ``true_times``
    on the clock of their presentation times where they drop or repeat frames, else at
    info.fps)."""
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=info.n_frames or None, unit="frame", desc="quantizers")
    try:
        clock = uneven_clock(video) if true_times else None
        return frame_quantizers(video, info.fps, bar.update if bar is not None else None, clock)
    finally:
        if bar is not None:
            bar.close()


def motion_acceleration(motion: pd.DataFrame, fps: float, mount: Mount, fy: float,
                        card: ModelCard) -> tuple[pd.DataFrame, str | None]:
    """(acceleration with its usable mask, a quality warning or None) of a video's motion."""
    acc = acceleration(motion, fps, mount, card.calibration_obj(), fy=fy)
    acc = mask_unusable(acc, motion, card.quality)
    return acc, quality_summary(motion, acc["usable"].to_numpy(), card.quality)


def detect(model: LoadedModel, acc: pd.DataFrame, motion: pd.DataFrame, fps: float, duration_s: float,
           name: str, rules: EventRules | None = None, rule_speed: np.ndarray | None = None,
           quantizers: Quantizers | None = None) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(steps, events): the bumps and potholes at their front-axle times and the rough
    stretches with their IRI, by the card's event rules (or ``rules``); per step the class
    probabilities, severity and IRI, and the label the events give it (``unknown`` where
    the flow is unusable). ``rule_speed`` (m/s per step, e.g. a GPS receiver's) replaces the
    camera's speed in the event rules (rear-axle gap, IRI segments per 100 m) where it is
    finite; the network reads the camera's, as it was trained, and so does the steps'
    ``speed``. ``quantizers`` (the video's, features.codec) mark the steps the codec left
    too coarse to measure (``codec_limited``; none without them); labels and events are the
    model's reading there all the same. Each step keeps the estimator's pitch-rate sd and the
    video's noise floor (rad/s), which the rules' sd_gate reads."""
    card = model.card
    rules = rules or card.rules
    steps = camera_steps(acc, motion, duration_s, fps)
    if len(steps) < 2:
        raise VideoError(f"{name}: {duration_s:.2f} s is shorter than the {MIN_SCORE_S:g} s a score needs")
    pred = model.predict(steps)
    usable = steps.usable.to_numpy() >= MIN_USABLE
    probs = np.where(usable[:, None], pred.probs, np.nan)
    t, speed = steps.t.to_numpy(), steps.speed.to_numpy()
    if rule_speed is not None and len(rule_speed) != len(t):
        raise ValueError(f"rule_speed has {len(rule_speed)} steps, the video {len(t)}")
    events, labels = decode(t, pred, usable, rules_speed(speed, rule_speed), card.classes, card.defects, rules,
                            steps_rel_sd(steps))
    out = pd.DataFrame({"t": t, "label": labels,
                        "confidence": np.where(usable, pred.probs.max(axis=1), np.nan), "usable": usable,
                        "severity_cm": np.where(usable, pred.severity_cm, np.nan),
                        "iri_m_km": np.where(usable, pred.iri_m_km, np.nan), "speed": speed,
                        "pitch_sd": steps.pitch_sd.to_numpy(), "noise_floor": steps.noise_floor.to_numpy(),
                        "codec_limited": (quantizers.coarse_at(t) if quantizers is not None
                                          else np.zeros(len(t), bool))})
    for i, c in enumerate(card.classes):
        out[f"p_{c}"] = probs[:, i]
    return out, events


def steps_rel_sd(steps: pd.DataFrame) -> np.ndarray | None:
    """A step table's relative pitch uncertainty for the rules' sd_gate (models.events.relative_sd
    of its ``pitch_sd`` over its ``noise_floor``), or None where it carries none: the IMU's
    steps, or steps built without the estimator's uncertainty (they are gated by nothing)."""
    if "pitch_sd" not in steps:
        return None
    return relative_sd(steps.pitch_sd.to_numpy(), steps.noise_floor.to_numpy())


def decode(t: np.ndarray, pred: StepPrediction, usable: np.ndarray, speed: np.ndarray, classes: tuple[str, ...],
           defects: tuple[str, ...], rules: EventRules,
           rel_sd: np.ndarray | None = None) -> tuple[pd.DataFrame, np.ndarray]:
    """(events, step labels) of one video's per-step outputs: its defect events and rough
    stretches as one table (event_table), and the label each step gets from them
    (event_labels). ``rel_sd``: the camera's relative pitch uncertainty per step
    (models.events.relative_sd) for the rules' sd_gate; None (the IMU's) gates nothing.
    Score and train's judging both decode through here."""
    events = event_table(defect_events(t, pred.probs, classes, pred.severity_cm, speed, usable, rules, defects,
                                       rel_sd),
                         rough_stretches(t, pred.probs, classes, pred.iri_m_km, speed, usable, rules))
    return events, event_labels(t, usable, events)


def event_labels(t: np.ndarray, usable: np.ndarray, events: pd.DataFrame) -> np.ndarray:
    """Each step's label as the reported events give it, defined as the training labels are
    (features.steps): a defect's class within FRONT_HALF_S of its time, rough inside a rough
    stretch, else smooth; ``unknown`` where the flow is unusable."""
    label = np.full(len(t), "smooth", dtype=object)
    for e in events[events.label == "rough"].itertuples():
        label[(t >= e.start_s) & (t < e.end_s)] = "rough"
    for e in events[events.label != "rough"].itertuples():
        # Half-open, as a crossing between steps labels them (features.steps): 6 steps, not 7.
        label[(t >= e.t_s - FRONT_HALF_S - 1e-9) & (t < e.t_s + FRONT_HALF_S - 1e-9)] = e.label
    label[~np.asarray(usable, bool)] = layout.UNKNOWN
    return label


def event_table(defects: pd.DataFrame, rough: pd.DataFrame) -> pd.DataFrame:
    """Defect events and rough stretches as one table of layout.EVENT_COLUMNS, by start."""
    parts = [p.reindex(columns=layout.EVENT_COLUMNS) for p in (defects, rough) if len(p)]
    if not parts:
        return pd.DataFrame({c: pd.Series(dtype=object if c == "label" else float) for c in layout.EVENT_COLUMNS})
    table = pd.concat(parts, ignore_index=True).sort_values("start_s", kind="stable").reset_index(drop=True)
    return table.astype({c: float for c in layout.EVENT_COLUMNS if c != "label"})


@dataclasses.dataclass(frozen=True)
class GpsInput:
    """A GPS track for a video and its clock offset (s; see pipeline.gps.align)."""

    path: Path
    offset_s: float = 0.0


def chosen_rules(rules: EventRules, threshold: float | None = None, sd_gate: float | None = None) -> EventRules:
    """A card's event rules with the user's threshold and sd_gate where given (score's
    --threshold and --sd-gate)."""
    given = {k: float(v) for k, v in (("threshold", threshold), ("sd_gate", sd_gate)) if v is not None}
    return dataclasses.replace(rules, **given)


def score_video(video: Path, model_dir: Path | None, out: Path, fps: float | None = None, progress: bool = True,
                force: bool = False, camera: CameraSpec | None = None, threshold: float | None = None,
                camera_options: CameraOptions | None = None, gps: GpsInput | None = None,
                runtime: str = "torch", sd_gate: float | None = None) -> dict:
    """Score ``video`` into ``out`` with the model of ``model_dir`` (None: the bundled one);
    ``threshold`` replaces the card's least defect probability for an event, ``sd_gate`` its
    gate on the estimator's pitch uncertainty (0: none). The camera is
    ``camera`` if known exactly, else ``camera_options`` completed from the card (and its
    height from GPS speed when ``gps`` is given and no height is). With ``gps`` the events
    get positions and the GeoJSON files and map are written too. A truncated video is scored
    as far as it decodes (``warnings`` says so). The model, the video, the track and the
    output folder are all checked before the video is streamed. ``runtime`` "onnx" runs the
    exported net of ``model_dir`` (a .onnx file or a folder holding model.onnx) without torch."""
    video, out = Path(video), Path(out)
    model = load_model(model_dir, runtime)
    rules = chosen_rules(model.card.rules, threshold, sd_gate)
    info = probe(video, fps)
    _check_length(video, info)
    if camera is not None:
        choice = known_camera(intrinsics_for(info, camera.intrinsics, strict=False), camera.mount)
    else:
        choice = choose_camera((camera_options or CameraOptions()).check(), info, model.card.intrinsics,
                               model.card.mount, gps is not None, focal_length_35mm(video))
    track, alignment = open_track(gps, video, info) if gps is not None else (None, None)
    identity = json.dumps({"video": file_sha256(video), "model": file_sha256(model.path), "fps": fps,
                           "camera": dataclasses.asdict(choice), "rules": dataclasses.asdict(rules),
                           "gps": None if gps is None else {"sha256": file_sha256(gps.path), "offset_s": gps.offset_s,
                                                            "rule_speed": "receiver"},
                           "version": layout.package_version(), "steps": layout.SCORE_STEPS.schema,
                           **({} if runtime == "torch" else  # "model" is then the .onnx file's sha256
                              {"runtime": runtime, "onnx_card": file_sha256(layout.onnx_card_path(model.path))})},
                          sort_keys=True, default=str)
    names = OUTPUTS + (GPS_OUTPUTS if gps is not None else ())
    with ResultSet(out, names, identity, force) as rs:
        if rs.complete:
            return {"video": str(video), "complete": True, "out": str(out)}
        t0 = time.perf_counter()
        if choice.from_video:
            choice = with_tilt(choice, tilt_from_video(video, choice.intrinsics, info.fps, model.card.motion,
                                                       choice.given_roll))
        motion, info, k, warnings = estimate(video, info, model.card, progress, choice, true_times=fps is None)
        quantizers = read_quantizers(video, info, progress, true_times=fps is None)
        codec = quantizers.record()
        if codec["warning"] is not None:
            warnings.append(f"{video}: {codec['warning']}")
        duration = (len(motion) + 1) / info.fps
        acc, line = motion_acceleration(motion, info.fps, choice.mount, k.fy, model.card)
        geo, rule_speed = None, None
        if track is not None:
            t_steps = step_times(duration)
            geo = dict(zip(("lat", "lon", "speed"), positions_at(track, alignment, t_steps), strict=True))
            rule_speed = receiver_speed_at(track, alignment, t_steps)
            if choice.sources["camera_height_m"] != GIVEN:
                choice, motion, rescaled = height_from_gps(choice, motion, acc, geo["speed"], t_steps)
                if rescaled:
                    acc, line = motion_acceleration(motion, info.fps, choice.mount, k.fy, model.card)
        if line is not None:
            warnings.append(f"{video}: {line}")
        # The receiver's speed, where the track reports it, stands in for the camera's in the
        # event rules: the camera's reads a standstill on many dusk and low-bitrate videos.
        steps, events = detect(model, acc, motion, info.fps, duration, video.stem, rules, rule_speed, quantizers)
        still = standstill_warning(steps, rules.min_speed_mps, gps=track is not None)
        if still is not None:
            warnings.append(f"{video}: {still}")
        if geo is not None:
            events = event_positions(events, geo["lat"], geo["lon"], steps.t.to_numpy())
        wall = time.perf_counter() - t0
        calibration = {"schema": layout.SCORE_CALIBRATION.schema, "video": video.name, "camera": choice.record(),
                       "codec": codec,
                       "gps": None if track is None else track_record(track, alignment, duration)
                       | {"rules_speed_share": float(np.isfinite(rule_speed).mean())}}
        write_outputs(rs, video, model.card, acc, steps, events, info.fps, rules, calibration)
        if track is not None:
            write_geo_outputs(rs, video.name, steps, events, geo, track)
    warnings = [*warnings, *(f"{video}: {w}" for w in choice.warnings)]
    return {"video": str(video), "complete": False, "fps": info.fps, "duration_s": duration,
            "n_steps": int(len(steps)), "events": events, "wall_s": wall, "rtf": duration / wall,
            "label_share": steps.label.value_counts(normalize=True).to_dict(),
            "codec_limited_share": codec_limited_share(steps), "warnings": warnings,
            "model": str(model.path), "camera": choice.record(), "gps": calibration["gps"]}


def codec_limited_share(steps: pd.DataFrame) -> float:
    """Share of the steps the codec left too coarse to measure (steps' ``codec_limited``)."""
    return float(steps.codec_limited.to_numpy(bool).mean()) if len(steps) else 0.0


def rules_speed(camera: np.ndarray, receiver: np.ndarray | None) -> np.ndarray:
    """The speed (m/s per step) the event rules read: the receiver's where it is finite (a
    GPS receiver's own speed), else the camera's; the camera's alone without a receiver."""
    if receiver is None:
        return camera
    receiver = np.asarray(receiver, float)
    return np.where(np.isfinite(receiver), receiver, camera)


#: Warn when the camera reads a standstill on at least this share of the usable steps.
STANDSTILL_WARN_SHARE = 0.5


def standstill_warning(steps: pd.DataFrame, min_speed_mps: float, gps: bool = False) -> str | None:
    """A warning line when the camera's speed (steps' ``speed``, m/s) is under ``min_speed_mps``
    on at least STANDSTILL_WARN_SHARE of the usable steps, else None: a parked car's road is
    not measured, and a moving car whose road band the codec or the dark left still reads so too."""
    usable = steps.usable.to_numpy(bool)
    if not usable.any():
        return None
    share = float(np.mean(np.nan_to_num(steps.speed.to_numpy(float)[usable], nan=0.0) < min_speed_mps))
    if share < STANDSTILL_WARN_SHARE:
        return None
    hint = "the event rules take the GPS receiver's speed" if gps else "give --gps for the speed"
    return (f"the camera reads a standstill (under {min_speed_mps:g} m/s) on {share:.0%} of the usable video: a parked "
            f"car, whose road is not measured, or a road band the codec or the dark left still while driving ({hint})")


def tilt_from_video(video: Path, k: Intrinsics, fps: float, motion_cfg, roll_deg: float | None = None) -> TiltEstimate:
    """The camera tilt and roll from the video's first seconds of driving (features.horizon),
    on the frames the estimator sees (undistorted, at the working size); the tilt with
    ``roll_deg`` (deg) if given."""
    pinhole = working_intrinsics(k, motion_cfg)
    with contextlib.closing(working_frames(video, k, pinhole)) as frames:
        return estimate_tilt(frames, pinhole, fps, roll_deg=roll_deg)


def height_from_gps(choice: CameraChoice, motion: pd.DataFrame, acc: pd.DataFrame, gps_speed: np.ndarray,
                    t_steps: np.ndarray) -> tuple[CameraChoice, pd.DataFrame, bool]:
    """(camera, motion, rescaled): the camera height found from GPS speed (m/s per step) and
    the motion's translations rescaled to it (they all scale with the height), or the choice
    unchanged with the reason among its warnings."""
    cam_speed = to_steps(t_steps, acc.t.to_numpy(), np.where(acc.usable, acc.speed, np.nan))
    factor, why = height_factor(cam_speed, gps_speed, np.isfinite(cam_speed), 1 / STEP_HZ)
    if factor is None:
        guess = (f"{choice.mount.height_m:.2f} m high (model card; not found from GPS speed: {why})",
                 "--camera-height")
        return dataclasses.replace(choice, guesses={**choice.guesses, "camera_height_m": guess}), motion, False
    return with_height(choice, factor), scale_translation(motion, factor), True


def open_track(gps: GpsInput, video: Path, info: VideoInfo) -> tuple[Track, Alignment]:
    """The track and its alignment to the video, or one InputError line if they do not
    overlap (checked before the video is decoded)."""
    track = read_track(gps.path)
    alignment = align(track, video_start_utc(video), gps.offset_s)
    length = info.n_frames / info.fps if info.n_frames else None
    if length and coverage(track, alignment, 0.0, length) == 0:
        raise InputError(f"{gps.path}: the track ({alignment.how} alignment, offset {alignment.offset_s:+.1f} s) "
                         f"does not overlap the video's {length:.0f} s; check --gps-offset")
    return track, alignment


def track_record(track: Track, alignment: Alignment, duration_s: float) -> dict:
    """calibration.json's ``gps``: the track and how it was placed on the video."""
    return {"file": str(track.path), "format": track.fmt, "fixes": int(len(track.t_s)), "alignment": alignment.how,
            "offset_s": alignment.offset_s, "given_offset_s": alignment.given_offset_s,
            "coverage": coverage(track, alignment, 0.0, duration_s)}


def as_reported(events: pd.DataFrame) -> pd.DataFrame:
    """``events`` as events.csv holds them: times, sizes and confidences to 3 decimals,
    positions to 7 (1 cm). Judging decoded events again (evaluate's curves) reads them so,
    or an event within 0.5 ms of a step's edge would fall on another step's label."""
    digits = {c: 7 if c in layout.EVENT_POSITION_COLUMNS else 3 for c in layout.EVENT_COLUMNS if c != "label"}
    return events.round(digits)


def event_csv(events: pd.DataFrame) -> str:
    """events.csv's text (as_reported)."""
    return as_reported(events).to_csv(index=False)


def write_outputs(rs: ResultSet, video: Path, card: ModelCard, acc: pd.DataFrame, steps: pd.DataFrame,
                  events: pd.DataFrame, fps: float, rules: EventRules, calibration: dict) -> None:
    layout.SCORE_ACCEL.write_to(acc[[c for c, _ in layout.SCORE_ACCEL.columns]], rs.path(file_name(layout.SCORE_ACCEL)),
                                {"units": card.units})
    layout.SCORE_STEPS.write_to(steps, rs.path(file_name(layout.SCORE_STEPS)))
    atomic_write_text(rs.path(file_name(layout.SCORE_EVENTS)), event_csv(events))
    atomic_write_text(rs.path(file_name(layout.SCORE_CALIBRATION)), json.dumps(calibration, indent=2))
    from pipeline.report import score_report

    score_report(rs.path(file_name(layout.SCORE_REPORT)), video.name, acc, fps, steps, events, card.units,
                 rules.threshold)


def write_geo_outputs(rs: ResultSet, video: str, steps: pd.DataFrame, events: pd.DataFrame, geo: dict,
                      track: Track) -> None:
    """events.geojson, track.geojson and map.png of a scored video with its positions per step."""
    pieces = track_pieces(steps, events, geo["lat"], geo["lon"])
    write_geojson(rs.path(file_name(layout.SCORE_EVENTS_GEOJSON)), events_collection(events, video))
    write_geojson(rs.path(file_name(layout.SCORE_TRACK_GEOJSON)),
                  track_collection(pieces, geo["lat"], geo["lon"], video))
    draw_map(rs.path(file_name(layout.SCORE_MAP)), video, geo["lat"], geo["lon"], track.lat, track.lon, pieces, events)
