"""The compiled robot: the C model and ids of hopper_mjx.sim.model, and its MJX twin."""

from __future__ import annotations

import copy
from dataclasses import dataclass

import jax

from hopper_mjx.config import ConfigError, RobotConfig
from hopper_mjx.sim.cholesky import use_unrolled_cholesky
from hopper_mjx.sim.engine import mjx, mujoco
from hopper_mjx.sim.model import (  # noqa: F401 -- the C model's part, importable from here as before
    ALPHA0,
    ARM_GEOMS,
    RHOMBUS_GEOMS,
    SENSORS,
    RobotIds,
    build_mj_model,
    lookup_ids,
    loop_closure_error,
    model_sha256,
    rhombus_height,
)

SOLVERS = {"newton": mujoco.mjtSolver.mjSOL_NEWTON, "cg": mujoco.mjtSolver.mjSOL_CG}  # RobotConfig.mjx_solver


@dataclass(frozen=True)
class Robot:
    """The compiled robot: the C model, its MJX twin, and the ids both share."""

    cfg: RobotConfig
    mj_model: mujoco.MjModel
    mjx_model: mjx.Model
    ids: RobotIds

    @property
    def total_mass(self) -> float:
        """Mass of everything under the torso, kg."""
        return float(self.mj_model.body_subtreemass[self.ids.torso_body])


def put_mjx_model(
    model: mujoco.MjModel,
    impl: str,
    ls_iterations: int | None = None,
    solver: str | None = None,
    iterations: int | None = None,
) -> mjx.Model:
    """The MJX model for `impl` ('jax' or 'warp'), with a clear error when the warp extra is missing; with
    `ls_iterations`, `solver` ('newton' or 'cg') and `iterations`, MJX's solver gets those (`model`, MuJoCo C's,
    keeps its own). Newton's Hessian goes through hopper_mjx.sim.cholesky (LAPACK's batched path deadlocks here)."""
    if impl not in ("jax", "warp"):
        raise ConfigError(f"robot.impl must be 'jax' or 'warp', got {impl!r}")
    if impl == "warp":
        try:
            import mujoco_warp  # noqa: F401
            import warp  # noqa: F401
        except ImportError:
            raise ConfigError("robot.impl='warp' needs the warp extra: pip install -e '.[warp]'") from None
    if solver is not None and solver not in SOLVERS:
        raise ConfigError(f"MJX's solver must be one of {tuple(SOLVERS)}, got {solver!r}")
    options = {"ls_iterations": ls_iterations, "solver": solver and SOLVERS[solver], "iterations": iterations}
    changed = {k: v for k, v in options.items() if v is not None and v != getattr(model.opt, k)}
    if changed:
        model = copy.deepcopy(model)
        for name, value in changed.items():
            setattr(model.opt, name, value)
    if impl == "jax" and model.opt.solver == mujoco.mjtSolver.mjSOL_NEWTON:
        use_unrolled_cholesky()
    if impl == "jax":  # this process's own device: mjx's default, jax.devices()[0], is process 0's
        return mjx.put_model(model, impl=impl, device=jax.local_devices()[0])
    return mjx.put_model(model, impl=impl)


def load_robot(cfg: RobotConfig | None = None) -> Robot:
    """Compile the MJCF with `cfg` and return the C model, the MJX model and the ids."""
    cfg = cfg or RobotConfig()
    model = build_mj_model(cfg)
    mjx_model = put_mjx_model(model, cfg.impl, cfg.mjx_ls_iterations, cfg.mjx_solver, cfg.mjx_solver_iterations)
    return Robot(cfg=cfg, mj_model=model, mjx_model=mjx_model, ids=lookup_ids(model))
