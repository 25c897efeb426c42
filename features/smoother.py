"""Rauch-Tung-Striebel smoothing of a rate measured once per frame pair.

Each pair's rigid fit measures a rate (pitch rad/s, heave m/s) with its own standard
error. Differentiating those independent measurements twice in a frequency band turns
their noise into an acceleration noise that grows with frequency: the noise floor. The
smoother instead treats the rate as the state of a continuous process,

    x = (rate, d rate / dt),   d^2 rate / dt^2 = white noise of spectral density q,

and weighs every pair by its own uncertainty: a blurred, occluded or dark pair (large
standard error) barely moves the estimate, and a lost pair (NaN) is bridged. ``q`` and a
scale on the fit's standard errors (they ignore that flow errors are correlated across
points) are chosen by maximum likelihood of the innovations over a grid, all grid points
filtered at once: the scale per video, q per step from the evidence around it (a bump
needs a wide band, a smooth stretch a narrow one). The white-jerk prior is broader than
a car's motion, so the likelihood favours a larger scale than the fit's own; the
posterior standard deviation is therefore conservative (measured: 2-5x the actual error
on synthetic rates). An innovation beyond ``gate``
standard deviations is down-weighted with Huber's weight (gate / |m| for an innovation of
|m| standard deviations, the weight its likelihood term implies), so a pair the fit got
confidently wrong does not drag its neighbours as far.

Output: the smoothed rate and its posterior standard deviation per pair (same units).
"""

from __future__ import annotations

import numpy as np

#: Candidate process-noise densities, relative to the measurements' own scale (see
#: ``smooth_rate``), and candidate scales on the fit's standard errors.
Q_GRID = np.logspace(-3, 4, 15)
SCALE_GRID = np.array([1.0, 1.5, 2.2, 3.3, 5.0])


def _filter(z: np.ndarray, r: np.ndarray, dt: float, q: np.ndarray, gate: float):
    """Kalman filter of the (rate, rate') model for G parameter sets at once.
    z: (n,) measurement (NaN = none); r: its variance, (n,) or (n, G) for one per set; q: (G,)
    process noise densities, or (n, G) for one per step. Returns filtered means (n, G, 2),
    covariances (n, G, 2, 2), the predicted ones, and each step's log-likelihood (n, G)."""
    n = z.size
    q = np.broadcast_to(q, (n, q.shape[-1]))
    g = q.shape[1]
    r = r[:, None] if r.ndim == 1 else r
    f = np.array([[1.0, dt], [0.0, 1.0]])
    unit_q = np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
    first = np.flatnonzero(np.isfinite(z))
    x = np.zeros((g, 2))
    x[:, 0] = z[first[0]] if first.size else 0.0
    # A diffuse start, scaled robustly: one failed fit's 1e9 must not set it (a variance
    # of 1e19 beside measurements of 1e-2 leaves nothing but rounding in the update).
    med = np.nanmedian(z) if first.size else 0.0
    spread = (1.4826 * np.nanmedian(np.abs(z - med))) ** 2 if first.size else 0.0
    big = np.broadcast_to(1e2 * (spread + np.nanmedian(r, axis=0) + 1e-12), (g,))
    p = np.zeros((g, 2, 2))
    p[:, 0, 0], p[:, 1, 1] = big, big * 1e2
    xs, ps, xp, pp = (np.empty((n, g, 2)), np.empty((n, g, 2, 2)), np.empty((n, g, 2)), np.empty((n, g, 2, 2)))
    loglik = np.zeros((n, g))
    for k in range(n):
        if k:
            x = x @ f.T
            p = f @ p @ f.T + q[k][:, None, None] * unit_q
        xp[k], pp[k] = x, p
        rk = r[k]
        if np.isfinite(z[k]) and np.isfinite(rk).all():
            s = p[:, 0, 0] + rk
            nu = z[k] - x[:, 0]
            m2 = nu**2 / s
            inflate = np.maximum(1.0, np.sqrt(m2) / gate)  # beyond the gate: Huber's weight gate / |m|
            s_eff = p[:, 0, 0] + rk * inflate
            loglik[k] = -0.5 * (np.log(2 * np.pi * s) + np.minimum(m2, gate * (2 * np.sqrt(m2) - gate)))
            gain = p[:, :, 0] / s_eff[:, None]
            x = x + gain * nu[:, None]
            # Joseph's form: the same covariance as P - K H P in exact arithmetic, but it stays
            # symmetric and positive however large an innovation or small a variance is.
            a = np.tile(np.eye(2), (g, 1, 1))
            a[:, :, 0] -= gain
            p = a @ p @ a.transpose(0, 2, 1) + (rk * inflate)[:, None, None] * gain[:, :, None] * gain[:, None, :]
        xs[k], ps[k] = x, p
    return xs, ps, xp, pp, loglik


