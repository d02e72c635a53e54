"""Evaluation scenarios as data: the paper's tests (Results section) and ours beyond it.

A scenario says which disturbances each lane meets; the evaluation runs it on many seeds at once.
Lanes are split round-robin across a scenario's groups (push directions, push forces), so one compiled
rollout serves every scenario: the schedules are data (`disturbances.fixed_schedule`), not code.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from hopper_mjx.config import (
    ABOUT_Y_DEG,
    MAX_GROUND_STEP,
    MAX_TILT_DEG,
    NON_NEGATIVE,
    POSITIVE,
    Bounds,
    ConfigError,
    check_number,
    validate_numbers,
)

SURVIVES, FALLS, NOT_IN_PAPER = "survives", "falls", "-"
KINDS = ("fixed", "directions", "random_push", "sweep", "random_sweep")
RANDOM_TIME_STEP = 0.01  # s: random push starts are rounded to the control period (a multiple of the physics step)


class ScenarioError(ValueError):
    """An unknown scenario name or a bad scenario parameter; the message lists what is allowed."""


@dataclass(frozen=True)
class Disturbance:
    """One lane's disturbances: the keyword arguments of `disturbances.fixed_schedule`."""

    push_force: float = 0.0  # N, horizontal, on the upper body
    push_direction_deg: float = 0.0  # deg from +x
    push_start: float = 0.0  # s into the episode
    push_duration: float = 0.1  # s
    drop: float = 0.0  # m the ground is lowered at drop_hop (negative raises it)
    drop_hop: int = 0  # touchdown number (from 1), 0 = none
    drop_second_hop: int = 0  # touchdown where the same drop repeats, 0 = none
    tilt_deg: float = 0.0  # deg
    tilt_axis_deg: float = 0.0  # horizontal tilt axis, deg from +x (90 = about y)
    tilt_hop: int = 0  # touchdown whose ground is tilted, 0 = none

    def __post_init__(self) -> None:
        bounds = {
            "push_force": NON_NEGATIVE,
            "push_start": NON_NEGATIVE,
            "push_duration": POSITIVE,
            "drop": Bounds(-MAX_GROUND_STEP, MAX_GROUND_STEP),
            "drop_hop": NON_NEGATIVE,
            "drop_second_hop": NON_NEGATIVE,
            "tilt_deg": Bounds(-MAX_TILT_DEG, MAX_TILT_DEG),
            "tilt_hop": NON_NEGATIVE,
        }
        try:
            validate_numbers(self, "disturbance", bounds)
        except ConfigError as error:
            raise ScenarioError(str(error)) from None

    def kwargs(self) -> dict:
        """As keyword arguments of `fixed_schedule`."""
        return dataclasses.asdict(self)

    def active(self) -> dict:
        """Only the parts that do something, for reports (a push without force is no push)."""
        out: dict = {}
        if self.push_force > 0:
            out.update(
                push_force_n=self.push_force,
                push_direction_deg=self.push_direction_deg,
                push_start_s=self.push_start,
                push_duration_s=self.push_duration,
            )
        if self.drop != 0 and self.drop_hop:
            out.update(drop_m=self.drop, drop_hop=self.drop_hop)
            if self.drop_second_hop:
                out["drop_second_hop"] = self.drop_second_hop
        if self.tilt_deg != 0 and self.tilt_hop:
            out.update(tilt_deg=self.tilt_deg, tilt_axis_deg=self.tilt_axis_deg, tilt_hop=self.tilt_hop)
        return out


