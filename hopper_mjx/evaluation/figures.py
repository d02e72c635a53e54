"""Figures like the paper's (Figs. 10-14, 16-23) from a recorded `Trace`, and a video of one episode.

Matplotlib's Agg backend through `Figure` objects (no pyplot state), one PNG per figure, every figure the same
pixel size. The video renders in a child process, because MuJoCo picks its OpenGL backend (MUJOCO_GL) once
at import: the child tries EGL, then OSMesa, without touching the evaluating process.

    python -m hopper_mjx.evaluation.figures video TRACE.npz OUT.gif [--lane 0] [--seconds 10]
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from hopper_mjx.evaluation.traces import Trace  # noqa: E402

FIG_INCHES = (8.0, 5.0)
FIG_DPI = 100
FIG_PX = (int(FIG_INCHES[0] * FIG_DPI), int(FIG_INCHES[1] * FIG_DPI))  # (width, height) of every PNG
FIGURES = ("height_spring", "joints", "torques", "poincare", "path", "leg_angles")
GL_BACKENDS = ("egl", "osmesa")
VIDEO_HINT = (
    "video: no OpenGL backend works here (tried MUJOCO_GL={tried}); install one, e.g. "
    "`apt-get install -y libegl1 libosmesa6`, then rerun (or set MUJOCO_GL=egl / MUJOCO_GL=osmesa)"
)


def _new(rows: int = 1, cols: int = 1, sharex: bool = True) -> tuple[Figure, np.ndarray]:
    fig = Figure(figsize=FIG_INCHES, dpi=FIG_DPI, layout="constrained")
    axes = fig.subplots(rows, cols, sharex=sharex, squeeze=False).ravel()
    return fig, axes


def _save(fig: Figure, out_dir: Path, trace: Trace, name: str) -> Path:
    path = out_dir / f"{trace.scenario}_{name}.png"
    fig.savefig(path, dpi=FIG_DPI)
    return path


def _valid(trace: Trace, lane: int) -> np.ndarray:
    """Rows of lane `lane` that belong to its first episode."""
    return np.nonzero(trace.alive[lane])[0]


def _mark_events(ax: object, trace: Trace, lane: int = 0) -> None:
    """Shade the push, mark the touchdowns whose ground changes, and where the lane ended."""
    events = trace.events[lane]
    if "push_start_s" in events:
        start = events["push_start_s"]
        ax.axvspan(start, start + events["push_duration_s"], color="tab:red", alpha=0.2, lw=0)
    rows = trace.touchdown_rows(lane)
    for key in ("drop_hop", "drop_second_hop", "tilt_hop"):
        hop = events.get(key, 0)
        if hop and hop <= len(rows):
            ax.axvline(trace.time[rows[hop - 1]], color="tab:purple", ls=":", lw=1)
    valid = _valid(trace, lane)
    if valid.size and trace.fell[lane]:
        ax.axvline(trace.time[valid[-1]], color="k", ls="--", lw=1)


def _title(fig: Figure, trace: Trace, what: str, paper_fig: str) -> None:
    fig.suptitle(f"{trace.scenario}: {what} ({trace.labels[0]}; cf. paper {paper_fig})", fontsize=10)


def height_spring(trace: Trace, out_dir: Path) -> Path:
    """Fig. 10: torso height above the ground and spring deformation vs time."""
    fig, (top, bottom) = _new(2)
    top.plot(trace.time, trace.height[0], lw=0.8, label="torso above ground")
    top.plot(trace.time, trace.ground_pos[0, :, 2], lw=0.8, ls="--", color="tab:green", label="ground z")
    top.set_ylabel("height (m)")
    top.legend(loc="upper right", fontsize=8)
    bottom.plot(trace.time, trace.obs_of("P_s")[0], lw=0.8, color="tab:orange")
    bottom.set_ylabel("spring d (m)")
    bottom.set_xlabel("time (s)")
    for ax in (top, bottom):
        _mark_events(ax, trace)
    _title(fig, trace, "body height and spring displacement", "Fig. 10")
    return _save(fig, out_dir, trace, "height_spring")


def joints(trace: Trace, out_dir: Path) -> Path:
    """Fig. 11: four-link angle alpha and both arm joint positions vs time."""
    fig, axes = _new(3)
    series = (("A_4l", "alpha (deg)"), ("A_a1", "arm 1 joint (deg)"), ("A_a2", "arm 2 joint (deg)"))
    for ax, (name, label) in zip(axes, series, strict=True):
        ax.plot(trace.time, np.degrees(trace.obs_of(name)[0]), lw=0.8)
        ax.set_ylabel(label)
        _mark_events(ax, trace)
    axes[-1].set_xlabel("time (s)")
    _title(fig, trace, "joint positions", "Fig. 11")
    return _save(fig, out_dir, trace, "joints")


def torques(trace: Trace, out_dir: Path) -> Path:
    """Figs. 12, 16, 18, 22: actuator torques T1 (four-link), T2, T3 (arms) vs time, with their limits."""
    fig, axes = _new(3)
    for i, ax in enumerate(axes):
        ax.plot(trace.time, trace.torques[0, :, i], lw=0.7)
        for sign in (-1, 1):
            ax.axhline(sign * trace.torque_limits[i], color="gray", ls=":", lw=0.8)
        ax.set_ylabel(f"T{i + 1} (N*m)")
        _mark_events(ax, trace)
    axes[-1].set_xlabel("time (s)")
    _title(fig, trace, "actuator torques", "Figs. 12, 16, 18, 22")
    return _save(fig, out_dir, trace, "torques")


def poincare(trace: Trace, out_dir: Path) -> Path:
    """Fig. 13: each joint's angle against its rate, sampled at every touchdown (a bounded cloud = a steady gait)."""
    fig, axes = _new(1, 3, sharex=False)
    a1, a2 = trace.arm_dofs
    joints_ = (
        ("four-link alpha", trace.obs_of("A_4l"), trace.obs_of("W_4l")),
        ("arm 1", trace.obs_of("A_a1"), trace.qvel[..., a1]),
        ("arm 2", trace.obs_of("A_a2"), trace.qvel[..., a2]),
    )
    for ax, (name, angle, rate) in zip(axes, joints_, strict=True):
        for lane, label in enumerate(trace.labels):
            rows = trace.touchdown_rows(lane)
            ax.plot(np.degrees(angle[lane, rows]), np.degrees(rate[lane, rows]), ".", ms=3, label=label)
        ax.set_xlabel(f"{name} (deg)")
        ax.set_ylabel(f"{name} rate (deg/s)")
    axes[0].legend(fontsize=6)
    fig.suptitle(f"{trace.scenario}: Poincare section of the joints at touchdown (cf. paper Fig. 13)", fontsize=10)
    return _save(fig, out_dir, trace, "poincare")


