"""hopper_mjx: a 3D single-legged hopping robot (Hoseinifard & Sadedel 2024) trained with DDPG on batched MJX."""

import contextlib
import io

# mujoco.mjx prints "Failed to import warp" to stdout when the optional warp extra is absent;
# that is expected on the default install, so keep it off the user's terminal.
with contextlib.redirect_stdout(io.StringIO()):
    import mujoco.mjx  # noqa: F401

__version__ = "0.1.0"