@dataclass(frozen=True)
class Scenario:
    """A named test: the disturbance every lane meets, or how lanes split across directions/forces/times.

    kind: 'fixed' (the same `disturbance` on every lane), 'directions' (the push of `disturbance` turned to
    `directions` evenly spaced headings), 'random_push' (the push at a per-seed random start time and heading),
    'sweep' (the push of `disturbance` at `sweep_points` forces over `sweep_forces`, lanes split across them, to
    find the largest that every seed survives), 'random_sweep' (every seed at each force of that grid, pushed at
    its own random moment and heading, the same at every force: the largest force that `sweep_survival` of the
    seeds survive, whenever in the hop the push comes).
    """

    name: str
    description: str
    paper_outcome: str = NOT_IN_PAPER  # 'survives' / 'falls' as reported in the paper, '-' when not a paper test
    disturbance: Disturbance = Disturbance()
    kind: str = "fixed"
    directions: int = 8  # headings for 'directions'
    random_time_s: tuple[float, float] = (0.5, 10.0)  # s, start-time range for 'random_push'
    sweep_forces: tuple[float, float] = (0.0, 60.0)  # N, force range for 'sweep'
    sweep_points: int = 16  # forces on the first sweep grid (fewer when there are fewer lanes)
    sweep_survival: float = 1.0  # share of the seeds that must survive a force for 'random_sweep' to count it

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ScenarioError(f"scenario {self.name!r}: kind must be one of {', '.join(KINDS)}, got {self.kind!r}")
        if self.paper_outcome not in (SURVIVES, FALLS, NOT_IN_PAPER):
            raise ScenarioError(f"scenario {self.name!r}: paper_outcome {self.paper_outcome!r}")
        try:
            validate_numbers(
                self,
                f"scenario {self.name!r}",
                {"directions": Bounds(1), "sweep_points": Bounds(2), "sweep_survival": Bounds(0.0, 1.0)},
            )
        except ConfigError as error:
            raise ScenarioError(str(error)) from None
        if self.kind in ("sweep", "random_sweep") and not (0 <= self.sweep_forces[0] < self.sweep_forces[1]):
            raise ScenarioError(f"scenario {self.name!r}: sweep_forces must be 0 <= min < max, got {self.sweep_forces}")

    @property
    def group_key(self) -> str | None:
        """What the lane groups differ in, for the report ('direction_deg', 'force_n'), or None."""
        return {"directions": "direction_deg", "sweep": "force_n", "random_sweep": "force_n"}.get(self.kind)

    def params(self) -> dict:
        """JSON-ready description of what this scenario does."""
        out: dict = {"kind": self.kind, **self.disturbance.active()}
        if self.kind == "directions":
            out["directions"] = self.directions
            out.pop("push_direction_deg", None)
        if self.kind in ("random_push", "random_sweep"):
            out["push_start_range_s"] = list(self.random_time_s)
            for key in ("push_start_s", "push_direction_deg"):
                out.pop(key, None)
        if self.kind in ("sweep", "random_sweep"):
            out["sweep_forces_n"] = list(self.sweep_forces)
            out.pop("push_force_n", None)
        if self.kind == "random_sweep":
            out["sweep_survival"] = self.sweep_survival
        return out

    def at_force(self, force: float) -> Scenario:
        """One force of a 'random_sweep': a 'random_push' of `force` N, each seed pushed at its own moment and
        heading, which depend on the seed alone and so are the same at every force."""
        if self.kind != "random_sweep":
            raise ScenarioError(f"scenario {self.name!r} is not a random_sweep")
        return dataclasses.replace(
            self,
            name=f"{self.name}_{force:g}N",
            kind="random_push",
            disturbance=dataclasses.replace(self.disturbance, push_force=float(force)),
        )

    def sweep_grid(self, lanes: int) -> np.ndarray:
        """The first sweep grid of forces, N: `sweep_points` of them, or one per lane when lanes are fewer."""
        return np.linspace(*self.sweep_forces, max(2, min(self.sweep_points, lanes)))

    def group_values(self, lanes: int, forces: Sequence[float] | None = None) -> list[float] | None:
        """The value each group stands for (heading in deg or force in N), None for ungrouped kinds."""
        if self.kind == "directions":
            return [360.0 * g / self.directions for g in range(self.directions)]
        if self.kind == "sweep":
            return [float(f) for f in (self.sweep_grid(lanes) if forces is None else forces)]
        return None

    def lane_plan(
        self, seeds: Sequence[int], duration_s: float, forces: Sequence[float] | None = None
    ) -> tuple[list[Disturbance], list[int]]:
        """Each lane's disturbance and its group index (0 for ungrouped kinds); lane i has seed seeds[i].

        `forces` replaces the sweep grid (the engine refines the sweep around the first failure with it).
        """
        lanes = len(seeds)
        values = self.group_values(lanes, forces)
        groups = [i % len(values) for i in range(lanes)] if values else [0] * lanes
        base = self.disturbance
        if self.kind == "directions":
            plan = [dataclasses.replace(base, push_direction_deg=values[g]) for g in groups]
        elif self.kind == "sweep":
            plan = [dataclasses.replace(base, push_force=values[g]) for g in groups]
        elif self.kind == "random_sweep":  # one force at a time (`forces`, else the disturbance's own)
            return self.at_force(forces[0] if forces else base.push_force).lane_plan(seeds, duration_s)
        elif self.kind == "random_push":
            lo, hi = self.random_time_s
            hi = max(lo, min(hi, duration_s - 1.0))  # leave a second after the push to see its effect
            plan = []
            for seed in seeds:
                rng = np.random.default_rng(seed)  # per seed, so a lane replays alone with --seeds 1 --seed S
                start = round(rng.uniform(lo, hi) / RANDOM_TIME_STEP) * RANDOM_TIME_STEP
                plan.append(dataclasses.replace(base, push_start=start, push_direction_deg=rng.uniform(0.0, 360.0)))
        else:
            plan = [base] * lanes
        return plan, groups

    def record_lanes(self, lanes: int, count: int, forces: Sequence[float] | None = None) -> list[int]:
        """Which lanes to record for figures: spread across the groups, so each shown lane differs."""
        count = min(count, lanes)
        values = self.group_values(lanes, forces)
        if not values or len(values) <= count:
            return list(range(count))
        return sorted({int(round(g)) for g in np.linspace(0, min(len(values), lanes) - 1, count)})


