"""Which MuJoCo and MJX releases are installed, and whether they belong together (reads package metadata only).

mujoco and mujoco-mjx are versioned together; a mismatched pair imports fine and then fails deep inside
`mjx.put_model` (mujoco 4.1.0 with mujoco-mjx 3.17.0: "'MjModel' object has no attribute 'geom_solmix'").
`hopper_mjx.sim.engine` runs `check_versions` before it imports mujoco.mjx; policy files record
`installed_versions()` so that eval.py can say when a policy runs on another engine than it learned on.
"""

from __future__ import annotations

from importlib import metadata

TESTED = {"mujoco": "4.1.0", "mujoco-mjx": "4.1.0"}  # the pair pyproject.toml pins and the suite passed on


class EngineVersionError(ImportError):
    """mujoco and mujoco-mjx come from different releases (or one is missing); the message says how to fix it."""


def installed_versions() -> dict[str, str | None]:
    """{'mujoco': version or None, 'mujoco-mjx': version or None}, from the installed package metadata."""
    found: dict[str, str | None] = {}
    for name in TESTED:
        try:
            found[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            found[name] = None
    return found


def release(version: str) -> tuple[str, ...]:
    """Major.minor.patch: the release a version belongs to (a post-release or local suffix is ignored)."""
    return tuple(version.split("+")[0].split(".post")[0].split(".")[:3])


def check_versions(found: dict[str, str | None] | None = None) -> dict[str, str]:
    """The installed versions; EngineVersionError unless mujoco and mujoco-mjx are both there, from one release."""
    found = installed_versions() if found is None else found
    fix = "pip install " + " ".join(f"'{name}=={version}'" for name, version in TESTED.items())
    missing = [name for name, version in found.items() if version is None]
    if missing:
        raise EngineVersionError(f"hopper_mjx needs {' and '.join(missing)}, which is not installed: {fix}")
    if release(found["mujoco"]) != release(found["mujoco-mjx"]):
        raise EngineVersionError(
            f"mujoco {found['mujoco']} and mujoco-mjx {found['mujoco-mjx']} are installed, but they must come "
            f"from the same release (MJX fails on another release's mujoco); fix it with: {fix}"
        )
    return {name: str(version) for name, version in found.items()}
