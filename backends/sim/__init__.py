"""``sim``: a Pinocchio + PlaCo kinematic simulator of the Reachy 2021 left arm.

Each tick: PlaCo IK (joint limits, bounded joint step) from the last joint goal towards the
commanded tip position, then simulated joint motion tracking that goal (first-order lag,
velocity limit, joint limits), and the observed tip position = FK of the simulated joints
(+ optional sensor noise).  The prediction is never fed back: only the joints are measured.

Time advances only in ``tick()``: as fast as possible unless ``realtime=true``.  When compliant,
a built-in ``Demonstrator`` (the simulated person) can move the arm along a trajectory, and
``push`` applies a physical disturbance.

    cernet record --backend sim -o variation=high -o noise=0.001 --letters abc --out data/
"""

from __future__ import annotations

from cernet_cli.constants import DT
from cernet_cli.robot.backend import ArmDescription, BackendError, Features, Option

from ..reachy2021 import REACH_ENVELOPE, TABLE_WORKSPACE
from ..simulated import SimulatedArmBackend, seed_option
from .arm import HOME_TIP, JOINTS, TIP_FRAME, URDF, SimArm
from .demonstrator import VARIATIONS, Demonstrator, demonstrate, variation_gain, varied_path

__all__ = [
    "SimBackend",
    "SimArm",
    "Demonstrator",
    "demonstrate",
    "varied_path",
    "VARIATIONS",
    "URDF",
    "TIP_FRAME",
    "JOINTS",
    "HOME_TIP",
]


class SimBackend(SimulatedArmBackend):
    name = "sim"
    description = "Reachy 2021 left arm, kinematic simulator (Pinocchio + PlaCo), no hardware"
    features = Features(
        control_period=DT,
        can_move=True,
        can_compliant=True,
        simulated=True,
        can_push=True,
        can_demonstrate=True,
        workspace=TABLE_WORKSPACE,
        envelope=REACH_ENVELOPE,
        max_step_limit=0.05,
    )
    options = (
        Option("lag", 0.03, "joint tracking time constant (s), first-order lag", min=0, max=10),
        Option("max_velocity", 3.0, "joint velocity limit (rad/s)", min=0, max=100),
        Option("max_joint_step", 0.2, "largest joint change per IK call (rad)", min=1e-6, max=1.0),
        Option("ik_iters", 2, "PlaCo QP steps per tick", min=1, max=1000, integer=True),
        Option("noise", 0.0, "sensor noise on the measured tip position (m, one sd)", min=0, max=0.05),
        Option("variation", "human", f"demonstrator variation: {'|'.join(VARIATIONS)} or a gain"),
        seed_option(),
        Option("realtime", False, "pace ticks at the 20 Hz control period"),
        Option("urdf", "", "arm description (default: the built-in Reachy 2021 left arm)"),
    )
    requires = ("placo", "pinocchio")

    def __init__(self, **opts):
        super().__init__(**opts)
        variation_gain(self.opts["variation"])  # fail early on a bad level
        for k in ("lag", "max_velocity", "max_joint_step", "noise"):
            if not float(self.opts[k]) >= 0:
                raise BackendError(f"sim option {k} must be >= 0, got {self.opts[k]!r}")
        self.arm: SimArm | None = None
        self.demo: Demonstrator | None = None
        self._t = 0
        self.n_ticks = 0

    # --- lifecycle ---------------------------------------------------------------------------
    def connect(self) -> None:
        o = self.opts
        self.arm = SimArm(
            o["urdf"] or URDF,
            TIP_FRAME,
            lag=float(o["lag"]),
            max_velocity=float(o["max_velocity"]),
            noise=float(o["noise"]),
            seed=int(o["seed"]),
        )
        self._demo_count = 0

    def arm_description(self) -> ArmDescription:
        kin = self.arm.kin if self.arm is not None else None
        if kin is not None:
            return ArmDescription(kin.urdf_path, kin.tip_frame)
        return ArmDescription(self.opts["urdf"] or URDF, TIP_FRAME)

    def simulate_demonstrations(self, trajectories, variation="human", seed=None):
        """The simulated person performs each trajectory on a fresh simulated arm (``SimArm``'s
        default dynamics, this backend's sensor ``noise``); the measured tip positions, same shape."""
        return demonstrate(trajectories, variation, seed=seed, dt=self.features.control_period, noise=float(self.opts["noise"]))