def path(trace: Trace, out_dir: Path) -> Path:
    """Fig. 14: the torso's x-y path; a cross where a lane fell."""
    fig, (ax,) = _new()
    for lane, label in enumerate(trace.labels):
        xy = trace.body_pos[lane, _valid(trace, lane), :2]
        if not len(xy):
            continue
        line = ax.plot(xy[:, 0], xy[:, 1], lw=0.8, label=label)[0]
        ax.plot(*xy[0], "o", color=line.get_color(), ms=4)
        ax.plot(*xy[-1], "x" if trace.fell[lane] else "s", color=line.get_color(), ms=6)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=7)
    fig.suptitle(f"{trace.scenario}: path of the torso (o start, s end, x fell; cf. paper Fig. 14)", fontsize=10)
    return _save(fig, out_dir, trace, "path")


def ground_slopes(quat: np.ndarray) -> np.ndarray:
    """The ground's tilt about world x and y (..., 2), rad, measured like the leg angles (from its normal)."""
    w, x, y, z = np.moveaxis(quat, -1, 0)
    normal = np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], axis=-1)  # R @ e_z
    return np.stack([np.arctan2(-normal[..., 1], normal[..., 2]), np.arctan2(normal[..., 0], normal[..., 2])], -1)


def leg_angles(trace: Trace, out_dir: Path) -> Path:
    """Figs. 17, 19, 23: the leg (foot) angles about world x and y vs time, with the ground's tilt about each."""
    fig, axes = _new(2)
    slopes = np.degrees(ground_slopes(trace.ground_quat[0]))
    for i, (ax, name, axis) in enumerate(zip(axes, ("A_l_x", "A_l_y"), ("x", "y"), strict=True)):
        ax.plot(trace.time, np.degrees(trace.obs_of(name)[0]), lw=0.8, label="leg")
        if np.nanmax(np.abs(slopes[:, i]), initial=0.0) > 1e-6:
            ax.plot(trace.time, slopes[:, i], lw=0.8, ls="--", color="tab:green", label="ground tilt")
        ax.set_ylabel(f"angle about {axis} (deg)")
        ax.legend(loc="upper right", fontsize=8)
        _mark_events(ax, trace)
    axes[-1].set_xlabel("time (s)")
    _title(fig, trace, "foot (leg) angles", "Figs. 17, 19, 23")
    return _save(fig, out_dir, trace, "leg_angles")


