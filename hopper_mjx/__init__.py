"""hopper_mjx: a 3D single-legged hopping robot (Hoseinifard & Sadedel 2024) trained with DDPG on batched MJX.

Importing the package imports nothing heavy: `hopper_mjx.numpy_policy` runs an exported policy with NumPy
alone; the simulation modules import MuJoCo and MJX through `hopper_mjx.sim.engine`, which checks their versions.
"""

__version__ = "0.1.0"
