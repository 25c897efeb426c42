"""Free-decay tests of a vehicle: body bounce and wheel hop, measured in the simulator.

The car stands on a flat road; the body (or one wheel) is displaced and released, and a
damped sinusoid is fitted to the response. The fitted damped frequency (Hz) and damping
ratio are what a ride engineer would read off a drop test.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
import pandas as pd
from scipy.optimize import curve_fit

from sim.drive import DriveSpec, SimConfig, _Car, _euler, build_model
from sim.road import Road, events_frame
from sim.scene import SceneConfig
from sim.vehicle import CORNERS, Camera, VehicleParams


@dataclass(frozen=True)
class Mode:
    freq_hz: float  # damped natural frequency
    damping_ratio: float


def flat_road(length_m: float = 60.0, dx: float = 0.02) -> Road:
    x = np.arange(int(length_m / dx) + 1) * dx
    return Road(x=x, z=np.zeros((2, x.size)), segments=pd.DataFrame(), events=events_frame([]))


def free_decay(v: VehicleParams, *, body_m: float = 0.0, wheel_m: float = 0.0,
               duration_s: float = 3.0, sim: SimConfig | None = None) -> pd.DataFrame:
    """Release the car at rest with the body raised by ``body_m`` (m) and the front-left
    wheel raised by ``wheel_m`` (m). Returns t (s), heave (m), pitch (rad) and the
    front-left tyre deflection change (m) at the physics rate."""
    sim = sim or SimConfig(speed_gain=0.0, lateral_stiffness=0.0)
    road = flat_road()
    spec = DriveSpec(vehicle=v, speed_mps=0.0, duration_s=duration_s, seed=0)
    model = build_model(spec, road, Camera(width=64, height=48), SceneConfig(roadside_density=(0, 0)),
                        sim, np.random.default_rng(0))
    data = mujoco.MjData(model)
    car = _Car(model, v, road, sim)
    mujoco.mj_forward(model, data)
    z0 = data.qpos[2]
    data.qpos[2] += body_m
    # Raising the wheel relative to the body compresses its spring by the same amount.
    data.qpos[car.susp_q[0]] += wheel_m
    fl = model.body(f"wheel_{CORNERS[0]}").id
    n = int(duration_s * sim.physics_hz)
    out = np.zeros((n, 4))
    mujoco.mj_forward(model, data)
    wz0 = data.xpos[fl, 2] - wheel_m - body_m
    for i in range(n):
        mujoco.mj_step1(model, data)
        car.apply_forces(data, 0.0, model.opt.timestep)
        out[i] = (data.time, data.qpos[2] - z0, _euler(data.qpos[3:7])[1], data.xpos[fl, 2] - wz0)
        mujoco.mj_step2(model, data)
    return pd.DataFrame(out, columns=["t", "heave", "pitch", "wheel_z"])


def _damped(t, a, zeta, f, phi, c):
    w = 2 * np.pi * f / np.sqrt(max(1e-9, 1 - zeta**2))
    return a * np.exp(-zeta * w * t) * np.cos(2 * np.pi * f * t + phi) + c


def fit_mode(t: np.ndarray, y: np.ndarray, guess_hz: float) -> Mode:
    """Fit a * exp(-zeta w t) cos(2 pi f t + phi) + c; f is the damped frequency (Hz)."""
    p0 = [y[0] - y[-1], 0.3, guess_hz, 0.0, y[-1]]
    params, _ = curve_fit(_damped, t - t[0], y, p0=p0, maxfev=20000)
    return Mode(freq_hz=abs(float(params[2])), damping_ratio=abs(float(params[1])))


def vehicle_modes(v: VehicleParams) -> dict[str, Mode]:
    """Body bounce and front-left wheel hop from two free-decay runs."""
    body = free_decay(v, body_m=0.03, duration_s=3.0)
    wheel = free_decay(v, wheel_m=0.01, duration_s=0.6)
    return {
        "bounce": fit_mode(body.t.to_numpy(), body.heave.to_numpy(), 1.2),
        "wheel_hop": fit_mode(wheel.t.to_numpy(), wheel.wheel_z.to_numpy(), 12.0),
    }
