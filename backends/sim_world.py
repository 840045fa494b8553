"""The simulated world the simulated backends share: the Reachy 2021 left arm at joint level and
the simulated person who moves it.

``sim`` drives ``SimArm``; ``mujoco`` drives its own body (``mujoco/arm.py``) from the same home
pose (``home_q``) and has the same person move it; the Reachy rehearsal server
(``reachy/server.py``) serves ``SimArm`` joints and has the person draw on them.

**The arm.** ``SimArm`` is a kinematic simulator (no dynamics), its settings a ``SimArmConfig``;
each ``step(dt)``

* stiff arm: every joint tracks its goal as a first-order lag (time constant ``lag`` s) with a
  velocity limit (``max_velocity`` rad/s), then the joint limits;
* compliant arm: the goals are ignored and the arm goes where an external hand takes it
  (``move_hand(xyz)``: the tip is dragged there through IK from the present joints, as a person
  holding the gripper does); the goals follow the present position, so stiffening holds it;
* an external push (``apply_push(offset)``) holds the tip displaced by ``offset`` during that step
  (joints moved through IK); once released, the displacement relaxes with the servo lag.

The measured tip position is the forward kinematics of the simulated joints plus optional
Gaussian sensor noise (``noise`` m); it never comes from a command.

**The person** (kinesthetic teaching) does not replay the trajectory exactly.  With a seed, each
demonstration gets

* a timing warp: a smooth monotone re-timing of the trajectory (the letter is drawn faster in
  places and slower in others, start and end fixed),
* a small scaling about the letter's centre and a small offset (the letter is drawn a little
  bigger or smaller, a little elsewhere on the table; z offset smaller than x/y),
* jitter: smooth (low-pass) hand tremor added to every step.

Variation levels (``variation=``), the numbers being one standard deviation:

====== ===== ============= ========= ========== ==========
level  gain  timing warp   scale     offset xy  jitter
====== ===== ============= ========= ========== ==========
none   0     0             0         0          0          (the trajectory exactly)
low    0.5   1.5 steps     2.5 %     5 mm       1 mm
human  1     3 steps       5 %       10 mm      2 mm       (default)
high   2     6 steps       10 %      20 mm      4 mm
====== ===== ============= ========= ========== ==========

A float is a gain on the ``human`` numbers (``variation=1.0`` == ``human``).  The hand moves the
simulated arm; what ``demonstrate`` returns is what the arm's sensors measured (FK of the
simulated joints, plus the arm's sensor noise), not the hand path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from cernet_cli.data.augment import LEVELS, level_gain

from .kinematics import ArmKinematics, IKError
from .reachy2021 import HOME_POSE_LEFT, TIP_FRAME, URDF

# tip position of the authors' home pose (reachy2021.HOME_POSE_LEFT), torso frame
HOME_TIP = HOME_POSE_LEFT[:3, 3].copy()
ELBOW_90 = np.array([0.0, 0.0, 0.0, -math.pi / 2, 0.0, 0.0, 0.0])


def home_q(kin: ArmKinematics) -> np.ndarray:
    """The joint angles of the home pose (tip at ``HOME_TIP``, elbow bent) of the arm ``kin``
    describes: IK from the elbow at 90 degrees, found once per URDF and tip frame."""
    return np.array(_solve_home(str(kin.urdf_path), kin.tip_frame))


@lru_cache(maxsize=None)
def _solve_home(urdf: str, tip: str) -> tuple[float, ...]:
    kin = ArmKinematics(urdf, tip)
    q = ELBOW_90[: kin.n].copy() if kin.n == len(ELBOW_90) else np.zeros(kin.n)
    try:
        for _ in range(100):
            q = kin.ik(q, HOME_TIP)
    except IKError as e:
        raise e.at("while finding the home pose") from None
    return tuple(q)


@dataclass(frozen=True)
class SimArmConfig:
    """What a ``SimArm`` is: its description, servo dynamics and sensor noise."""

    urdf: str | Path = URDF
    tip_frame: str = TIP_FRAME
    lag: float = 0.05  # s, the joints' first-order tracking time constant
    max_velocity: float = 3.0  # rad/s
    noise: float = 0.0  # m, one sd on the measured tip
    seed: int | None = None  # of the sensor noise (None: fresh)
    hand_iters: int = 3  # IK steps per tick a hand drags the compliant tip with


class SimArm:
    def __init__(self, config: SimArmConfig | None = None):
        c = self.config = config or SimArmConfig()
        self.kin = ArmKinematics(c.urdf, c.tip_frame)
        self.lag, self.max_velocity, self.noise = float(c.lag), float(c.max_velocity), float(c.noise)
        self.hand_iters = int(c.hand_iters)
        self.rng = np.random.default_rng(c.seed)
        self.home_q = home_q(self.kin)
        self._q_servo = self.kin.clip(self.home_q)
        self.q_goal = self._q_servo.copy()
        self.q = self._q_servo.copy()  # present joint positions (rad)
        self.compliant = False
        self._hand: np.ndarray | None = None
        self._push: np.ndarray | None = None
        self._disp = np.zeros(3)  # tip displacement held by an external force
        self.time = 0.0

    @property
    def joint_names(self) -> list[str]:
        return self.kin.joint_names

    # --- what a controller sees ---------------------------------------------------------------
    def set_joint_goals(self, q_goal) -> None:
        self.q_goal = self.kin.clip(np.asarray(q_goal, dtype=float))

    def set_compliant(self, on: bool) -> None:
        self.compliant = bool(on)
        if not on:  # stiffen where it is: hold, do not jump
            self._hand = None
            self.q_goal = self.q.copy()

    def tip_position(self) -> np.ndarray:
        x = self.kin.fk(self.q)
        if self.noise > 0:
            x = x + self.rng.normal(0.0, self.noise, 3)
        return x

    def true_tip_position(self) -> np.ndarray:
        return self.kin.fk(self.q)

    # --- the outside world --------------------------------------------------------------------
    def move_hand(self, xyz) -> None:
        """A hand takes the (compliant) tip towards ``xyz`` during the next step."""
        self._hand = np.asarray(xyz, dtype=float).reshape(3)

    def release_hand(self) -> None:
        self._hand = None

    def apply_push(self, offset) -> None:
        """An external force holds the tip displaced by ``offset`` (m) during the next step."""
        self._push = np.asarray(offset, dtype=float).reshape(3)

    def teleport(self, q) -> None:
        """Put the joints at ``q`` at once (resets, tests)."""
        self._q_servo = self.kin.clip(np.asarray(q, dtype=float))
        self.q = self._q_servo.copy()
        self.q_goal = self.q.copy()
        self._disp[:] = 0.0

    # --- time ---------------------------------------------------------------------------------
    def step(self, dt: float) -> None:
        kin = self.kin
        if self.compliant:
            if self._hand is not None:
                self._q_servo = kin.ik(self.q, self._hand, iters=self.hand_iters)
            else:
                self._q_servo = self.q.copy()
            self.q_goal = self._q_servo.copy()
        else:
            a = 1.0 if self.lag <= 0 else 1.0 - math.exp(-dt / self.lag)
            dq = a * (self.q_goal - self._q_servo)
            vmax = self.max_velocity * dt
            self._q_servo = kin.clip(self._q_servo + np.clip(dq, -vmax, vmax))
        # an external force: held while applied, relaxes with the servo lag once released
        if self._push is not None:
            self._disp = self._push
            self._push = None
        elif self._disp.any():
            self._disp = self._disp * (0.0 if self.lag <= 0 else math.exp(-dt / self.lag))
            if np.abs(self._disp).max() < 1e-6:
                self._disp = np.zeros(3)
        if self._disp.any():
            x = kin.fk(self._q_servo) + self._disp
            self.q = kin.ik(self._q_servo, x, iters=3)
        else:
            self.q = self._q_servo.copy()
        self.time += dt


# --- the simulated person ----------------------------------------------------------------------
VARIATIONS = LEVELS  # none / low / human / high: gains 0, 0.5, 1, 2
# the 'human' numbers (gain 1): one sd
WARP_STEPS = 3.0
SCALE_SD = 0.05
OFFSET_XY_SD = 0.010
OFFSET_Z_SD = 0.002
JITTER_SD = 0.002


def variation_gain(variation: str | float) -> float:
    """The variation level as a gain on 'human' (the same levels as training augmentation)."""
    return level_gain(variation, what="variation")


def _smooth_noise(rng, T: int, width: float, dims: int = 1) -> np.ndarray:
    """Unit-sd noise low-passed with a Gaussian kernel of ``width`` steps, shape (T, dims)."""
    w = max(1, int(3 * width))
    k = np.exp(-0.5 * (np.arange(-w, w + 1) / width) ** 2)
    n = rng.normal(size=(T + 2 * w, dims))
    out = np.stack([np.convolve(n[:, d], k, mode="valid") for d in range(dims)], axis=1)
    return out / (out.std(axis=0, keepdims=True) + 1e-12)


def varied_path(trajectory, variation: str | float = "human", seed: int | None = None) -> np.ndarray:
    """The path the simulated hand follows for one demonstration of ``trajectory`` (T, 3)."""
    ref = np.asarray(trajectory, dtype=float)
    if ref.ndim != 2 or ref.shape[1] != 3:
        raise ValueError(f"a trajectory is (T, 3), got {ref.shape}")
    g = variation_gain(variation)
    if g == 0:
        return ref.copy()
    rng = np.random.default_rng(seed)
    T = len(ref)
    t = np.arange(T, dtype=float)
    # timing warp: t -> t + w(t), w smooth, zero at both ends, kept monotone
    bump = np.sin(np.pi * t / (T - 1))
    w = g * WARP_STEPS * bump * _smooth_noise(rng, T, T / 6)[:, 0]
    tw = t + w
    tw = np.maximum.accumulate(np.clip(tw, 0, T - 1))
    warped = np.stack([np.interp(tw, t, ref[:, d]) for d in range(3)], axis=1)
    # scale about the centre (x/y of the letter; z kept near the table), offset
    centre = warped.mean(axis=0)
    s = 1.0 + g * SCALE_SD * rng.normal(size=3) * np.array([1.0, 1.0, 0.2])
    off = g * rng.normal(size=3) * np.array([OFFSET_XY_SD, OFFSET_XY_SD, OFFSET_Z_SD])
    path = centre + (warped - centre) * s + off
    # hand jitter
    path = path + g * JITTER_SD * _smooth_noise(rng, T, 2.0, 3)
    return path


class Demonstrator:
    """The simulated person: moves a compliant arm (``SimArm``, mujoco's body) along a varied copy of ``trajectory``, one step at a time.

    ``start(arm)`` puts the hand (and the arm) at the first point, as the person does during the
    countdown; then each ``drive(arm, t)`` before the arm's step ``t`` -> ``t+1`` moves the hand
    to point ``t + 1``.  After the last point the hand holds still.
    """

    def __init__(self, trajectory, variation: str | float = "human", seed: int | None = None):
        self.trajectory = np.asarray(trajectory, dtype=float)
        self.variation, self.seed = variation, seed
        self.path = varied_path(self.trajectory, variation, seed)

    def __len__(self):
        return len(self.path)

    def start(self, arm) -> None:
        arm.set_compliant(True)
        for _ in range(30):  # bring the arm to the start point
            arm.move_hand(self.path[0])
            arm.step(0.0)

    def drive(self, arm, t: int) -> None:
        arm.move_hand(self.path[min(t + 1, len(self.path) - 1)])


def demonstrate(
    trajectories, variation: str | float = "human", seed: int | None = None, arm=None, dt: float = 0.05
) -> np.ndarray:
    """Run the simulated arm through demonstrations and return what its sensors measured.

    ``trajectories`` (T, 3) or (B, T, 3) m -> observed positions of the same shape.  Demonstration
    b uses seed ``seed + b`` (or fresh randomness when ``seed`` is None).  ``arm``: the arm it is
    performed on (default: a ``SimArm`` of the default ``SimArmConfig``, noise seeded by ``seed``).
    """
    trajs = np.asarray(trajectories, dtype=float)
    single = trajs.ndim == 2
    if single:
        trajs = trajs[None]
    if trajs.ndim != 3 or trajs.shape[2] != 3:
        raise ValueError(f"trajectories must be (T, 3) or (B, T, 3), got {np.shape(trajectories)}")
    if arm is None:
        arm = SimArm(SimArmConfig(seed=seed))
    out = np.empty_like(trajs)
    for b, ref in enumerate(trajs):
        demo = Demonstrator(ref, variation, None if seed is None else seed + b)
        arm.teleport(arm.home_q)
        demo.start(arm)
        for t in range(len(ref)):
            out[b, t] = arm.tip_position()
            demo.drive(arm, t)
            arm.step(dt)
        arm.set_compliant(False)
    return out[0] if single else out
