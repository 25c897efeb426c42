"""Pictures of the camera-against-IMU comparison: the paper's Fig. 3 and Fig. 4 remade."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from features.codec import H264_QP_LIMIT  # noqa: E402
from features.extract import Method  # noqa: E402
from features.fidelity import hann_spectrum, peak_frequency  # noqa: E402
from features.signal import bridged_bandpass, dynamic_acc, nyquist_cap  # noqa: E402
from models.events import unknown_spans  # noqa: E402
from pipeline import layout  # noqa: E402
from pipeline.io import save_png  # noqa: E402
from pipeline.mapping import CODEC_LIMITED, CONDITION_COLOURS  # noqa: E402


def _dense_line(ax, x: np.ndarray, y: np.ndarray, bins: int = 1500, **style) -> None:
    """Plot y(x); past 4 samples a bin, as each of ``bins`` bins' min and max joined in a
    zigzag, which looks the same at figure resolution (quiet stretches stay a visible
    line) and costs a fraction of the memory (Agg holds every segment of a dense
    10-minute line, ~40 MB)."""
    if x.size <= 4 * bins:
        ax.plot(x, y, **style)
        return
    edges = np.linspace(0, x.size, bins + 1).astype(int)
    lo = np.full(bins, np.nan)
    hi = np.full(bins, np.nan)
    ok = np.isfinite(y)
    for i, (a, b) in enumerate(zip(edges[:-1], edges[1:], strict=True)):
        seg = y[a:b][ok[a:b]]
        if seg.size:
            lo[i], hi[i] = seg.min(), seg.max()
    ax.plot(np.repeat(x[(edges[:-1] + edges[1:]) // 2], 2), np.column_stack([lo, hi]).ravel(), **style)


def fidelity_figures(out_dir: Path, method: Method, accel: pd.DataFrame, imu: pd.DataFrame,
                     events: pd.DataFrame, drive_id: str, fps: float, fid: dict,
                     band: tuple[float, float]) -> list[Path]:
    """fig3_timeline.png (camera a_z against IMU a_z) and fig4_spectrum.png (FFT peaks)."""
    t = accel.t.to_numpy()
    cam = bridged_bandpass(t, accel.a_z.to_numpy(), fps, *band)
    mount = dynamic_acc(imu.t.to_numpy(), imu.cam_acc_z.to_numpy(), band, t, fps)
    cg = dynamic_acc(imu.t.to_numpy(), imu.acc_z.to_numpy(), band, t, fps)
    cm, fc = fid["camera_mount"], fid["cg"]
    paths = []

    fig, ax = plt.subplots(figsize=(12, 4.5), constrained_layout=True)
    ax.plot(t, mount, lw=0.9, color="tab:blue", label="IMU at camera mount")
    ax.plot(t, cg, lw=0.7, color="tab:gray", alpha=0.7, label="IMU at CG")
    unit = method.units
    if unit == "m/s^2":
        ax.plot(t, cam, lw=0.9, color="tab:red", label=f"camera ({method.name})")
        ax.set_ylabel("a_z (m/s²), band-passed")
    else:
        ax2 = ax.twinx()
        ax2.plot(t, cam, lw=0.9, color="tab:red", label=f"camera ({method.name}, px/s²)")
        ax2.set_ylabel("camera a_z (px/s²)", color="tab:red")
        ax.set_ylabel("IMU a_z (m/s²), band-passed")
    for e in events[events.label != "rough"].itertuples():
        ax.axvline(e.t_front, color=layout.CLASS_COLOURS[e.label], ls="--", lw=1)
    ax.set_xlabel("t (s)")
    ax.set_title(f"{drive_id}: camera vs IMU, {band[0]}-{band[1]} Hz — r = {cm['r']:.2f} "
                 f"(camera mount, lag {cm['lag_s'] * 1000:+.0f} ms), r = {fc['r']:.2f} (CG); "
                 "dashed: front axle on a bump/pothole")
    ax.legend(loc="upper right", fontsize=8)
    paths.append(Path(out_dir) / "fig3_timeline.png")
    save_png(fig, paths[-1])
    plt.close(fig)

    fig, axes = plt.subplots(1, 2, figsize=(12, 4), constrained_layout=True)
    for ax, (name, x, f_peak) in zip(axes, [(f"camera ({method.name})", cam, cm["f_peak_cam_hz"]),
                                           ("IMU at camera mount", mount, cm["f_peak_imu_hz"])], strict=True):
        f, mag = hann_spectrum(x[np.isfinite(x)], fps)
        inside = (f >= band[0] * 0.5) & (f <= band[1] * 1.2)
        ax.plot(f[inside], mag[inside], lw=1)
        ax.axvline(f_peak, color="red", ls="--")
        ax.set(xlabel="frequency (Hz)", ylabel="|FFT|", title=f"{name}: peak {f_peak:.2f} Hz")
    fig.suptitle(f"{drive_id}: mean of 4 s FFT peaks, camera {cm['f_cam_hz']:.2f} Hz vs IMU {cm['f_imu_hz']:.2f} Hz "
                 f"(paper: 0.80 vs 0.87 Hz); red: whole-drive peak")
    paths.append(Path(out_dir) / "fig4_spectrum.png")
    save_png(fig, paths[-1])
    plt.close(fig)
    return paths


MAX_EVENT_NOTES = 40
#: The hatch colour of codec-limited stretches (steps' codec_limited), the map's.
CODEC_HATCH = CONDITION_COLOURS[CODEC_LIMITED]


def score_report(path: Path, name: str, acc: pd.DataFrame, fps: float, steps: pd.DataFrame,
                 events: pd.DataFrame, units: str, threshold: float | None = None) -> Path:
    """Three panels: the camera a_z with each bump or pothole marked at its front-axle time
    with its size, rough stretches with their IRI and unknown stretches shaded; the
    per-step class probabilities; the a_z spectrum with its dominant peak."""
    from matplotlib.patches import Patch

    t = acc.t.to_numpy()
    a = acc.a_z.to_numpy()
    good = np.isfinite(a)
    fig, (ax, ax_p, ax_f) = plt.subplots(3, 1, figsize=(12, 9), constrained_layout=True,
                                         gridspec_kw={"height_ratios": [1.6, 1, 0.9]})
    spans = ax.get_xaxis_transform()
    ts = steps.t.to_numpy()
    unknown = unknown_spans(ts, steps.label.to_numpy() != layout.UNKNOWN)
    ax.broken_barh(list(zip(unknown.start_s, unknown.end_s - unknown.start_s, strict=True)), (0, 1), transform=spans,
                   color=layout.CLASS_COLOURS["unknown"], alpha=0.35, lw=0)
    coarse = unknown_spans(ts, ~steps.codec_limited.to_numpy(bool))
    ax.broken_barh(list(zip(coarse.start_s, coarse.end_s - coarse.start_s, strict=True)), (0, 1), transform=spans,
                   facecolor="none", edgecolor=CODEC_HATCH, hatch="//", lw=0)
    rough = events[events.label == "rough"]
    ax.broken_barh(list(zip(rough.start_s, rough.end_s - rough.start_s, strict=True)), (0, 1), transform=spans,
                   color=layout.CLASS_COLOURS["rough"], alpha=0.15, lw=0)
    legend = [Patch(color=layout.CLASS_COLOURS["unknown"], alpha=0.35, label="unknown: no usable optical flow"),
              Patch(color=layout.CLASS_COLOURS["rough"], alpha=0.15, label="rough stretch (IRI, m/km)")]
    if len(coarse):
        legend.append(Patch(facecolor="none", edgecolor=CODEC_HATCH, hatch="//",
                            label=f"codec-limited (H.264 QP ≥ {H264_QP_LIMIT:g}): smooth here is not measured"))
    defects = events[events.label.isin(layout.DEFECTS)]
    for label in layout.DEFECTS:
        group = defects[defects.label == label]
        ax.broken_barh(list(zip(group.start_s, group.end_s - group.start_s, strict=True)), (0, 1),
                       transform=spans, color=layout.CLASS_COLOURS[label], alpha=0.25, lw=0)
        ax.vlines(group.t_s, 0, 1, transform=spans, color=layout.CLASS_COLOURS[label], lw=1.2)
        legend.append(Patch(color=layout.CLASS_COLOURS[label], alpha=0.6, label=f"{label}: front-axle time, size"))
    if len(events) <= MAX_EVENT_NOTES:  # beyond that the labels overlap; events.csv lists them all
        for e in defects.itertuples():
            ax.annotate(f"{e.label} {e.severity_cm:.1f} cm", (e.t_s, 0.98), xycoords=("data", "axes fraction"),
                        fontsize=7, va="top", rotation=90, ha="right")
        for e in rough.itertuples():
            ax.annotate(f"IRI {e.iri_m_km:.1f}", ((e.start_s + e.end_s) / 2, 0.02),
                        xycoords=("data", "axes fraction"), fontsize=7, ha="center", color="darkolivegreen")
    _dense_line(ax, t, a, lw=0.7, color="k")
    ax.set(xlabel="t (s)", ylabel=f"camera a_z ({units.replace('^2', '²')})",
           title=f"{name}: camera vertical acceleration, {len(defects)} bump(s)/pothole(s), "
                 f"{len(rough)} rough stretch(es)")
    ax.legend(handles=legend, loc="upper left", fontsize=8, framealpha=0.8)
    for c in ("rough", *layout.DEFECTS):
        if f"p_{c}" in steps:
            ax_p.plot(ts, steps[f"p_{c}"].to_numpy(), lw=0.9, color=layout.CLASS_COLOURS[c], label=f"p({c})")
    if threshold is not None:
        ax_p.axhline(threshold, color="k", ls=":", lw=0.8, label=f"event threshold {threshold:.2f}")
    ax_p.set(xlim=ax.get_xlim(), ylim=(0, 1.02), xlabel="t (s)", ylabel="probability",
             title="per-step class probabilities (blank: unknown)")
    ax_p.legend(loc="upper right", fontsize=8, ncol=4)
    if good.sum() > 8:
        x = a[good]
        f, mag = hann_spectrum(x, fps)
        peak = peak_frequency(x, fps, (0.5, nyquist_cap(15.0, fps)))
        _dense_line(ax_f, f, mag, lw=0.8, color="C0")
        ax_f.axvline(peak, color="red", ls="--")
        ax_f.set(xlim=(0, fps / 2), xlabel="frequency (Hz)", ylabel="|FFT|",
                 title=f"spectrum of camera a_z: peak {peak:.2f} Hz")
    save_png(fig, path)
    plt.close(fig)
    return Path(path)