def scenario_figures(trace: Trace, out_dir: str | Path) -> list[Path]:
    """Every figure of one scenario into `out_dir`, named `<scenario>_<figure>.png`."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    makers = (height_spring, joints, torques, poincare, path, leg_angles)
    return [make(trace, out_dir) for make in makers]


# ----- video -----


def _render_model(xml_path: str) -> object:
    """The robot's MJCF with a checkered floor, a sky and brighter light, so motion over the ground shows."""
    import mujoco

    spec = mujoco.MjSpec.from_file(xml_path)
    floor = spec.add_texture(name="floor", type=mujoco.mjtTexture.mjTEXTURE_2D)
    floor.builtin = mujoco.mjtBuiltin.mjBUILTIN_CHECKER
    floor.rgb1, floor.rgb2 = [0.55, 0.6, 0.55], [0.42, 0.47, 0.42]
    floor.width = floor.height = 256
    sky = spec.add_texture(name="sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX)
    sky.builtin = mujoco.mjtBuiltin.mjBUILTIN_GRADIENT
    sky.rgb1, sky.rgb2 = [0.75, 0.85, 0.95], [0.35, 0.45, 0.6]
    sky.width = sky.height = 256
    material = spec.add_material(name="floor")
    material.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "floor"
    material.texrepeat = [10, 10]  # per m (texuniform): 0.05 m checker squares
    material.texuniform = True
    ground = spec.geom("ground")
    ground.material, ground.rgba = "floor", [1, 1, 1, 1]
    ground.size = [5, 5, 0.05]  # m: rendered extent (the physics plane is infinite either way)
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.6, 0.6, 0.6]
    return spec.compile()


def render_frames(trace: Trace, lane: int, seconds: float, fps: int, size: tuple[int, int]) -> list[np.ndarray]:
    """RGB frames of one lane, replayed from its recorded qpos and ground pose (needs a working MUJOCO_GL)."""
    import mujoco

    from hopper_mjx.config import MODEL_PATH

    model = _render_model(str(MODEL_PATH))
    data = mujoco.MjData(model)
    torso = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "torso")
    mocap = model.body_mocapid[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "ground")]
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_FREE
    camera.distance, camera.azimuth, camera.elevation = 1.2, 90.0, -20.0  # m, deg, deg: from -y, a little above
    step = max(1, round(1.0 / (fps * (trace.time[1] - trace.time[0]))))
    rows = _valid(trace, lane)
    rows = rows[trace.time[rows] <= seconds][::step]
    frames = []
    with mujoco.Renderer(model, height=size[1], width=size[0]) as renderer:
        for row in rows:
            data.qpos[:] = trace.qpos[lane, row]
            data.mocap_pos[mocap] = trace.ground_pos[lane, row]
            data.mocap_quat[mocap] = trace.ground_quat[lane, row]
            mujoco.mj_kinematics(model, data)
            camera.lookat[:] = (data.xpos[torso][0], data.xpos[torso][1], 0.3)  # follow the torso, steady height
            renderer.update_scene(data, camera)
            frames.append(renderer.render().copy())
    return frames


