"""A trained actor as plain NumPy: load `policy.npz`, call it on observations. No JAX import.

File format (read with allow_pickle=False):
    kernel_0 .. kernel_{L-1}, bias_0 .. bias_{L-1}   Dense layers; ReLU between, tanh after the last
    obs_mean, obs_var (obs_dim,), obs_clip ()         the running normalizer: clip((obs - mean) / sqrt(var + 1e-8))
    action_scale (action_dim,)                        N*m per unit action (torque = action * action_scale)
    obs_names (obs_dim,) str                          the observation order (Table 1)
    mirror_obs (G, obs_dim), mirror_action (G, action_dim)   optional: a mirrored actor's sign tables; the action is
                                                      the mean over the G images of signs_a * mlp(signs_o * x)
    metadata () str                                   JSON: config, command, git commit, MJCF sha256, training counters
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

NORMALIZER_EPS = 1e-8


class PolicyFileError(ValueError):
    """The policy file is missing, unreadable, or not a policy of the expected shape."""


@dataclass(frozen=True)
class NumpyPolicy:
    """Deterministic actor: obs (obs_dim,) or (B, obs_dim) -> action in [-1, 1] of shape (action_dim,) or (B, action_dim)."""

    kernels: tuple[np.ndarray, ...]
    biases: tuple[np.ndarray, ...]
    obs_mean: np.ndarray
    obs_var: np.ndarray
    obs_clip: float
    action_scale: np.ndarray
    obs_names: tuple[str, ...]
    metadata: dict[str, Any]
    mirrors: tuple[np.ndarray, np.ndarray] | None = None  # (mirror_obs, mirror_action): a mirrored actor's signs

    @property
    def obs_dim(self) -> int:
        return int(self.kernels[0].shape[0])

    @property
    def action_dim(self) -> int:
        return int(self.kernels[-1].shape[1])

    @classmethod
    def load(cls, path: str | Path) -> NumpyPolicy:
        """Read and validate a policy file written by `hopper_mjx.training.checkpoint.export_policy`."""
        path = Path(path)
        if not path.is_file():
            raise PolicyFileError(f"no policy file at {str(path)!r}")
        if not zipfile.is_zipfile(path):  # np.load would suggest unpickling it: never for a policy
            raise PolicyFileError(f"{str(path)!r} is not a policy file (an .npz archive exported by train.py)")
        try:
            with np.load(path, allow_pickle=False) as npz:
                arrays = {k: npz[k] for k in npz.files}
        except Exception as error:
            first_line = str(error).splitlines()[0] if str(error) else type(error).__name__
            raise PolicyFileError(f"{str(path)!r} is not a readable .npz policy: {first_line}") from None
        try:
            layers = sum(1 for k in arrays if k.startswith("kernel_"))
            mirrored = "mirror_obs" in arrays or "mirror_action" in arrays
            kernels = tuple(arrays[f"kernel_{i}"].astype(np.float32) for i in range(layers))
            biases = tuple(arrays[f"bias_{i}"].astype(np.float32) for i in range(layers))
            policy = cls(
                kernels=kernels,
                biases=biases,
                obs_mean=arrays["obs_mean"].astype(np.float32),
                obs_var=arrays["obs_var"].astype(np.float32),
                obs_clip=float(arrays["obs_clip"]),
                action_scale=arrays["action_scale"].astype(np.float32),
                obs_names=tuple(str(n) for n in arrays["obs_names"]),
                metadata=json.loads(str(arrays["metadata"])),
                mirrors=(arrays["mirror_obs"].astype(np.float32), arrays["mirror_action"].astype(np.float32))
                if mirrored
                else None,
            )
        except (KeyError, ValueError) as error:
            raise PolicyFileError(f"{str(path)!r} is not a hopper_mjx policy (missing or bad entry: {error})") from None
        policy.validate(path)
        return policy

    def validate(self, path: str | Path = "<policy>") -> None:
        """Check that the layers chain and every vector matches them; raise PolicyFileError otherwise."""
        if not self.kernels:
            raise PolicyFileError(f"{str(path)!r} has no layers")
        width = self.obs_dim
        for i, (kernel, bias) in enumerate(zip(self.kernels, self.biases, strict=True)):
            if kernel.ndim != 2 or kernel.shape[0] != width or bias.shape != (kernel.shape[1],):
                raise PolicyFileError(
                    f"{str(path)!r}: layer {i} has kernel {kernel.shape} and bias {bias.shape}, expected ({width}, n) and (n,)"
                )
            width = kernel.shape[1]
        for name, vector, size in (
            ("obs_mean", self.obs_mean, self.obs_dim),
            ("obs_var", self.obs_var, self.obs_dim),
            ("action_scale", self.action_scale, self.action_dim),
        ):
            if vector.shape != (size,):
                raise PolicyFileError(f"{str(path)!r}: {name} has shape {vector.shape}, expected ({size},)")
        if self.mirrors is not None:
            obs_signs, action_signs = self.mirrors
            images = obs_signs.shape[0] if obs_signs.ndim == 2 else -1
            if obs_signs.shape != (images, self.obs_dim) or action_signs.shape != (images, self.action_dim):
                raise PolicyFileError(
                    f"{str(path)!r}: mirror_obs {obs_signs.shape} and mirror_action {action_signs.shape} must be "
                    f"(G, {self.obs_dim}) and (G, {self.action_dim}) for one G"
                )
            if not np.all(np.abs(obs_signs) == 1.0) or not np.all(np.abs(action_signs) == 1.0):
                raise PolicyFileError(f"{str(path)!r}: the mirror tables must hold signs (+1 or -1) only")
        if len(self.obs_names) != self.obs_dim:
            raise PolicyFileError(f"{str(path)!r}: {len(self.obs_names)} observation names for {self.obs_dim} inputs")

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Action(s) in [-1, 1]; multiply by `action_scale` for torques in N*m."""
        obs = np.asarray(obs, dtype=np.float32)
        if obs.shape[-1:] != (self.obs_dim,) or obs.ndim not in (1, 2):
            raise ValueError(
                f"observation must have shape ({self.obs_dim},) or (batch, {self.obs_dim}), got {obs.shape}"
            )
        return mlp_forward(self.layers, self.obs_mean, self.obs_var, self.obs_clip, obs, np, self.mirrors)

    @property
    def layers(self) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
        return tuple(zip(self.kernels, self.biases, strict=True))


def mlp_forward(
    layers: tuple[tuple[Any, Any], ...],
    obs_mean: Any,
    obs_var: Any,
    obs_clip: float,
    obs: Any,
    xp: Any,
    mirrors: tuple[Any, Any] | None = None,
) -> Any:
    """The actor's forward pass with array module `xp` (numpy here; jax.numpy inside a jitted evaluation); with
    `mirrors` (observation signs [G, obs_dim], action signs [G, action_dim]), the mean over the mirror images,
    as ddpg.networks.Actor computes it in training."""
    x = xp.clip((obs - obs_mean) / xp.sqrt(obs_var + NORMALIZER_EPS), -obs_clip, obs_clip)
    if mirrors is not None:
        x = x[..., None, :] * mirrors[0]  # [..., G, obs_dim]
    for i, (kernel, bias) in enumerate(layers):
        x = x @ kernel + bias
        x = xp.tanh(x) if i == len(layers) - 1 else xp.maximum(x, 0.0)
    return x if mirrors is None else xp.mean(x * mirrors[1], axis=-2)
