"""`pipeline score --live`: a file read in real time, a stream on the loopback address, a
source that stalls or ends early, dropped frames, SIGINT, and the bad inputs."""

import http.server
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import av
import numpy as np
import pandas as pd
import pytest
from conftest import PRESETS

from features.live_source import LiveFrame, open_source, source_kind
from pipeline import layout
from pipeline.cli import main
from pipeline.live import LiveConfig
from pipeline.live_score import LIVE_OUTPUTS, score_live

BUMPY = """
[drive]
duration_s = 12.0
speed_mps = [9.0, 11.0]
vehicles = ["sedan"]
[road]
rough_fraction = 0.0
defect_mix = { bump = 1.0, hump = 0.0, pothole = 0.0 }
[sim]
defect_gap_s = [3.0, 3.5]
""" + PRESETS


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    """One 12 s 320x240 drive over bumps, its offline score by the bundled model, and the
    same video as H.264 in MPEG-TS (what a network stream carries)."""
    root = tmp_path_factory.mktemp("live")
    (root / "bumpy.toml").write_text(BUMPY)
    data = root / "data"
    assert main(["-q", "generate", "--out", str(data), "--drives", "1", "--seed", "5", "--config",
                 str(root / "bumpy.toml"), "--workers", "1"]) == 0
    video = layout.drive_dir(data, "drive_00000") / "video.mp4"
    assert main(["-q", "score", str(video), "--out", str(root / "offline")]) == 0
    ts = root / "drive.ts"
    transcode(video, ts)
    tilt = float(pd.read_parquet(layout.DRIVES.at(data)).cam_tilt_deg.iloc[0])
    return {"video": video, "offline": pd.read_csv(root / "offline" / "events.csv"), "ts": ts, "tilt": tilt,
            "truth": pd.read_parquet(layout.drive_dir(data, "drive_00000") / "events.parquet"), "root": root}


def transcode(src: Path, dst: Path, seconds: float | None = None, **options: str) -> None:
    with av.open(str(src)) as inp, av.open(str(dst), "w", format="mpegts") as out:
        s_in = inp.streams.video[0]
        s_out = out.add_stream("libx264", rate=s_in.average_rate)
        s_out.width, s_out.height, s_out.pix_fmt = s_in.width, s_in.height, "yuv420p"
        s_out.options = {"preset": "ultrafast", "tune": "zerolatency", **options}
        for i, frame in enumerate(inp.decode(s_in)):
            if seconds is not None and i >= seconds * float(s_in.average_rate):
                break
            frame = frame.reformat(format="yuv420p")
            frame.pts, frame.time_base = i, 1 / s_in.average_rate
            out.mux(s_out.encode(frame))
        out.mux(s_out.encode())


def defects(events: pd.DataFrame) -> pd.DataFrame:
    return events[events.label.isin(layout.DEFECTS)]


def matched(a: pd.DataFrame, b: pd.DataFrame, tol: float = 0.15) -> bool:
    """Every event of ``a`` has one of ``b`` with its label within ``tol`` s (3 steps of 0.05 s;
    step times are sums of floats, so exactly 3 steps apart may read 0.15 + 4e-16)."""
    return all(((b.label == e.label) & ((b.t_s - e.t_s).abs() <= tol + 1e-9)).any() for e in a.itertuples())


