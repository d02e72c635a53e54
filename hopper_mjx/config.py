"""One configuration object for everything: robot, controllers, environment, disturbances, DDPG, training.

Every field is a frozen dataclass field with a docstring; `train.py` turns them into `--help` text.
Values marked "ruling" are this project's choices where the paper's appendices are missing
(see shared/design/robot.md); the paper's value, where it gave one, is named beside them.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

MODEL_PATH = Path(__file__).resolve().parent.parent / "models" / "hopper.xml"


class ConfigError(ValueError):
    """A configuration value is out of range; the message names the field and the value."""


def _check(condition: bool, message: str) -> None:
    if not condition:
        raise ConfigError(message)


def _check_range(name: str, lo: float, hi: float) -> None:
    _check(lo <= hi, f"{name}: min {lo} > max {hi}")


@dataclass(frozen=True)
class Bounds:
    """Where a number may lie: [lo, hi], each end open or closed, None for unbounded."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    why: str = ""  # said after the bounds in the error message

    def admits(self, value: float) -> bool:
        if self.lo is not None and (value <= self.lo if self.lo_open else value < self.lo):
            return False
        return self.hi is None or (value < self.hi if self.hi_open else value <= self.hi)

    def __str__(self) -> str:
        if self.hi is None:
            text = f"{'>' if self.lo_open else '>='} {self.lo:g}"
        elif self.lo is None:
            text = f"{'<' if self.hi_open else '<='} {self.hi:g}"
        else:
            text = f"in {'(' if self.lo_open else '['}{self.lo:g}, {self.hi:g}{')' if self.hi_open else ']'}"
        return f"{text} ({self.why})" if self.why else text


POSITIVE = Bounds(0.0, lo_open=True)
NON_NEGATIVE = Bounds(0.0)
AT_LEAST_ONE = Bounds(1.0)
FRACTION = Bounds(0.0, 1.0)
HOP = Bounds(1.0, why="hops count from 1")


def check_number(name: str, value: float, bounds: Bounds | None = None, shown: object = None) -> None:
    """A finite number (NaN and inf are never a setting) within `bounds`; else ConfigError naming it and
    `shown` (the whole setting, when the number is one item of a tuple)."""
    shown = value if shown is None else shown
    _check(math.isfinite(value), f"{name} must be a finite number, got {shown!r}")
    if bounds is not None:
        _check(bounds.admits(value), f"{name} must be {bounds}, got {shown!r}")


def validate_numbers(obj: object, section: str, bounds: dict[str, Bounds]) -> None:
    """Every number of a config section (tuples item by item) must be finite, and those in `bounds` within
    them; the error names the field and the value."""
    for f in dataclasses.fields(obj):  # type: ignore[arg-type]
        value = getattr(obj, f.name)
        for number in value if isinstance(value, tuple) else (value,):
            if isinstance(number, int | float) and not isinstance(number, bool):
                check_number(f"{section}.{f.name}", number, bounds.get(f.name), value)


PHYSICS_BACKENDS = ("mjx", "mujoco-c")
C_BRIDGES = ("auto", "ffi", "callback")
MJX_SOLVERS = ("newton", "cg")
REWARDS = ("paper", "paper_fixed", "balance", "steady")
# No time factor, every term but alive <= 0; the others are Eq. 6's 60 t [terms] Ts.
STATIONARY_REWARDS = ("balance", "steady")
OBS_FRAMES = ("world", "heading")
FLIGHT_CONTROLLERS = ("policy", "baseline", "none")
TOE_HEIGHTS = ("world", "ground")
MAX_EPISODE_STEPS = 2**31 - 1  # control steps: the env counts them in int32
MAX_GROUND_STEP = 0.20  # m: a ground drop or rise beyond the leg's length is not a disturbance but a cliff
MAX_TILT_DEG = 30.0  # deg: past this the toe's friction (0.8, ~39 deg) cannot hold any stance
ABOUT_Y_DEG = 90.0  # deg from +x: the tilt axis of the paper's tilt test ("around the y-axis")
FIRST_EVAL_SEED = 1_000_000  # test seeds (eval.py, deploy): training seeds start at 0, validation's at 2,000,000


def _field_names(obj: object) -> list[str]:
    return [f.name for f in dataclasses.fields(obj)]  # type: ignore[arg-type]


