"""Seeded training-time augmentation of demonstrations (``cernet train --augment LEVEL``).

Each augmented copy of a demonstration (T, 3) metres, in the robot's base frame (z up), gets

* a **time warp**: t -> t + w(t), w smooth (Gaussian low-pass, width T/6), zero at both ends
  (a sin(pi t / (T-1)) envelope), kept monotone: the letter is drawn faster in places, slower
  in others, starting and ending at the same steps;
* a **scale** about the letter's centre (x/y; z gets a fifth of it);
* a **rotation about the vertical** axis through the letter's centre;
* an **offset** (x/y; z a fifth of it);
* **jitter**: smooth (width 2 steps) hand tremor on every axis.

Levels are gains on the ``human`` numbers, as the simulator's demonstrator
(``cernet_backends.sim``): every quantity below is one standard deviation at gain 1, and every
draw is a normal **truncated at 2 sd**, so the bounds in the last column always hold:

======== ==== ================= ========= ============= =========== ====================
level    gain time warp (sd)    scale     rotation      offset x/y  jitter (sd)
======== ==== ================= ========= ============= =========== ====================
none     0    0                 0         0             0           0
low      0.5  1.5 steps         2.5 %     1.5 deg       5 mm        1 mm
human    1    3 steps           5 %       3 deg         10 mm       2 mm
high     2    6 steps           10 %      6 deg         20 mm       4 mm
bound    2g   |w| <= 2g*3 steps |s-1|<=2g*5 %  |r|<=2g*3 deg  |o|<=2g*10 mm  |j|<=2g*2 mm per axis
======== ==== ================= ========= ============= =========== ====================

A float level is a gain on ``human``.  ``augment(x, level, copies, seed)`` is deterministic for
a seed: copy c of demonstration i draws from ``numpy.random.SeedSequence([seed, i, c])``, so a
demonstration's copies do not depend on the others in the batch.
"""

from __future__ import annotations

import math

import numpy as np

LEVELS = {"none": 0.0, "low": 0.5, "human": 1.0, "high": 2.0}
WARP_STEPS = 3.0  # sd of the time warp at gain 1 (steps)
SCALE_SD = 0.05  # relative
ROTATION_SD_DEG = 3.0  # about the vertical (z) axis
OFFSET_XY_SD = 0.010  # metres
JITTER_SD = 0.002  # metres
Z_FACTOR = 0.2  # z gets this fraction of the scale and offset
TRUNCATE = 2.0  # every draw is clipped to +- TRUNCATE sd


def level_gain(level: str | float, what: str = "augmentation level") -> float:
    """'none' | 'low' | 'human' | 'high' or a number >= 0 (a gain on 'human').  The same levels
    name the simulated person's variation (cernet_backends.sim_world)."""
    if isinstance(level, str):
        v = level.strip().lower()
        if v in LEVELS:
            return LEVELS[v]
        try:
            level = float(v)
        except ValueError:
            raise ValueError(
                f"unknown {what} {level!r}; use one of {', '.join(LEVELS)} or a number (a gain on 'human')"
            ) from None
    g = float(level)
    if not (math.isfinite(g) and g >= 0):
        raise ValueError(f"{what} must be >= 0, got {level!r}")
    return g


def bounds(level: str | float) -> dict:
    """The largest change each component can make at ``level`` (the table's last row)."""
    g = level_gain(level)
    return {
        "warp_steps": TRUNCATE * g * WARP_STEPS,
        "scale": TRUNCATE * g * SCALE_SD,
        "rotation_deg": TRUNCATE * g * ROTATION_SD_DEG,
        "offset_xy_m": TRUNCATE * g * OFFSET_XY_SD,
        "offset_z_m": TRUNCATE * g * OFFSET_XY_SD * Z_FACTOR,
        "jitter_m": TRUNCATE * g * JITTER_SD,
    }


def _tnormal(rng, size=None):
    return np.clip(rng.normal(size=size), -TRUNCATE, TRUNCATE)


