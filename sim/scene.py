"""The visible world: procedural textures, roadside objects, lighting, sky and fog,
baked shadows, parked cars and moving traffic.

Optical flow needs texture at every scale, so the road, verge and objects carry seeded
1/f noise (several octaves, gravel-like speckle) instead of MuJoCo's builtin marks.
Nothing here collides: the physics of the road lives in the tyre model, so every geom
is visual only (contype 0). Style is drawn from the seed so no two drives look alike.

MuJoCo's own shadows cost software GL 10-40% of a frame, so the shadows of static
objects are baked: one thin, soft-edged, translucent box just above the road per
shadow, placed from its caster and the light direction. Moving vehicles are mocap
bodies that ``Traffic`` moves before each rendered frame; they never touch the physics.

Road texture mapping: on a MuJoCo plane with ``texuniform``, a texrepeat of r repeats the
texture every 2 / r m. The legacy ``fine_asphalt`` road keeps today's texrepeat of 1/8, so
its 8 m tile is drawn 16 m x 16 m and only half of it is seen across the road: one edge
line at y = +3.2 m and one dashed line at y = -1.4 m. Every other surface maps its tile
exactly: ROAD_TEXTURE_M across the road (edge lines at +-3.6 m, dashed lane lines at
+-1.3 m, so lanes are centred on y = 0 and y = +-LANE_Y_M) and ``tile_m`` along it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import NamedTuple

import cv2
import numpy as np
import pandas as pd

from sim.mjcf import el

ROAD_WIDTH_M = 8.0  # three 2.6 m lanes between edge lines; the car drives on y = 0
ROAD_TEXTURE_M = 8.0  # a road texture tile is 8 m across the road (see the module note)
VERGE_M = 400.0  # width of the grass on each side
PLANE_GRID_M = 50.0  # render grid of the ground planes; a fine grid costs software GL dearly
LANE_Y_M = 2.45  # centre of the lanes beside the ego's: +y same direction, -y oncoming
SHADOW_Z_M = 0.01  # height of baked shadow patches: clear of the road in a 24-bit depth buffer
SURFACES = ("fine_asphalt", "coarse_asphalt", "concrete_slabs", "patched_asphalt", "gravel",
            "wet_asphalt", "dark_asphalt", "pavers")
PAVER_M = (0.2, 0.1)  # pavers: block length along the road and width across it (m)


@dataclass(frozen=True)
class SceneConfig:
    """Scene variation ranges. Distances in m; density is objects per 10 m per side;
    traffic and parked cars per km of road (per direction for traffic); shares are the
    fraction of drives; angles in degrees; speeds in m/s."""

    texture_px: int = field(default=512, metadata={"range": (64, 2048)})
    roadside_density: tuple[float, float] = field(default=(0.6, 1.6), metadata={"range": (0.0, 5.0)})
    fog: bool = True
    fog_start_m: tuple[float, float] = field(default=(40.0, 120.0), metadata={"range": (1.0, 250.0)})
    fog_span_m: tuple[float, float] = field(default=(60.0, 150.0), metadata={"range": (1.0, 150.0)})
    light_elevation_deg: tuple[float, float] = field(default=(25.0, 80.0), metadata={"range": (5.0, 90.0)})
    brightness: tuple[float, float] = field(default=(0.55, 1.0), metadata={"range": (0.05, 2.0)})
    # Roadside objects farther ahead than this are not drawn: at 120 m a 5 m tree is
    # ~9 px tall at 320x240, and every drawn geom costs software GL 40-80 us a frame.
    draw_distance_m: float = field(default=120.0, metadata={"range": (20.0, 1000.0)})
    surfaces: tuple[str, ...] = field(default=SURFACES, metadata={"choices": SURFACES})
    slab_length_m: tuple[float, float] = field(default=(4.0, 6.0), metadata={"range": (2.0, 10.0)})
    # A shadow drive has a sideways sun this high, and shadows baked under its casters.
    shadow_share: float = field(default=0.5, metadata={"range": (0.0, 1.0)})
    shadow_elevation_deg: tuple[float, float] = field(default=(18.0, 50.0), metadata={"range": (5.0, 90.0)})
    shadow_darkness: tuple[float, float] = field(default=(0.45, 0.75), metadata={"range": (0.0, 0.9)})
    traffic_ahead_per_km: tuple[float, float] = field(default=(0.0, 12.0), metadata={"range": (0.0, 60.0)})
    traffic_oncoming_per_km: tuple[float, float] = field(default=(0.0, 15.0), metadata={"range": (0.0, 60.0)})
    traffic_speed_mps: tuple[float, float] = field(default=(6.0, 22.0), metadata={"range": (0.0, 40.0)})
    parked_per_km: tuple[float, float] = field(default=(0.0, 20.0), metadata={"range": (0.0, 200.0)})
    dusk_share: float = field(default=0.2, metadata={"range": (0.0, 1.0)})
    dusk_elevation_deg: tuple[float, float] = field(default=(2.0, 10.0), metadata={"range": (0.0, 30.0)})
    dusk_light: tuple[float, float] = field(default=(0.45, 0.8), metadata={"range": (0.05, 1.0)})  # x brightness


#: What turns the variety off: with these, a config renders exactly the scene of before.
PLAIN = {"surfaces": ("fine_asphalt",), "shadow_share": 0.0, "traffic_ahead_per_km": (0.0, 0.0),
         "traffic_oncoming_per_km": (0.0, 0.0), "parked_per_km": (0.0, 0.0), "dusk_share": 0.0}


def plain(cfg: SceneConfig | None = None) -> SceneConfig:
    """``cfg`` (default SceneConfig()) with surfaces, shadows, traffic and dusk turned off."""
    return dataclasses.replace(cfg or SceneConfig(), **PLAIN)


# ---------------------------------------------------------------- textures

def _noise(shape: tuple[int, int], rng: np.random.Generator, beta: float) -> np.ndarray:
    """Periodic 1/f^beta noise in [0, 1] of any shape: tiles without seams."""
    white = rng.standard_normal(shape)
    f = np.hypot(*np.meshgrid(np.fft.fftfreq(shape[0]), np.fft.fftfreq(shape[1]), indexing="ij"))
    f[0, 0] = 1.0
    img = np.real(np.fft.ifft2(np.fft.fft2(white) / f**beta))
    return (img - img.min()) / (np.ptp(img) + 1e-12)


def fractal_noise(size: int, rng: np.random.Generator, beta: float = 1.6) -> np.ndarray:
    """Periodic 1/f^beta noise in [0, 1], shape (size, size): tiles without seams."""
    return _noise((size, size), rng, beta)


def gravel(size: int, rng: np.random.Generator, base: tuple[float, float, float],
           contrast: float = 0.5, speckle: float = 0.04) -> np.ndarray:
    """RGB uint8 texture: coloured fractal noise plus bright and dark stones."""
    lum = 0.6 * fractal_noise(size, rng, 1.2) + 0.4 * fractal_noise(size, rng, 0.6)
    lum = 1 + contrast * (lum - lum.mean()) / (lum.std() + 1e-9) * 0.35
    stones = rng.random((size, size))
    lum = np.where(stones < speckle / 2, lum * 0.45, lum)
    lum = np.where(stones > 1 - speckle / 2, lum * 1.6, lum)
    rgb = np.clip(lum[..., None] * np.array(base)[None, None, :], 0, 1)
    # Never pure black: the renderer treats (0, 0, 0) as empty sky.
    return np.maximum(rgb * 255, 6).astype(np.uint8)


def road_texture(size: int, rng: np.random.Generator, grey: float) -> np.ndarray:
    """The legacy ``fine_asphalt`` tile: asphalt with edge lines and dashed lane lines
    (drawn at texrepeat 1/8, i.e. half of it across the road; see the module note)."""
    img = gravel(size, rng, (grey, grey, grey * 1.03), contrast=0.8, speckle=0.08).astype(float)
    px = size / ROAD_TEXTURE_M
    v = (np.arange(size) + 0.5) / px - ROAD_TEXTURE_M / 2  # lateral position (m)
    u = (np.arange(size) + 0.5) / px  # longitudinal position (m)
    paint = np.zeros((size, size), bool)
    for y0 in (-3.6, 3.6):
        paint[np.abs(v - y0) < 0.08, :] = True
    dash = (u % ROAD_TEXTURE_M) < 3.0
    for y0 in (-1.3, 1.3):
        paint[np.ix_(np.abs(v - y0) < 0.06, dash)] = True
    wear = 0.75 + 0.25 * fractal_noise(size, rng, 1.0)
    img[paint] = (230 * wear[paint])[:, None]
    return np.clip(img, 0, 255).astype(np.uint8)


def _grain(shape: tuple[int, int], rng: np.random.Generator, contrast: float, speckle: float,
           stone_px: int = 1) -> np.ndarray:
    """Luminance around 1: two octave bands of fractal noise plus dark and bright stones
    of about ``stone_px`` px."""
    lum = 0.6 * _noise(shape, rng, 1.2) + 0.4 * _noise(shape, rng, 0.6)
    lum = 1 + contrast * 0.35 * (lum - lum.mean()) / (lum.std() + 1e-9)
    stones = rng.random(shape)
    dark, bright = stones < speckle / 2, stones > 1 - speckle / 2
    if stone_px > 1:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (stone_px, stone_px))
        dark = cv2.dilate(dark.astype(np.uint8), k).astype(bool)
        bright = cv2.dilate(bright.astype(np.uint8), k).astype(bool) & ~dark
    return np.where(dark, lum * 0.45, np.where(bright, lum * 1.6, lum))


def _rgb(lum: np.ndarray, tint: tuple[float, float, float]) -> np.ndarray:
    rgb = np.clip(lum[..., None] * np.asarray(tint)[None, None, :], 0, 1)
    return np.maximum(rgb * 255, 6)  # never pure black (the sky key)


def _axes(shape: tuple[int, int], px: float) -> tuple[np.ndarray, np.ndarray]:
    """Lateral v (m, row 0 at the +y road edge) and longitudinal u (m) of each row/column."""
    return ROAD_TEXTURE_M / 2 - (np.arange(shape[0]) + 0.5) / px, (np.arange(shape[1]) + 0.5) / px


def _markings(img: np.ndarray, px: float, dash_period_m: float, rng: np.random.Generator,
              paint: float, wear: float) -> None:
    """Paint solid edge lines at +-3.6 m and dashed lane lines at +-1.3 m into ``img``."""
    v, u = _axes(img.shape[:2], px)
    mask = np.zeros(img.shape[:2], bool)
    for y0 in (-3.6, 3.6):
        mask[np.abs(v - y0) < 0.08, :] = True
    dash = (u % dash_period_m) < 0.375 * dash_period_m
    for y0 in (-1.3, 1.3):
        mask[np.ix_(np.abs(v - y0) < 0.06, dash)] = True
    w = (1 - wear) + wear * _noise(img.shape[:2], rng, 1.0)
    img[mask] = (paint * w[mask])[:, None]


def _cracks(lum: np.ndarray, rng: np.random.Generator, n: int, px: float, depth: float, width_px: int) -> None:
    """Dark random-walk lines (cracks or tar-sealed cracks), kept inside the tile."""
    rows, cols = lum.shape
    for _ in range(n):
        p = np.array([rng.uniform(0.1, 0.9) * cols, rng.uniform(0.1, 0.9) * rows])
        heading = rng.uniform(0, 2 * np.pi)
        pts = [p.copy()]
        for _ in range(int(rng.integers(6, 16))):
            heading += rng.normal(0, 0.5)
            p = p + 0.25 * px * np.array([np.cos(heading), np.sin(heading)])
            p = np.clip(p, [2, 2], [cols - 3, rows - 3])
            pts.append(p.copy())
        mask = np.zeros(lum.shape, np.uint8)
        cv2.polylines(mask, [np.round(pts).astype(np.int32)], False, 1, max(1, width_px))
        lum[mask.astype(bool)] *= depth


def surface_tile_m(style: SceneStyle) -> float:
    """Length (m) of the road texture tile along the road for the drive's surface."""
    return {"concrete_slabs": style.slab_m, "patched_asphalt": 16.0, "gravel": 16.0,
            "wet_asphalt": 16.0, "pavers": 8.0}.get(style.surface, ROAD_TEXTURE_M)


