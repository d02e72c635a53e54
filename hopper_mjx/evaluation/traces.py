"""The recorded trajectory of a few evaluation lanes: what the figures and the video are drawn from."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hopper_mjx.sim.signals import OBS_NAMES

OBS = {name: i for i, name in enumerate(OBS_NAMES)}


@dataclass(frozen=True)
class Trace:
    """Recorded lanes at the control rate (100 Hz), NaN after each lane's end; arrays are (lanes, steps, ...)."""

    time: np.ndarray  # (T,) s, the time after each control step
    seeds: np.ndarray  # (R,)
    labels: tuple[str, ...]  # legend text per lane
    qpos: np.ndarray  # (R, T, nq): free joint (x, y, z, quat), then the joints
    qvel: np.ndarray  # (R, T, nv)
    obs: np.ndarray  # (R, T, 24) Table 1
    ground_pos: np.ndarray  # (R, T, 3) m
    ground_quat: np.ndarray  # (R, T, 4)
    phase: np.ndarray  # (R, T) controllers.FLIGHT / LANDING / TAKEOFF
    hops: np.ndarray  # (R, T) touchdowns so far
    height: np.ndarray  # (R, T) m, torso centre above the lane's ground plane
    alive: np.ndarray  # (R, T) bool: still in the first episode
    fell: np.ndarray  # (R,) bool: the first episode ended by a fall (else it reached the time limit)
    events: tuple[dict, ...]  # per lane: that lane's Disturbance.active()
    scenario: str = ""
    description: str = ""
    arm_dofs: tuple[int, int] = (0, 0)  # qvel indices of the arm joints
    torque_limits: tuple[float, float, float] = (1.0, 1.0, 1.0)  # N*m, T1, T2, T3

    def obs_of(self, name: str) -> np.ndarray:
        """One Table 1 signal (R, T) by name, e.g. 'P_s' (spring deformation, m)."""
        return self.obs[..., OBS[name]]

    @property
    def body_pos(self) -> np.ndarray:
        return self.qpos[..., :3]  # m, torso centre

    @property
    def torques(self) -> np.ndarray:
        return self.obs[..., OBS["T_1"] : OBS["T_3"] + 1]  # N*m

    def touchdown_rows(self, lane: int) -> np.ndarray:
        """Rows at which lane `lane` counted a new touchdown."""
        hops = np.nan_to_num(self.hops[lane], nan=-1.0)
        return np.nonzero(np.diff(hops, prepend=0.0) > 0)[0]

    def save(self, path: str | Path) -> None:
        """As an .npz (the video renderer reads it in its own process)."""
        arrays = {k: v for k, v in dataclasses.asdict(self).items() if k not in ("events", "labels")}
        np.savez_compressed(
            path, **arrays, labels=np.asarray(self.labels), events=np.asarray(json.dumps(list(self.events)))
        )

    @classmethod
    def load(cls, path: str | Path) -> Trace:
        with np.load(path, allow_pickle=False) as npz:
            raw = {k: npz[k] for k in npz.files}
        raw["labels"] = tuple(str(x) for x in raw["labels"])
        raw["events"] = tuple(json.loads(str(raw["events"])))
        for key in ("scenario", "description"):
            raw[key] = str(raw[key])
        raw["arm_dofs"] = tuple(int(x) for x in raw["arm_dofs"])
        raw["torque_limits"] = tuple(float(x) for x in raw["torque_limits"])
        return cls(**raw)