@dataclass(frozen=True)
class RobotConfig:
    """Mechanical parameters applied to models/hopper.xml when it is loaded (robot.md rulings).

    The defaults are robot.md's starting set (a 1.63 kg robot) x 12 in every mass, armature, joint stiffness
    and damping, like every force or torque gain of ControllerConfig; geometry and time constants are not
    scaled. The motion is the same (the same hop, apex and period) with 12x the forces, except where a fixed
    force or torque meets it: a push in N, and the paper's 1 N*m arm torques. The factor comes from the
    paper's push results (docs/robot.md: the scales tried and what the classical baseline held).
    models/hopper.xml holds the x12 values of what this config does not override (shank mass, armatures).
    """

    xml_path: str = str(MODEL_PATH)
    """MJCF file of the robot."""
    torso_mass: float = 12.0
    """Upper body mass, kg (ruling: mass concentrated in the upper body; robot.md's 1.0 kg x 12)."""
    arm_mass: float = 2.4
    """Mass of each arm, rod plus both counterweights, kg (paper: ~20x the toe; robot.md's 0.2 kg x 12)."""
    link_mass: float = 0.6
    """Mass of each of the four rhombus links, kg (ruling: 0.05 kg x 12)."""
    toe_mass: float = 0.12
    """Toe sphere mass, kg (ruling: 0.01 kg x 12)."""
    spring_stiffness: float = 8400.0
    """Leg spring stiffness, N/m (ruling: 700 x 12 gives the 0.18 s stance of robot.md)."""
    spring_damping: float = 9.6
    """Leg spring damping, N*s/m (zeta ~0.012: robot.md's 3 (zeta 0.05) cut to 0.8 so that the four-link sustains
    the hop, x 12)."""
    fourlink_stiffness: float = 720.0
    """Passive stiffness of the actuated rhombus hinge about alpha0, N*m/rad (paper: stiffness in every joint;
    60 x 12)."""
    arm_damping: float = 0.12
    """Arm joint damping, N*m*s/rad (ruling: 0.01 x 12)."""
    friction: float = 0.8
    """Toe-ground sliding friction coefficient (ruling)."""
    timestep: float = 0.002
    """Physics timestep, s."""
    solver_iterations: int = 8
    """CG solver iterations (MuJoCo default 100; docs/performance.md, "Solver options")."""
    ls_iterations: int = 6
    """CG line-search iterations (MuJoCo default 50)."""
    mjx_ls_iterations: int = 3
    """Line-search iterations of MJX's solver (physics='mjx'; MuJoCo C keeps ls_iterations). Under vmap MJX runs
    every one of them in every CG iteration (its line search is a scan whose early exit becomes a select): 3
    instead of 6 is 1.25x MJX's step and the same trajectories (docs/performance.md, "Where MJX's step goes")."""
    mjx_solver: str = "newton"
    """MJX's constraint solver (physics='mjx'; MuJoCo C keeps the MJCF's CG): 'newton' or 'cg'. Its Hessian is
    factored by hopper_mjx.sim.cholesky, since LAPACK's batched path deadlocks on this CPU (docs/performance.md,
    "Where MJX's step goes")."""
    mjx_solver_iterations: int = 3
    """MJX's solver iterations (physics='mjx'; MuJoCo C keeps solver_iterations). Under vmap the solver loop runs
    until every lane meets the MJCF's 1e-8 tolerance or the cap, so the cap sets the cost: with the MJCF's 8,
    Newton ran `python train.py`'s iteration no faster than CG; with 3, 1.2x (docs/performance.md)."""
    physics: str = "mjx"
    """Physics backend: 'mjx' (MJX under jit/vmap; any device) or 'mujoco-c' (MuJoCo's C engine for all lanes
    per step, called from the jitted step through robot.c_bridge; CPU, one JAX device; fastest on a CPU)."""
    impl: str = "jax"
    """MJX implementation when physics='mjx': 'jax' (default) or 'warp' (the `warp` extra; HopperEnv does not run it yet)."""
    c_threads: int = 0
    """Threads of MuJoCo's C engine when physics='mujoco-c'; 0 = one per CPU core."""
    c_bridge: str = "auto"
    """How the jitted step reaches the C engine when physics='mujoco-c': 'ffi' (an XLA FFI handler in C++, built
    with the system's C++ compiler on first use), 'callback' (jax.pure_callback into mujoco.batch; slower per
    substep) or 'auto' (ffi where it builds, else callback with a warning). Both give the same numbers."""

    def __post_init__(self) -> None:
        positive = ("torso_mass", "arm_mass", "link_mass", "toe_mass")
        non_negative = ("spring_stiffness", "spring_damping", "fourlink_stiffness", "arm_damping", "friction")
        bounds = {name: POSITIVE for name in positive} | {name: NON_NEGATIVE for name in non_negative}
        bounds |= {
            "timestep": Bounds(0.0, 0.02, lo_open=True),  # s; beyond 20 ms the 4 ms contact solref is meaningless
            "solver_iterations": AT_LEAST_ONE,
            "ls_iterations": AT_LEAST_ONE,
            "mjx_ls_iterations": AT_LEAST_ONE,
            "mjx_solver_iterations": AT_LEAST_ONE,
            "c_threads": Bounds(0, 1024),
        }
        validate_numbers(self, "robot", bounds)
        _check(self.impl in ("jax", "warp"), f"robot.impl must be 'jax' or 'warp', got {self.impl!r}")
        _check(
            self.mjx_solver in MJX_SOLVERS, f"robot.mjx_solver must be one of {MJX_SOLVERS}, got {self.mjx_solver!r}"
        )
        _check(
            self.physics in PHYSICS_BACKENDS, f"robot.physics must be one of {PHYSICS_BACKENDS}, got {self.physics!r}"
        )
        _check(self.physics == "mjx" or self.impl == "jax", "robot.impl='warp' needs robot.physics='mjx'")
        _check(self.c_bridge in C_BRIDGES, f"robot.c_bridge must be one of {C_BRIDGES}, got {self.c_bridge!r}")


