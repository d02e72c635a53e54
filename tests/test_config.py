"""Every invalid number is refused where it enters: the config sections and the scenarios raise the project's
own error, naming the field and the value (property-based over every numeric field, plus a hand table)."""

from __future__ import annotations

import dataclasses
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hopper_mjx import config as cf
from hopper_mjx.evaluation import scenarios as sc

SECTIONS = {
    "robot": cf.RobotConfig,
    "controller": cf.ControllerConfig,
    "env": cf.EnvConfig,
    "disturbances": cf.DisturbanceConfig,
    "ddpg": cf.DDPGConfig,
    "train": cf.TrainConfig,
}
NUMERIC = [
    (section, f.name)
    for section, kind in SECTIONS.items()
    for f in dataclasses.fields(kind)
    if isinstance(f.default, int | float) and not isinstance(f.default, bool)
]
NOT_FINITE = st.sampled_from([math.nan, math.inf, -math.inf])


@settings(max_examples=300, deadline=None)
@given(field=st.sampled_from(NUMERIC), value=NOT_FINITE)
def test_no_numeric_field_takes_nan_or_inf(field, value):
    section, name = field
    with pytest.raises(cf.ConfigError) as error:
        SECTIONS[section](**{name: value})
    assert f"{section}.{name}" in str(error.value) and str(value) in str(error.value)


# (section, field, a value outside its range): hand-picked, independent of the bounds written in config.py
OUT_OF_RANGE = [
    ("robot", "torso_mass", 0.0),
    ("robot", "toe_mass", -0.1),
    ("robot", "spring_stiffness", -1.0),
    ("robot", "timestep", 0.0),
    ("robot", "timestep", 0.5),
    ("robot", "solver_iterations", 0),
    ("controller", "landing_kp", -1.0),
    ("controller", "arm_torque_limit", 0.0),
    ("controller", "leg_free_length", -0.3),
    ("controller", "contact_off_force", -2.0),
    ("env", "episode_s", 0.0),
    ("env", "episode_s", 1e12),
    ("env", "control_dt", -0.01),
    ("env", "max_leg_tilt", 2.0),
    ("env", "init_tilt_deg", -1.0),
    ("env", "init_speed", 100.0),
    ("env", "action_scale", 0.0),
    ("disturbances", "push_prob", 1.5),
    ("disturbances", "push_force_max", -5.0),
    ("disturbances", "push_duration", 0.0),
    ("disturbances", "drop_max", 3.0),
    ("disturbances", "tilt_max_deg", 80.0),
    ("disturbances", "drop_hop_min", 0),
    ("ddpg", "actor_lr", 0.0),
    ("ddpg", "critic_lr", -1e-3),
    ("ddpg", "gamma", 1.0),
    ("ddpg", "tau", 0.0),
    ("ddpg", "batch_size", 0),
    ("ddpg", "noise_sigma", -0.1),
    ("ddpg", "noise_theta", 2.5),
    ("ddpg", "reward_scale", 0.0),
    ("ddpg", "actor_hidden", (64, 0)),
    ("train", "lanes", 0),
    ("train", "iterations", -3),
    ("train", "env_steps_per_iter", 0),
    ("train", "seed", -1),
    ("train", "stop_at_survival", 1.5),
    ("train", "stop_at_drift", -0.5),
    ("env", "hop_speed_weight", 0.2),
]


@pytest.mark.parametrize("section, name, value", OUT_OF_RANGE)
def test_out_of_range_values_are_refused_by_name(section, name, value):
    with pytest.raises(cf.ConfigError) as error:
        SECTIONS[section](**{name: value})
    assert f"{section}.{name}" in str(error.value) and str(value) in str(error.value)


@pytest.mark.parametrize(
    ("section", "name"),
    [
        ("robot", "physics"),
        ("robot", "mjx_solver"),
        ("env", "reward"),
        ("env", "obs_frame"),
        ("env", "toe_height"),
        ("env", "flight_controller"),
    ],
)
def test_unknown_choices_are_refused_by_name(section, name):
    with pytest.raises(cf.ConfigError, match=rf"{section}\.{name} must be .*'nonsense'"):
        SECTIONS[section](**{name: "nonsense"})


def test_defaults_and_presets_are_valid():
    for preset in cf.PRESETS.values():
        assert cf.replace(preset) == preset  # rebuilt through every __post_init__
    with pytest.raises(cf.ConfigError, match="multiple of robot.timestep"):
        cf.replace(cf.Config(), env={"control_dt": 0.005}, robot={"timestep": 0.003})