def _check_params(kind: str, **params: tuple[float, Bounds | None]) -> None:
    """The parameters of a parametric scenario, each finite and within its bounds (named as the CLI names them)."""
    try:
        for name, (value, bounds) in params.items():
            check_number(f"{kind}: --{name.replace('_', '-')}", value, bounds)
    except ConfigError as error:
        raise ScenarioError(str(error)) from None


def push(force: float = 25.0, duration: float = 0.1, direction_deg: float = 0.0, at_time: float = 0.8) -> Scenario:
    """A parametric push (N, s, deg from +x, s into the episode), from the CLI."""
    _check_params(
        "push",
        force=(force, NON_NEGATIVE),
        duration=(duration, POSITIVE),
        direction_deg=(direction_deg, None),
        at_time=(at_time, NON_NEGATIVE),
    )
    name = f"push_{force:g}N_{duration:g}s_{direction_deg:g}deg_at{at_time:g}s"
    return Scenario(
        name,
        f"push of {force:g} N for {duration:g} s toward {direction_deg:g} deg at {at_time:g} s",
        disturbance=Disturbance(
            push_force=force, push_duration=duration, push_direction_deg=direction_deg, push_start=at_time
        ),
    )


def drop(height_cm: float = 3.0, at_hop: int = 3, second_hop: int = 0) -> Scenario:
    """A parametric ground drop (cm, negative raises it) at touchdown `at_hop` (and `second_hop`), from the CLI."""
    _check_params(
        "drop",
        height_cm=(height_cm, Bounds(-100 * MAX_GROUND_STEP, 100 * MAX_GROUND_STEP)),
        at_hop=(at_hop, Bounds(1)),
        second_hop=(second_hop, NON_NEGATIVE),
    )
    again = f"+{second_hop}" if second_hop else ""
    return Scenario(
        f"drop_{height_cm:g}cm_hop{at_hop}{again}",
        f"ground {height_cm:g} cm lower at hop {at_hop}" + (f" and {second_hop}" if second_hop else ""),
        disturbance=Disturbance(drop=height_cm / 100.0, drop_hop=at_hop, drop_second_hop=second_hop),
    )


def tilt(deg: float = 3.0, axis_deg: float = 0.0, at_hop: int = 3) -> Scenario:
    """A parametric ground tilt (deg, about the horizontal axis at `axis_deg` from +x) at touchdown `at_hop`."""
    _check_params(
        "tilt",
        deg=(deg, Bounds(-MAX_TILT_DEG, MAX_TILT_DEG)),
        axis_deg=(axis_deg, None),
        at_hop=(at_hop, Bounds(1)),
    )
    return Scenario(
        f"tilt_{deg:g}deg_axis{axis_deg:g}_hop{at_hop}",
        f"ground tilted {deg:g} deg about the axis at {axis_deg:g} deg from +x at hop {at_hop}",
        disturbance=Disturbance(tilt_deg=deg, tilt_axis_deg=axis_deg, tilt_hop=at_hop),
    )


PAPER_PUSH_TIME = 0.8  # s, the impact in the paper's Fig. 16
ANY_MOMENT_S = (1.0, 8.0)  # s: the any-moment pushes' start range, many hops of ~0.5 s after the first landings


def _paper_push(force: float) -> Disturbance:
    return Disturbance(push_force=force, push_duration=0.1, push_start=PAPER_PUSH_TIME)  # along +x


def _paper_drop(drop_m: float) -> Disturbance:
    return Disturbance(drop=drop_m, drop_hop=3, drop_second_hop=13)


