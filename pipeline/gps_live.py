"""A live NMEA source for `score --live --gps-live SOURCE`: fixes stamped as they arrive.

SOURCE is ``tcp://HOST:PORT`` (a receiver or phone app serving NMEA sentences over TCP) or
a path: a serial device such as /dev/ttyACM0 (set its baud rate first, e.g. with ``stty``), a
named pipe, or a file another program appends to (read from its end on). A reader thread parses each line
(pynmea2; RMC with status A, GGA with a fix; bad checksums skipped; RMC's speed over ground
kept for the event rules) and stamps the fix with
its arrival on time.monotonic(), the clock the video frames are stamped on, so an event's
position is where the receiver was when the event's frame arrived. The receiver's own
clock is not used: it says nothing about the camera's.
"""

from __future__ import annotations

import bisect
import math
import os
import socket
import threading
import time
from pathlib import Path

import numpy as np

from pipeline import geodesy
from pipeline.gps import KNOT_MPS
from pipeline.io import InputError

#: s: a position is held this long past the newest fix (fixes come at 1-10 Hz).
HOLD_S = 2.0
CONNECT_TIMEOUT_S = 5.0


def _message(line: str):
    """The pynmea2 message of an NMEA line (text before the ``$`` ignored), or None."""
    import pynmea2

    start = line.find("$")
    if start < 0:
        return None
    try:
        return pynmea2.parse(line[start:].strip())
    except (pynmea2.ParseError, ValueError, TypeError, AttributeError):  # ChecksumError is a ParseError
        return None


def _fix_of(msg) -> tuple[float, float] | None:
    import pynmea2

    try:
        fix = ((isinstance(msg, pynmea2.types.RMC) and msg.status == "A")
               or (isinstance(msg, pynmea2.types.GGA) and int(msg.gps_qual or 0) > 0)) and msg.lat and msg.lon
        lat, lon = (float(msg.latitude), float(msg.longitude)) if fix else (math.nan, math.nan)
    except (ValueError, TypeError, AttributeError):
        return None
    return (lat, lon) if abs(lat) <= 90 and abs(lon) <= 180 else None  # NaN fails too


def _speed_of(msg) -> float | None:
    import pynmea2

    if not (isinstance(msg, pynmea2.types.RMC) and msg.status == "A"):
        return None
    try:
        v = float(msg.spd_over_grnd) * KNOT_MPS
    except (ValueError, TypeError, AttributeError):
        return None
    return v if math.isfinite(v) and v >= 0 else None


def parse_fix(line: str) -> tuple[float, float] | None:
    """(lat, lon) in deg of an NMEA RMC (status A) or GGA (with a fix) sentence, else None."""
    return _fix_of(_message(line))


def parse_speed(line: str) -> float | None:
    """The receiver's own speed over ground (m/s) of an RMC sentence with status A, else None."""
    return _speed_of(_message(line))


def held_interp(t: np.ndarray, v: np.ndarray, q: np.ndarray, hold_s: float = HOLD_S) -> np.ndarray:
    """``v`` sampled at increasing times ``t`` (s), at times ``q`` (s): linear between samples
    and held ``hold_s`` past the newest; NaN before the first sample, more than ``hold_s``
    after the last one before q (a receiver that lost its fix), or without samples."""
    t, v, q = (np.asarray(a, dtype=float) for a in (t, v, q))
    if not t.size:
        return np.full(q.shape, np.nan)
    before = np.searchsorted(t, q, side="right") - 1
    inside = (before >= 0) & (q - t[np.maximum(before, 0)] <= hold_s)
    return np.where(inside, np.interp(q, t, v), np.nan)