def test_a_file_scored_live_finds_the_bumps_the_offline_score_finds(drive, tmp_path):
    lines = []
    rec = score_live(str(drive["video"]), None, tmp_path / "live", emit=lines.append)
    live = pd.read_csv(tmp_path / "live" / "events.csv")
    offline, truth = defects(drive["offline"]), drive["truth"]
    assert len(offline) >= 2, offline  # the bundled model finds these bumps in the file
    # The same events, at the same front-axle times: the lag still shows the network both axles.
    assert matched(offline[offline.confidence >= 0.6], defects(live))
    assert matched(defects(live)[lambda d: d.confidence >= 0.6], offline)
    for b in truth[truth.t_front < 10.5].itertuples():
        assert ((live.label == "bump") & ((live.t_s - b.t_front).abs() <= 0.3)).sum() == 1, (b.t_front, live)
    # One JSON line per event, in events.jsonl too; live.json says how the run went.
    printed = [json.loads(line) for line in lines]
    assert len(printed) == len(live) and [p["label"] for p in printed] == list(live.label)
    assert (tmp_path / "live" / "events.jsonl").read_text().splitlines() == lines
    assert all(p["decided_at_s"] >= p["t_s"] + LiveConfig().lag_s - 1e-6 for p in printed
               if p["t_s"] is not None and not p["at_stop"])
    assert rec["ended"] == "the source ended" and rec["frames_used"] == 360 and rec["dropped_frames"] == 0
    assert rec["codec_warning"] is None and rec["codec_limited_share"] == 0  # the simulator's lossless H.264
    assert json.loads((tmp_path / "live" / "calibration.json").read_text())["codec"]["qp_median"] == 0
    acc = pd.read_parquet(tmp_path / "live" / "acceleration.parquet")
    assert len(acc) == 359 and acc.usable.mean() > 0.95
    assert sorted(os.listdir(tmp_path / "live")) == sorted([*LIVE_OUTPUTS, ".roadvib-set.json"])


def test_a_realtime_file_prints_events_as_it_plays_and_stops_cleanly_on_sigint(drive, tmp_path):
    out = tmp_path / "rt"
    # With the tilt and roll given, nothing waits for the first seconds' self-calibration.
    argv = ["score", "--live", str(drive["video"]), "--realtime", "--tilt", f"{drive['tilt']:.3f}", "--roll", "0",
            "--out", str(out)]
    proc = subprocess.Popen([sys.executable, "-m", "pipeline", *argv], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env={**os.environ, "MUJOCO_GL": "egl"})
    first = proc.stdout.readline()  # the first bump is crossed ~4 s in; its line comes while the file plays
    running = proc.poll() is None
    proc.send_signal(signal.SIGINT)
    rest, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert running, (first, err)
    event = json.loads(first)
    assert event["label"] in layout.DEFECTS and not event["at_stop"] and event["decided_at_s"] < 6.0, first
    rec = json.loads((out / "live.json").read_text())
    assert rec["ended"] == "stopped on request" and rec["duration_s"] < 11.0, rec
    assert rec["realtime"] and rec["latency"]["n"] >= 1
    assert (out / "report.png").stat().st_size > 10_000
    # One row per tick pair of the clock: a frame dropped on a busy machine leaves its tick missing.
    ticks = round(rec["duration_s"] * rec["fps"])
    assert len(pd.read_parquet(out / "acceleration.parquet")) == ticks - 1
    assert rec["frames_used"] + rec["missing_ticks"] == ticks and rec["missing_ticks"] <= rec["dropped_frames"]


class _Server(http.server.ThreadingHTTPServer):
    daemon_threads = True


