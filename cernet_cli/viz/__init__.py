"""Live visualisation in Rerun: what the paper's figures show, streamed while the arm moves.

One small logger that every live loop calls once per step, independent of robots and models:

    viz = open_viz("save:runs/gen.rrd", config=VizConfig(classes=mem.classes, arm_urdf=URDF, dt=0.05))
    viz.begin("a", mode="closed loop")                 # a new letter / trial
    for t in range(T):
        viz.step(t, Frame(observed=x_obs, predicted=x_pred, future=fut, layer_errors=e,
                          class_vector=C, top=["a", "d"], confidence=mse, disturbance=False,
                          joints=backend.joint_positions()))
    viz.close()                                        # flushes

``VizConfig`` and ``Frame`` check their values once, when built (a ``VizError`` names the field).

Sinks (``--rerun`` on every live command):

``off``            (default) a no-op logger: no recording stream exists, nothing accumulates.
``save:PATH``      write an .rrd file (open it later with ``rerun PATH``), default blueprint included.
``spawn``          start a local viewer; needs a display, and without one this is an error (Rerun
                   itself would start a viewer with no window and silently drop the data).
``connect[:URL]``  stream to a running viewer (default ``rerun+http://127.0.0.1:9876/proxy``);
                   an error at once when nothing listens there.
``serve[:PORT]``   serve the stream over gRPC from this process (memory bounded by
                   ``SERVE_MEMORY_LIMIT``, oldest data dropped first); connect a viewer with
                   ``rerun --connect rerun+http://HOST:PORT/proxy``.

Timelines: ``step`` (sequence, counting every logged step of the session) and ``time``
(duration: ``step`` x dt for a simulator, whose steps are its time, else seconds of wall clock
since the logger opened; ``LoopViz`` sets it from the backend's features).  The default
blueprint (``blueprint.py``) is sent with the first letter: its plots show one letter's worth of
steps up to the time cursor, it opens on ``step`` (simulated) or ``time`` (a robot), and its 3-D
view draws in ``tf#/world``, the frame every 3-D entity below resolves to.  Entity paths:

    tip/{x,y,z}                        Scalars [observed, predicted], metres (torso frame)
    world/paths                        LineStrips3D [observed, predicted]: the paths of the current letter
                                       so far, and Points3D: the observed (and predicted) tip now
    world/disturbed                    Points3D, the observed tip during the disturbance window (red)
    world/future                       LineStrips3D, the prediction of the next steps under the current C
    world/past                         LineStrips3D, the past reconstruction over the inference window
    world/truth                        LineStrips3D, the training trajectory of the letter (if given)
    world                              ViewCoordinates (z up): the robot's base frame, tf#/world
    world/arm                          Transform3D (static): the URDF's root link under tf#/world
    world/arm/<link>                   each link drawn in its own frame (CoordinateFrame <link>)
    world/table                        Boxes3D, a table under the first training letter
    transforms                         Transform3D per joint (parent/child frames of the URDF)
    <robot name>                       the arm description itself (log_file_from_path of the URDF)
    arm/joints                         Scalars, joint angles (rad), when there is no arm description
    error/prediction                   Scalars [|predicted - observed| (m), |e^n| of every layer n = 0
                                       (bottom) .. N-1 (the network's units)]
    class/C                            Scalars, the class vector over time (one series per class)
    class/vector                       BarChart, the class vector now (class names in class/names)
    class/confidence                   Scalars, past-reconstruction MSE (lower = more confident)
    class/top                          TextLog, running Top-1 / Top-2 and the confidence
    perturb/active                     Scalars, 1 inside the disturbance window, else 0
    log                                TextLog, letters / trials / modes as they start, and each one's last step
"""

from cernet_cli.viz.arm import ArmModel, find_arm
from cernet_cli.viz.blueprint import default_blueprint
from cernet_cli.viz.logger import NULL, Frame, RerunViz, Viz, VizConfig, open_viz
from cernet_cli.viz.loop import LoopViz, chain
from cernet_cli.viz.preview import preview
from cernet_cli.viz.sinks import (
    DEFAULT_CONNECT_URL,
    DEFAULT_SERVE_PORT,
    SERVE_MEMORY_LIMIT,
    SINK_HELP,
    Sink,
    VizError,
    has_display,
    parse_sink,
)

__all__ = [
    "ArmModel",
    "find_arm",
    "default_blueprint",
    "NULL",
    "RerunViz",
    "Viz",
    "VizConfig",
    "Frame",
    "open_viz",
    "LoopViz",
    "chain",
    "preview",
    "DEFAULT_CONNECT_URL",
    "DEFAULT_SERVE_PORT",
    "SERVE_MEMORY_LIMIT",
    "SINK_HELP",
    "Sink",
    "VizError",
    "has_display",
    "parse_sink",
]