@dataclass(frozen=True)
class ControllerConfig:
    """Gains of the paper's hybrid controllers (Eq. 1-5); the paper's Appendix C values are not public."""

    leg_free_length: float = 0.30
    """L0 of Eq. 1-2, m: the leg's free length (ruling, robot.md)."""
    k2: float = 1.0 / 0.30
    """k2 of Eq. 1, 1/m; k1 = 4 k2 L0 / pi follows from Eq. 2."""
    landing_kp: float = 60.0
    """Jump PD proportional gain while landing (spring compressing), N*m per unit e1 (5 x 12)."""
    landing_kd: float = 6.0
    """Jump PD derivative gain while landing, N*m*s per unit e1 (0.5 x 12)."""
    takeoff_kp: float = 960.0
    """Jump PD proportional gain after maximum compression (spring extending), N*m per unit e1 (80 x 12)."""
    takeoff_kd: float = 6.0
    """Jump PD derivative gain after maximum compression, N*m*s per unit e1 (0.5 x 12)."""
    arm_safe_kp: float = 6.0
    """Stance arm PD, safe gain set (Eq. 4-5), N*m/rad (0.5 x 12)."""
    arm_safe_kd: float = 1.2
    """Stance arm PD, safe gain set, N*m*s/rad (0.1 x 12)."""
    arm_risky_kp: float = 1.5
    """Stance arm PD, risky (reduced) gain set, N*m/rad (0.125 x 12)."""
    arm_risky_kd: float = 0.6
    """Stance arm PD, risky gain set, N*m*s/rad (0.05 x 12)."""
    risky_leg_angle: float = math.radians(1.0)
    """Leg tilt beyond which a landing counts as risky when the arm correction would tilt it further, rad."""
    contact_on_force: float = 12.0
    """Phase detector: toe force that starts contact, N (hysteresis: above the off threshold; 1 x 12)."""
    contact_off_force: float = 2.4
    """Phase detector: toe force below which contact ends, N (0.2 x 12)."""
    extending_rate: float = 0.01
    """Phase detector: spring rate above which the stance switches to take-off, m/s."""
    fourlink_torque_limit: float = 72.0
    """Saturation of actuator 1 (four-link), N*m (ruling: sets the sustained apex, ~0.40 m; 6 x 12)."""
    arm_torque_limit: float = 1.0
    """Saturation of actuators 2 and 3 (arms), N*m (paper: the actor outputs [-1, 1] N*m)."""
    baseline_kp: float = 24.0
    """Classical flight baseline: arm torque per rad of leg-angle error, N*m/rad (2 x 12)."""
    baseline_kd: float = 1.2
    """Classical flight baseline: arm torque per rad/s of leg rate, N*m*s/rad (0.1 x 12)."""
    baseline_kv: float = 0.25
    """Classical flight baseline (Raibert): leg angle per m/s of horizontal speed, rad*s/m."""

    def __post_init__(self) -> None:
        gains = [n for n in _field_names(self) if n.endswith(("_kp", "_kd")) or n == "baseline_kv"]
        bounds = {name: NON_NEGATIVE for name in gains + ["contact_on_force", "contact_off_force", "extending_rate"]}
        bounds |= {
            "leg_free_length": POSITIVE,
            "k2": POSITIVE,
            "risky_leg_angle": Bounds(0.0, math.pi / 2),
            "fourlink_torque_limit": POSITIVE,
            "arm_torque_limit": POSITIVE,
        }
        validate_numbers(self, "controller", bounds)
        _check(
            self.contact_on_force >= self.contact_off_force,
            f"controller.contact_on_force {self.contact_on_force} < contact_off_force {self.contact_off_force}",
        )

    @property
    def k1(self) -> float:
        """k1 of Eq. 2, 1/rad: makes e1 = 0 at alpha = pi/4 and d = 0."""
        return 4.0 * self.k2 * self.leg_free_length / math.pi


@dataclass(frozen=True)
class DisturbanceConfig:
    """Per-lane, per-episode disturbance ranges; each is drawn uniformly in [min, max] at reset."""

    push_prob: float = 0.0
    """Probability that an episode has a push on the upper body."""
    push_force_min: float = 0.0
    """Push magnitude, N (paper: 25 N survives, 32 N falls)."""
    push_force_max: float = 0.0
    """Push magnitude upper bound, N."""
    push_duration: float = 0.1
    """Push duration, s (paper: 0.1 s)."""
    push_time_min: float = 0.5
    """Earliest push start, s into the episode."""
    push_time_max: float = 3.0
    """Latest push start, s."""
    push_direction_min_deg: float = 0.0
    """Push direction in the horizontal plane, deg from +x."""
    push_direction_max_deg: float = 360.0
    """Push direction upper bound, deg."""
    drop_prob: float = 0.0
    """Probability of a ground height change."""
    drop_min: float = 0.0
    """Ground lowered by this much at the chosen hop, m (negative raises it; paper: 3 cm ok, 4 cm falls)."""
    drop_max: float = 0.0
    """Ground drop upper bound, m."""
    drop_hop_min: int = 3
    """Hop (touchdown number, from 1) whose ground is changed (paper: 3 and 13)."""
    drop_hop_max: int = 3
    """Hop upper bound."""
    drop_second_hop: int = 0
    """Touchdown where the same drop repeats (paper: 13), 0 = none."""
    tilt_prob: float = 0.0
    """Probability of a ground tilt."""
    tilt_min_deg: float = 0.0
    """Ground tilt angle, deg (paper: 3 deg ok, 4 deg falls after ~7 s)."""
    tilt_max_deg: float = 0.0
    """Ground tilt upper bound, deg."""
    tilt_axis_min_deg: float = 0.0
    """Horizontal tilt axis, deg from +x."""
    tilt_axis_max_deg: float = 360.0
    """Tilt axis upper bound, deg."""
    tilt_hop_min: int = 3
    """Hop whose ground is tilted."""
    tilt_hop_max: int = 3
    """Hop upper bound."""

    def __post_init__(self) -> None:
        fractions = ("push_prob", "drop_prob", "tilt_prob")
        bounds = {name: FRACTION for name in fractions}
        non_negative = ("push_force_min", "push_force_max", "push_time_min", "push_time_max")
        bounds |= {name: NON_NEGATIVE for name in non_negative}
        bounds |= {
            "push_duration": POSITIVE,
            "drop_min": Bounds(-MAX_GROUND_STEP, MAX_GROUND_STEP),
            "drop_max": Bounds(-MAX_GROUND_STEP, MAX_GROUND_STEP),
            "tilt_min_deg": Bounds(-MAX_TILT_DEG, MAX_TILT_DEG),
            "tilt_max_deg": Bounds(-MAX_TILT_DEG, MAX_TILT_DEG),
            "drop_hop_min": HOP,
            "drop_hop_max": HOP,
            "tilt_hop_min": HOP,
            "tilt_hop_max": HOP,
            "drop_second_hop": NON_NEGATIVE,
        }
        validate_numbers(self, "disturbances", bounds)
        for prefix in (
            "push_force",
            "push_time",
            "push_direction",
            "drop",
            "drop_hop",
            "tilt",
            "tilt_axis",
            "tilt_hop",
        ):
            suffix = "_deg" if prefix in ("push_direction", "tilt", "tilt_axis") else ""
            _check_range(
                f"disturbances.{prefix}_min/max",
                getattr(self, f"{prefix}_min{suffix}"),
                getattr(self, f"{prefix}_max{suffix}"),
            )