def surface_texture(style: SceneStyle, size: int, rng: np.random.Generator) -> np.ndarray:
    """RGB uint8 road tile of the drive's surface: ``size`` rows across ROAD_TEXTURE_M and
    as many columns as keep the pixels square over ``surface_tile_m(style)``."""
    s, grey = style.surface, style.asphalt_grey
    if s == "fine_asphalt":
        return road_texture(size, rng, grey)
    px = size / ROAD_TEXTURE_M
    tile = surface_tile_m(style)
    shape = (size, max(8, int(round(tile * px))))
    v, u = _axes(shape, px)
    stone = max(2, int(round(3 * size / 512)))
    if s == "coarse_asphalt":
        lum = _grain(shape, rng, contrast=1.0, speckle=0.16, stone_px=stone)
        img = _rgb(lum, (grey, grey, grey * 1.02))
        _markings(img, px, tile, rng, paint=215, wear=0.35)
    elif s == "concrete_slabs":
        lum = 1 + 0.3 * (_noise(shape, rng, 1.4) - 0.5) + 0.15 * (_noise(shape, rng, 0.5) - 0.5)
        lum *= 1 + 0.03 * rng.standard_normal(shape[1])[None, :]  # transverse broom marks
        # Dirt darkens each slab towards its joints; the joint itself is a dark groove.
        lum *= 1 - 0.18 * (0.5 + 0.5 * np.cos(2 * np.pi * u / tile))[None, :]
        d = np.minimum(u, tile - u)
        lum *= 1 - 0.7 * np.exp(-(d / 0.045) ** 2)[None, :]
        _cracks(lum, rng, int(rng.integers(0, 3)), px, 0.6, 1)
        img = _rgb(lum, (grey * 1.02, grey, grey * 0.95))
        _markings(img, px, tile, rng, paint=225, wear=0.3)
    elif s == "patched_asphalt":
        lum = _grain(shape, rng, contrast=0.8, speckle=0.08)
        patch, edge = _grain(shape, rng, 0.7, 0.06), 0.15 * (_noise(shape, rng, 1.5) - 0.5)
        for _ in range(int(rng.integers(3, 7))):
            cu, cv = rng.uniform(3, tile - 3), rng.choice([-0.8, 0.8, rng.uniform(-3, 3)])
            hu, hv = rng.uniform(0.4, 2.0), rng.uniform(0.4, 1.6)
            inside = np.maximum(np.abs(u - cu)[None, :] / hu, np.abs(v - cv)[:, None] / hv) < 1 + edge
            lum = np.where(inside, patch * rng.choice([rng.uniform(0.6, 0.78), rng.uniform(1.2, 1.35)]), lum)
        _cracks(lum, rng, int(rng.integers(4, 9)), px, 0.4, max(2, int(round(3 * size / 512))))
        img = _rgb(lum, (grey, grey, grey * 1.03))
        _markings(img, px, 8.0, rng, paint=200, wear=0.4)
    elif s == "gravel":
        lum = _grain(shape, rng, contrast=1.3, speckle=0.3, stone_px=stone)
        tracks = np.exp(-((np.abs(v) - 0.8) / 0.3) ** 2)[:, None]
        lum = lum * (1 - 0.15 * tracks) + 0.1 * tracks * (1 - lum)  # smoother, darker wheel tracks
        img = _rgb(lum, (grey * 1.15, grey, grey * 0.8))
        verge = np.clip((np.abs(v) - 3.0) / 1.0, 0, 1)[:, None] * (0.5 + 0.5 * _noise(shape, rng, 1.2))
        img = img * (1 - verge[..., None]) + _rgb(lum, (0.25, 0.4, 0.15)) * verge[..., None]
    elif s == "pavers":
        # Running bond: PAVER_M blocks, the long side along the road, every other row shifted
        # by half a block (the tile is a whole number of blocks); each block a little lighter
        # or darker. Chamfers and sand joints are box-filtered over the pixel: no aliasing.
        length, width = PAVER_M
        a = (np.arange(shape[0]) + 0.5)[:, None] / px  # m across from row 0
        row = np.floor(a / width).astype(int)
        b = u[None, :] + (row % 2) * length / 2  # m along, per row
        n = int(round(tile / length))
        blocks = 1 + 0.08 * np.clip(rng.standard_normal((int(row.max()) + 1, n)), -2.5, 2.5)
        lum = blocks[row, np.floor(b / length).astype(int) % n] * _grain(shape, rng, 0.45, 0.02)
        lum *= 1 + 0.2 * (_noise(shape, rng, 1.6) - 0.5)  # dirt and wear over many blocks
        dist = (np.abs(a - width * np.round(a / width)), np.abs(b - length * np.round(b / length)))
        for half, depth in ((0.018, 0.12), (0.006, 0.55)):  # chamfer, then the joint
            inside = [np.clip(np.minimum(d + 0.5 / px, half) - np.maximum(d - 0.5 / px, -half), 0, 1 / px) * px
                      for d in dist]
            lum *= 1 - depth * (1 - (1 - inside[0]) * (1 - inside[1]))
        red = rng.random() < 0.5  # brick red or grey concrete
        img = _rgb(lum, (grey * 1.3, grey * 0.82, grey * 0.68) if red else (grey * 1.02, grey, grey * 0.96))
    elif s == "wet_asphalt":
        lum = _grain(shape, rng, contrast=0.65, speckle=0.05)
        puddle = np.clip((_noise(shape, rng, 2.0) - 0.55) / 0.1, 0, 1)
        lum *= 1 - 0.35 * puddle
        img = _rgb(lum, (grey, grey, grey * 1.06))
        _markings(img, px, 8.0, rng, paint=150, wear=0.3)
    elif s == "dark_asphalt":
        lum = _grain(shape, rng, contrast=0.85, speckle=0.08)
        img = _rgb(lum, (grey, grey, grey * 1.03))
        _markings(img, px, tile, rng, paint=240, wear=0.1)
    else:
        raise ValueError(f"unknown surface {s!r}; allowed: {', '.join(SURFACES)}")
    return np.clip(img, 0, 255).astype(np.uint8)


