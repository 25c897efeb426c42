"""Tyre model: a radial spring-damper riding on the rigid-ring envelope of the road.

MuJoCo contacts between a wheel and a heightfield chatter (DESIGN.md measured 0.85 g of
spurious acc_z), so the tyre is modelled the way ride-comfort codes do it: the wheel
centre follows the envelope a rigid ring of radius R traces over the profile (so it
bridges a short pothole and climbs a bump's edge), and the tyre pushes along the
envelope's normal with force k_t * deflection + c_t * deflection rate, never pulling.
"""

from __future__ import annotations

import numpy as np


def ring_envelope(z: np.ndarray, dx: float, radius: float) -> np.ndarray:
    """Height (m) of the lowest point of a rigid ring of ``radius`` (m) resting on the
    profile ``z`` (m, spacing dx m) above each sample: centre height minus radius."""
    k = int(np.floor(radius / dx))
    offsets = np.arange(-k, k + 1)
    drop = radius - np.sqrt(np.maximum(radius**2 - (offsets * dx) ** 2, 0.0))
    padded = np.pad(z, k, mode="edge")
    out = np.full(z.shape, -np.inf)
    for off, d in zip(offsets, drop, strict=True):
        np.maximum(out, padded[k + off: k + off + z.size] - d, out=out)
    return out


def tyre_force(deflection: np.ndarray, rate: np.ndarray, k: float, c: float) -> np.ndarray:
    """Radial tyre force (N) for deflection (m, > 0 compressed) and its rate (m/s)."""
    force = k * deflection + c * rate
    return np.where(deflection > 0, np.maximum(force, 0.0), 0.0)