@dataclass(frozen=True)
class EnvConfig:
    """The batched environment: control rate, episode, reward, termination, initial states."""

    control_dt: float = 0.01
    """Control period of the learned flight torques, s (paper: 100 Hz)."""
    episode_s: float = 10.0
    """Episode length before truncation, s (paper's tests: 40 s)."""
    reward: str = "balance"
    """'paper' (Eq. 6 as printed), 'paper_fixed' (-8|arm world angles|, Fn in body weights), 'balance'
    (ruling: every living step worth 0.2-1, no time factor) or 'steady' (ruling: 'balance' that also charges
    speed, the arms' travel and spin, quadratically; reward.STEADY); docs say which the presets use and why."""
    obs_frame: str = "world"
    """Axes of the horizontal components of Table 1's velocities and leg angles (and of the stance PD's risky
    test): 'world' (as printed) or 'heading' (the torso's heading frame, so the policy need not see its yaw)."""
    toe_height: str = "world"
    """Table 1's toe height P_t_z measured from 'world' z = 0 (as printed) or from this lane's 'ground' under the
    toe: with 'world' a policy trained on flat ground reads a 3 cm lower ground as a toe 3 cm lower than it has
    ever seen (docs/learning.md)."""
    alive_bonus: float = 0.0
    """Ruling: added to every living step (inside Eq. 6's bracket, or to balance's alive term; 0 = as defined)."""
    thrust_correction: float = 0.0
    """Our extension: a third action, times this many N*m, is added to the jump PD's T1 (Eq. 1-3) in every phase
    (saturated at the four-link limit), so the actor can also change the leg's thrust and its swing after a push;
    0 = the two actions (T2, T3) of the paper. Ignored when no policy acts; the reward does not charge it."""
    flight_controller: str = "policy"
    """Who sets T2, T3 in flight: 'policy' (the action, as in the paper), 'baseline' (the classical PD alone,
    hopper_mjx.control.baseline), or 'none' (zero torque)."""
    actuators_off: bool = False
    """T1 = T2 = T3 = 0 throughout: the passive robot of the paper's drop test (Fig. 8)."""
    action_scale: float = 1.0
    """Torque per unit action, N*m (paper: the actor's [-1, 1] is [-1, 1] N*m; capped by the arm torque limit)."""
    max_leg_tilt: float = 0.6
    """Terminate when the leg tilts more than this from vertical about x or y, rad (Eq. 6's 0.6)."""
    min_torso_height: float = 0.12
    """Terminate when the torso is this close to the ground, m (anything but the toe touching it)."""
    drop_height_min: float = 0.18
    """Initial drop height of the toe above the ground, m (paper's drop test: 0.22)."""
    drop_height_max: float = 0.24
    """Initial drop height upper bound, m."""
    init_tilt_deg: float = 1.0
    """Initial body tilt drawn uniformly up to this, deg, about a random horizontal axis."""
    init_speed: float = 0.1
    """Initial horizontal speed drawn uniformly up to this, m/s, in a random direction."""
    init_yaw_deg: float = 0.0
    """Initial heading drawn uniformly in +-this, deg (ruling for training: start where drift leads; evaluation
    keeps 0)."""
    init_arm_deg: float = 0.0
    """Initial arm joint angles drawn uniformly in +-this, deg (ruling for training, as init_yaw_deg)."""
    arm_travel_scale: float = 0.6
    """The arms' joint angle at which the 'steady' reward's arm-travel charge reaches its full weight, rad (the stops
    are at 1.57): past it the charge stops growing, so a larger scale keeps charging the last of the range."""
    hop_speed_weight: float = 0.0
    """'steady' only: the weight of its charge on each flight's horizontal speed (the hop's drift; full at
    reward.HOP_SPEED_SCALE m/s). Below 0.2, so with the other charges (0.8 in all) a living step stays worth more
    than a fall; 0 = off."""
    reset_chunk: int = 32
    """When at most this many lanes end in a step, only they are reset; more, and every lane is reset in one pass
    and kept where it ended (0: always every lane). A reset costs MJX kinematics per lane it touches: one pass
    over all 1,024 lanes for the one or two that ended cost ~14% of a mujoco-c step. The same lanes either way, to
    float32 rounding (XLA rounds a batch of another size differently)."""

    def __post_init__(self) -> None:
        bounds = {
            "reset_chunk": NON_NEGATIVE,
            "control_dt": Bounds(0.0, 1.0, lo_open=True),  # s
            "episode_s": POSITIVE,
            "action_scale": POSITIVE,
            "max_leg_tilt": Bounds(0.0, math.pi / 2, lo_open=True),  # rad
            "min_torso_height": NON_NEGATIVE,
            "drop_height_min": Bounds(0.0, 2.0),  # m
            "drop_height_max": Bounds(0.0, 2.0),
            "init_tilt_deg": Bounds(0.0, 45.0),
            "init_speed": Bounds(0.0, 10.0),  # m/s
            "init_yaw_deg": Bounds(0.0, 180.0),
            "init_arm_deg": Bounds(0.0, 80.0),  # the stops are at 90
            "arm_travel_scale": Bounds(0.0, math.pi / 2, lo_open=True),  # rad
            "hop_speed_weight": Bounds(0.0, 0.2, hi_open=True, why="so that a living step beats a fall"),
            "thrust_correction": NON_NEGATIVE,  # N*m; at most controller.fourlink_torque_limit (Config checks)
        }
        validate_numbers(self, "env", bounds)
        _check(
            self.episode_s / self.control_dt < MAX_EPISODE_STEPS,
            f"env.episode_s {self.episode_s!r} s is {self.episode_s / self.control_dt:.3g} control steps, "
            f"more than the step counter holds ({MAX_EPISODE_STEPS:,})",
        )
        _check(
            self.reward in REWARDS, f"env.reward must be one of {', '.join(map(repr, REWARDS))}, got {self.reward!r}"
        )
        _check(
            self.toe_height in TOE_HEIGHTS,
            f"env.toe_height must be one of {', '.join(map(repr, TOE_HEIGHTS))}, got {self.toe_height!r}",
        )
        _check(
            self.obs_frame in OBS_FRAMES,
            f"env.obs_frame must be one of {', '.join(map(repr, OBS_FRAMES))}, got {self.obs_frame!r}",
        )
        _check(
            self.flight_controller in FLIGHT_CONTROLLERS,
            f"env.flight_controller must be one of {', '.join(map(repr, FLIGHT_CONTROLLERS))}, got {self.flight_controller!r}",
        )
        _check_range("env.drop_height_min/max", self.drop_height_min, self.drop_height_max)

    @property
    def action_dim(self) -> int:
        """The actor's outputs: (T2, T3), and with thrust_correction a third, the addition to T1."""
        return 3 if self.thrust_correction > 0 else 2