def facade(size: int, rng: np.random.Generator) -> np.ndarray:
    """Building wall: tinted noise with a grid of dark windows."""
    base = tuple(rng.uniform(0.35, 0.85, 3))
    img = gravel(size, rng, base, contrast=0.6, speckle=0.02)
    n = int(rng.integers(3, 7))
    cell = size // n
    for i in range(n):
        for j in range(n):
            y0, x0 = i * cell + cell // 4, j * cell + cell // 4
            img[y0: y0 + cell // 2, x0: x0 + cell // 2] = (rng.uniform(0.05, 0.3, 3) * 255)
    return img


def stripes(size: int, rng: np.random.Generator) -> np.ndarray:
    """Speed-bump paint: yellow and black diagonal bands with noise."""
    noise = gravel(size, rng, (1.0, 1.0, 1.0), contrast=0.6).astype(float) / 255
    yy, xx = np.mgrid[0:size, 0:size]
    band = ((xx + yy) // (size // 8)) % 2 == 0
    colour = np.where(band[..., None], [0.9, 0.75, 0.1], [0.1, 0.1, 0.1])
    return np.clip(colour * noise * 255, 0, 255).astype(np.uint8)


def shadow_mask(size: int, rng: np.random.Generator, darkness: float, crown: bool) -> np.ndarray:
    """RGBA uint8 shadow: white, with an alpha that darkens the road by ``darkness``
    inside a soft-edged disk dappled by foliage gaps (``crown``) or a soft-edged
    rectangle (poles, walls, cars)."""
    c = (np.arange(size) + 0.5) / size * 2 - 1
    yy, xx = np.meshgrid(c, c, indexing="ij")
    if crown:
        r = np.hypot(xx, yy) * (1 + 0.3 * _noise((size, size), rng, 2.0))  # ragged, inside the box
        a = np.clip((1 - r) / 0.3, 0, 1)
        a *= 0.6 + 0.4 * np.clip((_noise((size, size), rng, 0.9) - 0.3) / 0.3, 0, 1)
    else:
        a = np.clip((1 - np.abs(xx)) / 0.3, 0, 1) * np.clip((1 - np.abs(yy)) / 0.3, 0, 1)
    a = a * a * (3 - 2 * a)  # smoothstep edges
    # MuJoCo blends both the top and the bottom face of a translucent box: two layers of
    # alpha 1 - sqrt(1 - d) darken by d.
    out = np.full((size, size, 4), 255, np.uint8)
    out[..., 3] = np.round(255 * (1 - np.sqrt(1 - darkness * a))).astype(np.uint8)
    return out


def _png(img: np.ndarray) -> bytes:
    code = cv2.COLOR_RGBA2BGRA if img.shape[-1] == 4 else cv2.COLOR_RGB2BGR
    ok, buf = cv2.imencode(".png", cv2.cvtColor(img, code))
    if not ok:
        raise RuntimeError("could not encode texture")
    return buf.tobytes()


# ---------------------------------------------------------------- style

@dataclass(frozen=True)
class SceneStyle:
    """One drive's draw: lighting (light_rgb and ambient_rgb in [0, 1] per channel, angles
    in degrees), atmosphere (m), road surface, shadows, traffic and parked cars. Counts
    (n_*) are filled in by ``scene_mjcf``; every field is JSON-able."""

    sky_horizon: tuple[float, float, float]
    light_dir: tuple[float, float, float]
    diffuse: float
    ambient: float
    fog_start_m: float
    fog_end_m: float
    density: float
    asphalt_grey: float
    surface: str
    slab_m: float  # slab length of concrete_slabs; 0 otherwise
    road_specular: float
    road_shininess: float
    light_elevation_deg: float
    light_azimuth_deg: float
    light_rgb: tuple[float, float, float]
    ambient_rgb: tuple[float, float, float]
    dusk: bool
    shadows: bool
    shadow_darkness: float  # fraction of the light a full shadow takes away; 0 without shadows
    traffic_ahead_per_km: float
    traffic_oncoming_per_km: float
    speed_ahead_mps: float
    speed_oncoming_mps: float
    parked_per_km: float
    n_shadows: int = 0
    n_ahead: int = 0
    n_oncoming: int = 0
    n_moving: int = 0
    n_parked: int = 0

    def record(self) -> dict[str, float | int | str | bool]:
        """Flat scalars for a table row: tuple fields become name_0, name_1, name_2."""
        out: dict[str, float | int | str | bool] = {}
        for k, v in dataclasses.asdict(self).items():
            out.update({f"{k}_{i}": x for i, x in enumerate(v)} if isinstance(v, tuple) else {k: v})
        return out


_SURFACE_LOOK = {  # grey range, specular range, shininess range
    "coarse_asphalt": ((0.3, 0.45), (0.1, 0.1), (0.1, 0.1)),
    "concrete_slabs": ((0.5, 0.66), (0.1, 0.15), (0.1, 0.2)),
    "patched_asphalt": ((0.3, 0.45), (0.1, 0.1), (0.1, 0.1)),
    "gravel": ((0.35, 0.5), (0.05, 0.05), (0.05, 0.05)),
    "wet_asphalt": ((0.13, 0.2), (0.5, 0.8), (0.6, 0.9)),
    "dark_asphalt": ((0.12, 0.2), (0.15, 0.2), (0.15, 0.25)),
    "pavers": ((0.4, 0.55), (0.1, 0.15), (0.1, 0.2)),
}


def draw_style(cfg: SceneConfig, rng: np.random.Generator) -> SceneStyle:
    """One drive's style. The legacy draws come first and in their old order; everything
    newer comes from a child generator, so ``plain(cfg)`` gives the old scene exactly."""
    elev = np.radians(rng.uniform(*cfg.light_elevation_deg))
    azim = rng.uniform(0, 2 * np.pi)
    overcast = rng.random()
    top = np.array([0.25, 0.45, 0.85]) * (1 - overcast) + np.array([0.6, 0.62, 0.65]) * overcast
    horizon = np.clip(top + rng.uniform(0.15, 0.35), 0, 1)
    bright = rng.uniform(*cfg.brightness)
    start = rng.uniform(*cfg.fog_start_m)
    end = start + rng.uniform(*cfg.fog_span_m)
    density = rng.uniform(*cfg.roadside_density)
    grey = rng.uniform(0.28, 0.5)

    aux = rng.spawn(1)[0]  # a fixed number of draws, whatever is switched on
    surface = str(cfg.surfaces[int(aux.integers(len(cfg.surfaces)))])
    u_look = aux.random(3)
    slab = aux.uniform(*cfg.slab_length_m)
    is_dusk, dusk_elev, dusk_f, warm = aux.random() < cfg.dusk_share, *aux.random(3)
    is_sunny, sun_elev, sun_azim, u_dark = aux.random() < cfg.shadow_share, *aux.random(3)
    traffic = [aux.uniform(*r) for r in (cfg.traffic_ahead_per_km, cfg.traffic_oncoming_per_km,
                                         cfg.traffic_speed_mps, cfg.traffic_speed_mps, cfg.parked_per_km)]

    spec = shin = 0.1
    if surface != "fine_asphalt":
        (g, s, h) = _SURFACE_LOOK[surface]
        grey, spec, shin = (lo + u * (hi - lo) for (lo, hi), u in zip((g, s, h), u_look, strict=True))
    diffuse, ambient = 0.7 * bright, 0.35 * bright
    light_rgb, ambient_rgb = (diffuse, diffuse, 0.95 * diffuse), (ambient,) * 3
    if is_sunny:  # sideways sun: the shadows of roadside objects fall across the road
        elev = np.radians(_lerp(cfg.shadow_elevation_deg, sun_elev))
        azim = np.pi / 2 + np.pi * (sun_azim > 0.5) + (2 * sun_azim % 1 - 0.5) * np.pi / 2
    if is_dusk:  # low, warm, dim sun; a glowing horizon; bluish ambient
        elev = np.radians(_lerp(cfg.dusk_elevation_deg, dusk_elev))
        f = _lerp(cfg.dusk_light, dusk_f)
        diffuse, ambient = diffuse * f, ambient * f
        light_rgb = (diffuse, diffuse * (0.62 + 0.15 * warm), diffuse * (0.38 + 0.15 * warm))
        ambient_rgb = (ambient * 0.85, ambient * 0.9, ambient * 1.1)
        glow = np.array([0.95, 0.58, 0.36]) * (1 - warm) + np.array([0.42, 0.4, 0.52]) * warm
        horizon = np.clip(glow * (0.55 + 0.5 * f), 0, 1)
    light = (-np.cos(elev) * np.cos(azim), -np.cos(elev) * np.sin(azim), -np.sin(elev))
    darkness = _lerp(cfg.shadow_darkness, u_dark) * (0.6 if is_dusk else 1.0) if is_sunny else 0.0
    return SceneStyle(
        sky_horizon=tuple(float(c) for c in horizon), light_dir=tuple(float(c) for c in light),
        diffuse=float(diffuse), ambient=float(ambient), fog_start_m=float(start), fog_end_m=float(end),
        density=float(density), asphalt_grey=float(grey), surface=surface,
        slab_m=float(slab) if surface == "concrete_slabs" else 0.0,
        road_specular=float(spec), road_shininess=float(shin),
        light_elevation_deg=float(np.degrees(elev)), light_azimuth_deg=float(np.degrees(azim) % 360),
        light_rgb=tuple(float(c) for c in light_rgb), ambient_rgb=tuple(float(c) for c in ambient_rgb),
        dusk=bool(is_dusk), shadows=bool(is_sunny), shadow_darkness=float(darkness),
        traffic_ahead_per_km=float(traffic[0]), traffic_oncoming_per_km=float(traffic[1]),
        speed_ahead_mps=float(traffic[2]), speed_oncoming_mps=float(traffic[3]), parked_per_km=float(traffic[4]),
    )


def _lerp(lo_hi: tuple[float, float], u: float) -> float:
    return float(lo_hi[0] + u * (lo_hi[1] - lo_hi[0]))


# ---------------------------------------------------------------- static objects

class Caster(NamedTuple):
    """Something that casts a shadow: a ``crown`` (ellipsoid of radii size at height h),
    a ``bar`` (vertical post of height h, width size[0]) or a ``box`` (footprint half
    sizes size[:2], height h). Position (x, y) of its foot, in m."""

    kind: str
    x: float
    y: float
    h: float
    size: tuple[float, ...]


def _roadside(length_m: float, style: SceneStyle, rng: np.random.Generator) -> tuple[list[str], list[Caster]]:
    geoms: list[str] = []
    casters: list[Caster] = []
    if style.density <= 0:
        return geoms, casters
    for side in (1, -1):
        x = rng.uniform(0, 5)
        while x < length_m + 200:
            kind = rng.choice(["tree", "pole", "building", "hedge", "sign"], p=[0.4, 0.2, 0.2, 0.1, 0.1])
            y = side * rng.uniform(6.0, 14.0)
            leaves = f"leaves{int(rng.integers(2))}"
            if kind == "tree":
                h = rng.uniform(3, 9)
                geoms.append(el("geom", type="cylinder", size=(rng.uniform(0.1, 0.3), h / 2),
                                pos=(x, y, h / 2), material="bark"))
                crown = (rng.uniform(1, 2.5), rng.uniform(1, 2.5), rng.uniform(1.5, 3))
                geoms.append(el("geom", type="ellipsoid", size=crown, pos=(x, y, h), material=leaves))
                casters.append(Caster("crown", x, y, h, crown))
            elif kind == "pole":
                h = rng.uniform(5, 9)
                geoms.append(el("geom", type="cylinder", size=(0.12, h / 2), pos=(x, side * 4.8, h / 2),
                                material="concrete"))
                casters.append(Caster("bar", x, side * 4.8, h, (0.3,)))
            elif kind == "building":
                size = (rng.uniform(4, 12), rng.uniform(4, 10), rng.uniform(3, 12))
                y = side * (rng.uniform(14, 30) + size[1])
                geoms.append(el("geom", type="box", size=size, pos=(x, y, size[2]),
                                material=f"facade{int(rng.integers(3))}"))
                casters.append(Caster("box", x, y, 2 * size[2], size[:2]))
            elif kind == "hedge":
                size = (rng.uniform(3, 10), 0.5, rng.uniform(0.5, 1.2))
                hy = side * rng.uniform(6, 9)
                geoms.append(el("geom", type="box", size=size, pos=(x, hy, 0.5), material=leaves))
                casters.append(Caster("box", x, hy, 0.5 + size[2], size[:2]))
            else:
                geoms.append(el("geom", type="box", size=(0.05, 0.5, 0.4), pos=(x, side * 5.0, 2.0),
                                material="sign"))
                geoms.append(el("geom", type="cylinder", size=(0.04, 1.0), pos=(x, side * 5.0, 1.0),
                                material="concrete"))
                casters.append(Caster("bar", x, side * 5.0, 2.4, (0.5,)))
            x += rng.exponential(10.0 / style.density) + 1.0
    return geoms, casters


def _defect_geoms(events: pd.DataFrame, track_m: float) -> list[str]:
    """Visible bumps (half-buried ellipsoids across the road) and potholes (dark patches
    under the affected tracks)."""
    geoms = []
    for e in events.itertuples():
        length, xc = e.x_end - e.x_start, (e.x_start + e.x_end) / 2
        if e.label == "bump":
            geoms.append(el("geom", type="ellipsoid", size=(length / 2, ROAD_WIDTH_M / 2 - 0.3, e.amplitude_m),
                            pos=(xc, 0, 0), material="hump" if e.kind == "hump" else "bump"))
        elif e.label == "pothole":
            yc, half_width = {"left": (track_m / 2, 0.45), "right": (-track_m / 2, 0.45),
                              "both": (0.0, track_m / 2 + 0.45)}[e.tracks]
            geoms.append(el("geom", type="box", size=(length / 2, half_width, 0.002), pos=(xc, yc, 0.001),
                            material="pothole"))
    return geoms


_PAINT = np.array([[0.85, 0.85, 0.83], [0.62, 0.63, 0.65], [0.33, 0.34, 0.36], [0.1, 0.1, 0.11],
                   [0.1, 0.13, 0.3], [0.55, 0.08, 0.06], [0.15, 0.3, 0.6], [0.45, 0.38, 0.28], [0.12, 0.25, 0.14]])
_PAINT_P = np.array([0.22, 0.2, 0.15, 0.15, 0.07, 0.08, 0.06, 0.04, 0.03])
_GLASS = (0.1, 0.11, 0.13, 1.0)
_BAND = 0.28  # lower fraction of a vehicle body texture that is dark: wheels and underbody


def vehicle_texture(size: int, rng: np.random.Generator) -> np.ndarray:
    """Light paint noise with a dark band at the bottom (box faces map the texture's last
    rows to their bottom): the wheels and underbody, without a geom of their own. Never
    darker than 0.3, so that even black paint does not render as the sky key."""
    img = gravel(size, rng, (1.0, 1.0, 1.0), contrast=0.25, speckle=0.0).astype(float)
    img[int(round(size * (1 - _BAND))):] *= 0.3
    return np.clip(img, 0, 255).astype(np.uint8)


def vehicle_parts(kind: str, rng: np.random.Generator, facing: int) -> tuple[float, list[tuple]]:
    """Half length (m) and two boxes (offset, half size, rgba, material) of a ``car``,
    ``van`` or ``truck`` standing on the ground at the origin, its front towards
    ``facing`` (+1: +x). The lower box carries the wheels in its texture."""
    paint = (*_PAINT[rng.choice(len(_PAINT), p=_PAINT_P)], 1.0)
    if kind == "car":
        ln, w = rng.uniform(4.0, 4.8), rng.uniform(1.72, 1.9)
        lower = ((0, 0, 0.5), (ln / 2, w / 2, 0.44), paint, "vehicle")  # 0.06-0.94 m
        upper = ((-0.08 * ln * facing, 0, 1.17), (0.27 * ln, 0.44 * w, 0.23), _GLASS, "vehicle_top")
    elif kind == "van":
        ln, w = rng.uniform(4.8, 5.6), rng.uniform(1.9, 2.05)
        lower = ((0, 0, 0.6), (ln / 2, w / 2, 0.55), paint, "vehicle")  # 0.05-1.15 m
        upper = ((-0.05 * ln * facing, 0, 1.6), (0.42 * ln, 0.49 * w, 0.45), paint, "vehicle_top")
    else:  # the cab, and the cargo box behind it
        ln, w = rng.uniform(7.5, 10.0), 2.45
        cargo = (*_PAINT[int(rng.integers(3))], 1.0)
        lower = ((facing * (ln / 2 - 0.9), 0, 1.35), (0.9, w / 2, 1.3), paint, "vehicle")  # 0.05-2.65 m
        upper = ((-0.95 * facing, 0, 1.65), (ln / 2 - 0.95, w / 2, 1.55), cargo, "vehicle")  # 0.1-3.2 m
    return ln / 2, [lower, upper]


def _vehicle_geoms(parts: list[tuple], at: tuple[float, float]) -> list[str]:
    return [el("geom", type="box", size=size, pos=(at[0] + off[0], at[1] + off[1], off[2]),
               material=mat, rgba=rgba) for off, size, rgba, mat in parts]


def _parked(length_m: float, style: SceneStyle, casters: list[Caster],
            rng: np.random.Generator) -> tuple[list[str], list[Caster]]:
    """Cars and vans parked on the verge edge, clear of poles, signs and each other."""
    n = int(rng.poisson(style.parked_per_km * (length_m + 100) / 1000))
    posts = [(c.x, np.sign(c.y)) for c in casters if c.kind == "bar"]
    taken: list[tuple[float, float, float]] = []
    geoms, out = [], []
    for _ in range(n):
        x, side = rng.uniform(10, length_m + 100), float(rng.choice([-1, 1]))
        half, parts = vehicle_parts("van" if rng.random() < 0.15 else "car", rng, facing=1)
        y = side * (ROAD_WIDTH_M / 2 + rng.uniform(0.5, 0.85))
        if any(s == side and abs(px - x) < half + 0.6 for px, s in posts) or \
                any(s == side and abs(tx - x) < half + th + 1.0 for tx, s, th in taken):
            continue
        taken.append((x, side, half))
        geoms += _vehicle_geoms(parts, (x, y))
        out.append(Caster("box", x, y, max(p[0][2] + p[1][2] for p in parts), (half, parts[0][1][1])))
    return geoms, out


def _shadows(casters: list[Caster], light_dir: tuple[float, float, float],
             rng: np.random.Generator) -> list[str]:
    """One soft shadow patch per caster whose shadow reaches the road, for a sun along
    ``light_dir``: a rotated thin box with a crown or bar mask, just above the road."""
    dx, dy, dz = light_dir
    s = np.array([dx, dy]) / max(-dz, 1e-3)  # ground shift per metre of height
    ls = float(np.hypot(*s))
    u = s / ls if ls > 1e-6 else np.array([1.0, 0.0])
    theta = float(np.arctan2(u[1], u[0]))
    geoms = []
    for c in casters:
        foot = np.array([c.x, c.y])
        if c.kind == "crown":
            b = (c.size[0] + c.size[1]) / 2
            centre, half = foot + c.h * s, (float(np.hypot(b, c.size[2] * ls)), b)
            mat = f"shadow_crown{int(rng.integers(3))}"
        else:
            if c.kind == "bar":
                along, across = c.size[0] / 2, c.size[0] / 2
            else:
                along = c.size[0] * abs(u[0]) + c.size[1] * abs(u[1])
                across = c.size[0] * abs(u[1]) + c.size[1] * abs(u[0])
            centre, half = foot + c.h * s / 2, (c.h * ls / 2 + along, across)
            mat = "shadow_bar"
            if abs(u[1]) > 0.3:  # keep only the part over the road and a metre beside it
                t = np.sort([(-ROAD_WIDTH_M / 2 - 1 - centre[1]) / u[1], (ROAD_WIDTH_M / 2 + 1 - centre[1]) / u[1]])
                lo, hi = max(t[0], -half[0]), min(t[1], half[0])
                if hi <= lo:
                    continue
                centre, half = centre + (lo + hi) / 2 * u, ((hi - lo) / 2, half[1])
        # Only where the shadow's core (inside its soft edge) reaches onto the road.
        reach_y = 0.7 * (half[0] * abs(u[1]) + half[1] * abs(u[0]))
        if abs(centre[1]) - reach_y < ROAD_WIDTH_M / 2 and half[0] > 0.05:
            geoms.append(el("geom", type="box", size=(half[0], half[1], 0.001),
                            pos=(centre[0], centre[1], SHADOW_Z_M), euler=(0.0, 0.0, np.degrees(theta)),
                            material=mat))
    return geoms


# ---------------------------------------------------------------- moving traffic

TRAFFIC_BEHIND_M = 20.0  # the traffic ring starts this far behind the ego car
CULL_BEHIND_M = 10.0  # as CulledView: vehicles more than this behind are not drawn
MERGE_GAP_M = (15.0, 24.0)  # a merging car is in the ego's lane beyond 24 m, beside it within 15 m
_TRAFFIC_HEAD = 6  # ring_m, behind_m, ahead_m, merge near, merge far, lane y; then 5 per vehicle


def _traffic(style: SceneStyle, cfg: SceneConfig, rng: np.random.Generator) -> tuple[str, str, int, int]:
    """Mocap bodies of the moving vehicles, the <custom> block that describes their motion
    to ``Traffic.from_model``, and the counts ahead and oncoming.

    Vehicles sit on a ring of ``ring_m`` that follows the ego car (a periodic stream,
    wrapped behind the car and beyond the draw distance, where no one sees it). All
    vehicles of one direction share a speed, so they never run into each other. Half of
    those going the ego's way drive in its lane when far ahead and move to the lane beside
    it when near: an ego that is faster overtakes them, a faster one cuts in ahead of it."""
    ring = max(400.0, cfg.draw_distance_m + TRAFFIC_BEHIND_M + 60.0)
    rows, bodies, counts = [], [], []
    for direction, per_km, speed in ((1, style.traffic_ahead_per_km, style.speed_ahead_mps),
                                     (-1, style.traffic_oncoming_per_km, style.speed_oncoming_mps)):
        n = min(int(rng.poisson(per_km * ring / 1000)), int(ring // 16))
        counts.append(n)
        if n == 0:
            continue
        vehicles = [vehicle_parts(str(rng.choice(["car", "van", "truck"], p=[0.75, 0.15, 0.1])), rng, direction)
                    for _ in range(n)]
        halves = np.array([h for h, _ in vehicles])
        need = halves + np.roll(halves, -1) + 5.0  # bumper-to-bumper gap of 5 m at least
        slack = rng.exponential(1.0, n)
        gaps = need + (ring - need.sum()) * slack / slack.sum()
        x0 = (rng.uniform(0, ring) + np.concatenate([[0.0], np.cumsum(gaps)[:-1]])) % ring
        for x, (half, parts) in zip(x0, vehicles, strict=True):
            merge = direction > 0 and rng.random() < 0.5
            y = direction * LANE_Y_M + rng.uniform(-0.2, 0.2)
            i = len(rows)
            rows.append((x, y, direction * speed, float(merge), half))
            bodies.append(el("body", *_vehicle_geoms(parts, (0.0, 0.0)), name=f"traffic{i}", mocap=True,
                             pos=(x, y, 0.0)))
    if not rows:
        return "", "", 0, 0
    head = (ring, TRAFFIC_BEHIND_M, cfg.draw_distance_m, *MERGE_GAP_M, LANE_Y_M)
    data = [float(v) for v in head] + [float(v) for r in rows for v in r]
    custom = el("custom", el("numeric", name="traffic", data=data))
    return "\n    ".join(bodies), custom, counts[0], counts[1]


class Traffic:
    """Where the moving vehicles are at time t (s) for the ego car at x_ego (m), and how
    to put them into a MuJoCo model: set their mocap positions and hide the far ones."""

    def __init__(self, table: np.ndarray, mocap: np.ndarray, geom_ids: np.ndarray, geom_owner: np.ndarray):
        head, rows = table[:_TRAFFIC_HEAD], table[_TRAFFIC_HEAD:].reshape(-1, 5)
        self.ring, self.behind, self.ahead, self.near, self.far, self.lane_y = head
        self.x0, self.y, self.speed, self.merge, self.half = rows.T
        self.merge = self.merge > 0.5
        self.mocap, self.geom_ids, self.geom_owner = mocap, geom_ids, geom_owner

    @classmethod
    def from_model(cls, model) -> Traffic | None:
        """The traffic described in ``model`` (built from ``scene_mjcf``), or None."""
        names = {model.numeric(i).name for i in range(model.nnumeric)}
        if "traffic" not in names:
            return None
        table = np.asarray(model.numeric("traffic").data, dtype=float)
        n = (table.size - _TRAFFIC_HEAD) // 5
        bodies = np.array([model.body(f"traffic{i}").id for i in range(n)], dtype=int)  # increasing
        geom_ids = np.flatnonzero(np.isin(model.geom_bodyid, bodies))
        owner = np.searchsorted(bodies, model.geom_bodyid[geom_ids])
        return cls(table, model.body_mocapid[bodies], geom_ids, owner)

    def positions(self, t: float, x_ego: float) -> np.ndarray:
        """(n, 2) x, y (m) of each vehicle's centre at time t with the ego car at x_ego."""
        start = x_ego - self.behind
        x = start + np.mod(self.x0 + self.speed * t - start, self.ring)
        s = np.clip((self.far - (x - x_ego)) / (self.far - self.near), 0.0, 1.0)
        y = np.where(self.merge, (self.y - self.lane_y) + self.lane_y * s * s * (3 - 2 * s), self.y)
        return np.column_stack([x, y])

    def visible(self, x: np.ndarray, x_ego: float) -> np.ndarray:
        """Whether a vehicle at x is within the draw window, like CulledView's."""
        return (x + self.half > x_ego - CULL_BEHIND_M) & (x - self.half < x_ego + self.ahead)

    def place(self, model, data, t: float, x_ego: float, hidden_group: int) -> None:
        """Move the mocap bodies to time t (call before the step's kinematics) and put
        the geoms of vehicles outside the draw window into ``hidden_group``."""
        xy = self.positions(t, x_ego)
        data.mocap_pos[self.mocap, :2] = xy
        shown = self.visible(xy[:, 0], x_ego)
        model.geom_group[self.geom_ids] = np.where(shown[self.geom_owner], 0, hidden_group)


# ---------------------------------------------------------------- assembly

class SceneParts(NamedTuple):
    """MJCF snippets of a scene: ``visual``, ``asset`` and ``world`` go into their
    elements, ``bodies`` (moving vehicles) into the worldbody after the car, ``custom``
    after the worldbody; ``assets`` are the PNGs they reference and ``style`` the drawn
    style with its counts filled in."""

    visual: str
    asset: str
    world: str
    assets: dict[str, bytes]
    bodies: str
    custom: str
    style: SceneStyle


def scene_mjcf(length_m: float, events: pd.DataFrame, track_m: float, style: SceneStyle,
               cfg: SceneConfig, rng: np.random.Generator, offscreen: tuple[int, int] = (640, 480),
               ) -> SceneParts:
    """The scene of a drive on a road of ``length_m``.

    ``offscreen`` (px) sizes the render buffer: keep it at the camera's size, since
    software GL clears the whole buffer every frame. The legacy textures and roadside
    draw from ``rng`` in their old order; other road surfaces, parked cars, shadows and
    traffic from children of it, so switching one of them changes nothing else."""
    n = cfg.texture_px
    legacy = road_texture(n, rng, style.asphalt_grey)  # drawn always: the rest of the scene stays put
    textures = {
        "road": legacy if style.surface == "fine_asphalt" else surface_texture(style, n, rng.spawn(1)[0]),
        "grass": gravel(n, rng, (0.25, 0.45, 0.15), contrast=0.9, speckle=0.05),
        "bark": gravel(n // 2, rng, (0.35, 0.25, 0.15), contrast=0.8),
        "leaves0": gravel(n // 2, rng, (0.15, 0.4, 0.12), contrast=1.0, speckle=0.1),
        "leaves1": gravel(n // 2, rng, (0.3, 0.45, 0.1), contrast=1.0, speckle=0.1),
        "concrete": gravel(n // 2, rng, (0.6, 0.6, 0.58), contrast=0.5),
        "sign": gravel(n // 4, rng, (0.8, 0.2, 0.15), contrast=0.4),
        "pothole": gravel(n // 2, rng, (0.12, 0.11, 0.1), contrast=1.2, speckle=0.15),
        "bump": stripes(n // 2, rng),
        "hump": gravel(n // 2, rng, (0.55, 0.5, 0.45), contrast=0.9, speckle=0.1),
        **{f"facade{i}": facade(n // 2, rng) for i in range(3)},
    }
    roadside, casters = _roadside(length_m, style, rng)
    park_rng, shadow_rng, traffic_rng, tex_rng = rng.spawn(4)
    parked, parked_casters = _parked(length_m, style, casters, park_rng)
    shadows = _shadows(casters + parked_casters, style.light_dir, shadow_rng) if style.shadows else []
    bodies, custom, n_ahead, n_oncoming = _traffic(style, cfg, traffic_rng)
    extra = {}
    if shadows:
        m = max(32, n // 8)
        extra.update({f"shadow_crown{i}": shadow_mask(m, tex_rng, style.shadow_darkness, True) for i in range(3)})
        extra["shadow_bar"] = shadow_mask(m, tex_rng, style.shadow_darkness, False)
    if parked or bodies:
        extra["vehicle"] = vehicle_texture(max(16, n // 8), tex_rng)
        extra["vehicle_top"] = gravel(max(16, n // 8), tex_rng, (1.0, 1.0, 1.0), contrast=0.25, speckle=0.0)

    repeat = {"road": 1 / ROAD_TEXTURE_M, "grass": 0.25}
    mats = []
    for k in textures:
        rep = repeat.get(k, 0.5)
        rep, spec, shin = (rep, rep), 0.1, 0.1
        if k == "road" and style.surface != "fine_asphalt":
            rep = (2 / surface_tile_m(style), 2 / ROAD_TEXTURE_M)  # one tile exactly across the road
            spec, shin = style.road_specular, style.road_shininess
        mats.append(el("texture", name=k, type="2d", file=f"{k}.png"))
        mats.append(el("material", name=k, texture=k, texrepeat=rep, texuniform=True,
                       specular=spec, shininess=shin))
    for k in extra:
        if k.startswith("shadow"):
            mats.append(el("texture", name=k, type="2d", file=f"{k}.png", nchannel=4))
            mats.append(el("material", name=k, texture=k, rgba=(0.02, 0.025, 0.045, 0.99), specular=0.0,
                           shininess=0.0))
        else:
            mats.append(el("texture", name=k, type="2d", file=f"{k}.png"))
            mats.append(el("material", name=k, texture=k, specular=0.5, shininess=0.6))
    assets = {f"{k}.png": _png(v) for k, v in {**textures, **extra}.items()}
    asset = "".join(mats)
    extent = 100.0  # the model's <statistic extent>; map distances are in its units
    fog = (*style.sky_horizon, 1.0)
    visual = "".join([
        el("global", offwidth=offscreen[0], offheight=offscreen[1]),
        el("quality", shadowsize=0, numslices=10, numstacks=5, numquads=1),
        el("map", znear=0.2 / extent, zfar=600 / extent, fogstart=style.fog_start_m / extent,
           fogend=style.fog_end_m / extent),
        el("rgba", fog=fog, haze=fog),
        el("headlight", ambient=style.ambient_rgb, diffuse=(0.4 * style.diffuse,) * 3, specular=(0, 0, 0)),
    ])
    half_len = (length_m + 400) / 2
    world = [
        el("light", directional=True, pos=(0, 0, 100), dir=style.light_dir, castshadow=False,
           diffuse=style.light_rgb),
        el("geom", name="road", type="plane", size=(half_len, ROAD_WIDTH_M / 2, PLANE_GRID_M),
           pos=(half_len - 100, 0, 0), material="road"),
        # Verges left and right of the road, not under it: overdraw costs software GL.
        *(el("geom", name=f"verge{i}", type="plane", size=(half_len, VERGE_M / 2, PLANE_GRID_M),
             pos=(half_len - 100, side * (ROAD_WIDTH_M + VERGE_M) / 2, -0.01), material="grass")
          for i, side in enumerate((1, -1))),
        *_defect_geoms(events, track_m),
        *roadside,
        *parked,
        *shadows,
    ]
    style = dataclasses.replace(style, n_shadows=len(shadows), n_ahead=n_ahead, n_oncoming=n_oncoming,
                                n_moving=n_ahead + n_oncoming, n_parked=len(parked) // 2)
    return SceneParts(visual, asset, "\n    ".join(world), assets, bodies, custom, style)
