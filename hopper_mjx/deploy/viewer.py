"""One robot live in mujoco.viewer, in real time, with the hop count on screen and arrow keys that push it."""

from __future__ import annotations

import time

import mujoco
import mujoco.viewer

from hopper_mjx.deploy.episode import Push, Robot

PUSH_N, PUSH_S = 25.0, 0.1  # N, s: the paper's push
KEYS = {262: 0.0, 263: 180.0, 265: 90.0, 264: 270.0}  # GLFW arrow keys -> push heading, deg from +x
KEY_NAMES = "right arrow +x, left arrow -x, up arrow +y, down arrow -y"
FRAME_S = 1 / 60  # s of robot time between viewer syncs
MAX_LAG_S = 0.1  # s behind the wall clock before the viewer stops trying to catch up


def overlay(robot: Robot, pushed: list[float]) -> tuple:
    """The text at the top left: hops, time, the keys, the pushes given."""
    status = "fell" if robot.fell else "hopping"
    last = f"{len(pushed)} (last toward {pushed[-1]:.0f} deg)" if pushed else "0"
    return (
        mujoco.mjtFontScale.mjFONTSCALE_150,
        mujoco.mjtGridPos.mjGRID_TOPLEFT,
        f"hops\ntime\npush 25 N\npushes given\n{status}",
        f"{robot.controller.hops}\n{robot.time_s:.1f} s\narrow keys\n{last}",
    )


def run_viewer(robot: Robot, seconds: float) -> dict:
    """Step `robot` in real time while the window is open (or for `seconds`); returns the run's measures."""
    pushes: list[float] = []
    pushed = []  # headings of the pushes given so far, deg
    keys = lambda key: pushes.append(KEYS[key]) if key in KEYS else None  # noqa: E731 -- runs on the viewer thread
    with mujoco.viewer.launch_passive(robot.model, robot.data, key_callback=keys) as viewer:
        viewer.cam.distance, viewer.cam.elevation, viewer.cam.azimuth = 1.6, -15.0, 90.0
        viewer.cam.trackbodyid = robot.ids.torso_body
        viewer.cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
        begin = time.perf_counter() - robot.time_s  # wall clock of robot time 0, s
        while viewer.is_running() and robot.time_s < seconds and not robot.fell:
            while pushes:
                pushed.append(pushes.pop(0))
                robot.push(Push(PUSH_N, robot.time_s, pushed[-1], PUSH_S))
            frame_end = robot.time_s + FRAME_S
            with viewer.lock():
                while robot.time_s < frame_end and not robot.fell:
                    robot.step()
            viewer.set_texts(overlay(robot, pushed))  # outside the lock: it takes the viewer's lock itself
            viewer.sync()
            ahead = begin + robot.time_s - time.perf_counter()  # s the robot is ahead of the wall clock
            if ahead > 0:
                time.sleep(ahead)
            elif ahead < -MAX_LAG_S:  # slower than real time here: run as fast as it can, do not catch up
                begin -= ahead
        if robot.fell:
            time.sleep(1.0)
    return robot.measures(time.perf_counter() - begin)
