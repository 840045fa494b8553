"""The built-in alphabet: 26 lowercase letters written on the table by project code.

So that a fresh install works with no download, the letters are generated deterministically
from the Hershey "scripts" stroke font (the ``Hershey-Fonts`` package), in the frame and format
of the paper's Reachy 2021 recordings (26 x 100 x 3, metres, torso frame: x forward, y left,
z up).  What the recordings look like, and what we copy from them:

- the letters lie flat on the table (z = -0.40 m), read upright from behind the robot: the
  letter's *up* is +x (forward) and its *right* is -y (the robot's right); see
  :func:`page_to_torso` and ``plotting.to_page_xy``;
- each letter is 7-18 cm tall (mean 14) and 3-18 cm wide, its box centred near
  x = 0.305, y = 0.185;
- every recording starts hovering ~6.5 cm above the table near the authors' home pose
  (0.34, 0.245, -0.335), comes down onto the first point, writes, lifts the pen a few cm and
  holds still until step 100; the pen also lifts between strokes (i, j, t, x);
- 20 Hz, a smooth speed profile.

How a letter is written here: the font's strokes are chained (the script font leaves out the
parts that a pen retraces, e.g. the up-stroke of an ``n``; we draw them pen-down), split at
cusps and passed through a centripetal cubic spline; then every piece (approach, pen-down
piece, pen-up transfer, final lift) is traversed with a minimum-jerk time law (zero velocity
and acceleration at both ends), so the speed is smooth everywhere and drops to zero at cusps
like a hand does.  Values are rounded to
1 micrometre before the float32 cast, so the bytes are the same on every machine.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import lru_cache

import numpy as np

from cernet_cli.constants import DT, FRAME, LETTERS, STEPS_PER_LETTER, TABLE_Z
from cernet_cli.data.format import Dataset

FONT = "scripts"  # Hershey "Script Simplex": single-line cursive


# placement on the table (torso frame, metres)
CENTRE = (0.305, 0.185)  # x, y of the centre of each letter's bounding box


START = (0.34, 0.245, TABLE_Z + 0.065)  # hover point where the Reachy recordings start


LETTER_HEIGHT = 0.15  # height of a letter as tall as the font's ascenders


SIZE_EXPONENT = 0.3  # height ~ font height^0.3: small letters written large,


# as the person did on Reachy (x-height ~12 cm, tall ~16)
SQUEEZE = 0.85  # handwriting is narrower than the font


MAX_WIDTH = 0.17  # wide letters (m, w) are shrunk to this width


PEN_LIFT = 0.04  # pen-up height between strokes


END_LIFT = 0.06  # the pen lifts this much after the letter


# timing (seconds)
APPROACH_S = 0.7  # from the start hover point down to the first point


WRITE_BASE_S, WRITE_SPEED = 1.6, 0.30  # writing lasts 1.6 s + path length / 0.30 m/s ...


WRITE_MAX_FRACTION = 0.70  # ... but at most 70 % of the sequence


LIFT_S = 0.5  # final lift; then the pen holds still


# font facts (Hershey units, y down): strokes that begin with a pen lift; dots (i, j) are
# always written last after a lift.  Every other gap between two strokes of the script font is
# a retrace drawn with the pen down.
LIFT_BEFORE = {"t": {2}, "x": {1}}


ASCENDER_UNITS = 21.0  # cap line -12 to base line 9


CUSP_DEG = 100.0  # a turn sharper than this stops the pen (a cusp)


def min_jerk(tau: np.ndarray) -> np.ndarray:
    """Minimum-jerk progress 0 -> 1 over tau in [0, 1] (zero velocity and acceleration at ends)."""
    tau = np.clip(tau, 0.0, 1.0)
    return tau**3 * (10 - 15 * tau + 6 * tau**2)


def bump(tau: np.ndarray) -> np.ndarray:
    """A smooth 0 -> 1 -> 0 bump over [0, 1] (64 tau^3 (1-tau)^3), flat at both ends."""
    tau = np.clip(tau, 0.0, 1.0)
    return 64 * tau**3 * (1 - tau) ** 3


def page_to_torso(uv: np.ndarray, centre=CENTRE) -> np.ndarray:
    """Page coordinates (u right, v up, metres, origin = letter centre) -> torso x, y on the table.

    The letter's up is the robot's forward (+x) and its right is the robot's right (-y), the way
    the Reachy recordings read from behind the robot.  Inverse of ``plotting.to_page_xy``.
    """
    uv = np.asarray(uv, dtype=np.float64)
    return np.stack([centre[0] + uv[..., 1], centre[1] - uv[..., 0]], axis=-1)


# --- glyphs --------------------------------------------------------------------------------------


@lru_cache(maxsize=4)
def _font(name: str):
    from HersheyFonts import HersheyFonts

    h = HersheyFonts()
    h.load_default_font(name)
    return h


def glyph_chains(letter: str, font: str = FONT) -> list[np.ndarray]:
    """The pen-down chains of one letter in page units (u right, v up), in writing order."""
    strokes = [np.array(s, dtype=np.float64) * (1.0, -1.0) for s in _font(font).strokes_for_text(letter)]
    if not strokes:
        raise ValueError(f"font {font!r} has no glyph for {letter!r}")
    is_dot = [np.ptp(s, axis=0).max() < 2.0 for s in strokes]
    lifts = LIFT_BEFORE.get(letter, set())
    chains: list[list[np.ndarray]] = []
    for i, s in enumerate(strokes):
        if is_dot[i]:
            continue
        if chains and i not in lifts:
            chains[-1].append(s)  # a retrace: joined by a straight pen-down line
        else:
            chains.append([s])
    chains += [[s] for s, d in zip(strokes, is_dot) if d]
    return [np.concatenate(c) for c in chains]


def _split_at_cusps(p: np.ndarray) -> list[np.ndarray]:
    """Split a polyline where it turns by more than CUSP_DEG (the pen stops there)."""
    d = np.diff(p, axis=0)
    keep = np.linalg.norm(d, axis=1) > 1e-9
    p = np.concatenate([p[:1], p[1:][keep]])
    if len(p) < 3:
        return [p]
    d = np.diff(p, axis=0)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    cos = np.einsum("ij,ij->i", d[:-1], d[1:])
    cusps = np.where(cos < np.cos(np.radians(CUSP_DEG)))[0] + 1
    bounds = [0, *cusps.tolist(), len(p) - 1]
    return [p[a : b + 1] for a, b in zip(bounds[:-1], bounds[1:]) if b > a]


def _smooth(p: np.ndarray, ds: float = 0.0005) -> np.ndarray:
    """A smooth curve through the font's points (centripetal cubic spline), every ~``ds`` metres."""
    from scipy.interpolate import make_interp_spline

    k = min(3, len(p) - 1)
    u = np.concatenate([[0.0], np.cumsum(np.sqrt(np.linalg.norm(np.diff(p, axis=0), axis=1)))])
    spline = make_interp_spline(u, p, k=k)
    n = max(int(np.ceil(_path_len(p) / ds)) + 1, 2)
    q = spline(np.linspace(0.0, u[-1], n))
    q[0], q[-1] = p[0], p[-1]
    return q


