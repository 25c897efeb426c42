"""`pipeline inspect DATA/drives/<id>`: one PNG to look at a drive.

Panels: the road profile under each wheel track with labeled defects; IMU acc_z (CG and
camera mount) and pitch rate against time with the front-axle crossing times; and one
camera frame, a second before the front axle reaches the first bump or pothole (the
camera looks ahead).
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
import pandas as pd  # noqa: E402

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
    """Draw the drive's inspection PNG to ``out`` (default ``<drive>/inspect.png``); returns its path."""
    drive = Path(drive)
    meta, t = read_drive(drive)
    road, events, imu, truth = t["road"], t["events"], t["imu"], t["truth"]
    road = road[road.x <= truth.x.iloc[-1] + 10]
    defects = events[events.label != "rough"]
    fps = len(truth) / meta["duration_s"]
    t_show = frame_time(defects, meta["duration_s"])
    frame_idx = min(len(truth) - 1, int(round(t_show * fps)))
    frame = read_frame(drive / meta["video"], frame_idx)

    fig = plt.figure(figsize=(13, 10), constrained_layout=True)
    grid = fig.add_gridspec(3, 2, height_ratios=[1, 1, 1.4])
    title = (f"{drive.name}: {meta['vehicle']} at {meta['speed_mps']:.1f} m/s, road profile "
             "(shaded: rough segments, ISO class in events)")
    plot_road(fig.add_subplot(grid[0, :]), road, events, title)
    plot_imu(fig.add_subplot(grid[1, :]), imu, defects, t_show)
    ax_img = fig.add_subplot(grid[2, 0])
    ax_img.imshow(frame)
    ax_img.set(title=f"camera frame {frame_idx} (t = {frame_idx / fps:.2f} s)", xticks=[], yticks=[])
    plot_event_table(fig.add_subplot(grid[2, 1]), events)
    out = Path(out) if out else drive / "inspect.png"
    save_png(fig, out, dpi=90)
    plt.close(fig)
    return out


def read_drive(drive: Path) -> tuple[dict, dict[str, pd.DataFrame]]:
    """The drive's ``drive.json`` and its road, events, imu and truth tables, checked. The
    folder may sit anywhere: its files are read by name, not from a dataset root."""
    path = drive / Path(layout.DRIVE_META.path).name
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        meta = None
    if not isinstance(meta, dict) or meta.get("schema") != layout.DRIVE_META.schema:
        raise InputError(f"{drive}: not a complete drive folder (no readable {path.name} "
                         f"of schema {layout.DRIVE_META.schema})")
    tables = {}
    for art in (layout.ROAD, layout.EVENTS, layout.IMU, layout.TRUTH):
        file = drive / Path(art.path).name
        tables[art.name] = art.check(read_parquet(file, art.schema), file)
    layout.check_labels(tables["events"], drive / Path(layout.EVENTS.path).name)
    return meta, tables


def frame_time(defects: pd.DataFrame, duration_s: float) -> float:
    """When (s) to show a frame. The camera looks ahead: a second before the front axle
    reaches the first defect, or mid-drive if there is none."""
    return max(0.0, float(defects.t_front.iloc[0]) - 1.0) if len(defects) else duration_s / 2


def plot_road(ax: plt.Axes, road: pd.DataFrame, events: pd.DataFrame, title: str) -> None:
    """Both tracks' height (cm) against x (m), events shaded and defects annotated."""
    ax.plot(road.x, road.z_left * 100, lw=0.7, label="left track")
    ax.plot(road.x, road.z_right * 100, lw=0.7, label="right track")
    for e in events.itertuples():
        ax.axvspan(e.x_start, max(e.x_end, e.x_start + 0.5), color=layout.CLASS_COLOURS[e.label],
                   alpha=0.15 if e.label == "rough" else 0.6, lw=0)
        if e.label != "rough":
            ax.annotate(f"{e.kind}\n{e.amplitude_m * 100:.0f} cm {e.tracks}", (e.x_start, 0),
                        xytext=(0, 28), textcoords="offset points", fontsize=7, ha="center")
    ax.set(xlabel="x (m)", ylabel="height (cm)", title=title)
    ax.legend(loc="upper right", fontsize=8)


def plot_imu(ax: plt.Axes, imu: pd.DataFrame, defects: pd.DataFrame, t_show: float) -> None:
    """acc_z at the CG and the camera mount, pitch rate on a second axis, and the times
    the front axle reaches each defect and the frame shown (s)."""
    ax.plot(imu.t, imu.acc_z, lw=0.6, label="acc_z at IMU (CG)")
    ax.plot(imu.t, imu.cam_acc_z, lw=0.6, alpha=0.8, label="acc_z at camera mount")
    ax.set(xlabel="t (s)", ylabel="proper acc_z (m/s²)")
    ax_rate = ax.twinx()
    ax_rate.plot(imu.t, np.degrees(imu.gyro_y), color="k", lw=0.6, alpha=0.6, label="pitch rate")
    ax_rate.set_ylabel("pitch rate (deg/s)")
    for e in defects.itertuples():
        ax.axvline(e.t_front, color=layout.CLASS_COLOURS[e.label], lw=1.2, ls="--")
    ax.axvline(t_show, color="red", lw=0.8)
    lines = ax.get_legend_handles_labels()[0] + ax_rate.get_legend_handles_labels()[0]
    ax.legend(lines, [ln.get_label() for ln in lines], loc="upper right", fontsize=8)
    ax.set_title("IMU (dashed: front axle reaches a bump / pothole; red: frame shown)")


def plot_event_table(ax: plt.Axes, events: pd.DataFrame, rows: int = 14) -> None:
    """The first ``rows`` events as a table."""
    ax.axis("off")
    cells = [[e.label, e.kind, f"{e.x_start:.1f}", f"{e.t_front:.2f}", f"{e.severity:.2f}", e.tracks]
             for e in events.head(rows).itertuples()]
    if cells:
        table = ax.table(cellText=cells, colLabels=["label", "kind", "x (m)", "t_front (s)",
                                                    "severity", "tracks"], loc="upper center")
        table.auto_set_font_size(False)
        table.set_fontsize(7)
    ax.set_title(f"events ({len(events)})")


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("inspect", help="plot a drive: road profile, IMU, a camera frame")
    p.add_argument("drive", type=Path, help="a drive folder, DATA/drives/<id>")
    p.add_argument("--out", type=Path, help="PNG path (default: <drive>/inspect.png)")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    print(inspect_drive(args.drive, args.out))
    return 0