def _paper_tilt(deg: float) -> Disturbance:
    return Disturbance(tilt_deg=deg, tilt_axis_deg=ABOUT_Y_DEG, tilt_hop=3)


PAPER_SCENARIOS: tuple[Scenario, ...] = (
    Scenario("flat", "flat ground, no disturbance", SURVIVES),
    Scenario("push25", "25 N for 0.1 s on the upper body along +x at 0.8 s", SURVIVES, _paper_push(25.0)),
    Scenario("push32", "32 N for 0.1 s on the upper body along +x at 0.8 s", FALLS, _paper_push(32.0)),
    Scenario("drop3", "ground 3 cm lower at hops 3 and 13", SURVIVES, _paper_drop(0.03)),
    Scenario("drop4", "ground 4 cm lower at hops 3 and 13", FALLS, _paper_drop(0.04)),
    Scenario("tilt3", "ground tilted 3 deg about y at hop 3", SURVIVES, _paper_tilt(3.0)),
    Scenario("tilt4", "ground tilted 4 deg about y at hop 3", FALLS, _paper_tilt(4.0)),
)

OUR_SCENARIOS: tuple[Scenario, ...] = (
    Scenario(
        "push_dirs",
        "25 N for 0.1 s at 0.8 s from 8 horizontal directions (lanes split across them)",
        disturbance=_paper_push(25.0),
        kind="directions",
    ),
    Scenario(
        "push32_dirs",
        "32 N for 0.1 s at 0.8 s from 8 horizontal directions (lanes split across them)",
        disturbance=_paper_push(32.0),
        kind="directions",
    ),
    Scenario(
        "push_random",
        "25 N for 0.1 s at a random time (0.5-10 s) and heading per seed",
        disturbance=Disturbance(push_force=25.0, push_duration=0.1),
        kind="random_push",
    ),
    *(
        Scenario(
            f"push_any{force}",
            f"{force} N for 0.1 s at a random moment of the hop (1-8 s) and a random heading per seed",
            disturbance=Disturbance(push_force=float(force), push_duration=0.1),
            kind="random_push",
            random_time_s=ANY_MOMENT_S,
        )
        for force in (30, 36)
    ),
    Scenario("step_up", "ground 2 cm higher at hop 3", disturbance=Disturbance(drop=-0.02, drop_hop=3)),
    Scenario(
        "mixed",
        "15 N push at 2 s toward 45 deg, ground 2 cm lower at hop 6, tilted 2 deg about y at hop 10",
        disturbance=Disturbance(
            push_force=15.0,
            push_start=2.0,
            push_direction_deg=45.0,
            drop=0.02,
            drop_hop=6,
            tilt_deg=2.0,
            tilt_axis_deg=ABOUT_Y_DEG,
            tilt_hop=10,
        ),
    ),
    Scenario(
        "push_sweep",
        "largest survivable 0.1 s push along +x at 0.8 s: a force grid across lanes, refined once",
        disturbance=_paper_push(0.0),
        kind="sweep",
    ),
    Scenario(
        "sweep_any",
        "largest 0.1 s push that 95% of the seeds survive, each pushed at its own random moment (1-8 s) and heading, "
        "the same at every force: 5 N steps up to the first failing force, then 0.5 N steps below it",
        disturbance=Disturbance(push_duration=0.1),
        kind="random_sweep",
        random_time_s=ANY_MOMENT_S,
        sweep_forces=(5.0, 60.0),
        sweep_points=12,
        sweep_survival=0.95,
    ),
)

SCENARIOS: dict[str, Scenario] = {s.name: s for s in PAPER_SCENARIOS + OUR_SCENARIOS}
GROUPS: dict[str, tuple[Scenario, ...]] = {
    "all": PAPER_SCENARIOS + OUR_SCENARIOS,
    "paper": PAPER_SCENARIOS,
    "ours": OUR_SCENARIOS,
}
PARAMETRIC = ("push", "drop", "tilt")


def names() -> list[str]:
    """Every name `select` accepts."""
    return list(GROUPS) + list(SCENARIOS) + list(PARAMETRIC)


def select(name: str) -> tuple[Scenario, ...]:
    """The scenarios named by `name`: one scenario, or a group ('all', 'paper', 'ours')."""
    if name in GROUPS:
        return GROUPS[name]
    if name in SCENARIOS:
        return (SCENARIOS[name],)
    raise ScenarioError(f"unknown scenario {name!r}; choose from: {', '.join(names())}")
