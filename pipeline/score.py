"""`pipeline score VIDEO --out OUT [--model MODEL] [--threshold P] [--fps F]`: road defects
in any video.

See ``pipeline.scoring``: the video is streamed once through the estimator the model's card
describes (the bundled model's without --model); unusable stretches are ``unknown``; the
results are written to OUT as one set.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pipeline.config import check_float
from pipeline.scoring import OUTPUTS, score_video


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("score", help="score a drive video for bumps, potholes and rough road")
    p.add_argument("video", type=Path, help="any video OpenCV or PyAV reads")
    p.add_argument("--model", type=Path, help="model folder from `pipeline train` (default: the bundled model)")
    p.add_argument("--out", required=True, type=Path, help="folder for the results (created if missing)")
    p.add_argument("--fps", type=float, help="frame rate (Hz) if the container's is missing or wrong")
    p.add_argument("--threshold", type=float,
                   help="least peak probability (0.01-1) of a bump or pothole event (default: the model card's)")
    p.add_argument("--force", action="store_true", help="replace an earlier result in --out")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    quiet = getattr(args, "quiet", False)
    threshold = None if args.threshold is None else check_float("--threshold", args.threshold, 0.01, 1.0)
    res = score_video(args.video, args.model, args.out, args.fps, progress=not quiet, force=args.force,
                      threshold=threshold)
    if res["complete"]:
        print(f"{args.out} already holds this video's results from this model; nothing to do")
        return 0
    for w in res["warnings"]:
        print(f"warning: {w}", file=sys.stderr)
    if quiet:
        return 0
    ev = res["events"]
    print(f"{res['video']}: {res['duration_s']:.1f} s at {res['fps']:g} fps, scored at {res['rtf']:.1f}x real time "
          f"with {res['model']}")
    print("road, share of time: " + ", ".join(f"{k} {v:.0%}" for k, v in sorted(res["label_share"].items())))
    defects, rough = ev[ev.label != "rough"], ev[ev.label == "rough"]
    print(f"{len(defects)} bump(s)/pothole(s), {len(rough)} rough stretch(es)" + (":" if len(ev) else ""))
    for e in ev.itertuples():
        if e.label == "rough":
            print(f"  {e.start_s:7.2f}-{e.end_s:7.2f} s  rough    IRI {e.iri_m_km:4.1f} m/km"
                  f"  confidence {e.confidence:.2f}")
        else:
            print(f"  {e.t_s:7.2f} s ({e.start_s:.2f}-{e.end_s:.2f})  {e.label:8s} {e.severity_cm:4.1f} cm"
                  f"  confidence {e.confidence:.2f}")
    print(f"wrote {', '.join(OUTPUTS)} in {args.out}")
    return 0