def _smooth(rng, T: int, width: float, dims: int) -> np.ndarray:
    """Unit-sd Gaussian-low-passed noise (T, dims), truncated at TRUNCATE sd."""
    w = max(1, int(3 * width))
    k = np.exp(-0.5 * (np.arange(-w, w + 1) / width) ** 2)
    n = rng.normal(size=(T + 2 * w, dims))
    out = np.stack([np.convolve(n[:, d], k, mode="valid") for d in range(dims)], axis=1)
    out = out / (out.std(axis=0, keepdims=True) + 1e-12)
    return np.clip(out, -TRUNCATE, TRUNCATE)


def augment_one(x: np.ndarray, gain: float, rng: np.random.Generator) -> np.ndarray:
    """One augmented copy of a (T, D>=2) trajectory (metres, z = axis 2 when D >= 3)."""
    x = np.asarray(x, dtype=np.float64)
    T, D = x.shape
    if gain == 0:
        return x.copy()
    t = np.arange(T, dtype=float)
    w = gain * WARP_STEPS * np.sin(np.pi * t / max(T - 1, 1)) * _smooth(rng, T, T / 6, 1)[:, 0]
    tw = np.maximum.accumulate(np.clip(t + w, 0, T - 1))
    y = np.stack([np.interp(tw, t, x[:, d]) for d in range(D)], axis=1)
    centre = y.mean(axis=0)
    zf = np.ones(D)
    if D >= 3:
        zf[2:] = Z_FACTOR
    s = 1.0 + gain * SCALE_SD * _tnormal(rng, D) * zf
    y = centre + (y - centre) * s
    ang = math.radians(gain * ROTATION_SD_DEG * float(_tnormal(rng)))
    c, si = math.cos(ang), math.sin(ang)
    dx, dy = y[:, 0] - centre[0], y[:, 1] - centre[1]
    y[:, 0], y[:, 1] = centre[0] + c * dx - si * dy, centre[1] + si * dx + c * dy
    y = y + gain * OFFSET_XY_SD * _tnormal(rng, D) * zf
    y = y + gain * JITTER_SD * _smooth(rng, T, 2.0, D)
    return y


def augment(trajectories: np.ndarray, level: str | float = "human", copies: int = 1, seed: int = 0) -> np.ndarray:
    """(B, T, D) -> (copies * B, T, D): copy-major (all demonstrations' copy 0, then copy 1, ...)."""
    x = np.asarray(trajectories, dtype=np.float64)
    if x.ndim != 3 or x.shape[2] < 2:
        raise ValueError(f"trajectories must be (B, T, D>=2), got {x.shape}")
    if int(copies) < 0:
        raise ValueError(f"copies must be >= 0, got {copies}")
    g = level_gain(level)
    out = np.empty((int(copies) * len(x),) + x.shape[1:])
    for c in range(int(copies)):
        for i, traj in enumerate(x):
            rng = np.random.default_rng(np.random.SeedSequence([int(seed), i, c]))
            out[c * len(x) + i] = augment_one(traj, g, rng)
    return out


def augment_dataset(ds, level: str | float = "human", copies: int = 4, seed: int = 0):
    """The dataset followed by ``copies`` augmented copies of every demonstration (labels
    repeated), what ``cernet train --augment LEVEL`` trains on; metadata records the settings."""
    from cernet_cli.data.dataset import Dataset

    g = level_gain(level)
    if g == 0 or int(copies) == 0:
        return ds
    x = augment(ds.trajectories, g, copies, seed)
    meta = dict(ds.metadata)
    meta["augment"] = {
        "level": level if isinstance(level, str) else float(level),
        "gain": g,
        "copies": int(copies),
        "seed": int(seed),
        "originals": len(ds),
    }
    return Dataset(np.concatenate([ds.trajectories.astype(np.float64), x]), list(ds.labels) * (1 + int(copies)), ds.dt, meta)
