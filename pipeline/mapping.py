"""Where the road is bad: a scored drive laid on its GPS track.

The events get the position the track gives their time (a defect: its front-axle time; a
rough stretch: its start). The track is cut into pieces of one road condition (smooth,
rough, unknown, codec_limited) of at most PIECE_M metres, each carrying its IRI and defect counts, for
``track.geojson``; ``map.png`` draws them in local metres about the first position, without
map tiles.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from features.codec import H264_QP_LIMIT
from pipeline import geojson, layout
from pipeline.geodesy import path_length_m, to_local

#: m: the longest piece of track.geojson (a road-maintenance segment is typically 100 m).
PIECE_M = 100.0
#: Not rough, on video coded too coarsely to tell smooth road from a codec that hid its
#: motion (steps' codec_limited, features.codec): the road there is not measured.
CODEC_LIMITED = "codec_limited"
#: The conditions a track piece can have; bumps and potholes are points on a piece.
CONDITIONS = ("smooth", "rough", layout.UNKNOWN, CODEC_LIMITED)
CONDITION_COLOURS = {"smooth": "tab:green", "rough": "tab:red", layout.UNKNOWN: "0.6", CODEC_LIMITED: "darkkhaki"}
CONDITION_STYLES = {layout.UNKNOWN: "dashed", CODEC_LIMITED: "dotted"}
#: A track piece: its span (s), condition, length (m), IRI (m/km, rough only), defect counts
#: and its first and last step (inclusive).
PIECE_COLUMNS = ("start_s", "end_s", "condition", "length_m", "iri_m_km", "bumps", "potholes", "i0", "i1")


def event_positions(events: pd.DataFrame, lat: np.ndarray, lon: np.ndarray, t: np.ndarray) -> pd.DataFrame:
    """``events`` with lat, lon (deg) from the positions (lat, lon) at step times ``t`` (s):
    a defect at t_s, a rough stretch at its start; NaN where the track does not reach."""
    out = events.copy()
    when = np.where(out.label.to_numpy() == "rough", out.start_s.to_numpy(float), out.t_s.to_numpy(float))
    ok = np.isfinite(lat) & np.isfinite(lon)
    lat_col, lon_col = layout.EVENT_POSITION_COLUMNS
    if ok.sum() < 2 or not len(out):
        out[lat_col], out[lon_col] = np.nan, np.nan
        return out
    inside = (when >= t[ok][0]) & (when <= t[ok][-1])
    out[lat_col] = np.where(inside, np.interp(when, t[ok], lat[ok]), np.nan)
    out[lon_col] = np.where(inside, np.interp(when, t[ok], lon[ok]), np.nan)
    return out


def condition(steps: pd.DataFrame) -> np.ndarray:
    """Per step: rough, smooth, unknown or codec_limited (a defect step reads as the road
    around it; a step read smooth where the codec hid small motion is codec_limited: a rough
    reading there stands, as the codec takes motion away and adds none)."""
    label = steps.label.to_numpy(dtype=object)
    smooth = np.where(steps.codec_limited.to_numpy(bool), CODEC_LIMITED, "smooth")
    return np.where(label == "rough", "rough", np.where(label == layout.UNKNOWN, layout.UNKNOWN, smooth))


def track_pieces(steps: pd.DataFrame, events: pd.DataFrame, lat: np.ndarray, lon: np.ndarray,
                 piece_m: float = PIECE_M) -> pd.DataFrame:
    """Pieces of one condition and at most ``piece_m`` of the positioned steps: start_s,
    end_s, condition, length_m, iri_m_km (rough: the model's mean over the piece; else NaN),
    bumps, potholes, and the step index range [i0, i1] (inclusive; consecutive pieces share
    their boundary step so the line is unbroken)."""
    ok = np.isfinite(lat) & np.isfinite(lon)
    idx = np.flatnonzero(ok)
    if len(idx) < 2:
        return pd.DataFrame(columns=PIECE_COLUMNS)
    t, iri = steps.t.to_numpy(float), steps.iri_m_km.to_numpy(float)
    cond = condition(steps)
    defects = events[events.label != "rough"]
    rows = []
    for run in np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1):  # a gap in the track ends a run
        if len(run) < 2:
            continue
        dist, start = path_length_m(lat[run], lon[run]), 0
        for j in range(1, len(run)):
            last = j == len(run) - 1
            if not (last or cond[run[j]] != cond[run[start]] or dist[j] - dist[start] >= piece_m):
                continue
            a, b, c = run[start], run[j], cond[run[start]]
            inside = (defects.t_s >= t[a]) & ((defects.t_s <= t[b]) if last else (defects.t_s < t[b]))
            rows.append({"start_s": t[a], "end_s": t[b], "condition": c, "length_m": float(dist[j] - dist[start]),
                         "iri_m_km": float(np.nanmean(iri[a:b + last])) if c == "rough" else np.nan,
                         "bumps": int((inside & (defects.label == "bump")).sum()),
                         "potholes": int((inside & (defects.label == "pothole")).sum()), "i0": int(a), "i1": int(b)})
            start = j
    return pd.DataFrame(rows, columns=PIECE_COLUMNS)


def events_collection(events: pd.DataFrame, video: str) -> dict:
    """The positioned events as a FeatureCollection of Points (a rough stretch at its start)."""
    feats = []
    for e in events.itertuples():
        if not (np.isfinite(e.lat) and np.isfinite(e.lon)):
            continue
        props = {"video": video, "label": e.label, "t_s": e.t_s, "start_s": e.start_s, "end_s": e.end_s,
                 "confidence": e.confidence, "severity_cm": e.severity_cm, "iri_m_km": e.iri_m_km,
                 "length_m": e.length_m}
        feats.append(geojson.point(e.lon, e.lat, props))
    return geojson.feature_collection(feats)


def track_collection(pieces: pd.DataFrame, lat: np.ndarray, lon: np.ndarray, video: str) -> dict:
    """The track pieces as a FeatureCollection of LineStrings carrying their condition."""
    feats = []
    for p in pieces.itertuples():
        span = slice(p.i0, p.i1 + 1)
        props = {"video": video, "condition": p.condition, "start_s": p.start_s, "end_s": p.end_s,
                 "length_m": p.length_m, "iri_m_km": p.iri_m_km, "bumps": p.bumps, "potholes": p.potholes}
        feats.append(geojson.line(lon[span], lat[span], props))
    return geojson.feature_collection(feats)


def draw_map(path: Path, title: str, lat: np.ndarray, lon: np.ndarray, track_lat: np.ndarray,
             track_lon: np.ndarray, pieces: pd.DataFrame, events: pd.DataFrame) -> None:
    """map.png: the whole GPS track (thin grey), the scored stretch coloured by condition
    (rough: by IRI), bumps and potholes marked and sized by severity, in metres east and
    north of the track's first fix."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    lat0, lon0 = float(track_lat[0]), float(track_lon[0])
    e, n = to_local(lat, lon, lat0, lon0)
    te, tn = to_local(track_lat, track_lon, lat0, lon0)
    fig, ax = plt.subplots(figsize=(8, 7))
    ax.plot(te, tn, color="0.8", lw=1, zorder=1)
    rough = pieces[pieces.condition == "rough"]
    iri_hi = max(12.0, float(np.nanmax(rough.iri_m_km))) if len(rough) and np.isfinite(rough.iri_m_km).any() else 12
    norm = matplotlib.colors.Normalize(2.0, iri_hi)
    cmap = plt.get_cmap("YlOrRd")
    for c in CONDITIONS:
        part = pieces[pieces.condition == c]
        segs = [np.column_stack([e[p.i0:p.i1 + 1], n[p.i0:p.i1 + 1]]) for p in part.itertuples()]
        if not segs:
            continue
        if c == "rough":
            colours = [cmap(norm(v)) if np.isfinite(v) else CONDITION_COLOURS[c] for v in part.iri_m_km]
        else:
            colours = CONDITION_COLOURS[c]
        ax.add_collection(LineCollection(segs, colors=colours, linewidths=4 if c == "rough" else 3,
                                         linestyles=CONDITION_STYLES.get(c, "solid"), zorder=2))
    marks = {"bump": ("^", layout.CLASS_COLOURS["bump"]), "pothole": ("v", layout.CLASS_COLOURS["pothole"])}
    placed = events[np.isfinite(events.lat) & np.isfinite(events.lon)]
    for label, (marker, colour) in marks.items():
        ev = placed[placed.label == label]
        if not len(ev):
            continue
        ee, en = to_local(ev.lat.to_numpy(float), ev.lon.to_numpy(float), lat0, lon0)
        size = 30 + 12 * np.nan_to_num(ev.severity_cm.to_numpy(float), nan=3.0)
        ax.scatter(ee, en, s=size, marker=marker, c=colour, edgecolors="black", linewidths=0.6, zorder=3)
        if len(placed) <= 30:
            for x, y, s in zip(ee, en, ev.severity_cm, strict=True):
                if np.isfinite(s):
                    ax.annotate(f"{s:.0f} cm", (x, y), textcoords="offset points", xytext=(6, 4), fontsize=8)
    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()
    ax.set_xlabel("east of the first fix (m)")
    ax.set_ylabel("north of the first fix (m)")
    ax.set_title(f"{title}: road condition along the GPS track\n(first fix {lat0:.5f}, {lon0:.5f})")
    sm = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
    fig.colorbar(sm, ax=ax, shrink=0.7, label="rough road: IRI (m/km)")
    ax.legend(handles=_legend(cmap, marks), loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _legend(cmap, marks: dict) -> list:
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color=CONDITION_COLOURS["smooth"], lw=3, label="smooth"),
               Line2D([], [], color=cmap(0.7), lw=4, label="rough (colour: IRI)"),
               Line2D([], [], color=CONDITION_COLOURS[layout.UNKNOWN], lw=3, ls=CONDITION_STYLES[layout.UNKNOWN],
                      label="unknown (flow unusable)"),
               Line2D([], [], color=CONDITION_COLOURS[CODEC_LIMITED], lw=3, ls=CONDITION_STYLES[CODEC_LIMITED],
                      label=f"not measured: video compressed too hard (H.264 QP ≥ {H264_QP_LIMIT:g})"),
               Line2D([], [], color="0.8", lw=1, label="GPS track outside the video")]
    return handles + [Line2D([], [], marker=m, color=c, ls="", markeredgecolor="black", label=f"{k} (size: severity)")
                      for k, (m, c) in marks.items()]
