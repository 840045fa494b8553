"""``mujoco``: the Reachy 2021 left arm as a body in MuJoCo (gravity, servos, a table, a pen).

The physics model is built at run time from the arm's URDF (``model.build``: the project's
Reachy 2021 left arm, or ``-o urdf=PATH``), with the masses and inertias of ``model.INERTIALS``
for links that have none, the torso fixed, a table whose top is at ``table_z`` and a pen tip (a
sphere on the tip frame) in contact with it.  Every joint is held by a model of its actual
Dynamixel servo (``servos.py``: ROBOTIS datasheet numbers, firmware default gains).

Each tick: the same PlaCo IK as ``sim`` from the last joint goal towards the commanded tip, the
goals go to the servos (``latency`` ticks later), then 50 ms of physics; the measured tip is the
tip site of the simulated state (+ optional sensor ``noise``).  Compliant (record, live infer):
the servos' torque is off and the simulated person (``sim.demonstrator``) guides the tip by hand.
A push (``perturb --kind push --size S``) is a force on the tip, during each pushed tick, of the
size that would move the held tip by S metres statically against the servos' stiffness.

    cernet generate --backend mujoco --model runs/F --letters abc
    cernet perturb --backend mujoco --model runs/F --kind push --size 0.03
"""

from __future__ import annotations

from cernet_cli.constants import DT, TABLE_Z
from cernet_cli.robot.backend import ArmDescription, Features, Option

from ..reachy2021 import REACH_ENVELOPE, TABLE_WORKSPACE, TIP_FRAME, URDF
from ..sim.demonstrator import VARIATIONS, Demonstrator, demonstrate, variation_gain
from ..simulated import SimulatedArmBackend, seed_option

__all__ = ["MujocoBackend"]

# the table's top: 1 cm under the built-in alphabet's table (TABLE_Z), just under the lowest
# point of the paper's Reachy recordings (z = -0.4086 m): every recorded letter is above it
DEFAULT_TABLE_Z = round(TABLE_Z - 0.01, 6)  # -0.41, not -0.41000000000000003


class MujocoBackend(SimulatedArmBackend):
    name = "mujoco"
    description = "Reachy 2021 left arm as a body in MuJoCo: gravity, Dynamixel servo models, a table, a pen"
    features = Features(
        control_period=DT,
        can_move=True,
        can_compliant=True,
        simulated=True,
        physics=True,
        can_push=True,
        can_demonstrate=True,
        workspace=TABLE_WORKSPACE,
        envelope=REACH_ENVELOPE,
        max_step_limit=0.05,
    )
    options = (
        Option("noise", 0.0, "sensor noise on the measured tip position (m, one sd)", min=0, max=0.05),
        Option(
            "latency", 0, "control latency: a joint goal reaches the servos this many ticks later", min=0, max=20, integer=True
        ),
        Option("timestep", 0.002, "physics time step (s)", min=1e-4, max=0.01),
        Option("table_z", DEFAULT_TABLE_Z, "height of the table's top (m, torso frame)", min=-1.0, max=0.5),
        Option("friction", 0.3, "pen-table friction coefficient", min=0, max=2),
        Option("gravity", True, "gravity on (false: a weightless arm, for comparison)"),
        Option("max_joint_step", 0.2, "largest joint change per IK call (rad)", min=1e-6, max=1.0),
        Option("ik_iters", 2, "PlaCo QP steps per tick", min=1, max=1000, integer=True),
        Option("variation", "human", f"demonstrator variation: {'|'.join(VARIATIONS)} or a gain"),
        seed_option(),
        Option("realtime", False, "pace ticks at the 20 Hz control period"),
        Option("urdf", "", "arm description (default: the built-in Reachy 2021 left arm)"),
    )
    requires = ("mujoco", "placo", "pinocchio")
    extra = "mujoco"

    def __init__(self, **opts):
        super().__init__(**opts)
        variation_gain(self.opts["variation"])  # fail early on a bad level
        self.arm = None
        self.demo: Demonstrator | None = None
        self._t = 0
        self.n_ticks = 0
        self._demo_count = 0

    # --- lifecycle ---------------------------------------------------------------------------
    def _make_arm(self, seed=None):
        from .arm import PhysicsArm

        o = self.opts
        return PhysicsArm(
            o["urdf"] or URDF,
            TIP_FRAME,
            table_z=float(o["table_z"]),
            timestep=float(o["timestep"]),
            noise=float(o["noise"]),
            seed=int(o["seed"]) if seed is None else seed,
            latency=int(o["latency"]),
            friction=float(o["friction"]),
            gravity=bool(o["gravity"]),
        )

    def connect(self) -> None:
        self.arm = self._make_arm()
        self._demo_count = 0

    def external_forces(self):
        """The push acting during the last tick, for the 3-D view: [(tip point, force N)]."""
        arm = self.arm
        if arm is None or not arm.last_force.any():
            return []
        return [(arm.true_tip_position(), arm.last_force.copy())]

    def arm_description(self) -> ArmDescription:
        kin = self.arm.kin if self.arm is not None else None
        if kin is not None:
            return ArmDescription(kin.urdf_path, kin.tip_frame)
        return ArmDescription(self.opts["urdf"] or URDF, TIP_FRAME)

    def simulate_demonstrations(self, trajectories, variation="human", seed=None):
        """The simulated person performs each trajectory on a fresh physics arm (this backend's
        options); the measured tip positions, same shape."""
        arm = self._make_arm(seed=seed)
        return demonstrate(trajectories, variation, seed=seed, arm=arm, dt=self.features.control_period)