class LiveGps:
    """Fixes from ``spec`` (see the module docstring) as (arrival s, lat, lon), read on a thread
    until ``close``; ``at`` gives positions at arrival times, ``speed_at`` the receiver's own
    speed where its RMC sentences report one."""

    def __init__(self, spec: str):
        self.spec = spec
        self.t: list[float] = []
        self.lat: list[float] = []
        self.lon: list[float] = []
        self.t_speed: list[float] = []
        self.speed: list[float] = []
        self.error = ""
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._lines = self._open(spec)
        threading.Thread(target=self._read, daemon=True).start()

    def _open(self, spec: str):
        if spec.lower().startswith("tcp://"):
            host, _, port = spec[6:].rpartition(":")
            try:
                sock = socket.create_connection((host or "127.0.0.1", int(port)), timeout=CONNECT_TIMEOUT_S)
            except (OSError, ValueError) as exc:
                raise InputError(f"--gps-live {spec}: cannot connect ({exc})") from None
            sock.settimeout(1.0)
            self._close = sock.close
            return _socket_lines(sock, self._stop)
        path = Path(spec)
        if not path.exists():
            raise InputError(f"--gps-live {spec}: no such device, pipe or file (or give tcp://HOST:PORT)")
        if path.is_dir() or not os.access(path, os.R_OK):
            raise InputError(f"--gps-live {spec}: {'a folder' if path.is_dir() else 'not readable'}; give a device, "
                             "pipe or file of NMEA sentences")
        self._close = lambda: None
        return _file_lines(path, self._stop)

    def _read(self) -> None:
        try:
            for line in self._lines:
                msg = _message(line)
                fix = _fix_of(msg)
                speed = _speed_of(msg) if fix is not None else None  # a speed only with a position
                now = time.monotonic()
                with self._lock:
                    if fix is not None:
                        self.t.append(now)
                        self.lat.append(fix[0])
                        self.lon.append(fix[1])
                    if speed is not None:
                        self.t_speed.append(now)
                        self.speed.append(speed)
        except OSError as exc:
            self.error = str(exc)
        finally:
            self._close()

    def close(self) -> None:
        self._stop.set()

    @property
    def fixes(self) -> int:
        return len(self.t)

    @property
    def speeds(self) -> int:
        """Fixes that reported the receiver's speed (RMC sentences)."""
        return len(self.t_speed)

    def at(self, t_mono: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(lat, lon) in deg at monotonic times ``t_mono`` (s): interpolated in local metres
        between fixes, held for HOLD_S past the newest; NaN before the first fix, more than
        HOLD_S after the last one before it (a receiver that lost its fix), or without fixes."""
        with self._lock:
            t, lat, lon = (np.array(v, dtype=float) for v in (self.t, self.lat, self.lon))
        q = np.asarray(t_mono, dtype=float)
        if not t.size:
            return np.full(q.shape, np.nan), np.full(q.shape, np.nan)
        east, north = geodesy.to_local(lat, lon, lat[0], lon[0])
        return geodesy.to_latlon(held_interp(t, east, q), held_interp(t, north, q), lat[0], lon[0])

    def speed_at(self, t_mono: np.ndarray) -> np.ndarray:
        """The receiver's own speed (m/s) at monotonic times ``t_mono`` (s), as ``at`` holds
        positions; NaN where it reports none."""
        q = np.asarray(t_mono, dtype=float)
        with self._lock:  # from the last speed at or before the earliest time asked on: the rest can't matter
            first = max(0, bisect.bisect_right(self.t_speed, float(q.min())) - 1) if q.size else 0
            t, v = np.array(self.t_speed[first:], dtype=float), np.array(self.speed[first:], dtype=float)
        return held_interp(t, v, q)


def _socket_lines(sock: socket.socket, stop: threading.Event):
    buf = b""
    while not stop.is_set():
        try:
            chunk = sock.recv(4096)
        except TimeoutError:
            continue
        if not chunk:
            return
        buf += chunk
        *lines, buf = buf.split(b"\n")
        for line in lines:
            yield line.decode("ascii", errors="replace")


def _file_lines(path: Path, stop: threading.Event):
    with open(path, encoding="ascii", errors="replace") as f:  # a named pipe blocks here until a writer opens it
        if path.is_file():
            f.seek(0, 2)  # a log being appended to: its old lines arrived before this run
        while not stop.is_set():
            line = f.readline()
            if line:
                yield line
            else:
                time.sleep(0.05)  # a growing file or a quiet device: wait for more