@dataclass(frozen=True)
class DDPGConfig:
    """DDPG hyper-parameters (the paper used MATLAB's DDPG: sample time 0.01 s, discount 0.99, tau 1e-3)."""

    actor_hidden: tuple[int, ...] = (64, 64)
    """Actor MLP hidden sizes (paper: not given)."""
    critic_hidden: tuple[int, ...] = (128, 128)
    """Critic MLP hidden sizes (paper: not given)."""
    actor_lr: float = 1e-4
    """Actor Adam learning rate (3e-4 turned the body before the first landing in quick runs)."""
    critic_lr: float = 1e-3
    """Critic Adam learning rate."""
    gamma: float = 0.99
    """Discount per control step (paper: 0.99)."""
    n_step: int = 1
    """Rewards summed per transition before the critic bootstraps (ddpg/returns.py; 1 = one-step DDPG, as in the
    paper): a fall reaches the critic's values of the steps before it n at a time. At most train.env_steps_per_iter
    (the windows stay inside one iteration's collected chunk)."""
    tau: float = 0.05
    """Soft target update rate (paper: 1e-3). Ruling: 0.05, because the critic must bootstrap ~100 steps
    deep (gamma 0.99) and each round takes ~1/tau updates; at 5e-3 the quick run's Q stayed at a tenth of
    the returns and the actor followed it into falling sooner."""
    batch_size: int = 256
    """Minibatch size per gradient step."""
    buffer_size: int = 200_000
    """Replay ring-buffer capacity, transitions."""
    grad_clip: float = 1.0
    """Global gradient-norm clip for both networks."""
    noise: str = "ou"
    """Exploration noise: 'ou' (Ornstein-Uhlenbeck per lane) or 'gaussian'."""
    noise_sigma: float = 0.05
    """Noise scale, in units of the action range (small: 0.3 N*m turns the body past the fall limit within one flight)."""
    noise_theta: float = 0.15
    """OU mean-reversion rate per control step."""
    noise_decay: float = 0.999
    """Noise scale multiplier per iteration (floored at noise_sigma_min)."""
    noise_sigma_min: float = 0.05
    """Smallest noise scale after decay."""
    noise_sigma_max: float = 0.0
    """Per-lane exploration: above noise_sigma, the lanes' noise scales spread log-evenly from noise_sigma (lane 0) to
    this (the last lane), so a few lanes explore far from the actor while most stay near it (as in Parallel
    Q-Learning); the decay scales them all. 0 = every lane noise_sigma."""
    reward_scale: float = 1.0
    """Rewards are multiplied by this before learning (the env logs the unscaled ones)."""
    actor_average: float = 0.0
    """Polyak rate per update of a slow average of the actor, which is then what is validated and exported
    (0 = off: the online actor). DDPG's actor swings between updates; an average over ~1/rate updates does less."""
    twin_critics: bool = False
    """TD3's clipped double Q: two critics, the target takes the smaller (off = plain DDPG, as in the paper)."""
    target_noise: float = 0.0
    """TD3's target policy smoothing: Gaussian noise on the target action, in action units (0 = off)."""
    target_noise_clip: float = 0.5
    """Clip of that target noise, in action units."""
    policy_delay: int = 1
    """Update the actor and the targets every this many critic updates (TD3: 2; 1 = plain DDPG)."""
    critic_atoms: int = 0
    """A distributional critic (C51, as in D4PG and FastTD3): the return as a categorical distribution over this many
    values evenly spaced in [critic_v_min, critic_v_max], trained by cross-entropy to the projected Bellman target;
    the actor follows its mean. 0 = the scalar critic (the paper's)."""
    critic_v_min: float = -10.0
    """Smallest return the distributional critic represents (a living step of the `steady` reward pays 0.2-1, so
    returns lie in [0, 1 / (1 - gamma)]; targets outside the range are clipped to it, so a bounded reward whose
    largest return exceeds critic_v_max is refused)."""
    critic_v_max: float = 110.0
    """Largest return the distributional critic represents."""
    mirror_actor: bool = False
    """The actor as the mean of itself over the robot's mirror images (x -> -x, y -> -y in the torso's frame:
    sim.signals.MIRROR_FLIPS), so it prefers no direction and the drift of a learned foot-placement bias cannot
    arise (docs/learning.md, 15); the normalizer sees every observation's mirror images too. False = the plain MLP."""

    def __post_init__(self) -> None:
        bounds = {
            "actor_hidden": AT_LEAST_ONE,
            "critic_hidden": AT_LEAST_ONE,
            "actor_lr": Bounds(0.0, 1.0, lo_open=True),
            "critic_lr": Bounds(0.0, 1.0, lo_open=True),
            "gamma": Bounds(0.0, 1.0, hi_open=True),
            "tau": Bounds(0.0, 1.0, lo_open=True),
            "batch_size": AT_LEAST_ONE,
            "buffer_size": AT_LEAST_ONE,
            "grad_clip": POSITIVE,
            "noise_sigma": NON_NEGATIVE,
            "noise_theta": Bounds(0.0, 2.0, lo_open=True, hi_open=True),  # OU is stable for 0 < theta < 2
            "noise_decay": Bounds(0.0, 1.0, lo_open=True),
            "noise_sigma_min": NON_NEGATIVE,
            "noise_sigma_max": NON_NEGATIVE,
            "reward_scale": POSITIVE,
            "target_noise": NON_NEGATIVE,
            "target_noise_clip": NON_NEGATIVE,
            "policy_delay": AT_LEAST_ONE,
            "actor_average": FRACTION,
            "n_step": AT_LEAST_ONE,
            "critic_atoms": NON_NEGATIVE,
        }
        validate_numbers(self, "ddpg", bounds)
        _check(self.critic_atoms != 1, "ddpg.critic_atoms must be 0 (a scalar critic) or at least 2, got 1")
        _check(
            self.critic_v_min < self.critic_v_max,
            f"ddpg.critic_v_min ({self.critic_v_min}) must be below critic_v_max ({self.critic_v_max})",
        )
        _check(
            self.buffer_size >= self.batch_size, f"ddpg.buffer_size {self.buffer_size} < batch_size {self.batch_size}"
        )
        _check(self.noise in ("ou", "gaussian"), f"ddpg.noise must be 'ou' or 'gaussian', got {self.noise!r}")
        _check(
            self.noise_sigma_max == 0.0 or self.noise_sigma_max > self.noise_sigma > 0.0,
            f"ddpg.noise_sigma_max must be 0 (off) or above noise_sigma > 0, got {self.noise_sigma_max} "
            f"with noise_sigma {self.noise_sigma}",
        )
        _check(bool(self.actor_hidden) and bool(self.critic_hidden), "ddpg hidden sizes: at least one layer each")