def _rts(xs, ps, xp, pp, dt: float):
    """Backward (Rauch-Tung-Striebel) pass for one parameter set: (n, 2) means, (n, 2, 2)."""
    f = np.array([[1.0, dt], [0.0, 1.0]])
    x, p = xs.copy(), ps.copy()
    for k in range(len(x) - 2, -1, -1):
        c = ps[k] @ f.T @ np.linalg.pinv(pp[k + 1])
        x[k] = xs[k] + c @ (x[k + 1] - xp[k + 1])
        p[k] = ps[k] + c @ (p[k + 1] - pp[k + 1]) @ c.T
    return x, p


def smooth_rate(z: np.ndarray, sd: np.ndarray, fps: float, gate: float = 6.0,
                window_s: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Smoothed rate and its posterior standard deviation (units of z) from per-pair
    measurements z (one per 1 / fps s; NaN = none) with standard errors sd.

    The scale on sd is the maximum-likelihood one on SCALE_GRID for the whole video. The
    process noise is chosen per step: the q of Q_GRID whose innovations are likeliest over
    the ``window_s`` around it (so a bump gets the bandwidth it needs and a smooth stretch
    is smoothed hard). q is relative to (median sd)^2 * fps^3, so the grid covers any
    units and frame rate alike."""
    z = np.asarray(z, dtype=float)
    sd = np.asarray(sd, dtype=float)
    ok = np.isfinite(z) & np.isfinite(sd) & (sd > 0)
    if ok.sum() < 3:
        return np.full(z.size, np.nan), np.full(z.size, np.nan)
    z = np.where(ok, z, np.nan)
    dt = 1.0 / fps
    qs = Q_GRID * float(np.median(sd[ok])) ** 2 * fps**3
    # Every (scale, q) pair filtered in one pass: the loop over pairs costs what one set's does.
    loglik_all = _filter(z, np.repeat((SCALE_GRID[None, :] * sd[:, None]) ** 2, qs.size, axis=1), dt,
                         np.tile(qs, SCALE_GRID.size), gate)[4]
    runs = {scale: loglik_all[:, i * qs.size:(i + 1) * qs.size] for i, scale in enumerate(SCALE_GRID)}
    scale = max(runs, key=lambda c: runs[c].sum(axis=0).max())
    loglik = runs[scale]
    # Local evidence for each q: its innovations' log-likelihood summed over the window.
    half = max(1, int(round(window_s * fps / 2)))
    c = np.vstack([np.zeros(qs.size), np.cumsum(loglik, axis=0)])
    idx = np.arange(z.size)
    local = c[np.minimum(idx + half + 1, z.size)] - c[np.maximum(idx - half, 0)]
    q_step = qs[np.argmax(local, axis=1)]
    xs, ps, xp, pp, _ = _filter(z, (scale * sd) ** 2, dt, q_step[:, None], gate)
    x, p = _rts(xs[:, 0], ps[:, 0], xp[:, 0], pp[:, 0], dt)
    return x[:, 0], np.sqrt(np.clip(p[:, 0, 0], 0, None))
