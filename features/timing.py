"""True frame times: a video's frames placed on a constant clock.

Phone and dashcam videos often have a variable frame rate or drop frames, so frame i is not
at i / fps. The container's presentation times say where each frame is. ``frame_clock``
puts every frame on the nearest tick of a constant clock (the median frame interval): a
tick with no frame is a dropped frame, a second frame on one tick a duplicate (left out).
``to_clock`` turns the motion of consecutive decoded frames into one row per tick pair: a
pair spanning up to MAX_BRIDGE ticks has its increments shared evenly between them; across
a longer gap the rows are NaN, so the steps there are ``unknown``, not guessed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from features.motion import MOTION_COLUMNS
from features.video import VideoError

#: Ticks a decoded pair may span and still be shared out (2 = one dropped frame between).
MAX_BRIDGE = 3
#: Per-pair increments (rad, m, px): shared out over the ticks a pair spans.
INCREMENT_COLUMNS = ("d_paper", "pitch", "yaw", "roll", "heave", "forward", "lateral", "pitch_fit", "heave_fit")
#: Their standard errors: a g-tick pair's error shared as g rows, each sd / sqrt(g), so the
#: rows together carry the pair's information once, not g times.
SD_COLUMNS = ("pitch_sd", "heave_sd")


@dataclass(frozen=True)
class FrameClock:
    """``period_s`` (s) of the clock; per decoded frame its tick (``slots``, from 0) and
    whether it is used (``keep``: False for a second frame on one tick)."""

    period_s: float
    slots: np.ndarray
    keep: np.ndarray

    @property
    def fps(self) -> float:
        return 1.0 / self.period_s

    @property
    def n_ticks(self) -> int:
        return int(self.slots[-1]) + 1 if len(self.slots) else 0

    @property
    def duplicates(self) -> int:
        return int((~self.keep).sum())

    @property
    def dropped(self) -> int:
        return self.n_ticks - int(self.keep.sum())

    @property
    def regular(self) -> bool:
        return self.dropped == 0 and self.duplicates == 0


def frame_clock(times_s: np.ndarray, fps: float | None = None) -> FrameClock:
    """The clock of frames presented at ``times_s`` (s, any order). Each interval counts the
    ticks it spans, rounded (so timestamps quantised to 1 ms, as Matroska's are, never
    drift); the tick is 1 / ``fps`` if given, else the median interval, refined to the mean
    interval along the ticks found."""
    t = np.sort(np.asarray(times_s, dtype=float))
    if len(t) < 2:
        return FrameClock(1.0 / fps if fps else 1.0, np.zeros(len(t), dtype=np.int64), np.ones(len(t), bool))
    dt = np.diff(t)
    period = 1.0 / fps if fps else float(np.median(dt[dt > 0])) if (dt > 0).any() else 1.0
    steps = np.rint(dt / period).astype(np.int64)  # 0: a second frame on one tick; 2+: frames dropped
    slots = np.concatenate([[0], np.cumsum(steps)])
    if not fps and slots[-1] > 0:
        period = float((t[-1] - t[0]) / slots[-1])
    keep = np.concatenate([[True], steps > 0])
    return FrameClock(period, slots, keep)


def to_clock(motion: pd.DataFrame, clock: FrameClock) -> pd.DataFrame:
    """One row per tick pair from ``motion``'s rows of consecutive kept frames (their ticks
    ``clock.slots[clock.keep]``, or the first ones of a truncated video): t = (tick + 0.5) *
    period; a pair spanning g <= MAX_BRIDGE ticks gives g rows of 1/g of its increments (and
    1/sqrt(g) of their sd; its quality columns repeated); a longer gap gives NaN rows."""
    ticks = clock.slots[clock.keep]
    if len(motion) > len(ticks) - 1:
        raise VideoError(f"{len(motion) + 1} frames decode but the container times only {len(ticks)}; "
                         "give --fps to take the frames as evenly spaced")
    ticks = ticks[:len(motion) + 1]  # a truncated video decodes fewer frames than it lists
    span = np.diff(ticks)
    rows = np.repeat(np.arange(len(motion)), span)
    out = motion.iloc[rows].reset_index(drop=True)
    g = np.repeat(span, span).astype(float)
    for c in INCREMENT_COLUMNS:
        out[c] = out[c].to_numpy(float) / g
    for c in SD_COLUMNS:
        out[c] = out[c].to_numpy(float) / np.sqrt(g)
    lost = g > MAX_BRIDGE
    out.loc[lost, [c for c in MOTION_COLUMNS if c not in ("t", "n_used")]] = np.nan
    out.loc[lost, "n_used"] = 0
    out["t"] = (ticks[0] + np.arange(len(out)) + 0.5) * clock.period_s
    return out[MOTION_COLUMNS]
