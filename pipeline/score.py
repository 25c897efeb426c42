"""`pipeline score VIDEO... --out OUT`: road defects in any video, or in many.

See ``pipeline.scoring``: the video is streamed once through the estimator the model's card
describes (the bundled model's without --model); unusable stretches are ``unknown``; the
results are written to OUT as one set. With ``--gps`` the events get positions, and
GeoJSON files and a map are written. Several videos, or a folder, are scored one folder
each under OUT (``pipeline.batch``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from features.codec import H264_QP_LIMIT
from features.video import FPS_RANGE
from pipeline.camera_setup import LENS_PRESETS, CameraOptions
from pipeline.config import check_float
from pipeline.io import InputError
from pipeline.scoring import GPS_OUTPUTS, OUTPUTS, GpsInput, score_video


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("score", help="score drive videos for bumps, potholes and rough road")
    p.add_argument("video", type=Path, nargs="*",
                   help="a video OpenCV or PyAV reads; several videos or folders are scored one folder each")
    p.add_argument("--model", type=Path, help="model folder from `pipeline train` (default: the bundled model)")
    p.add_argument("--out", required=True, type=Path, help="folder for the results (created if missing)")
    p.add_argument("--fps", type=float, help="frame rate (Hz) if the container's is missing or wrong")
    p.add_argument("--threshold", type=float,
                   help="least peak probability (0.01-1) of a bump or pothole event (default: the model card's)")
    p.add_argument("--sd-gate", type=float,
                   help="drop a bump or pothole where the estimator's pitch-rate sd reaches this many times the "
                   "video's own (its median): 0 (no gate) or at least 1 (default: the model card's)")
    p.add_argument("--gps", type=Path, help="GPS track (GPX, NMEA or CSV t,lat,lon[,speed]); with several videos, "
                   "a folder of tracks named as the videos (default: a track beside each video)")
    p.add_argument("--gps-offset", type=float, default=0.0,
                   help="seconds the track's clock is ahead of the video's (default 0)")
    p.add_argument("--fov", type=float, help="horizontal field of view (deg); default: the model card's camera")
    p.add_argument("--k1", type=float, help="radial lens distortion, OpenCV's k1 (default 0, or the --lens preset's)")
    p.add_argument("--k2", type=float, help="OpenCV's k2, the r^4 term (default 0, or the --lens preset's)")
    p.add_argument("--lens", help=f"a named lens, field of view and distortion: {', '.join(LENS_PRESETS)}")
    p.add_argument("--camera-height", type=float, help="camera height above the road (m); default: estimated "
                   "from GPS speed with --gps, else the model card's")
    p.add_argument("--tilt", type=float, help="camera tilt below the horizon (deg); default: found from the video, "
                   "else the model card's")
    p.add_argument("--roll", type=float, help="camera roll about its optical axis (deg, right side down > 0); "
                   "default: found from the video, else level")
    p.add_argument("--force", action="store_true", help="replace an earlier result in --out")
    p.add_argument("--runtime", choices=("torch", "onnx"), default="torch",
                   help="run the net with torch, or with onnxruntime on an export (`pipeline export`; --model: "
                   "the .onnx file or its folder, default the bundled model.onnx)")
    p.add_argument("--live", metavar="SOURCE",
                   help="score as frames arrive, printing each event as a JSON line: a camera index (0), a device "
                   "(/dev/video0), a stream URL (rtsp://, http://, udp://...) or a file; stop with Ctrl-C")
    p.add_argument("--realtime", action="store_true", help="with --live FILE: read the file at its own frame rate")
    p.add_argument("--gps-live", metavar="NMEA", help="with --live: a live NMEA source for the events' positions, "
                   "tcp://HOST:PORT or a serial device, named pipe or growing file")
    p.add_argument("--lag", type=float, help="with --live: seconds of video after a crossing before its event is "
                   "decided (default 0.6; longer lets the network see more of the road after it)")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    quiet = getattr(args, "quiet", False)
    threshold = None if args.threshold is None else check_float("--threshold", args.threshold, 0.01, 1.0)
    sd_gate = None if args.sd_gate is None else check_float("--sd-gate", args.sd_gate, 0.0, 100.0)
    if sd_gate is not None and 0 < sd_gate < 1:
        raise InputError(f"--sd-gate: {sd_gate:g}; give 0 (no gate) or at least 1: the noise floor is the video's "
                         "median sd, so a gate under 1 drops most events")
    offset = check_float("--gps-offset", args.gps_offset, -86400.0, 86400.0)
    if args.fps is not None and not FPS_RANGE[0] <= args.fps <= FPS_RANGE[1]:  # NaN fails too
        raise InputError(f"--fps: {args.fps:g} Hz; give a rate in [{FPS_RANGE[0]:g}, {FPS_RANGE[1]:g}] Hz")
    opts = CameraOptions(args.fov, args.k1, args.lens, args.camera_height, args.tilt, args.k2, args.roll).check()
    kwargs = {"model_dir": args.model, "fps": args.fps, "force": args.force, "threshold": threshold,
              "sd_gate": sd_gate, "camera_options": opts, "runtime": args.runtime}
    if args.live is not None:
        from pipeline.live_score import run_live

        return run_live(args, opts, threshold, offset, quiet, sd_gate)
    for flag, value in (("--realtime", args.realtime), ("--lag", args.lag), ("--gps-live", args.gps_live)):
        if value is not None and value is not False:
            raise InputError(f"{flag}: only with --live")
    if not args.video:
        raise InputError("score: give a video, several videos or a folder, or --live SOURCE")
    if len(args.video) > 1 or args.video[0].is_dir():
        return run_batch(args, kwargs, offset, quiet)
    track = args.gps
    if track is not None and track.is_dir():
        raise InputError(f"--gps {track}: is a folder; for one video, --gps names a track file")
    if track is not None and not track.is_file():
        raise InputError(f"--gps {track}: no such GPS track file")
    if track is None:
        from pipeline.batch import sidecar_gps

        track = sidecar_gps(args.video[0], None) if args.video[0].is_file() else None
        if track is not None and not quiet:
            print(f"using the GPS track beside the video: {track}")
    if track is None and offset:
        raise InputError("--gps-offset: there is no GPS track to shift; give --gps")
    gps = GpsInput(track, offset) if track is not None else None
    res = score_video(args.video[0], out=args.out, progress=not quiet, gps=gps, **kwargs)
    if res["complete"]:
        if not quiet:
            print(f"{args.out} already holds this video's results from this model; nothing to do")
        return 0
    for w in res["warnings"]:
        print(f"warning: {w}", file=sys.stderr)
    if not quiet:
        print_result(res, args.out, gps is not None)
    return 0


def run_batch(args: argparse.Namespace, kwargs: dict, offset: float, quiet: bool) -> int:
    from pipeline.batch import plan_batch, score_batch
    from pipeline.scoring import load_model

    if args.gps is not None and not args.gps.is_dir():
        raise InputError(f"--gps {args.gps}: with several videos, --gps names a folder of tracks named as the videos")
    load_model(args.model, args.runtime)  # a bad model is one error before any video, not one per video
    items = plan_batch(args.video, args.gps)
    summary = score_batch(items, args.out, kwargs, offset, progress=not quiet)
    failed = summary[summary.status == "failed"]
    if not quiet:
        print(summary[["video", "status", "bumps", "potholes", "rough_stretches"]].to_string(index=False))
        print(f"wrote one folder per video, summary.csv and events.geojson in {args.out}")
    if len(failed):
        print(f"error: {len(failed)} of {len(summary)} videos failed; see {args.out / 'summary.csv'}", file=sys.stderr)
        return 1
    return 0


def print_result(res: dict, out: Path, gps: bool) -> None:
    ev = res["events"]
    print(f"{res['video']}: {res['duration_s']:.1f} s at {res['fps']:g} fps, scored at {res['rtf']:.1f}x real time "
          f"with {res['model']}")
    print("road, share of time: " + ", ".join(f"{k} {v:.0%}" for k, v in sorted(res["label_share"].items())))
    if res["codec_limited_share"] > 0:
        print(f"codec-limited (H.264 QP {H264_QP_LIMIT:g} or more; smooth there is not measured): "
              f"{res['codec_limited_share']:.0%} of the time")
    h = res["camera"]["camera_height_m"]
    print(f"camera: {res['camera']['fov_h_deg']['value']:.0f} deg wide ({res['camera']['fov_h_deg']['source']}), "
          f"{h['value']:.2f} m high ({h['source']}), tilt {res['camera']['tilt_deg']['value']:.1f} deg "
          f"({res['camera']['tilt_deg']['source']})")
    defects, rough = ev[ev.label != "rough"], ev[ev.label == "rough"]
    print(f"{len(defects)} bump(s)/pothole(s), {len(rough)} rough stretch(es)" + (":" if len(ev) else ""))
    for e in ev.itertuples():
        where = f"  at {e.lat:.6f}, {e.lon:.6f}" if gps and e.lat == e.lat else ""
        if e.label == "rough":
            print(f"  {e.start_s:7.2f}-{e.end_s:7.2f} s  rough    IRI {e.iri_m_km:4.1f} m/km"
                  f"  confidence {e.confidence:.2f}{where}")
        else:
            print(f"  {e.t_s:7.2f} s ({e.start_s:.2f}-{e.end_s:.2f})  {e.label:8s} {e.severity_cm:4.1f} cm"
                  f"  confidence {e.confidence:.2f}{where}")
    print(f"wrote {', '.join(OUTPUTS + (GPS_OUTPUTS if gps else ()))} in {out}")
