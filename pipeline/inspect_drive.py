"""`pipeline inspect DATA/drives/<id>`: one PNG to look at a drive.

Panels: the road profile under each wheel track with labeled defects; IMU acc_z (CG and
camera mount) and pitch rate against time with the front-axle crossing times; and one
camera frame, taken as the front axle reaches the first bump or pothole.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from pipeline import layout  # noqa: E402
from pipeline.io import InputError, read_parquet, save_png  # noqa: E402


def read_frame(video: Path, index: int) -> np.ndarray:
    cap = cv2.VideoCapture(str(video))
    try:
        if not cap.isOpened():
            raise InputError(f"{video}: cannot be opened as a video")
        cap.set(cv2.CAP_PROP_POS_FRAMES, index)
        ok, bgr = cap.read()
    finally:
        cap.release()
    if not ok:
        raise InputError(f"{video}: no frame {index}")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def inspect_drive(drive: Path, out: Path | None = None) -> Path:
    drive = Path(drive)
    try:
        meta = json.loads((drive / layout.DRIVE_META).read_text())
    except (OSError, json.JSONDecodeError):
        raise InputError(f"{drive}: not a complete drive folder (no readable {layout.DRIVE_META})") from None
    t = {name: read_parquet(drive / f"{name}.parquet", layout.SCHEMAS[name])
         for name in ("road", "events", "imu", "truth")}
    road, events, imu, truth = t["road"], t["events"], t["imu"], t["truth"]
    x_end = truth.x.iloc[-1] + 10
    road = road[road.x <= x_end]
    defects = events[events.label != "rough"]
    fps = len(truth) / meta["duration_s"]
    # The camera looks ahead: show the first defect a second before the front axle is on it.
    t_show = max(0.0, float(defects.t_front.iloc[0]) - 1.0) if len(defects) else meta["duration_s"] / 2
    frame_idx = min(len(truth) - 1, int(round(t_show * fps)))
    frame = read_frame(drive / meta["video"], frame_idx)

    fig = plt.figure(figsize=(13, 10), constrained_layout=True)
    grid = fig.add_gridspec(3, 2, height_ratios=[1, 1, 1.4])
    ax_road = fig.add_subplot(grid[0, :])
    ax_road.plot(road.x, road.z_left * 100, lw=0.7, label="left track")
    ax_road.plot(road.x, road.z_right * 100, lw=0.7, label="right track")
    for e in events.itertuples():
        ax_road.axvspan(e.x_start, max(e.x_end, e.x_start + 0.5), color=layout.CLASS_COLOURS[e.label],
                        alpha=0.15 if e.label == "rough" else 0.6, lw=0)
        if e.label != "rough":
            ax_road.annotate(f"{e.kind}\n{e.amplitude_m * 100:.0f} cm {e.tracks}", (e.x_start, 0),
                             xytext=(0, 28), textcoords="offset points", fontsize=7, ha="center")
    ax_road.set(xlabel="x (m)", ylabel="height (cm)",
                title=f"{drive.name}: {meta['vehicle']} at {meta['speed_mps']:.1f} m/s, road profile "
                      "(shaded: rough segments, ISO class in events)")
    ax_road.legend(loc="upper right", fontsize=8)

    ax_acc = fig.add_subplot(grid[1, :])
    ax_acc.plot(imu.t, imu.acc_z, lw=0.6, label="acc_z at IMU (CG)")
    ax_acc.plot(imu.t, imu.cam_acc_z, lw=0.6, alpha=0.8, label="acc_z at camera mount")
    ax_acc.set(xlabel="t (s)", ylabel="proper acc_z (m/s²)")
    ax_rate = ax_acc.twinx()
    ax_rate.plot(imu.t, np.degrees(imu.gyro_y), color="k", lw=0.6, alpha=0.6, label="pitch rate")
    ax_rate.set_ylabel("pitch rate (deg/s)")
    for e in defects.itertuples():
        ax_acc.axvline(e.t_front, color=layout.CLASS_COLOURS[e.label], lw=1.2, ls="--")
    ax_acc.axvline(t_show, color="red", lw=0.8)
    lines = ax_acc.get_legend_handles_labels()[0] + ax_rate.get_legend_handles_labels()[0]
    ax_acc.legend(lines, [ln.get_label() for ln in lines], loc="upper right", fontsize=8)
    ax_acc.set_title("IMU (dashed: front axle reaches a bump / pothole; red: frame shown)")

    ax_img = fig.add_subplot(grid[2, 0])
    ax_img.imshow(frame)
    ax_img.set(title=f"camera frame {frame_idx} (t = {frame_idx / fps:.2f} s)", xticks=[], yticks=[])
    ax_tab = fig.add_subplot(grid[2, 1])
    ax_tab.axis("off")
    rows = [[e.label, e.kind, f"{e.x_start:.1f}", f"{e.t_front:.2f}", f"{e.severity:.2f}", e.tracks]
            for e in events.head(14).itertuples()]
    if rows:
        table = ax_tab.table(cellText=rows, colLabels=["label", "kind", "x (m)", "t_front (s)",
                                                       "severity", "tracks"], loc="upper center")
        table.auto_set_font_size(False)
        table.set_fontsize(7)
    ax_tab.set_title(f"events ({len(events)})")
    out = Path(out) if out else drive / "inspect.png"
    save_png(fig, out, dpi=90)
    plt.close(fig)
    return out


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("inspect", help="plot a drive: road profile, IMU, a camera frame")
    p.add_argument("drive", type=Path, help="a drive folder, DATA/drives/<id>")
    p.add_argument("--out", type=Path, help="PNG path (default: <drive>/inspect.png)")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    print(inspect_drive(args.drive, args.out))
    return 0
