"""`pipeline score --live SOURCE`: score a camera, device, stream or file as it plays.

The wiring around ``pipeline.live.LiveDetector``: the model, the source, the camera and the
output folder are all checked before the first frame is measured; each decided event goes
to stdout as one JSON line; SIGINT or SIGTERM (or the source ending or stalling) stops the
run, and what was seen is written to OUT as one result set (layout.LIVE_FILES).
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import functools
import itertools
import json
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pandas as pd

from features.codec import Quantizers
from features.extract import get_method, undistorter, working_intrinsics
from features.horizon import TiltConfig, estimate_tilt
from features.live_source import READ_TIMEOUT_S, LiveFrame, LiveSource, open_source
from features.motion import Intrinsics
from features.road_tracker import MotionStream
from features.video import VideoError, VideoInfo, focal_length_35mm
from pipeline import layout
from pipeline.camera_setup import CameraChoice, CameraOptions, choose_camera, with_tilt
from pipeline.config import check_float
from pipeline.gps import align, positions_at, read_track, receiver_speed_at, video_start_utc
from pipeline.gps_live import LiveGps
from pipeline.io import InputError, atomic_write_text, file_sha256
from pipeline.live import LiveConfig, LiveDetector, json_line, latency_summary
from pipeline.outputs import ResultSet, fingerprint
from pipeline.scoring import (
    MIN_SCORE_S,
    GpsInput,
    LoadedModel,
    chosen_rules,
    codec_limited_share,
    decode,
    detect,
    event_labels,
    file_name,
    load_model,
    motion_acceleration,
    write_outputs,
)

LIVE_OUTPUTS = tuple(file_name(a) for a in layout.LIVE_FILES)


def score_live(spec: str, model_dir: Path | None, out: Path, *, fps: float | None = None, realtime: bool = False,
               threshold: float | None = None, camera_options: CameraOptions | None = None,
               gps: GpsInput | None = None, force: bool = False, cfg: LiveConfig | None = None,
               emit: Callable[[str], None] = print, stop: threading.Event | None = None,
               stall_s: float = READ_TIMEOUT_S, runtime: str = "torch", gps_live: str | None = None,
               sd_gate: float | None = None) -> dict:
    """Score the source ``spec`` live into ``out`` (see the module docstring) with the model
    of ``model_dir`` (None: the bundled one) run by ``runtime``; ``emit`` gets each event's
    JSON line as it is decided, ``stop`` ends the run when set. Events get positions from
    the track ``gps`` or the live NMEA source ``gps_live`` (pipeline.gps_live). Returns the
    run's record (live.json)."""
    out, cfg = Path(out), cfg or LiveConfig()
    model = load_model(model_dir, runtime)
    card = model.card
    rules = chosen_rules(card.rules, threshold, sd_gate)
    if gps is not None and gps_live is not None:
        raise InputError("--gps-live: give a track file (--gps) or a live NMEA source (--gps-live), not both")
    track = read_track(gps.path) if gps is not None else None
    source = open_source(spec, fps, realtime, stall_s)
    if gps_live is not None and not source.live:
        source.close()
        raise InputError("--gps-live: fixes are timed as they arrive, so the video must be live too "
                         "(a camera, a stream, or a file with --realtime)")
    receiver = None
    started_utc = dt.datetime.now(dt.UTC)
    try:
        info = VideoInfo(Path(spec), source.fps, source.width, source.height, 0)
        focal = focal_length_35mm(spec) if source.kind == "file" else None
        choice = choose_camera((camera_options or CameraOptions()).check(), info, card.intrinsics, card.mount,
                               False, focal)
        positions, alignment, rule_speed = None, None, None
        if track is not None:
            start = video_start_utc(Path(spec)) if source.kind == "file" else started_utc.replace(tzinfo=None)
            alignment = align(track, start, gps.offset_s)

            def positions(t):
                return positions_at(track, alignment, t)[:2]

            def rule_speed(t):  # the receiver's own speed, for the event rules (as a file's score)
                return receiver_speed_at(track, alignment, t)
        if gps_live is not None:
            receiver = LiveGps(gps_live)
        identity = fingerprint(spec, file_sha256(model.path), started_utc.isoformat(), dataclasses.asdict(choice))
        with ResultSet(out, LIVE_OUTPUTS, identity, force) as rs:
            record = _run(source, model, choice, rules, cfg, positions, emit, stop, rs, spec, out, receiver,
                          rule_speed)
            gps_record = None if track is None else {"file": str(gps.path), "alignment": alignment.how,
                                                     "offset_s": alignment.offset_s}
            if receiver is not None:
                gps_record = {"live": gps_live, "fixes": receiver.fixes, "speeds": receiver.speeds,
                              "error": receiver.error or None}
            record.update(started_utc=started_utc.isoformat(timespec="seconds"), gps=gps_record)
            atomic_write_text(rs.path(file_name(layout.LIVE_RECORD)), json.dumps(record, indent=2))
    finally:
        source.close()
        if receiver is not None:
            receiver.close()
    return record