def letter_pieces(letter: str, font: str = FONT) -> list[np.ndarray]:
    """The pen-down pieces (n, 2) of one letter in torso x, y (metres), placed and scaled."""
    chains = glyph_chains(letter, font)
    allp = np.concatenate(chains)
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    width, height = np.maximum(hi - lo, 1e-6)
    target_h = LETTER_HEIGHT * (height / ASCENDER_UNITS) ** SIZE_EXPONENT
    scale = min(target_h / height, MAX_WIDTH / (SQUEEZE * width))
    mid = (lo + hi) / 2
    pieces = []
    for c in chains:
        for part in _split_at_cusps(page_to_torso((c - mid) * scale * (SQUEEZE, 1.0))):
            pieces.append(_smooth(part))
    return pieces


# --- timing --------------------------------------------------------------------------------------


def _path_len(p: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def _along(p: np.ndarray, frac: np.ndarray) -> np.ndarray:
    """Points at fractions ``frac`` of the arc length of polyline ``p``."""
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    s = frac * cum[-1]
    return np.stack([np.interp(s, cum, p[:, k]) for k in range(p.shape[1])], axis=-1)


def write_letter(pieces: list[np.ndarray], steps: int = STEPS_PER_LETTER, dt: float = DT) -> np.ndarray:
    """Turn pen-down pieces (torso x, y) into a (steps, 3) trajectory: approach, write, lift, hold."""
    table = TABLE_Z
    segs: list[tuple[float, Callable[..., np.ndarray]]] = []  # (duration weight, tau in [0, 1] -> (n, 3) points)
    for i, p in enumerate(pieces):
        if i > 0:
            a, b = pieces[i - 1][-1], p[0]
            gap = float(np.linalg.norm(b - a))
            if gap > 1e-4:  # else: two pieces of one chain meeting at a cusp

                def transfer(tau, a=a, b=b):
                    xy = a + min_jerk(tau)[:, None] * (b - a)
                    return np.column_stack([xy, table + PEN_LIFT * bump(tau)])

                segs.append((gap + 2 * PEN_LIFT, transfer))

        def stroke(tau, p=p):
            return np.column_stack([_along(p, min_jerk(tau)), np.full(len(tau), table)])

        segs.append((_path_len(p) + 0.005, stroke))

    weights = np.array([w for w, _ in segs])
    bounds = np.concatenate([[0.0], np.cumsum(weights)]) / weights.sum()

    def writing(tau):  # each segment gets time in proportion to its weight
        out = np.empty((len(tau), 3))
        k = np.clip(np.searchsorted(bounds, tau, side="right") - 1, 0, len(segs) - 1)
        for j in np.unique(k):
            m = k == j
            out[m] = segs[j][1]((tau[m] - bounds[j]) / (bounds[j + 1] - bounds[j]))
        return out

    write_s = WRITE_BASE_S + weights.sum() / WRITE_SPEED
    return compose(writing, pieces[0][0], pieces[-1][-1], write_s, steps, dt)


def compose(writing, first_xy, last_xy, write_s: float, steps: int = STEPS_PER_LETTER, dt: float = DT) -> np.ndarray:
    """One recording-like trajectory (steps, 3) around a pen-down ``writing(tau)``, tau in [0, 1]:

    hover at START, come down onto ``first_xy`` (minimum jerk, APPROACH_S), write for
    ``write_s`` seconds (at most WRITE_MAX_FRACTION of the sequence), lift END_LIFT straight up
    from ``last_xy`` (LIFT_S), hold still to the end.  Short sequences shrink every phase alike.
    """
    total = (steps - 1) * dt
    approach, write, lift = APPROACH_S, min(write_s, WRITE_MAX_FRACTION * total), LIFT_S
    if approach + write + lift > 0.95 * total:
        k = 0.95 * total / (approach + write + lift)
        approach, write, lift = approach * k, write * k, lift * k
    start = np.array(START)
    first = np.array([*first_xy, TABLE_Z])
    last = np.array([*last_xy, TABLE_Z])
    t = np.arange(steps) * dt
    out = np.empty((steps, 3))
    m = t < approach
    out[m] = start + min_jerk(t[m] / approach)[:, None] * (first - start)
    m = (t >= approach) & (t < approach + write)
    out[m] = writing((t[m] - approach) / write)
    m = t >= approach + write
    out[m] = last + min_jerk((t[m] - approach - write) / lift)[:, None] * (0.0, 0.0, END_LIFT)
    return out


@lru_cache(maxsize=8)
def _alphabet_array(steps: int, dt: float, font: str) -> np.ndarray:
    a = np.stack([write_letter(letter_pieces(c, font), steps, dt) for c in LETTERS])
    a = np.round(a, 6).astype(np.float32)  # 1 um grid: same bytes on every machine
    a.flags.writeable = False
    return a


def builtin_alphabet(steps: int = STEPS_PER_LETTER, dt: float = DT) -> Dataset:
    """The project's own 26-letter alphabet (a-z), in the Reachy recordings' frame and format."""
    if int(steps) < 10:
        raise ValueError(f"the built-in alphabet needs at least 10 steps, got {steps}")
    a = _alphabet_array(int(steps), float(dt), FONT)
    meta = {
        "source": f"hershey:{FONT}",
        "robot": "reachy2021",
        "frame": FRAME,
        "table_z": TABLE_Z,
        "generator": "cernet_cli.data.alphabet",
    }
    return Dataset(a.copy(), list(LETTERS), float(dt), meta)