def test_a_config_stored_before_mjxs_solver_fields_keeps_the_cg_it_ran():
    """robot.mjx_solver and mjx_solver_iterations came after runs and policies were stored with MJX on the MJCF's
    CG and robot.solver_iterations: such a config loads as that, not as today's Newton."""
    stored = cf.config_to_dict(cf.replace(cf.PRESETS["quick"], robot={"solver_iterations": 6}))
    before = stored | {"robot": {k: v for k, v in stored["robot"].items() if not k.startswith("mjx_solver")}}
    robot = cf.config_from_dict(before).robot
    assert (robot.mjx_solver, robot.mjx_solver_iterations, robot.solver_iterations) == ("cg", 6, 6)
    assert cf.config_from_dict(stored).robot.mjx_solver == "newton"


def test_a_stored_config_with_removed_fields_loads_and_refuses_to_train_one_that_used_them():
    """Fields deleted with the research tools (config.REMOVED_AFTER) are dropped when they hold their neutral
    value; one that was on is refused for a run (naming it and the commit that still has it) and dropped for a
    policy's config, so the committed policies trained with them still load, unless it changes how the policy acts
    (config.REMOVED_ACTING): that is refused for a policy too; any other unknown field is refused."""
    stored = cf.config_to_dict(cf.PRESETS["robust"])
    off = {section: dict(stored[section]) for section in stored}
    for sections in cf.REMOVED_AFTER.values():
        for section, fields in sections.items():
            off[section] |= {k: 20.0 if v is None else v for k, v in fields.items()}  # None: any value is off
    assert cf.config_from_dict(off) == cf.PRESETS["robust"]
    for commit, section, field, value in (
        ("659ac9b", "train", "clone_steps", 4000),
        ("659ac9b", "ddpg", "train_outputs", "thrust"),
        ("659ac9b", "env", "stance_correction_cost", 0.2),
        ("e3bbb13", "train", "init_policy", "policies/beyond.npz"),
        ("e3bbb13", "ddpg", "actor_start", 4000),
        ("e3bbb13", "env", "stance_correction", 1.0),
        ("e3bbb13", "controller", "flight_return_kp", 1.5),
    ):
        on = off | {section: off[section] | {field: value}}
        message = rf"uses {section}\.{field}={value!r}, removed from hopper_mjx after commit {commit}"
        with pytest.raises(cf.RemovedFeatureError, match=message):
            cf.config_from_dict(on)
        if field in cf.REMOVED_ACTING.get(section, set()):
            with pytest.raises(cf.RemovedFeatureError, match=message):
                cf.config_from_dict(on, removed="drop")
        else:
            assert cf.config_from_dict(on, removed="drop") == cf.PRESETS["robust"]
    with pytest.raises(cf.ConfigError, match=r"unknown env fields in the stored config: \['stance_cost'\]"):
        cf.config_from_dict(stored | {"env": stored["env"] | {"stance_cost": 0.0}}, removed="drop")


def test_the_distributional_support_must_hold_the_largest_return():
    robust = cf.PRESETS["robust"]  # 'steady', gamma 0.99: returns up to 1 / 0.01 = 100, support up to 110
    assert robust.ddpg.critic_atoms and robust.ddpg.critic_v_max >= 100.0
    # gamma 0.995: up to 200 (by hand); alive_bonus 0.2: 1.2 / 0.01 = 120; either would clip the targets
    for changes, largest in (({"ddpg": {"gamma": 0.995}}, "200"), ({"env": {"alive_bonus": 0.2}}, "120")):
        with pytest.raises(cf.ConfigError, match=f"critic_v_max 110 is below the largest return .*, {largest} ="):
            cf.replace(robust, **changes)
    assert cf.replace(robust, ddpg={"gamma": 0.995, "critic_v_max": 210.0}).ddpg.critic_v_max == 210.0
    assert cf.replace(robust, ddpg={"gamma": 0.995, "critic_atoms": 0}).ddpg.gamma == 0.995  # a scalar critic


SCENARIO_PARAMS = {
    sc.push: {
        "force": st.floats(max_value=-1e-6),
        "duration": st.floats(max_value=0.0),
        "at_time": st.floats(max_value=-1e-6),
    },
    sc.drop: {"height_cm": st.floats(min_value=20.01), "at_hop": st.integers(max_value=0)},
    sc.tilt: {"deg": st.floats(min_value=30.01), "at_hop": st.integers(max_value=0)},
}
BAD_SCENARIO = st.sampled_from(list(SCENARIO_PARAMS)).flatmap(
    lambda make: st.sampled_from(list(SCENARIO_PARAMS[make])).flatmap(
        lambda name: st.tuples(st.just(make), st.just(name), SCENARIO_PARAMS[make][name] | NOT_FINITE)
    )
)


@settings(max_examples=300, deadline=None)
@given(case=BAD_SCENARIO)
def test_parametric_scenarios_refuse_bad_values_by_name(case):
    make, name, value = case
    with pytest.raises(sc.ScenarioError) as error:
        make(**{name: value})
    assert f"--{name.replace('_', '-')}" in str(error.value) and str(value) in str(error.value)
