"""What a fresh install promises: matching MuJoCo / MJX releases (or one clear line), exact pins, and a policy
runner that needs NumPy alone."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from hopper_mjx import versions

REPO = Path(__file__).resolve().parent.parent


def test_mismatched_engine_is_named_with_its_fix():
    with pytest.raises(versions.EngineVersionError) as error:
        versions.check_versions({"mujoco": "4.1.0", "mujoco-mjx": "3.17.0"})
    message = str(error.value)
    assert "mujoco 4.1.0 and mujoco-mjx 3.17.0" in message and "pip install 'mujoco==" in message
    with pytest.raises(versions.EngineVersionError, match="needs mujoco-mjx, which is not installed"):
        versions.check_versions({"mujoco": "4.1.0", "mujoco-mjx": None})
    assert versions.check_versions({"mujoco": "4.1.0", "mujoco-mjx": "4.1.0"}) == {
        "mujoco": "4.1.0",
        "mujoco-mjx": "4.1.0",
    }
    assert versions.check_versions() == versions.installed_versions()  # this environment's own pair matches


@pytest.mark.parametrize(
    "argv",
    [
        ["train.py", "--run-dir", "{tmp}/run", "--train.iterations", "1"],
        ["eval.py", "--controller", "baseline", "--seeds", "1", "--duration-s", "0.1", "--out", "{tmp}/out"],
    ],
)
def test_clis_refuse_a_mismatched_engine_in_one_line(argv, tmp_path):
    """The CLIs, with the installed metadata faked to report mujoco-mjx 3.17.0: exit 2, one line, no traceback,
    nothing written."""
    argv = [a.format(tmp=tmp_path) for a in argv]
    fake = (
        "import importlib.metadata as m, runpy, sys; real = m.version; "
        "m.version = lambda name: '3.17.0' if name == 'mujoco-mjx' else real(name); "
        f"sys.argv = {argv!r}; runpy.run_path({argv[0]!r}, run_name='__main__')"
    )
    run = subprocess.run([sys.executable, "-c", fake], cwd=REPO, capture_output=True, text=True, timeout=120)
    lines = [line for line in run.stderr.splitlines() if line.strip()]
    assert run.returncode == 2, run.stderr
    assert len(lines) == 1 and "mujoco-mjx 3.17.0" in lines[0] and "pip install" in lines[0], run.stderr
    assert not any(tmp_path.iterdir())


def test_pins_are_exact_and_the_engine_pair_matches():
    """Every runtime dependency is pinned to the version tested, and mujoco / mujoco-mjx to one release."""
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    pins = dict(dep.split("==") for dep in project["dependencies"])
    assert all("==" in dep for dep in project["dependencies"]), project["dependencies"]
    assert pins["mujoco"] == pins["mujoco-mjx"] == versions.TESTED["mujoco"] == versions.TESTED["mujoco-mjx"]
    assert pins["jax"] == pins["jaxlib"]


def test_numpy_policy_imports_numpy_alone():
    """A robot's computer runs the exported policy with NumPy only: no JAX, no MuJoCo imported."""
    code = (
        "import sys; from hopper_mjx.numpy_policy import NumpyPolicy; "
        "heavy = sorted(m for m in sys.modules if m.split('.')[0] in ('jax', 'jaxlib', 'mujoco', 'flax')); "
        "print(heavy); sys.exit(1 if heavy else 0)"
    )
    run = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stdout + run.stderr
