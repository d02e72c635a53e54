"""The CPU device split train.py sets up before JAX starts, and the device count it then trains on (no JAX)."""

from __future__ import annotations

import pytest

from hopper_mjx import cli
from hopper_mjx.config import Config, replace

FLAG = cli.DEVICE_COUNT_FLAG


@pytest.fixture
def cores(monkeypatch):
    """Pretend this machine has `n` usable cores and no XLA_FLAGS of the user's (set empty, so monkeypatch
    restores the real value after the test: what the split writes must not reach later tests' subprocesses)."""
    monkeypatch.setenv("XLA_FLAGS", "")
    return lambda n: monkeypatch.setattr(cli, "usable_cores", lambda: n)


def test_mjx_splits_over_the_largest_core_count_that_divides_lanes_and_batch(cores, monkeypatch):
    cores(2)
    assert cli.split_over_cpu_cores(Config(), None) == 2
    assert f"{FLAG}=2" in cli.os.environ["XLA_FLAGS"]
    monkeypatch.setenv("XLA_FLAGS", "")
    cores(6)  # 128 lanes and a batch of 256 share no factor 3 or 6: 4 devices
    assert cli.split_over_cpu_cores(replace(Config(), train={"lanes": 128}), None) == 4
    monkeypatch.setenv("XLA_FLAGS", "")
    cores(1)
    assert cli.split_over_cpu_cores(Config(), None) == 1 and cli.os.environ["XLA_FLAGS"] == ""


def test_the_split_leaves_the_c_backend_and_a_users_flag_alone(cores, monkeypatch):
    cores(2)
    assert cli.split_over_cpu_cores(replace(Config(), robot={"physics": "mujoco-c"}), None) is None
    assert cli.os.environ["XLA_FLAGS"] == ""
    monkeypatch.setenv("XLA_FLAGS", f"{FLAG}=3")
    assert cli.split_over_cpu_cores(Config(), None) is None
    assert cli.os.environ["XLA_FLAGS"] == f"{FLAG}=3"


def test_devices_asked_for_win_and_an_accelerator_ignores_the_cpu_split(cores):
    cores(2)
    assert cli.split_over_cpu_cores(Config(), 1) == 1  # --devices 1: no split
    assert cli.training_devices(None, 2, "cpu", 2) == 2
    assert cli.training_devices(None, 2, "gpu", 1) == 1  # the host's CPU devices are not the GPU's
    assert cli.training_devices(None, None, "gpu", 4) == 4
    assert cli.training_devices(3, 2, "cpu", 2) == 3


RESUMABLE = frozenset({"iterations", "log_every"})


def test_resume_accepts_the_runs_own_flags_and_names_one_that_differs():
    """A job script re-runs its command with --resume: the run's own flags and preset pass, a change is refused."""
    from hopper_mjx.config import PRESETS, ConfigError

    stored = cli.build_config("paper", {"ddpg": {"actor_lr": 3e-4}, "train": {"seed": 2}})
    same = {"ddpg": {"actor_lr": 3e-4}, "train": {"seed": 2, "iterations": 1600}}
    resumed = cli.resume_config(stored, "paper", same, RESUMABLE)
    assert resumed == replace(stored, train={"iterations": 1600})  # only the resumable field moved
    assert cli.resume_config(stored, None, {}, RESUMABLE) == stored
    for preset, changes, named in (
        (None, {"ddpg": {"actor_lr": 1e-4}}, "--ddpg.actor-lr 0.0001 differs from the run's 0.0003"),
        (None, {"train": {"seed": 3}}, "--train.seed 3 differs from the run's 2"),
        ("robust", {"ddpg": {"actor_lr": 3e-4}, "train": {"seed": 2}}, "--preset robust gives --"),
    ):
        with pytest.raises(ConfigError, match=named):
            cli.resume_config(stored, preset, changes, RESUMABLE)
    assert PRESETS["robust"] != PRESETS["paper"]
