"""Live recognition on a robot: the person moves the compliant arm, the recogniser sees each
measured tip position as it comes.
"""

from __future__ import annotations

import numpy as np

from cernet_cli.inference.config import InferConfig, StepResult
from cernet_cli.inference.recognisers import make_recogniser


# --- live: a person moves the compliant arm, the model only observes -----------------------------
def recognise_live(
    mem,
    backend,
    cfg: InferConfig | None = None,
    steps: int | None = None,
    person_draws: np.ndarray | None = None,
    on_step=None,
    countdown=None,
    calibration=None,
) -> tuple[np.ndarray, list[StepResult]]:
    """One live trial through the shared control loop: (steps, 3) observed, the per-step results.

    The arm is made compliant (a simulator with a demonstrator follows ``person_draws``), each tick
    the measured tip goes to the ``Recogniser``; the arm is stiffened again on exit, Ctrl-C
    included (the steps done so far are returned).  The recogniser is ``cfg.method``'s
    (synthesis with ``calibration``, or the paper's past reconstruction).
    """
    from cernet_cli.robot.loop import ControlLoop

    T = int(steps or mem.steps)
    loop = ControlLoop(backend)
    cfg = cfg or InferConfig()
    if cfg.method == "synthesis" and calibration is None:
        from cernet_cli.inference.calibration import calibration_for

        calibration = calibration_for(mem, cfg)
    rec = make_recogniser(mem, cfg, T, calibration)
    obs, results = [], []
    try:
        with loop.handed_over(person_draws, countdown, "recognise what a person draws"):
            for t in range(T):
                x = loop.observe()
                r = rec.observe(x)
                obs.append(x)
                results.append(r)
                if on_step is not None:
                    on_step(t, r)
                loop.tick()
    except KeyboardInterrupt:
        pass
    return np.asarray(obs).reshape(-1, 3), results
