"""The confidence of recognition by synthesis: p(class | prefix) = softmax(-cost / temperature(n)),
n the observed steps.

The cost (inference/costs.py) is a sum over the prefix and grows with it, so one temperature for
every prefix length is under-confident at some lengths and over-confident at others: the
temperature is a curve (``TemperatureCurve``), a n^b over 10 %, 20 %, ..., 100 % of the training
length observed, fitted by the NLL of the true class (``fit_temperature_curve``; on which takes:
inference/calibration.py), constant outside.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cernet_cli.inference.config import InferConfig

TEMPERATURE_GRID = tuple(round(0.1 * i, 1) for i in range(1, 11))  # the fractions observed the curve is fitted at
TEMPERATURE_KINDS = ("grid", "power", "flat")  # one temperature per grid fraction | a n^b | one for all


def probabilities(costs: np.ndarray, temperature) -> np.ndarray:
    """softmax(-cost / temperature) over the last axis (classes); ``temperature`` a number or an
    array broadcasting against ``costs`` (e.g. (T, 1) for costs (B, T, K): one per step)."""
    c = np.asarray(costs, dtype=float)
    z = -(c - c.min(axis=-1, keepdims=True)) / np.asarray(temperature, dtype=float)
    e = np.exp(z)
    return e / e.sum(axis=-1, keepdims=True)


def fit_temperature(costs: np.ndarray, truth: np.ndarray) -> float:
    """The temperature minimising the mean negative log-likelihood of the true class.

    costs (N, K) or (N, S, K) (S: several prefix lengths of the same trial), truth (N,)."""
    from scipy.optimize import minimize_scalar

    tr = np.asarray(truth, dtype=int)
    c = np.asarray(costs, dtype=float).reshape(len(tr), -1, np.shape(costs)[-1])

    def nll(log_t):
        p = probabilities(c, math.exp(log_t))
        return -np.log(np.clip(p[np.arange(len(tr)), :, tr], 1e-300, None)).mean()

    r = minimize_scalar(nll, bounds=(-14.0, 8.0), method="bounded")
    return float(math.exp(r.x))


@dataclass(frozen=True)
class TemperatureCurve:
    """The softmax temperature as a function of n, the observed steps: through the points
    (``steps``[i], ``values``[i]), linear in (log n, log temperature) between them (so a power
    law a n^b is exact), the end values outside.  One point: a flat temperature."""

    steps: tuple  # n observed, increasing, >= 1
    values: tuple  # temperature at each, > 0

    def __post_init__(self):
        n, v = np.asarray(self.steps, dtype=float), np.asarray(self.values, dtype=float)
        if n.ndim != 1 or n.shape != v.shape or n.size == 0 or np.any(n < 1) or np.any(np.diff(n) <= 0):
            raise ValueError(f"a temperature curve needs increasing steps >= 1, one value each, got {self.steps}, {self.values}")
        if not np.all(np.isfinite(v) & (v > 0)):
            raise ValueError(f"calibration temperature must be a finite number > 0, got {self.values}")
        object.__setattr__(self, "steps", tuple(float(x) for x in n))
        object.__setattr__(self, "values", tuple(float(x) for x in v))

    @classmethod
    def flat(cls, temperature: float) -> "TemperatureCurve":
        return cls((1.0,), (float(temperature),))

    @property
    def is_flat(self) -> bool:
        return len(set(self.values)) == 1

    def at(self, n):
        """The temperature after n observed steps (a number or an array of them)."""
        n = np.asarray(n, dtype=float)
        out = np.exp(np.interp(np.log(np.clip(n, 1.0, None)), np.log(self.steps), np.log(self.values)))
        out = np.where(n <= self.steps[0], self.values[0], np.where(n >= self.steps[-1], self.values[-1], out))
        return float(out) if out.ndim == 0 else out

    def per_step(self, T: int) -> np.ndarray:
        """(T,) the temperature after 1, 2, ..., T observed steps (what batch and live both use)."""
        return np.asarray(self.at(np.arange(1, int(T) + 1)), dtype=float).reshape(int(T))

    def to_json(self, T: int | None = None) -> dict:
        d = {"steps": [int(round(x)) for x in self.steps], "temperature": list(self.values)}
        if T:
            d["fraction"] = [round(x / T, 4) for x in self.steps]
        return d

    @classmethod
    def from_json(cls, d: dict) -> "TemperatureCurve":
        return cls(tuple(d["steps"]), tuple(d["temperature"]))

    def describe(self, T: int | None = None) -> str:
        """'0.41 at 10 % observed rising to 2.3 at 100 %' (or the one number when flat)."""
        if self.is_flat:
            return f"{self.values[0]:.3g}"
        where = (lambda n: f"{n / T:.0%} observed") if T else (lambda n: f"step {n:.0f}")
        verb = "rising" if self.values[-1] > self.values[0] else "falling"
        return f"{self.values[0]:.3g} at {where(self.steps[0])} {verb} to {self.values[-1]:.3g} at {where(self.steps[-1])}"


def describe_temperature(curve_json: dict | None) -> str:
    """``TemperatureCurve.describe`` of a result's ``temperature_curve`` (its JSON)."""
    if not curve_json:
        return "1"
    steps = curve_json["steps"]
    fr = curve_json.get("fraction")
    T = steps[-1] / fr[-1] if fr else None
    return TemperatureCurve.from_json(curve_json).describe(T)


