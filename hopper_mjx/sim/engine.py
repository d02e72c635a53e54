"""MuJoCo and MJX, imported in one place: after the release check (hopper_mjx.versions), and quietly.

Every module that needs MJX imports it from here, so a mismatched mujoco / mujoco-mjx pair stops at the
first import with one line that names both versions and the pip command that fixes it.
"""

from __future__ import annotations

import contextlib
import io

from hopper_mjx.versions import check_versions

VERSIONS = check_versions()  # raises hopper_mjx.versions.EngineVersionError on a mismatched pair

import mujoco  # noqa: E402

# mujoco.mjx prints "Failed to import warp" to stdout when the optional warp extra is absent; that is
# expected on the default install, so keep it off the user's terminal.
with contextlib.redirect_stdout(io.StringIO()):
    from mujoco import mjx  # noqa: E402

__all__ = ["VERSIONS", "mjx", "mujoco"]
