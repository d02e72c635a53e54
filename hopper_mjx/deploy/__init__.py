"""The whole hybrid controller for ONE robot with NumPy on a stock mujoco.MjData: what a robot's computer runs.

`HybridController` reads one MjData's sensors (encoders, an IMU, a toe force sensor: the MJCF's sensors), keeps
the phase, builds Table 1's observation in the policy's frame, runs the exported actor at 100 Hz and returns
(T1, T2, T3) at the physics rate, with the same source of the laws as the JAX env (hopper_mjx.control.torques).
Importing it imports no JAX. `python -m hopper_mjx.deploy --policy policies/paper.npz` runs it in the viewer.
"""

from hopper_mjx.deploy.controller import DeployError, HybridController, controller_config

__all__ = ["DeployError", "HybridController", "controller_config"]