def _run(source: LiveSource, model: LoadedModel, choice, rules, cfg: LiveConfig, positions, emit, stop,
         rs: ResultSet, spec: str, out: Path, receiver: LiveGps | None, rule_speed=None) -> dict:
    card, k = model.card, choice.intrinsics
    if model.runtime == "torch":
        import torch

        torch.set_num_threads(1)  # a few hundred steps at a time: threads only contend with the flow
    pinhole = working_intrinsics(k, card.motion)
    lens = undistorter(dataclasses.replace(pinhole, k1=k.k1, k2=k.k2)) if k.k1 or k.k2 else None
    fps = source.fps
    t0 = time.monotonic()
    frames = source.frames((pinhole.width, pinhole.height), lens, stop)
    if choice.from_video:
        choice, frames = calibrate(source, frames, choice, pinhole)
    mount = choice.mount
    fit, paper = get_method(card.method).make()
    stream = MotionStream(fps, pinhole, mount, card.motion, fit, paper)

    def decode_events(t, pred, usable, speed, rel_sd=None):
        return decode(t, pred, usable, speed, card.classes, card.defects, rules, rel_sd)

    def accelerate(motion):
        return motion_acceleration(motion, fps, mount, pinhole.fy, card)[0]

    detector = LiveDetector(stream, fps, card.motion, model.predict, decode_events, accelerate, rules, cfg,
                            positions, rough=card.classes.index("rough"), rule_speed=rule_speed)
    if receiver is not None:  # where the receiver was, and its speed, when the event's frame arrived
        detector.positions = lambda t: receiver.at(detector.arrival_at(t))
        detector.rule_speed = lambda t: receiver.speed_at(detector.arrival_at(t))
    lines = []

    def say(records):
        for r in records:
            line = json_line(r)
            lines.append(line)
            emit(line)

    for frame in frames:
        say(detector.push(frame))
    wall = time.monotonic() - t0
    requested = stop is not None and stop.is_set()
    ended = "stopped on request" if requested else source.end_reason or "stopped"  # a signal, or stdout closed
    say(detector.finish())
    duration = (detector.slots[-1] + 1) / fps if detector.frames_used else 0.0
    name = Path(spec).name if source.kind == "file" else source.kind
    events = detector.events_table()
    quantizers = detector.quantizers(source.codec)
    acc, steps = _run_tables(detector, model, mount, pinhole.fy, rules, events, fps, duration, name, quantizers)
    codec = quantizers.record()
    calibration = {"schema": layout.SCORE_CALIBRATION.schema, "video": spec, "camera": choice.record(), "gps": None,
                   "codec": codec}
    write_outputs(rs, Path(name), card, acc, steps, events, fps, rules, calibration)
    atomic_write_text(rs.path(file_name(layout.LIVE_EVENTS_JSONL)), "".join(f"{line}\n" for line in lines))
    return {"schema": layout.LIVE_RECORD.schema, "source": spec, "kind": source.kind, "fps": fps,
            "width": source.width, "height": source.height, "realtime": source.realtime,
            "duration_s": duration, "wall_s": wall, "rtf": duration / wall if wall > 0 else None,
            "frames_read": source.frames_read, "frames_used": detector.frames_used,
            "dropped_frames": source.dropped, "missing_ticks": _missing(detector.slots),
            "duplicate_frames": detector.duplicates, "clock_jumps": detector.clock_jumps, "events": len(events),
            "ended": ended, "codec_warning": codec["warning"], "codec_limited_share": codec_limited_share(steps),
            "latency": latency_summary(detector.decided), "model": str(model.path),
            "lag_s": cfg.lag_s, "out": str(out)}


