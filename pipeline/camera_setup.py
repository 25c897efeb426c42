"""The camera a score assumes, and where each value came from.

A user may describe the camera (`score --fov --k1 --k2 --lens --camera-height --tilt --roll`);
what is not given is the model card's training camera (a guess, warned about), except that the
tilt and roll are estimated from the video (features.horizon: the focus of expansion lies on the
horizon, and the road's inverse depth falls to zero along it) and the camera height from GPS
speed when a track is given: the road-plane fit measures every translation in units of the
camera height (the flow depends on t / h only), so the camera's speed over the GPS speed is the
assumed height over the true one. Every value used, and its source, goes to
``calibration.json``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from features.extract import intrinsics_for
from features.motion import Intrinsics, Mount
from features.video import VideoInfo
from pipeline.config import check_float
from pipeline.io import InputError

#: name: (horizontal FOV between the side edges' middles (deg), barrel, k2_share); the barrel
#: and k2 share are sim.imaging's lens parameters (how far the corner is pulled in).
LENS_PRESETS: dict[str, tuple[float, float, float] | None] = {
    "pinhole": None,
    "wide-dashcam": (120.0, 0.20, 0.2),
    "ultrawide-dashcam": (140.0, 0.28, 0.3),
}
GIVEN, ESTIMATED, CARD, DEFAULT, METADATA = "given", "estimated", "model card", "default", "container metadata"
#: mm: the diagonal of 35 mm film (36 x 24 mm), which a 35 mm-equivalent focal length refers to.
FILM_DIAGONAL_MM = 43.27
#: deg: the tilts a road camera can have (--tilt's range); an estimate outside is refused.
TILT_RANGE_DEG = (-30.0, 45.0)
#: deg: the rolls a road camera can have (--roll's range; right side down > 0); likewise.
ROLL_RANGE_DEG = (-20.0, 20.0)
#: m/s: steps slower than this are left out of the height estimate (the forward flow is tiny).
MIN_SPEED_MPS = 3.0
#: s: the least moving, usable time the height estimate needs.
MIN_MOVING_S = 3.0
#: The estimated height may differ from the assumed one by at most this factor either way.
MAX_HEIGHT_FACTOR = 2.5
#: The GPS-over-camera speed ratio's interquartile range, over its median, beyond which the
#: camera's speed is taken as unreliable (on bench_gps's varied drives the good ones spread
#: 3-8 %, those whose flow lost the road 20-110 %).
MAX_RATIO_SPREAD = 0.15


@dataclasses.dataclass(frozen=True)
class CameraOptions:
    """What the user said of the camera; None means not given. fov_deg is horizontal (deg),
    k1, k2 OpenCV's radial coefficients at the centre focal length, height_m above the road (m),
    tilt_deg downward (deg), roll_deg about the optical axis (deg, right side down > 0)."""

    fov_deg: float | None = None
    k1: float | None = None
    lens: str | None = None
    height_m: float | None = None
    tilt_deg: float | None = None
    k2: float | None = None
    roll_deg: float | None = None

    def check(self) -> CameraOptions:
        if self.fov_deg is not None:
            check_float("--fov", self.fov_deg, 20.0, 175.0)
        if self.k1 is not None:
            check_float("--k1", self.k1, -1.0, 1.0)
        if self.k2 is not None:
            check_float("--k2", self.k2, -1.0, 1.0)
        if self.height_m is not None:
            check_float("--camera-height", self.height_m, 0.2, 5.0)
        if self.tilt_deg is not None:
            check_float("--tilt", self.tilt_deg, *TILT_RANGE_DEG)
        if self.roll_deg is not None:
            check_float("--roll", self.roll_deg, *ROLL_RANGE_DEG)
        if self.lens is not None and self.lens not in LENS_PRESETS:
            raise InputError(f"--lens: {self.lens!r} is not a preset; choose from {', '.join(LENS_PRESETS)}")
        return self


def known_camera(intrinsics: Intrinsics, mount: Mount) -> CameraChoice:
    """A camera known exactly (``pipeline evaluate`` knows each simulated drive's)."""
    return CameraChoice(intrinsics, mount, dict.fromkeys(SOURCE_KEYS, GIVEN))


#: The values whose source calibration.json records.
SOURCE_KEYS = ("fov_h_deg", "lens", "camera_height_m", "tilt_deg", "lever_m", "roll_deg")


@dataclasses.dataclass(frozen=True)
class CameraChoice:
    """The intrinsics (px, at the video's size) and mount a score uses, per value its
    source, and the values it had to assume (``guesses``: key -> (what, the option that
    says it)), an estimate that was refused among them with its reason."""

    intrinsics: Intrinsics
    mount: Mount
    sources: dict[str, str]
    guesses: dict[str, tuple[str, str]] = dataclasses.field(default_factory=dict)

    @property
    def warnings(self) -> tuple[str, ...]:
        """One line naming every guess (none if nothing was guessed)."""
        if not self.guesses:
            return ()
        what = [g for g, _ in self.guesses.values()]
        return ("camera not fully described: assumed " + ", ".join(what) + "; give "
                + ", ".join(o for _, o in self.guesses.values()),)

    @property
    def given_roll(self) -> float | None:
        """The roll (deg) if the user gave it (the tilt estimate then uses it), else None."""
        return self.mount.roll_deg if self.sources.get("roll_deg") == GIVEN else None

    @property
    def from_video(self) -> bool:
        """Whether the tilt or the roll is left to the video (features.horizon; ``with_tilt``)."""
        return self.sources.get("tilt_deg") != GIVEN or self.sources.get("roll_deg") != GIVEN

    def record(self) -> dict:
        """calibration.json's ``camera``: every value with its source. fov_h_deg is the
        pinhole field of view at the centre focal length (a wide lens sees more at its edges)."""
        k, m = self.intrinsics, self.mount
        values = {"fov_h_deg": _hfov(k), "fov_v_deg": math.degrees(2 * math.atan(k.height / 2 / k.fy)),
                  "k1": k.k1, "k2": k.k2, "camera_height_m": m.height_m, "tilt_deg": m.tilt_deg,
                  "lever_m": m.lever_m, "roll_deg": m.roll_deg}
        return {"image_px": [k.width, k.height], "fx_px": k.fx, "fy_px": k.fy,
                **{n: {"value": round(float(v), 4), "source": self.sources[_SOURCE_KEY.get(n, n)]}
                   for n, v in values.items()},
                "warnings": list(self.warnings)}


_SOURCE_KEY = {"fov_v_deg": "fov_h_deg", "k1": "lens", "k2": "lens"}


def _hfov(k: Intrinsics) -> float:
    return math.degrees(2 * math.atan(k.width / 2 / k.fx))


def choose_camera(opts: CameraOptions, info: VideoInfo, card_intrinsics: Intrinsics, card_mount: Mount,
                  gps: bool, focal_35mm: float | None = None) -> CameraChoice:
    """The camera for a video of ``info``'s size: the given values; else the field of view
    of the container's 35 mm-equivalent focal length (mm) if it has one; else the card's
    (its intrinsics rescaled if the video has their shape, else a default pinhole). The
    tilt, roll and, with ``gps``, the height are left to be estimated (``with_tilt``,
    ``with_height``); until then they are the card's."""
    base = intrinsics_for(info, card_intrinsics, strict=False)
    same_shape = abs(info.height - card_intrinsics.height * info.width / card_intrinsics.width) <= 1
    assumed = CARD if same_shape else DEFAULT
    if focal_35mm is not None:  # the focal length over the film diagonal is the same share of the image's
        f = math.hypot(info.width, info.height) * focal_35mm / FILM_DIAGONAL_MM
        base, assumed = Intrinsics(f, f, info.width / 2, info.height / 2, info.width, info.height), METADATA
    k = base
    preset = LENS_PRESETS.get(opts.lens) if opts.lens is not None else None
    if preset is not None:
        from sim.variety import wide_lens

        hfov, barrel, share = preset
        fovy, k1, k2 = wide_lens(info.width, info.height, opts.fov_deg or hfov, barrel, share)
        k = dataclasses.replace(Intrinsics.from_fov(info.width, info.height, fovy), k1=k1, k2=k2)
    elif opts.fov_deg is not None:
        aspect = info.height / info.width
        fovy = math.degrees(2 * math.atan(math.tan(math.radians(opts.fov_deg) / 2) * aspect))
        k = Intrinsics.from_fov(info.width, info.height, fovy)
    if opts.lens == "pinhole":
        k = dataclasses.replace(k, k1=0.0, k2=0.0)
    if opts.k1 is not None or opts.k2 is not None:  # given coefficients replace the preset's
        k = dataclasses.replace(k, k1=opts.k1 if opts.k1 is not None else k.k1,
                                k2=opts.k2 if opts.k2 is not None else (k.k2 if preset else 0.0))
    sources = {"fov_h_deg": GIVEN if opts.fov_deg is not None or preset else assumed,
               "lens": GIVEN if opts.lens is not None or opts.k1 is not None or opts.k2 is not None
               else (assumed if k is base and assumed != METADATA else DEFAULT),
               "lever_m": CARD}
    guesses = {}
    if sources["fov_h_deg"] not in (GIVEN, METADATA):
        guesses["fov_h_deg"] = (f"a {_hfov(k):.0f} deg field of view ({assumed})", "--fov/--lens")
    if sources["lens"] != GIVEN:
        guesses["lens"] = ("no lens distortion" if not (k.k1 or k.k2) else "the card's lens", "--k1/--lens")
    mount = card_mount
    if opts.height_m is not None:
        mount, sources["camera_height_m"] = dataclasses.replace(mount, height_m=opts.height_m), GIVEN
    else:
        sources["camera_height_m"] = CARD
        if not gps:
            guesses["camera_height_m"] = (f"{mount.height_m:.2f} m high", "--camera-height or --gps")
    if opts.tilt_deg is not None:
        mount, sources["tilt_deg"] = dataclasses.replace(mount, tilt_deg=opts.tilt_deg), GIVEN
    else:
        sources["tilt_deg"] = CARD
    if opts.roll_deg is not None:
        mount, sources["roll_deg"] = dataclasses.replace(mount, roll_deg=opts.roll_deg), GIVEN
    else:
        sources["roll_deg"] = CARD
    return CameraChoice(k, mount, sources, guesses)


def with_tilt(choice: CameraChoice, estimate) -> CameraChoice:
    """The choice with the tilt and roll estimated from the video (features.horizon.TiltEstimate)
    where they were not given, or, where an estimate is unreliable, the card's value named as a
    guess with the reason."""
    if choice.sources.get("tilt_deg") != GIVEN:
        choice = _with_estimate(choice, "tilt_deg", estimate.tilt_deg, estimate.reliable, estimate.why,
                                TILT_RANGE_DEG, "tilt", f"tilted {choice.mount.tilt_deg:.1f} deg down", "--tilt")
    if choice.sources.get("roll_deg") != GIVEN:
        choice = _with_estimate(choice, "roll_deg", estimate.roll_deg, estimate.roll_reliable, estimate.roll_why,
                                ROLL_RANGE_DEG, "roll", f"rolled {choice.mount.roll_deg:.1f} deg", "--roll")
    return choice


def _with_estimate(choice: CameraChoice, key: str, value: float, reliable: bool, why: str,
                   limits: tuple[float, float], what: str, card_value: str, option: str) -> CameraChoice:
    """The choice with mount field ``key`` estimated, or the card's named as a guess with the reason."""
    if reliable:
        lo, hi = limits
        if lo <= value <= hi:
            mount = dataclasses.replace(choice.mount, **{key: float(value)})
            return dataclasses.replace(choice, mount=mount, sources={**choice.sources, key: ESTIMATED})
        why = f"{value:.0f} deg is no road camera's {what} ({lo:g} to {hi:g})"
    guess = (f"{card_value} ({CARD}; not found from the video: {why})", option)
    return dataclasses.replace(choice, guesses={**choice.guesses, key: guess})


def height_factor(camera_speed: np.ndarray, gps_speed: np.ndarray, usable: np.ndarray,
                  step_s: float) -> tuple[float | None, str]:
    """(true height over assumed height, why not): the median of GPS speed over camera speed
    (m/s per step) where both exceed MIN_SPEED_MPS on usable steps. None, with the reason,
    under MIN_MOVING_S of such steps, when the ratio wanders (its interquartile range over
    MAX_RATIO_SPREAD of its median: the camera's speed is then wrong, not its height), or
    when the factor is implausible."""
    cam, gps = np.asarray(camera_speed, float), np.asarray(gps_speed, float)
    ok = np.asarray(usable, bool) & np.isfinite(cam) & np.isfinite(gps) & (cam > MIN_SPEED_MPS) & (gps > MIN_SPEED_MPS)
    if ok.sum() * step_s < MIN_MOVING_S:
        return None, f"under {MIN_MOVING_S:g} s of usable driving above {MIN_SPEED_MPS:g} m/s"
    q25, factor, q75 = np.percentile(gps[ok] / cam[ok], [25, 50, 75])
    if (q75 - q25) / factor > MAX_RATIO_SPREAD:
        return None, (f"the camera's speed does not follow the GPS speed, their ratio spreads "
                      f"{(q75 - q25) / factor:.0%} (a hood, traffic or a texture the flow loses)")
    if not 1 / MAX_HEIGHT_FACTOR <= factor <= MAX_HEIGHT_FACTOR:
        return None, f"the GPS speed is {factor:.2f}x the camera's, beyond any plausible mount"
    return float(factor), ""


def with_height(choice: CameraChoice, factor: float) -> CameraChoice:
    """The choice with its camera height scaled by ``factor`` and marked estimated."""
    mount = dataclasses.replace(choice.mount, height_m=choice.mount.height_m * factor)
    return dataclasses.replace(choice, mount=mount, sources={**choice.sources, "camera_height_m": ESTIMATED})
