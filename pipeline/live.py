"""Live scoring: frames in as they arrive, each defect printed as one JSON line once decided.

The video's motion is measured pair by pair as frames arrive (``features.road_tracker.
MotionStream``, the estimator the model's card names), on a constant clock of the source's
frame rate: a dropped frame leaves its tick empty and is bridged as in a file
(``features.timing``). Every ``decide_every_s`` of stream the last ``window_s`` are turned
into steps and run through the network, and the events are decoded exactly as a file's
are (``pipeline.scoring.decode``), save that the rules' sd_gate compares the pitch sd with
the window's own noise floor (its median), not the whole video's. A bump or pothole is
decided once ``lag_s`` of stream has followed its front-axle crossing (the network has seen
both axles by then), rough road once its run has ended or, while it goes on, in pieces of a
few seconds; each is printed once.
The network is non-causal, so near "now" it sees less of the future than in a file: the
live events are those of a file scored with a ``lag_s`` horizon, and ``bench/bench_live.py``
measures what that costs.

When the source ends or stalls, or on SIGINT / SIGTERM, the events still pending are decided
with the stream that was seen, and the score's files over the whole run are written as one
set: acceleration, steps, events.csv (the events as they were printed), report.png,
calibration.json, events.jsonl and live.json (frames read, dropped, latency, why it ended).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from features.codec import Quantizers
from features.live_source import LiveFrame
from features.motion import MOTION_COLUMNS
from features.road_tracker import MotionStream, finish_motion
from features.steps import MIN_USABLE, STEP_HZ, camera_steps
from features.timing import MAX_BRIDGE, FrameClock
from models.events import EventRules, known_speed
from pipeline import layout
from pipeline.scoring import MIN_SCORE_S, rules_speed, steps_rel_sd

#: s: a frame time this far from the last one is a jump of the stream's clock, not a gap.
MAX_JUMP_S = 10.0
#: Positions (lat, lon in deg, NaN where unknown) at stream times (s).
Positions = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class LiveConfig:
    """How live decisions are made (s of stream time).

    lag_s: a bump or pothole is decided this long after its front-axle crossing.
    decide_every_s: how often the recent stream is re-read.
    window_s: how much recent stream each decision reads at least (more than twice the
      network's reach; it grows with lag_s so that every event stays decidable).
    edge_s: events this close to a window's start are left out (the filters' and the network's
      edge); earlier windows decided them.
    """

    lag_s: float = field(default=0.6, metadata={"range": (0.2, 10.0)})
    decide_every_s: float = field(default=0.5, metadata={"range": (0.05, 5.0)})
    window_s: float = field(default=10.0, metadata={"range": (6.0, 120.0)})
    edge_s: float = field(default=4.0, metadata={"range": (0.0, 30.0)})

    @property
    def span_s(self) -> float:
        """The stream each decision reads (s): window_s, or more when lag_s needs it."""
        return max(self.window_s, self.edge_s + self.lag_s + 2 * self.decide_every_s + MIN_PIECE_S)

    @property
    def piece_s(self) -> float:
        """The longest rough piece one decision can close (s); a longer rough run is printed in
        pieces of about this length as it goes on."""
        return self.span_s - self.edge_s - self.lag_s - 2 * self.decide_every_s


#: s: the shortest rough piece printed while its run goes on.
MIN_PIECE_S = 3.0


class Growing:
    """A float table that grows by rows (amortised doubling): per-frame and per-pair values of
    a run of any length in compact arrays, not Python objects."""

    def __init__(self, width: int, dtype=float):
        self._data = np.empty((1024, width), dtype=dtype)
        self.n = 0

    def append(self, row) -> None:
        if self.n == len(self._data):
            self._data = np.concatenate([self._data, np.empty_like(self._data)])
        self._data[self.n] = row
        self.n += 1

    @property
    def rows(self) -> np.ndarray:
        return self._data[:self.n]


class LiveDetector:
    """Frames in (``push``), decided events out; ``finish`` decides what is pending.

    ``predict(steps) -> StepPrediction`` runs the network; ``decode(t, pred, usable, speed,
    rel_sd) -> (events, labels)`` turns its output into events (rel_sd: the window's
    models.events.relative_sd, for the rules' sd_gate); ``accelerate(motion) -> acc`` is the
    score's acceleration with its usable mask; ``rough`` is the column of p_rough in the
    network's class probabilities. ``rule_speed(t) -> m/s`` (a GPS receiver's own speed at
    stream times t, NaN where it has none) replaces the camera's speed in the event rules, as
    in a file's score; the network still reads the camera's."""

    def __init__(self, stream: MotionStream, fps: float, motion_cfg, predict: Callable, decode: Callable,
                 accelerate: Callable, rules: EventRules, cfg: LiveConfig = LiveConfig(),
                 positions: Positions | None = None, rough: int = 1, rule_speed: Callable | None = None):
        self.stream, self.fps, self.motion_cfg = stream, fps, motion_cfg
        self.predict, self.decode, self.accelerate = predict, decode, accelerate
        self.rules, self.cfg, self.positions, self.rough = rules, cfg, positions, rough
        self.rule_speed = rule_speed
        self._rows = Growing(len(MOTION_COLUMNS))  # per pair (MotionStream rows)
        self._frames = Growing(3)  # per frame used: its tick, its arrival (time.monotonic() s), its QP
        self.duplicates = 0
        self.clock_jumps = 0
        self._shift = 0  # ticks added to the stream's own times after its clock jumped
        self.decided: list[dict] = []
        self._next_decision = cfg.decide_every_s
        self._rough_until = -math.inf
        self._rough_closed = True  # the last rough piece printed ended its run

    @property
    def slots(self) -> np.ndarray:
        """The tick of every frame used."""
        return self._frames.rows[:, 0].astype(np.int64)

    @property
    def frames_used(self) -> int:
        return self._frames.n

    @property
    def now_s(self) -> float:
        """Stream time (s) of the newest frame."""
        return self._frames.rows[-1, 0] / self.fps if self._frames.n else 0.0

    def push(self, frame: LiveFrame) -> list[dict]:
        """Measure the pair ``frame`` closes; the events decided now (maybe none)."""
        slot = int(round(frame.t_s * self.fps)) + self._shift
        last = int(self._frames.rows[-1, 0]) if self._frames.n else None
        if last is not None and (slot - last > MAX_JUMP_S * self.fps or slot < last - MAX_BRIDGE):
            # The stream's clock jumped (a restart, a wrapped timestamp): the time between is a
            # gap longer than any bridge, so its steps are unknown, and the clock goes on from here.
            shift = last + MAX_BRIDGE + 1 - slot
            self._shift, slot = self._shift + shift, slot + shift
            self.clock_jumps += 1
        if last is not None and slot <= last:
            self.duplicates += 1  # a second frame on one tick of the clock
            return []
        before_gap = []
        if last is not None and (slot - last) / self.fps > self.cfg.span_s - self.cfg.edge_s - self.cfg.lag_s:
            # A gap the next window cannot see across: what came before it is decided now, as at a stop.
            before_gap = self.finish()
        row = self.stream.push(frame.image)
        self._frames.append((slot, frame.arrival_s, frame.qp))
        if row is not None:
            self._rows.append(row)
        if self.now_s < max(self._next_decision, MIN_SCORE_S):  # too little context for the network before
            return before_gap
        self._next_decision = self.now_s + self.cfg.decide_every_s
        return before_gap + self._decide(final=False)

    def finish(self) -> list[dict]:
        """The events still pending, decided with the stream seen so far."""
        return self._decide(final=True) if self.now_s >= MIN_SCORE_S else []

    def arrival_at(self, t_s: np.ndarray) -> np.ndarray:
        """When (time.monotonic() s) the frames at stream times ``t_s`` (s) arrived."""
        frames = self._frames.rows
        return np.interp(t_s, frames[:, 0] / self.fps, frames[:, 1])

    def _motion(self, first: int) -> pd.DataFrame:
        """The motion from frame ``first`` on, on the clock (to_clock), smoothed."""
        slots = self.slots[first:]
        return finish_motion(pd.DataFrame(self._rows.rows[first:], columns=MOTION_COLUMNS), self.fps,
                             self.motion_cfg, FrameClock(1.0 / self.fps, slots, np.ones(len(slots), bool)))

    def _decide(self, final: bool) -> list[dict]:
        ticks = self._frames.rows[:, 0]
        first = int(np.searchsorted(ticks, ticks[-1] - self.cfg.span_s * self.fps))
        first = max(0, min(first, self._frames.n - 5))  # at least 4 pairs
        motion = self._motion(first)
        if len(motion) < 4:  # a very low frame rate: nothing to differentiate yet
            return []
        t_off = math.floor(ticks[first] / self.fps * STEP_HZ) / STEP_HZ  # steps stay on the file's grid
        motion["t"] = motion.t - t_off
        acc = self.accelerate(motion)
        steps = camera_steps(acc, motion, float(motion.t.iloc[-1]) + 0.5 / self.fps, self.fps)
        steps["t"] = steps.t + t_off  # stream time again
        t = steps.t.to_numpy()
        usable = steps.usable.to_numpy() >= MIN_USABLE
        pred = self.predict(steps)
        speed = rules_speed(steps.speed.to_numpy(), None if self.rule_speed is None else self.rule_speed(t))
        events, _ = self.decode(t, pred, usable, speed, steps_rel_sd(steps))
        horizon = math.inf if final else self.now_s - self.cfg.lag_s
        earliest = t_off + self.cfg.edge_s if t_off > 0 else -math.inf
        rough = self._new_rough(events, earliest, horizon, t, pred, usable, speed, final)
        new = [*self._new_defects(events, earliest, horizon), *rough]
        return [self._record(e, final) for e in sorted(new, key=lambda e: e["start_s"])]

    def _new_defects(self, events: pd.DataFrame, earliest: float, horizon: float) -> list[dict]:
        done = np.array([e["t_s"] for e in self.decided if e["label"] != "rough"])
        out = []
        for e in events[events.label != "rough"].to_dict("records"):
            if not earliest <= e["t_s"] <= horizon:
                continue
            if done.size and np.min(np.abs(done - e["t_s"])) < self.rules.min_gap_s:
                continue  # printed already, maybe at a slightly different time
            out.append(e)
        return out

    def _new_rough(self, events: pd.DataFrame, earliest: float, horizon: float, t: np.ndarray, pred,
                   usable: np.ndarray, speed: np.ndarray, final: bool) -> list[dict]:
        """Rough road not yet printed: the part of each rough run (the decoded pieces, joined)
        after the last printed piece and the window's ``earliest`` time (s), once the run has
        ended before the lag's ``horizon`` (s) or, while it goes on, once piece_s of it lies
        before the horizon. The rest of a run printed piece by piece is printed however short;
        a run that was closed and then turns out longer is a new run."""
        out = []
        pieces = events[events.label == "rough"]
        for a, b in _joined(pieces.start_s.to_numpy(float), pieces.end_s.to_numpy(float)):
            start = max(a, self._rough_until, earliest)
            ended = b <= horizon or final  # the lag has passed its end: it is over
            end = b if ended else horizon
            rest = start > a and not self._rough_closed  # the rest of a run printed in part
            shortest = self.cfg.piece_s if not ended else 1e-9 if rest else self.rules.rough_min_s / 2
            if end - start < shortest:
                continue
            out.append(self._rough_piece(start, end, t, pred, usable, speed))
            self._rough_until, self._rough_closed = end, ended
        return out

    def _rough_piece(self, start: float, end: float, t: np.ndarray, pred, usable: np.ndarray,
                     speed: np.ndarray) -> dict:
        """A rough piece's row as models.events.rough_stretches gives it: the mean p_rough and IRI
        over its usable steps, its length from the speed (NaN if unknown anywhere in it)."""
        dt = 1.0 / STEP_HZ
        sel = (t >= start - 1e-9) & (t < end - 1e-9)  # each step in one piece: pieces meet anywhere
        u = sel & usable
        v = known_speed(speed[sel], self.rules)
        return {"t_s": math.nan, "start_s": start, "end_s": end, "label": "rough",
                "confidence": _mean(pred.probs[u, self.rough]), "severity_cm": math.nan,
                "iri_m_km": _mean(pred.iri_m_km[u]),
                "length_m": float(np.sum(v) * dt) if v.size and np.isfinite(v).all() else math.nan}

    def _record(self, e: dict, final: bool) -> dict:
        """The event as printed: its columns, where it was (with a position source), when it
        was decided (stream s), its latency (s, from the arrival of the crossing, or of a rough
        piece's end, to now) and whether it was decided at the stop (``final``)."""
        when = e["start_s"] if e["label"] == "rough" else e["t_s"]
        lat_col, lon_col = layout.EVENT_POSITION_COLUMNS
        e[lat_col] = e[lon_col] = math.nan
        if self.positions is not None:
            lat, lon = self.positions(np.array([when]))
            e[lat_col], e[lon_col] = float(lat[0]), float(lon[0])
        arrived = float(self.arrival_at(np.array([e["end_s"] if e["label"] == "rough" else e["t_s"]]))[0])
        record = {c: e.get(c, math.nan) for c in layout.EVENT_COLUMNS}
        record.update(decided_at_s=self.now_s, latency_s=time.monotonic() - arrived, at_stop=final)
        self.decided.append(record)
        return record

    def quantizers(self, codec: str) -> Quantizers:
        """The quantizer of every frame used, at its time on the clock (features.codec), on
        the scale ``codec`` names (the source's)."""
        rows = self._frames.rows
        return Quantizers(codec, rows[:, 2].copy(), self.fps, rows[:, 0] / self.fps)

    def run_motion(self) -> pd.DataFrame:
        """The motion of the whole run on its clock (as a file of it would give)."""
        return self._motion(0)

    def events_table(self) -> pd.DataFrame:
        """The decided events as a score's events.csv table (EVENT_COLUMNS), by start."""
        table = pd.DataFrame(self.decided, columns=[*layout.EVENT_COLUMNS, "decided_at_s", "latency_s", "at_stop"])
        table = table.sort_values("start_s", kind="stable").reset_index(drop=True)
        return table[list(layout.EVENT_COLUMNS)].astype({c: float for c in layout.EVENT_COLUMNS if c != "label"})


def _joined(starts: np.ndarray, ends: np.ndarray, gap_s: float = 1.5 / STEP_HZ) -> list[tuple[float, float]]:
    """Spans that touch (within ``gap_s``) joined: the rough pieces of one run become the run."""
    out: list[list[float]] = []
    for a, b in sorted(zip(starts, ends, strict=True)):
        if out and a - out[-1][1] <= gap_s:
            out[-1][1] = max(out[-1][1], b)
        else:
            out.append([a, b])
    return [(a, b) for a, b in out]


def _mean(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(x.mean()) if x.size else math.nan


def json_line(record: dict) -> str:
    """One event as printed: NaN as null, times (s) to 1 ms, positions to 7 decimals (1 cm),
    the rest to 4 decimals."""
    def clean(key, v):
        if isinstance(v, float):
            if not math.isfinite(v):
                return None
            return round(v, 7 if key in layout.EVENT_POSITION_COLUMNS else 3 if key.endswith("_s") else 4)
        return v
    return json.dumps({k: clean(k, v) for k, v in record.items()}, separators=(", ", ": "))


def latency_summary(records: list[dict]) -> dict:
    """Median, 90th percentile and maximum latency (s) of the events decided while the stream
    ran (those decided at the stop wait for no more stream and are left out)."""
    lat = np.array([r["latency_s"] for r in records if not r["at_stop"]], float)
    if not lat.size:
        return {"n": 0, "median_s": None, "p90_s": None, "max_s": None}
    return {"n": int(lat.size), "median_s": float(np.median(lat)), "p90_s": float(np.percentile(lat, 90)),
            "max_s": float(lat.max())}