@dataclass(frozen=True)
class TrainConfig:
    """The training loop: lanes, iteration shape, length, logging and checkpoints."""

    lanes: int = 256
    """Parallel environment lanes."""
    env_steps_per_iter: int = 20
    """Control steps per lane collected in one jitted iteration (K)."""
    updates_per_iter: int = 40
    """Gradient steps per iteration (U): with K = 20 and 128 lanes, 4 sampled transitions per collected one."""
    iterations: int = 300
    """Training iterations."""
    warmup_iters: int = 5
    """Iterations of pure exploration before the first gradient step."""
    seed: int = 0
    """Training seed (evaluation seeds start at 1,000,000 and never overlap)."""
    checkpoint_every: int = 50
    """Save a checkpoint every this many iterations (and at the end)."""
    keep_checkpoints: int = 3
    """Keep the last this many checkpoints."""
    log_every: int = 5
    """Log metrics every this many iterations."""
    eval_every: int = 0
    """Validate the actor (no noise, train.eval_scenario, seeds from 2,000,000) every this many iterations, and export the
    one that validated best as policy.npz (the last as policy_last.npz); 0 = off: policy.npz is the last."""
    eval_seeds: int = 32
    """Validation seeds (parallel lanes)."""
    eval_scenario: str = "flat"
    """The evaluation scenario validated on (hopper_mjx.evaluation.scenarios; not a sweep), e.g. 'push_random'."""
    eval_duration_s: float = 40.0
    """Validation episode length, s (the paper's flat test: 40)."""
    stop_at_survival: float = 0.0
    """Stop training (a checkpoint at that iteration, the policy exported) once a validation (train.eval_every)
    reaches this survival fraction: train.iterations is then the most it runs; 0 = off, or no validations."""
    stop_at_drift: float = 0.0
    """With train.stop_at_survival: stop only once that validation's drift (the torso's mean horizontal path over
    it, m; eval's distance_m) is also at most this, so the policy exported hops in place; 0 = no drift condition."""

    def __post_init__(self) -> None:
        at_least_one = (
            "lanes",
            "env_steps_per_iter",
            "iterations",
            "checkpoint_every",
            "keep_checkpoints",
            "log_every",
        )
        bounds = {name: AT_LEAST_ONE for name in at_least_one}
        bounds |= {"updates_per_iter": NON_NEGATIVE, "warmup_iters": NON_NEGATIVE, "seed": Bounds(0, 2**32 - 1)}
        bounds |= {"eval_every": NON_NEGATIVE, "eval_seeds": AT_LEAST_ONE, "eval_duration_s": POSITIVE}
        bounds |= {"stop_at_survival": Bounds(0.0, 1.0), "stop_at_drift": NON_NEGATIVE}
        validate_numbers(self, "train", bounds)
        _check(
            self.eval_every % self.log_every == 0,
            f"train.eval_every {self.eval_every} must be a multiple of train.log_every {self.log_every} "
            "(validations are logged with the metrics)",
        )