def fit_temperature_curve(costs: np.ndarray, truth: np.ndarray, steps, kind: str = "grid") -> TemperatureCurve:
    """costs (N, S, K) after ``steps`` (S,) observed steps, truth (N,) -> the temperature curve
    minimising the NLL of the true class: ``grid`` one temperature per step (fitted alone),
    ``power`` a n^b (a and b by the NLL over every step at once), ``flat`` one for all."""
    c = np.asarray(costs, dtype=float)
    steps = np.asarray(steps, dtype=float)
    if kind == "flat":
        return TemperatureCurve.flat(fit_temperature(c, truth))
    if kind == "grid":
        return TemperatureCurve(tuple(steps), tuple(fit_temperature(c[:, i], truth) for i in range(len(steps))))
    if kind != "power":
        raise ValueError(f"temperature curve kind must be one of {TEMPERATURE_KINDS}, got {kind!r}")
    from scipy.optimize import minimize

    tr = np.asarray(truth, dtype=int)
    ln = np.log(steps) - np.log(steps).mean()  # centred: a and b nearly independent

    def nll(ab):
        p = probabilities(c, np.exp(ab[0] + ab[1] * ln)[None, :, None])
        return -np.log(np.clip(p[np.arange(len(tr)), :, tr], 1e-300, None)).mean()

    x0 = np.array([math.log(fit_temperature(c, tr)), 0.0])
    r = minimize(nll, x0, method="Nelder-Mead", options={"xatol": 1e-4, "fatol": 1e-7})
    a, b = float(np.clip(r.x[0], -14, 8)), float(np.clip(r.x[1], -3, 3))
    return TemperatureCurve(tuple(steps), tuple(np.exp(a + b * ln)))


def curve_nll(costs: np.ndarray, truth: np.ndarray, steps, curve: TemperatureCurve) -> float:
    """The mean NLL of the true class under ``curve``: costs (N, S, K) after ``steps`` (S,)
    observed steps, truth (N,); what ``fit_temperature_curve`` minimises."""
    tr = np.asarray(truth, dtype=int)
    p = probabilities(costs, np.asarray(curve.at(np.asarray(steps, dtype=float)), dtype=float).reshape(1, -1, 1))
    return float(-np.log(np.clip(p[np.arange(len(tr)), :, tr], 1e-300, None)).mean())


def temperature_curve(cfg: InferConfig, cal) -> TemperatureCurve:
    """The temperature recognition uses: ``cfg.temperature`` (flat) when given, else the
    calibration's curve (``cal``: a ``calibration.Calibration`` or None), else 1 (uncalibrated)."""
    if cfg.temperature is not None:
        return TemperatureCurve.flat(cfg.temperature)
    return cal.temperature_curve if cal is not None else TemperatureCurve.flat(1.0)


def temperature_report(curve: TemperatureCurve, cal) -> tuple[float, dict]:
    """(the temperature at the calibration's 100 %, the curve as JSON) for results and reports."""
    T = cal.steps if cal is not None else None
    return float(curve.at(T or curve.steps[-1])), curve.to_json(T)