def serve(data: bytes, stall_after: int | None = None, seconds: float = 4.0) -> tuple[_Server, str]:
    """An HTTP server on 127.0.0.1 sending ``data`` as a live stream would: in chunks, over
    ``seconds``; with ``stall_after``, it sends that many bytes and then nothing, holding the
    connection."""
    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self):
            self.send_response(200)
            self.send_header("Content-Type", "video/mp2t")
            self.end_headers()
            end = len(data) if stall_after is None else stall_after
            chunk = 16384
            for i in range(0, end, chunk):
                self.wfile.write(data[i:min(i + chunk, end)])
                self.wfile.flush()
                time.sleep(seconds * chunk / len(data))
            if stall_after is not None:
                time.sleep(30)

        def log_message(self, *args):
            pass

    server = _Server(("127.0.0.1", 0), Handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server, f"http://127.0.0.1:{server.server_address[1]}/drive.ts"


def test_a_stream_on_the_loopback_address_is_scored_like_the_file(drive, tmp_path):
    server, url = serve(drive["ts"].read_bytes(), seconds=12.0)  # at the video's own pace
    try:
        assert source_kind(url) == "stream"
        rec = score_live(url, None, tmp_path / "stream", emit=lambda line: None)
    finally:
        server.shutdown()
    live = pd.read_csv(tmp_path / "stream" / "events.csv")
    offline = defects(drive["offline"])
    # Every frame sent is decoded, and used unless the machine fell behind (then it is counted).
    assert rec["kind"] == "stream" and rec["ended"].startswith("the stream closed") and rec["frames_read"] == 360
    assert rec["frames_used"] + rec["dropped_frames"] == 360 and rec["dropped_frames"] <= 18
    assert matched(offline[offline.confidence >= 0.6], defects(live), tol=0.2)  # H.264 re-encoded: near, not equal


def test_a_stream_that_stalls_mid_window_ends_with_what_was_seen(drive, tmp_path):
    data = drive["ts"].read_bytes()
    server, url = serve(data, stall_after=len(data) // 2)
    try:
        t0 = time.monotonic()
        rec = score_live(url, None, tmp_path / "stall", emit=lambda line: None, stall_s=1.5)
        took = time.monotonic() - t0
    finally:
        server.shutdown()
    assert rec["ended"].startswith("stalled"), rec["ended"]
    assert 2.0 < rec["duration_s"] < 8.0 and took < 30
    acc = pd.read_parquet(tmp_path / "stall" / "acceleration.parquet")
    assert len(acc) == rec["frames_used"] - 1
    assert (tmp_path / "stall" / "report.png").is_file()


def test_a_stream_coded_coarsely_in_part_is_marked_where_the_file_is(drive, tmp_path, capsys):
    """The drive's 4-8 s coded at QP 48 (x264 zones), the rest at CRF 20: live scoring reads
    the decoder's quantizers as it goes, marks those steps codec_limited as the file's score
    does, records them and warns (features.codec)."""
    from features.codec import H264_QP_LIMIT

    coarse = tmp_path / "coarse.ts"
    transcode(drive["video"], coarse, crf="20", **{"x264-params": "zones=120,239,q=48"})
    assert main(["-q", "score", "--live", str(coarse), "--out", str(tmp_path / "live")]) == 0
    assert f"warning: {coarse}: H.264 quantizer QP {H264_QP_LIMIT:g} or more" in capsys.readouterr().err
    codec = json.loads((tmp_path / "live" / "calibration.json").read_text())["codec"]
    assert codec["codec"] == "h264" and codec["frames"] == 360 and 0.25 <= codec["over_limit_share"] <= 0.4
    assert main(["-q", "score", str(coarse), "--out", str(tmp_path / "file")]) == 0
    live, file = layout.SCORE_STEPS.read(tmp_path / "live"), layout.SCORE_STEPS.read(tmp_path / "file")
    t = live.t.to_numpy()
    assert live.codec_limited[(t > 4.1) & (t < 7.9)].all() and not live.codec_limited[(t < 3.9) | (t > 8.1)].any()
    n = min(len(live), len(file))
    np.testing.assert_array_equal(live.codec_limited[:n], file.codec_limited[:n])


def test_a_source_that_ends_before_a_decision_still_writes_its_outputs(drive, tmp_path):
    short = tmp_path / "short.ts"
    transcode(drive["video"], short, seconds=1.0)
    rec = score_live(str(short), None, tmp_path / "short", emit=lambda line: None)
    assert rec["frames_used"] == 30 and rec["events"] == 0
    assert len(pd.read_parquet(tmp_path / "short" / "acceleration.parquet")) == 29
    assert pd.read_csv(tmp_path / "short" / "events.csv").empty


def test_a_slow_consumer_of_a_realtime_file_drops_frames_and_counts_them(drive):
    source = open_source(str(drive["video"]), realtime=True, depth=2)
    got = []
    for f in source.frames((source.width, source.height)):
        got.append(f)
        time.sleep(3 / source.fps)  # three frame periods per frame: a machine too slow to keep up
        if f.t_s > 2.0:
            source.stop()
    assert source.dropped > 0.4 * source.frames_read
    ticks = np.rint(np.array([f.t_s for f in got]) * source.fps)
    assert (np.diff(ticks) >= 2).mean() > 0.5  # the frames kept are the ticks they were shown at


def test_a_hold_queues_frames_and_after_it_the_backlog_drains_or_frames_drop(drive):
    from features.live_source import DRAIN_EVERY

    source = open_source(str(drive["video"]), realtime=True, depth=4)
    source.hold(3.0)
    frames = source.frames((source.width, source.height))
    got = [next(frames)]
    time.sleep(1.5)  # busy with a calibration: 45 frames arrive meanwhile, none is lost
    assert source.dropped == 0 and source._queue.qsize() >= 30
    source.release()
    backlog = source._queue.qsize()
    for f in frames:  # a consumer as fast as the source: it never catches up by itself
        got.append(f)
        time.sleep(1 / source.fps)
        if f.t_s > 1.5 + (DRAIN_EVERY + 1) * backlog / source.fps:
            break
    assert source.dropped > 0 and source._queue.qsize() <= source.depth + 1  # the backlog is gone
    source.stop()


def measuring_detector(video):
    """A source and a detector that measures its frames with the real estimator but decides
    nothing in the first 5 s (no network is needed)."""
    from features.extract import get_method
    from features.motion import Intrinsics, MotionConfig, Mount
    from features.road_tracker import MotionStream
    from pipeline.live import LiveDetector

    source = open_source(str(video))
    k = Intrinsics.from_fov(source.width, source.height, 60.0)
    stream = MotionStream(source.fps, k, Mount(), MotionConfig(), get_method("dis").make()[0])
    return source, LiveDetector(stream, source.fps, MotionConfig(), None, None, None, None,
                                LiveConfig(decide_every_s=5.0))


def test_dropped_frames_leave_their_ticks_missing_and_are_bridged(drive):
    source, det = measuring_detector(drive["video"])
    for i, f in enumerate(source.frames((source.width, source.height))):
        if i >= 90:  # 3 s: no decision is due yet
            break
        if i % 3 != 1:  # every third frame lost on the way
            assert det.push(f) == []
    source.stop()
    motion = det.run_motion()
    assert len(motion) == det.slots[-1]  # one row per tick pair: the lost frames' ticks are shared out
    assert np.isfinite(motion.pitch.to_numpy()).mean() > 0.9


def test_a_jump_of_the_streams_clock_is_a_short_unknown_gap_not_hours_of_ticks(drive):
    import dataclasses

    from features.timing import MAX_BRIDGE

    source, det = measuring_detector(drive["video"])
    for i, f in enumerate(source.frames((source.width, source.height))):
        if i >= 60:
            break
        det.push(f if i < 30 else dataclasses.replace(f, t_s=f.t_s + 3600.0))  # an hour's jump after 1 s
    source.stop()
    assert det.clock_jumps == 1 and det.slots[-1] == 59 + MAX_BRIDGE
    motion = det.run_motion()
    assert len(motion) == 59 + MAX_BRIDGE and motion.pitch_fit.isna().sum() == MAX_BRIDGE + 1  # the gap: unknown


@pytest.mark.parametrize("argv, message", [
    (["--live", "no/such/video.mp4"], "no such video file, camera index, device or stream URL"),
    (["--live", "rtsp://127.0.0.1:9/none"], "cannot open the stream"),
    (["--live", "7"], "7: cannot open the camera"),
    (["--live", "VIDEO", "--realtime", "--gps-live", "/"], "--gps-live /: a folder"),
    (["--realtime", "VIDEO"], "--realtime: only with --live"),
    (["--live", "VIDEO", "VIDEO"], "give the source after --live and no video arguments"),
    (["--live", "VIDEO", "--lag", "0"], "--lag"),
])
def test_bad_live_input_is_one_line_and_exit_2(drive, tmp_path, capsys, argv, message):
    argv = [str(drive["video"]) if a == "VIDEO" else a for a in argv]
    assert main(["score", *argv, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and message in err[0], err
    assert not (tmp_path / "o").exists()


def test_live_frames_carry_their_stream_times(drive):
    source = open_source(str(drive["video"]))
    frames = []
    for f in source.frames((160, 120)):
        frames.append(f)
        if len(frames) == 10:
            source.stop()
    assert all(isinstance(f, LiveFrame) and f.image.shape == (120, 160) for f in frames)
    np.testing.assert_allclose([f.t_s for f in frames], np.arange(10) / source.fps, atol=1e-3)


def nmea_rmc(lat: float, lon: float) -> str:
    """An RMC sentence (status A) for a position north and east of the equator and Greenwich."""
    import pynmea2

    def dm(v, width):
        d = int(v)
        return f"{d:0{width}d}{(v - d) * 60:07.4f}"
    fields = ("120000.00", "A", dm(lat, 2), "N", dm(lon, 3), "E", "19.4", "0.0", "151226", "", "")
    return str(pynmea2.RMC("GP", "RMC", fields))


def test_nmea_speed_over_ground_and_fixes_held_between_arrivals():
    import pynmea2

    from pipeline.gps import KNOT_MPS
    from pipeline.gps_live import held_interp, parse_fix, parse_speed

    assert parse_speed(nmea_rmc(45.5, 7.25)) == pytest.approx(19.4 * KNOT_MPS)  # the sentence's 19.4 knots
    gga = "$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*47"
    assert parse_fix(gga) == pytest.approx((48.1173, 11.516667), abs=1e-5) and parse_speed(gga) is None
    void = str(pynmea2.RMC("GP", "RMC", ("120000.00", "V", "4530.0000", "N", "00715.0000", "E", "19.4", "0.0",
                                         "151226", "", "")))
    assert parse_speed(void) is None and parse_speed("$GPRMC,garbage*00") is None and parse_speed("no nmea") is None
    # linear between arrivals, nothing before the first, nor more than 2 s after the last arrival
    # before a time (a receiver that lost its fix from 2 s to 9 s), and held 2 s past the newest
    got = held_interp([0.0, 1.0, 2.0, 9.0], [0.0, 10.0, 20.0, 5.0], [-0.5, 0.5, 2.0, 3.9, 4.1, 10.5, 11.5],
                      hold_s=2.0)
    np.testing.assert_allclose(got, [np.nan, 5.0, 20.0, 20.0 - 15.0 * 1.9 / 7.0, np.nan, 5.0, np.nan])
    assert np.isnan(held_interp([], [], [1.0])).all()


def test_live_speed_reads_only_the_fixes_it_needs_and_gives_the_same():
    import threading

    from pipeline.gps_live import LiveGps, held_interp

    rng = np.random.default_rng(0)
    t, v = np.sort(rng.uniform(0.0, 100.0, 500)), rng.uniform(0.0, 30.0, 500)
    gps = LiveGps.__new__(LiveGps)  # the fixes a reader thread would have stored, without a source
    gps._lock, gps.t_speed, gps.speed = threading.Lock(), list(t), list(v)
    for q in ([50.0, 50.2, 51.0], [-5.0, 3.0], [99.9, 103.0], [t[10]], []):
        np.testing.assert_array_equal(gps.speed_at(np.array(q)), held_interp(t, v, q))


def test_a_live_nmea_source_places_each_event_where_the_receiver_was(drive, tmp_path):
    import socket

    from pipeline.camera_setup import CameraOptions
    from pipeline.gps_live import parse_fix

    lat0, lon0, north_mps = 45.0, 7.0, 10.0
    assert parse_fix(nmea_rmc(45.5, 7.25)) == pytest.approx((45.5, 7.25), abs=1e-6)
    t0 = time.monotonic()

    def where(t_mono):
        return lat0 + north_mps * (t_mono - t0) / 111_132.0, lon0

    listener = socket.create_server(("127.0.0.1", 0))

    def send():
        conn, _ = listener.accept()
        with conn:
            while time.monotonic() - t0 < 40:
                lat, lon = where(time.monotonic())
                try:
                    conn.sendall((nmea_rmc(lat, lon) + "\r\n$GPGGA,bad*00\r\n").encode())
                except OSError:
                    return
                time.sleep(0.1)

    threading.Thread(target=send, daemon=True).start()
    clip = tmp_path / "clip.ts"
    transcode(drive["video"], clip, seconds=6.0)
    said = []
    rec = score_live(str(clip), None, tmp_path / "gps", realtime=True, emit=lambda line: said.append(
        (time.monotonic(), json.loads(line))), camera_options=CameraOptions(tilt_deg=drive["tilt"], roll_deg=0.0),
        gps_live=f"tcp://127.0.0.1:{listener.getsockname()[1]}")
    listener.close()
    assert rec["gps"]["fixes"] >= 30 and rec["gps"]["speeds"] == rec["gps"]["fixes"] and said, rec
    for when, e in said:
        lat, _ = where(when - e["latency_s"])  # where the receiver was as the crossing's frame arrived
        assert abs(e["lat"] - lat) * 111_132.0 < 3.0 and e["lon"] == pytest.approx(lon0, abs=1e-7), (e, lat)
    events = pd.read_csv(tmp_path / "gps" / "events.csv")
    assert events.lat.notna().all()


def test_gps_live_needs_a_live_video(drive, tmp_path, capsys):
    nmea = tmp_path / "fixes.nmea"
    nmea.write_text(nmea_rmc(45.0, 7.0) + "\n")
    assert main(["score", "--live", str(drive["video"]), "--gps-live", str(nmea), "--out", str(tmp_path / "o")]) == 2
    assert "--gps-live: fixes are timed as they arrive" in capsys.readouterr().err


class _StillStream:
    """A stand-in for the motion estimator: every pair a tiny, well-measured motion."""

    def __init__(self, fps):
        self.fps, self.i = fps, 0

    def push(self, image):
        self.i += 1
        if self.i == 1:
            return None
        return ((self.i - 1.5) / self.fps, np.nan, 1e-5, 0.0, 0.0, 1e-5, 0.3, 0.0, 0.2, 200, 0.95, 5.0, 0.9,
                1e-5, 1e-5, 1e-4, 1e-4)


BUMPS_AT = np.arange(5.0, 36.0, 5.0)  # s: front-axle crossings of the scripted net's bumps
ROUGH_S = (12.0, 31.0)  # s: the scripted net's rough run


def scripted_net(steps):
    """A net that 'sees' a bump at each of BUMPS_AT and rough road over ROUGH_S, whatever the
    input, so what the live decisions make of it is known exactly."""
    from models.prediction import StepPrediction

    t = steps.t.to_numpy()
    bump = np.max([0.95 * np.exp(-0.5 * ((t - b) / 0.05) ** 2) for b in BUMPS_AT], axis=0)
    rough = np.where((t >= ROUGH_S[0]) & (t < ROUGH_S[1]), 0.9, 0.0) * (1 - bump)
    probs = np.column_stack([1 - bump - rough, rough, bump, np.zeros_like(t)])
    return StepPrediction(probs, np.full(len(t), 6.0), np.full(len(t), 8.0))


def scripted_detector(net, fps: float, cfg: LiveConfig | None = None, speed: float = 10.0, rule_speed=None):
    """A detector over still frames whose network is ``net`` and whose acceleration is flat at
    ``speed`` (m/s), decoding events with the default rules: what it prints depends on ``net``."""
    from features.motion import MotionConfig
    from models.events import EventRules
    from pipeline.live import LiveDetector
    from pipeline.scoring import decode

    rules = EventRules()

    def accelerate(m):
        return pd.DataFrame({"t": m.t, "a_z": 0.0, "pitch_rate": 0.0, "roll_rate": 0.0, "speed": speed,
                             "usable": True, "a_z_px": np.nan})

    return LiveDetector(_StillStream(fps), fps, MotionConfig(), net,
                        lambda t, p, u, v, r: decode(t, p, u, v, layout.CLASSES, layout.DEFECTS, rules, r), accelerate,
                        rules, cfg or LiveConfig(), rule_speed=rule_speed)


@pytest.mark.parametrize("lag", [1.0, 7.0])
def test_live_decisions_print_every_bump_once_and_rough_road_in_pieces_at_any_lag(lag):
    fps, cfg = 10.0, LiveConfig(lag_s=lag)
    det = scripted_detector(scripted_net, fps, cfg)
    printed = []
    image = np.zeros((2, 2), np.uint8)
    for i in range(int(38 * fps)):
        printed += det.push(LiveFrame(i / fps, float(i), image))
        late = [e for e in printed if e["label"] == "bump" and e["decided_at_s"] > e["t_s"] + lag + cfg.decide_every_s
                + 0.06]
        assert not late, late  # each bump is decided within a decision period of its lag
    printed += det.finish()
    bumps = sorted(e["t_s"] for e in printed if e["label"] == "bump")
    np.testing.assert_allclose(bumps, BUMPS_AT, atol=0.06)  # each once, at its crossing
    rough = sorted((e["start_s"], e["end_s"]) for e in printed if e["label"] == "rough")
    assert rough and abs(rough[0][0] - ROUGH_S[0]) < 0.2 and abs(rough[-1][1] - ROUGH_S[1]) < 0.2, rough
    assert all(abs(b[0] - a[1]) < 1e-9 for a, b in zip(rough, rough[1:], strict=False)), rough  # contiguous
    assert all(e - s <= cfg.piece_s + cfg.decide_every_s + 0.06 for s, e in rough[:-1])  # pieces as the run went on
    lengths = [e["length_m"] for e in printed if e["label"] == "rough"]
    assert sum(lengths) == pytest.approx(10.0 * (ROUGH_S[1] - ROUGH_S[0]), rel=0.02)


def test_live_rough_pieces_at_a_standstill_reading_have_no_length():
    """A camera reading 0.05 m/s (a codec or dusk that hides the road's motion) is an unknown
    speed to the event rules, live as offline: the rough pieces still print, every 10 s of
    road time at most, and none claims a length."""
    rough = scripted_rough(scripted_detector(scripted_net, 10.0, speed=0.05), 10.0)
    assert rough and all(np.isnan(e["length_m"]) for e in rough), rough


def scripted_rough(det, fps: float, seconds: float = 38.0) -> list[dict]:
    """The rough pieces ``det`` prints over ``seconds`` of still frames at ``fps``, and at the end."""
    image = np.zeros((2, 2), np.uint8)
    printed = []
    for i in range(int(seconds * fps)):
        printed += det.push(LiveFrame(i / fps, float(i), image))
    return [e for e in printed + det.finish() if e["label"] == "rough"]


def test_live_rough_pieces_take_the_receivers_speed_where_it_reports_one():
    """The camera reads 0.05 m/s; a GPS receiver reports 20 m/s until 25 s and nothing after:
    pieces before then get their length from the receiver's speed, later ones have none."""
    def receiver(t):
        return np.where(np.asarray(t) < 25.0, 20.0, np.nan)

    rough = scripted_rough(scripted_detector(scripted_net, 10.0, speed=0.05, rule_speed=receiver), 10.0)
    known = [e for e in rough if e["end_s"] <= 25.0 + 1e-9]
    assert known and all(e["length_m"] == pytest.approx(20.0 * (e["end_s"] - e["start_s"]), rel=0.02) for e in known)
    late = [e for e in rough if e["start_s"] >= 25.0]
    assert late and all(np.isnan(e["length_m"]) for e in late), rough


def test_rough_road_seen_only_at_a_windows_edge_is_never_printed():
    from models.prediction import StepPrediction

    def edgy_net(steps):  # 'rough' in the first 3 s of whatever it is given: an edge effect, no road
        t = steps.t.to_numpy()
        rough = np.where(t < t[0] + 3.0, 0.9, 0.0)
        return StepPrediction(np.column_stack([1 - rough, rough, np.zeros_like(t), np.zeros_like(t)]),
                              np.zeros(len(t)), np.full(len(t), 2.0))

    fps = 10.0
    det = scripted_detector(edgy_net, fps)
    printed = []
    for i in range(int(30 * fps)):
        printed += det.push(LiveFrame(i / fps, float(i), np.zeros((2, 2), np.uint8)))
    # Only the first window starts at the stream's start, where there is no earlier window: its
    # 3 s may be printed once; every later window's edge is left out.
    assert all(e["end_s"] <= 3.05 for e in printed), printed