@dataclass(frozen=True)
class Config:
    """Everything a run needs; presets below, overrides from the command line."""

    robot: RobotConfig = field(default_factory=RobotConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    env: EnvConfig = field(default_factory=EnvConfig)
    disturbances: DisturbanceConfig = field(default_factory=DisturbanceConfig)
    ddpg: DDPGConfig = field(default_factory=DDPGConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    def __post_init__(self) -> None:
        self.n_substeps  # noqa: B018 -- refuses a control period that is not a multiple of the timestep
        _check(
            self.env.thrust_correction <= self.controller.fourlink_torque_limit,
            f"env.thrust_correction {self.env.thrust_correction:g} N*m exceeds controller.fourlink_torque_limit "
            f"{self.controller.fourlink_torque_limit:g} N*m (T1 is saturated there)",
        )
        _check(
            self.ddpg.n_step <= self.train.env_steps_per_iter,
            f"ddpg.n_step {self.ddpg.n_step} must be <= train.env_steps_per_iter {self.train.env_steps_per_iter}",
        )
        dcfg = self.ddpg
        if dcfg.critic_atoms and self.env.reward in STATIONARY_REWARDS:
            # a living step pays at most the alive term: the largest return the support must hold, else it clips
            largest = dcfg.reward_scale * (1.0 + self.env.alive_bonus) / (1.0 - dcfg.gamma)
            _check(
                dcfg.critic_v_max >= largest,
                f"ddpg.critic_v_max {dcfg.critic_v_max:g} is below the largest return of the {self.env.reward!r} reward, "
                f"{largest:.4g} = reward_scale * (1 + env.alive_bonus) / (1 - gamma {dcfg.gamma:g}): raise it",
            )

    @property
    def n_substeps(self) -> int:
        """Physics steps per control step."""
        n = round(self.env.control_dt / self.robot.timestep)
        _check(
            n >= 1 and abs(n * self.robot.timestep - self.env.control_dt) < 1e-9,
            f"env.control_dt {self.env.control_dt} must be a positive multiple of robot.timestep {self.robot.timestep}",
        )
        return n

    @property
    def episode_steps(self) -> int:
        """Control steps per episode."""
        return max(1, round(self.env.episode_s / self.env.control_dt))


def replace(cfg: Config, **sections: dict) -> Config:
    """Return a copy of `cfg` with fields of its sections replaced, e.g. replace(cfg, env={"episode_s": 5})."""
    updates = {name: dataclasses.replace(getattr(cfg, name), **values) for name, values in sections.items()}
    return dataclasses.replace(cfg, **updates)


# The paper's split of work: the actor alone sets the flight arm torques (env.flight_controller="policy"). What
# made that learn and hold (docs/learning.md): the 'steady' reward, observations in the torso's heading frame
# with the toe's height above its ground, training starts at any heading with the arms up to 30 deg off, tilted
# up to 3 deg, moving up to 0.3 m/s, from 15-30 cm, 20 s episodes, TD3's twin critics, target
# smoothing and delayed actor, a slowly averaged actor as the deployed one, and validation-based selection; and,
# to hop in place, the charge on each flight's horizontal speed (env.hop_speed_weight: docs/learning.md, 12).
PURE_ENV = EnvConfig(
    reward="steady",
    obs_frame="heading",
    toe_height="ground",
    init_yaw_deg=180.0,
    init_arm_deg=30.0,
    init_tilt_deg=3.0,
    init_speed=0.3,
    drop_height_min=0.15,
    drop_height_max=0.30,
    episode_s=20.0,
    hop_speed_weight=0.1,
)
PURE_DDPG = DDPGConfig(twin_critics=True, target_noise=0.1, policy_delay=2, actor_average=0.002)
C_ROBOT = RobotConfig(physics="mujoco-c")
VALIDATED = {"eval_every": 100, "eval_seeds": 32, "eval_duration_s": 40.0, "log_every": 10, "checkpoint_every": 100}

# Beyond the paper: pushes (15-40 N from any heading, 70% of episodes), ground drops (-2 to 4.5 cm) and tilts
# (up to 4.5 deg) at hops 2-12 (30% each), randomized per lane and per episode.
ROBUST_DISTURBANCES = DisturbanceConfig(
    push_prob=0.7,
    push_force_min=15.0,
    push_force_max=40.0,
    push_time_min=0.5,
    push_time_max=15.0,
    drop_prob=0.3,
    drop_min=-0.02,
    drop_max=0.045,
    drop_hop_min=2,
    drop_hop_max=12,
    tilt_prob=0.3,
    tilt_min_deg=0.0,
    tilt_max_deg=4.5,
    tilt_hop_min=2,
    tilt_hop_max=12,
)

# policies/robust.npz: the paper's split of work trained with disturbances from scratch (starting from a paper
# run's learner collapsed first and did worse: docs/learning.md),
# validated on 32 N pushes from 8 headings. 5-step returns and per-lane exploration scales; 1,024 lanes with
# minibatches of 2,048 (as in Parallel Q-Learning and FastTD3) and a distributional critic (C51, 51 atoms):
# each measured in docs/learning.md. 300 iterations = 6.1 M env steps, 17-23 min of training here.
ROBUST = Config(
    robot=C_ROBOT,
    env=PURE_ENV,
    ddpg=dataclasses.replace(
        PURE_DDPG, n_step=5, noise_sigma_max=0.3, batch_size=2048, buffer_size=1_000_000, critic_atoms=51
    ),
    disturbances=ROBUST_DISTURBANCES,
    train=TrainConfig(
        lanes=1024,
        iterations=300,
        keep_checkpoints=12,
        eval_scenario="push32_dirs",
        **(VALIDATED | {"eval_every": 25, "checkpoint_every": 25, "log_every": 5}),
    ),
)

PRESETS: dict[str, Config] = {
    # The README's first command: the paper's setting on MJX; leaves checkpoints, metrics and the best-validated
    # policy. 5-step returns held validation from iteration ~200-300 (one-step: ~400-500), and the mirrored actor
    # (ddpg.mirror_actor) from ~100, drifting 0.1-0.3 m where the plain one drifted 0.4-5 m (docs/learning.md, 8, 12
    # and 15); a failed validation ends early and costs seconds, so it validates every 50 and stops at the first
    # that every seed survives while drifting <= 0.5 m.
    "quick": Config(
        env=PURE_ENV,
        ddpg=dataclasses.replace(PURE_DDPG, n_step=5, mirror_actor=True),
        train=TrainConfig(
            lanes=128, iterations=800, stop_at_survival=1.0, stop_at_drift=0.5, **(VALIDATED | {"eval_every": 50})
        ),
    ),
    # policies/paper.npz: the paper's setting (no disturbances while training) on MuJoCo's C engine (the fastest
    # backend on a CPU; --robot.physics mjx works too) with quick's learner: 5-step returns and one exploration scale
    # (per-lane scales, --ddpg.noise-sigma-max 0.3, and 1,200 iterations drifted 0.57 m at best, one-step returns
    # 0.89 m: docs/learning.md, 12). Its checkpoint is then chosen on push_random's validation seeds
    # (hopper_mjx.training.selection) among the last 8 (350-700, every 50), those that drift <= 0.5 m on flat
    # ground: a checkpoint's drift swings between 0.4 and 2.5 m from one to the next. 8.3 min of training here.
    "paper": Config(
        robot=C_ROBOT,
        env=PURE_ENV,
        ddpg=dataclasses.replace(PURE_DDPG, n_step=5),
        train=TrainConfig(
            lanes=128,
            iterations=700,
            keep_checkpoints=8,
            **(VALIDATED | {"eval_every": 50, "checkpoint_every": 50}),
        ),
    ),
    "robust": ROBUST,
    # policies/beyond.npz: the robust preset with a third output, up to 36 N*m added to the jump PD's thrust T1 in
    # every phase (env.thrust_correction), learned from scratch by the same DDPG with the mirrored actor and twice
    # the updates per iteration (8 sampled transitions per collected one, not 4); the recipe chooses it on pushes at
    # any moment of the hop (issue 45, item 3; docs/learning.md, 13, 15 and 17).
    "beyond": dataclasses.replace(
        ROBUST,
        env=dataclasses.replace(PURE_ENV, thrust_correction=36.0),
        ddpg=dataclasses.replace(ROBUST.ddpg, mirror_actor=True),
        train=dataclasses.replace(ROBUST.train, updates_per_iter=80),
    ),
}


def config_to_dict(cfg: Config) -> dict:
    """Plain nested dict of every field (JSON-ready), stored beside checkpoints and in exported policies."""
    return dataclasses.asdict(cfg)


# Fields deleted with the research tools and experiments that alone used them (issue 45: no committed recipe ran
# them), by the last commit that has them (e.g. `git show 659ac9b:hopper_mjx/training/imitation.py`):
# commit -> section -> field -> the value that leaves the feature off (None: a setting of a feature switched on
# elsewhere).
REMOVED_AFTER: dict[str, dict[str, dict[str, object]]] = {
    "659ac9b": {
        "env": {"stance_correction_cost": 0.0},  # a reward charge for the stance correction
        "ddpg": {"demo_weight": 0.0, "train_outputs": "all"},  # recordings in the actor loss; DDPG on the thrust alone
        "train": {"clone_steps": 0, "clone_demos": "", "clone_demo_s": None, "clone_demo_share": None},  # cloning
    },
    "e3bbb13": {
        "controller": {"takeoff_alpha_offset": 0.0, "flight_return_kp": 0.0, "flight_return_kd": 0.0},  # never on
        "env": {"policy_in_all_phases": False, "stance_correction": 0.0},  # the actor in stance (learning.md, 14)
        "ddpg": {"action_l2": 0.0, "actor_start": 0, "freeze_normalizer": False},  # warm starts and their guards
        "train": {"init_from": "", "init_policy": ""},  # a learner or an actor from another run or a policy file
        "disturbances": {  # training pushes timed from a touchdown (late flight), repeated, turned to the arm axes
            "push_axis_prob": 0.0,
            "push_touchdown_prob": 0.0,
            "push_touchdown_min": None,
            "push_touchdown_max": None,
            "push_delay_min": None,
            "push_delay_max": None,
            "push_every": 0,
        },
    },
}
# Removed fields that change how a policy acts, not only how it learned: a policy that used one is refused too.
REMOVED_ACTING: dict[str, set[str]] = {
    "controller": {"takeoff_alpha_offset", "flight_return_kp", "flight_return_kd"},
    "env": {"policy_in_all_phases", "stance_correction"},
}


class RemovedFeatureError(ConfigError):
    """A stored config uses a feature this version no longer has; the message names it and the commit that has it."""


def _with_added(section: str, given: dict) -> dict:
    """`given` (one stored section) with the fields added since it was stored set to what that version did: MJX
    ran the MJCF's CG with robot.solver_iterations before robot.mjx_solver and mjx_solver_iterations existed."""
    if section != "robot" or not given or "mjx_solver" in given:
        return given
    return {"mjx_solver": "cg", "mjx_solver_iterations": given.get("solver_iterations", 8)} | given


def _without_removed(section: str, given: dict, refuse: bool) -> dict:
    """`given` (one stored section) less the removed fields; RemovedFeatureError if one of them was on and `refuse`
    (or it changes how a policy acts)."""
    kept = dict(given)
    for commit, sections in REMOVED_AFTER.items():
        removed = sections.get(section, {})
        on = {k: v for k, v in given.items() if k in removed and removed[k] is not None and v != removed[k]}
        if on and (refuse or set(on) & REMOVED_ACTING.get(section, set())):
            used = ", ".join(f"{section}.{k}={v!r}" for k, v in on.items())
            raise RemovedFeatureError(
                f"the stored config uses {used}, removed from hopper_mjx after commit {commit} with the research "
                f"tools that used it: run it at that commit (git checkout {commit})"
            )
        kept = {k: v for k, v in kept.items() if k not in removed}
    return kept


def config_from_dict(values: dict, removed: str = "refuse") -> Config:
    """Rebuild a Config from `config_to_dict` output; unknown keys are an error (a sign of a foreign file).

    Fields added since the config was stored keep the behaviour it was stored with (`_with_added`). Fields in
    REMOVED_AFTER are dropped. One that was on (not its neutral value) is refused with `removed`
    'refuse' (a run to resume or start from: this version cannot train it) and dropped too with 'drop' (the
    config a policy was trained with, read to evaluate or deploy it: those fields only shaped how its weights
    were made), unless it is one of REMOVED_ACTING, which change how the policy acts."""
    _check(removed in ("refuse", "drop"), f"removed must be 'refuse' or 'drop', got {removed!r}")
    sections = {}
    for f in dataclasses.fields(Config):
        section_type = type(getattr(Config(), f.name))
        given = _with_added(f.name, _without_removed(f.name, dict(values.get(f.name, {})), refuse=removed == "refuse"))
        known = {g.name: g for g in dataclasses.fields(section_type)}
        unknown = set(given) - set(known)
        if unknown:
            raise ConfigError(f"unknown {f.name} fields in the stored config: {sorted(unknown)}")
        for name, value in given.items():
            if isinstance(value, list):
                given[name] = tuple(value)
        sections[f.name] = section_type(**given)
    return Config(**sections)


def load_run_config(run_dir: str | Path) -> Config:
    """The config a training run was started with (run_dir/config.json); ConfigError when it is missing or foreign."""
    path = Path(run_dir) / "config.json"
    if not path.is_file():
        raise ConfigError(f"no config.json in {str(run_dir)!r}: not a hopper_mjx run directory")
    try:
        return config_from_dict(json.loads(path.read_text())["config"])
    except (json.JSONDecodeError, KeyError, TypeError, ConfigError) as error:
        raise ConfigError(f"{str(path)!r} is not a readable run config: {error}") from None
