"""One robot live in mujoco.viewer, in real time, with the hop count on screen and arrow keys that push it."""

from __future__ import annotations

import time

import mujoco
import mujoco.viewer

from hopper_mjx.deploy.episode import Push, Robot

PUSH_N, PUSH_S = 25.0, 0.1  # N, s: the paper's push
KEYS = {262: 0.0, 263: 180.0, 265: 90.0, 264: 270.0}  # GLFW arrow keys -> push heading, deg from +x
KEY_NAMES = "right arrow +x, left arrow -x, up arrow +y, down arrow -y"
FRAME_S = 1 / 60  # s between viewer syncs


def run_viewer(robot: Robot, seconds: float) -> dict:
    """Step `robot` in real time while the window is open (or for `seconds`); returns the run's measures."""
    pushes: list[float] = []
    keys = lambda key: pushes.append(KEYS[key]) if key in KEYS else None  # noqa: E731 -- runs on the viewer thread
    begin = time.perf_counter()
    with mujoco.viewer.launch_passive(robot.model, robot.data, key_callback=keys) as viewer:
        viewer.cam.distance, viewer.cam.elevation, viewer.cam.azimuth = 1.6, -15.0, 90.0
        viewer.cam.trackbodyid = robot.ids.torso_body
        viewer.cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
        while viewer.is_running() and robot.time_s < seconds and not robot.fell:
            while pushes:
                robot.push(Push(PUSH_N, robot.time_s, pushes.pop(0), PUSH_S))
            target = time.perf_counter() - begin + FRAME_S
            with viewer.lock():
                while robot.time_s < target and not robot.fell:
                    robot.step()
                status = "fell" if robot.fell else "hopping"
                viewer.set_texts(
                    (
                        mujoco.mjtFontScale.mjFONTSCALE_150,
                        mujoco.mjtGridPos.mjGRID_TOPLEFT,
                        f"hops\ntime\npush (25 N)\n{status}",
                        f"{robot.controller.hops}\n{robot.time_s:.1f} s\narrow keys",
                    )
                )
            viewer.sync()
            time.sleep(max(0.0, begin + robot.time_s - time.perf_counter()))
        if robot.fell:
            time.sleep(1.0)
    return robot.measures(time.perf_counter() - begin)