def write_video(frames: list[np.ndarray], out: Path, fps: int) -> Path:
    """MP4 through ffmpeg when it is installed, else an animated GIF through Pillow."""
    if out.suffix == ".mp4" and shutil.which("ffmpeg"):
        h, w = frames[0].shape[:2]
        cmd = ["ffmpeg", "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{w}x{h}"]
        cmd += ["-r", str(fps), "-i", "-", "-pix_fmt", "yuv420p", "-vcodec", "libx264", str(out)]
        subprocess.run(cmd, input=b"".join(f.tobytes() for f in frames), check=True)
        return out
    from PIL import Image

    out = out.with_suffix(".gif")
    images = [Image.fromarray(f) for f in frames]
    images[0].save(out, save_all=True, append_images=images[1:], duration=round(1000 / fps), loop=0)
    return out


def make_video(
    trace_path: str | Path,
    out: str | Path,
    lane: int = 0,
    seconds: float = 10.0,
    fps: int = 25,
    size: tuple[int, int] = (480, 360),
) -> tuple[Path | None, str]:
    """Render in a child process with the first OpenGL backend that works; (path, '') or (None, a hint)."""
    out = Path(out)
    if out.suffix == ".mp4" and not shutil.which("ffmpeg"):
        out = out.with_suffix(".gif")
    tried = []
    backends = [os.environ["MUJOCO_GL"]] if os.environ.get("MUJOCO_GL") else []
    backends += [b for b in GL_BACKENDS if b not in backends]
    for backend in backends:
        tried.append(backend)
        env = dict(os.environ, MUJOCO_GL=backend, PYOPENGL_PLATFORM=backend)
        cmd = [sys.executable, "-m", "hopper_mjx.evaluation.figures", "video", str(trace_path), str(out)]
        cmd += ["--lane", str(lane), "--seconds", str(seconds), "--fps", str(fps), "--size", *map(str, size)]
        try:
            done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
        except subprocess.TimeoutExpired:
            continue
        if done.returncode == 0:
            return Path(done.stdout.strip().splitlines()[-1]), ""
    return None, VIDEO_HINT.format(tried=", ".join(tried))


def main(argv: list[str] | None = None) -> int:
    """The child-process entry point of `make_video`; prints the written path."""
    parser = argparse.ArgumentParser(prog="python -m hopper_mjx.evaluation.figures")
    sub = parser.add_subparsers(dest="command", required=True)
    video = sub.add_parser("video", help="render one recorded lane of a trace .npz")
    video.add_argument("trace")
    video.add_argument("out")
    video.add_argument("--lane", type=int, default=0)
    video.add_argument("--seconds", type=float, default=10.0)
    video.add_argument("--fps", type=int, default=25)
    video.add_argument("--size", type=int, nargs=2, default=(480, 360), metavar=("W", "H"))
    args = parser.parse_args(argv)
    if not os.environ.get("MUJOCO_GL"):  # run by hand: pick a backend that works, as eval.py --video does
        path, hint = make_video(args.trace, args.out, args.lane, args.seconds, args.fps, tuple(args.size))
        print(path if path else hint, file=sys.stdout if path else sys.stderr)
        return 0 if path else 1
    trace = Trace.load(args.trace)
    frames = render_frames(trace, args.lane, args.seconds, args.fps, tuple(args.size))
    if not frames:
        print(f"lane {args.lane} has no recorded frames", file=sys.stderr)
        return 1
    print(write_video(frames, Path(args.out), args.fps))
    return 0


if __name__ == "__main__":
    sys.exit(main())
