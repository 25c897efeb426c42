"""The visible world: procedural textures, roadside objects, lighting, sky and fog.

Optical flow needs texture at every scale, so the road, verge and objects carry seeded
1/f noise (several octaves, gravel-like speckle) instead of MuJoCo's builtin marks.
Nothing here collides: the physics of the road lives in the tyre model, so every geom
is visual only (contype 0). Style is drawn from the seed so no two drives look alike.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
import pandas as pd

from sim.mjcf import el

ROAD_WIDTH_M = 8.0  # three 2.6 m lanes between edge lines; the car drives on y = 0
ROAD_TEXTURE_M = 8.0  # one road texture tile covers 8 m x 8 m
VERGE_M = 400.0  # width of the grass on each side
PLANE_GRID_M = 50.0  # render grid of the ground planes; a fine grid costs software GL dearly


@dataclass(frozen=True)
class SceneConfig:
    """Scene variation ranges. Distances in m; density is objects per 10 m per side."""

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


def fractal_noise(size: int, rng: np.random.Generator, beta: float = 1.6) -> np.ndarray:
    """Periodic 1/f^beta noise in [0, 1], shape (size, size): tiles without seams."""
    white = rng.standard_normal((size, size))
    f = np.hypot(*np.meshgrid(np.fft.fftfreq(size), np.fft.fftfreq(size), indexing="ij"))
    f[0, 0] = 1.0
    img = np.real(np.fft.ifft2(np.fft.fft2(white) / f**beta))
    img = (img - img.min()) / (np.ptp(img) + 1e-12)
    return img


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
    """Asphalt tile of ROAD_TEXTURE_M metres with edge lines and dashed lane lines."""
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


def _png(img: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    if not ok:
        raise RuntimeError("could not encode texture")
    return buf.tobytes()


@dataclass(frozen=True)
class SceneStyle:
    """One drive's draw of lighting and atmosphere."""

    sky_horizon: tuple[float, float, float]
    light_dir: tuple[float, float, float]
    diffuse: float
    ambient: float
    fog_start_m: float
    fog_end_m: float
    density: float
    asphalt_grey: float


def draw_style(cfg: SceneConfig, rng: np.random.Generator) -> SceneStyle:
    elev = np.radians(rng.uniform(*cfg.light_elevation_deg))
    azim = rng.uniform(0, 2 * np.pi)
    light = (-np.cos(elev) * np.cos(azim), -np.cos(elev) * np.sin(azim), -np.sin(elev))
    overcast = rng.random()
    top = np.array([0.25, 0.45, 0.85]) * (1 - overcast) + np.array([0.6, 0.62, 0.65]) * overcast
    horizon = np.clip(top + rng.uniform(0.15, 0.35), 0, 1)
    bright = rng.uniform(*cfg.brightness)
    start = rng.uniform(*cfg.fog_start_m)
    return SceneStyle(
        sky_horizon=tuple(horizon), light_dir=tuple(light),
        diffuse=0.7 * bright, ambient=0.35 * bright, fog_start_m=start,
        fog_end_m=start + rng.uniform(*cfg.fog_span_m), density=rng.uniform(*cfg.roadside_density),
        asphalt_grey=rng.uniform(0.28, 0.5),
    )


def _roadside(length_m: float, style: SceneStyle, rng: np.random.Generator) -> list[str]:
    geoms = []
    if style.density <= 0:
        return geoms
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
            elif kind == "pole":
                h = rng.uniform(5, 9)
                geoms.append(el("geom", type="cylinder", size=(0.12, h / 2), pos=(x, side * 4.8, h / 2),
                                material="concrete"))
            elif kind == "building":
                size = (rng.uniform(4, 12), rng.uniform(4, 10), rng.uniform(3, 12))
                y = side * (rng.uniform(14, 30) + size[1])
                geoms.append(el("geom", type="box", size=size, pos=(x, y, size[2]),
                                material=f"facade{int(rng.integers(3))}"))
            elif kind == "hedge":
                size = (rng.uniform(3, 10), 0.5, rng.uniform(0.5, 1.2))
                geoms.append(el("geom", type="box", size=size, pos=(x, side * rng.uniform(6, 9), 0.5),
                                material=leaves))
            else:
                geoms.append(el("geom", type="box", size=(0.05, 0.5, 0.4), pos=(x, side * 5.0, 2.0),
                                material="sign"))
                geoms.append(el("geom", type="cylinder", size=(0.04, 1.0), pos=(x, side * 5.0, 1.0),
                                material="concrete"))
            x += rng.exponential(10.0 / style.density) + 1.0
    return geoms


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


def scene_mjcf(length_m: float, events: pd.DataFrame, track_m: float, style: SceneStyle,
               cfg: SceneConfig, rng: np.random.Generator, offscreen: tuple[int, int] = (640, 480),
               ) -> tuple[str, str, str, dict[str, bytes]]:
    """(visual, asset, worldbody) XML snippets and the PNG assets they reference.

    ``offscreen`` (px) sizes the render buffer: keep it at the camera's size, since
    software GL clears the whole buffer every frame."""
    n = cfg.texture_px
    textures = {
        "road": road_texture(n, rng, style.asphalt_grey),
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
    assets = {f"{k}.png": _png(v) for k, v in textures.items()}
    repeat = {"road": 1 / ROAD_TEXTURE_M, "grass": 0.25}
    mats = []
    for k in textures:
        rep = repeat.get(k, 0.5)
        mats.append(el("texture", name=k, type="2d", file=f"{k}.png"))
        mats.append(el("material", name=k, texture=k, texrepeat=(rep, rep), texuniform=True,
                       specular=0.1, shininess=0.1))
    asset = "".join(mats)
    extent = 100.0  # the model's <statistic extent>; map distances are in its units
    fog = (*style.sky_horizon, 1.0)
    visual = "".join([
        el("global", offwidth=offscreen[0], offheight=offscreen[1]),
        el("quality", shadowsize=0, numslices=10, numstacks=5, numquads=1),
        el("map", znear=0.2 / extent, zfar=600 / extent, fogstart=style.fog_start_m / extent,
           fogend=style.fog_end_m / extent),
        el("rgba", fog=fog, haze=fog),
        el("headlight", ambient=(style.ambient,) * 3, diffuse=(0.4 * style.diffuse,) * 3, specular=(0, 0, 0)),
    ])
    half_len = (length_m + 400) / 2
    world = [
        el("light", directional=True, pos=(0, 0, 100), dir=style.light_dir, castshadow=False,
           diffuse=(style.diffuse, style.diffuse, 0.95 * style.diffuse)),
        el("geom", name="road", type="plane", size=(half_len, ROAD_WIDTH_M / 2, PLANE_GRID_M),
           pos=(half_len - 100, 0, 0), material="road"),
        # Verges left and right of the road, not under it: overdraw costs software GL.
        *(el("geom", name=f"verge{i}", type="plane", size=(half_len, VERGE_M / 2, PLANE_GRID_M),
             pos=(half_len - 100, side * (ROAD_WIDTH_M + VERGE_M) / 2, -0.01), material="grass")
          for i, side in enumerate((1, -1))),
        *_defect_geoms(events, track_m),
        *_roadside(length_m, style, rng),
    ]
    return visual, asset, "\n    ".join(world), assets