def calibrate(source: LiveSource, frames: Iterator[LiveFrame], choice: CameraChoice,
              pinhole: Intrinsics) -> tuple[CameraChoice, Iterator[LiveFrame]]:
    """The camera's tilt and roll from the first seconds of frames (features.horizon, as a
    file's), and the frames again from the first: the source queues what arrives meanwhile."""
    cfg = TiltConfig()
    source.hold(3 * cfg.seconds)  # the stretch, its estimate, and measuring the stretch again
    first = list(itertools.islice(frames, int(round(cfg.seconds * source.fps)) + 1))
    estimate = estimate_tilt((f.image for f in first), pinhole, source.fps, cfg, roll_deg=choice.given_roll)

    def rest():
        source.release()  # the first frames are measured: now the queued ones
        yield from frames
    return with_tilt(choice, estimate), itertools.chain(first, rest())


def _missing(slots) -> int:
    """Ticks of the clock with no frame (dropped by the reader or never sent)."""
    return int(slots[-1] + 1 - len(slots)) if len(slots) else 0


def _run_tables(detector: LiveDetector, model: LoadedModel, mount, fy: float, rules, events: pd.DataFrame,
                fps: float, duration: float, name: str,
                quantizers: Quantizers | None = None) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(acceleration, steps) of the whole run, the steps labelled by the events decided live
    and marked where ``quantizers`` are coarse (codec_limited); empty tables for a run too
    short to measure."""
    if detector.frames_used < 4:
        return _empty(layout.SCORE_ACCEL), _empty(layout.SCORE_STEPS)
    motion = detector.run_motion()
    acc, _ = motion_acceleration(motion, fps, mount, fy, model.card)
    if duration < MIN_SCORE_S:
        return acc, _empty(layout.SCORE_STEPS)
    steps, _ = detect(model, acc, motion, fps, duration, name, rules, quantizers=quantizers)
    t = steps.t.to_numpy()
    steps["label"] = event_labels(t, steps.usable.to_numpy(), events)
    return acc, steps


def _empty(artifact: layout.Artifact) -> pd.DataFrame:
    kinds = {"f": float, "b": bool, "s": object}
    return pd.DataFrame({c: pd.Series(dtype=kinds.get(k, float)) for c, k in artifact.columns})


def _print_line(line: str, stop: threading.Event) -> None:
    """An event's line on stdout; a reader that went away (``| head``) stops the run cleanly."""
    try:
        print(line, flush=True)
    except BrokenPipeError:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit
        stop.set()


def run_live(args, opts: CameraOptions, threshold: float | None, offset: float, quiet: bool,
             sd_gate: float | None = None) -> int:
    """The CLI side: one source, stdout for the events, SIGINT / SIGTERM for a clean stop."""
    if args.video:
        raise InputError("--live: give the source after --live and no video arguments")
    if args.gps is not None and args.gps_live is not None:
        raise InputError("--gps-live: give a track file (--gps) or a live NMEA source (--gps-live), not both")
    if args.gps is not None and not args.gps.is_file():
        raise InputError(f"--gps {args.gps}: no such GPS track file")
    if args.gps is None and offset:
        raise InputError("--gps-offset: there is no GPS track to shift; give --gps")
    cfg = LiveConfig(lag_s=check_float("--lag", args.lag, 0.2, 10.0)) if args.lag is not None else LiveConfig()
    stop = threading.Event()

    def request_stop(signum, frame):
        stop.set()
        for s in (signal.SIGINT, signal.SIGTERM):  # a second signal ends the process at once
            signal.signal(s, signal.SIG_DFL)

    previous = {s: signal.signal(s, request_stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        record = score_live(args.live, args.model, args.out, fps=args.fps, realtime=args.realtime,
                            threshold=threshold, sd_gate=sd_gate, camera_options=opts,
                            gps=GpsInput(args.gps, offset) if args.gps else None, force=args.force, cfg=cfg,
                            emit=functools.partial(_print_line, stop=stop), stop=stop, runtime=args.runtime,
                            gps_live=args.gps_live)
    except VideoError as exc:
        raise InputError(str(exc)) from None
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
    if not quiet:
        lat = record["latency"]
        late = f", latency median {lat['median_s']:.2f} s, max {lat['max_s']:.2f} s" if lat["n"] else ""
        print(f"{record['ended']}: {record['duration_s']:.1f} s of {record['kind']} at {record['fps']:g} fps, "
              f"{record['events']} event(s){late}; {record['dropped_frames']} frame(s) dropped; "
              f"wrote {', '.join(LIVE_OUTPUTS)} in {args.out}", file=sys.stderr)
    if record["codec_warning"] is not None:
        print(f"warning: {args.live}: {record['codec_warning']}", file=sys.stderr)
    return 0

