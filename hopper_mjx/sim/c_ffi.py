"""The C engine's XLA FFI handler (c_step.cc): built with the system's C++ compiler on first use, then loaded.

Why: the pure_callback bridge pays JAX's Python callback machinery on every physics substep (~0.25 ms, more
than MuJoCo's own step of 128 lanes here; docs/performance.md); an FFI handler is called by XLA directly.
The shared library is compiled once per machine against the installed mujoco and jaxlib headers (both
wheels ship them) into `~/.cache/hopper_mjx` (or $XDG_CACHE_HOME), keyed by a hash of the source and the
versions, so upgrading either rebuilds it. Where no compiler is found, `load()` raises FFIUnavailable and
`robot.c_bridge='auto'` falls back to the callback.
"""

from __future__ import annotations

import ctypes
import fcntl
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import jax
import jaxlib

from hopper_mjx.config import ConfigError
from hopper_mjx.sim.engine import mujoco

SOURCE = Path(__file__).with_name("c_step.cc")
TARGET = "hopper_c_step"  # the name XLA knows the handler by


class FFIUnavailable(ConfigError):
    """robot.c_bridge='ffi' cannot be used here: no compiler, or the build or the load failed."""


_LIBRARY: ctypes.CDLL | None = None
_FAILURE: FFIUnavailable | None = None  # a failed build is not retried in the same process


def build_dir() -> Path:
    """Where the compiled handler is kept."""
    root = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return root / "hopper_mjx"


def _compile(library: Path) -> None:
    compiler = shutil.which(os.environ.get("CXX", "c++"))
    if compiler is None:
        raise FFIUnavailable("no C++ compiler found (set CXX, or install g++)")
    mujoco_dir = Path(mujoco.__file__).parent
    shared = sorted(mujoco_dir.glob("libmujoco.so*")) or sorted(mujoco_dir.glob("libmujoco*.dylib"))
    if not shared:
        raise FFIUnavailable(f"no libmujoco shared library in {mujoco_dir}")
    library.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=library.parent) as tmp:
        built = Path(tmp) / library.name
        command = [
            compiler,
            "-O2",
            "-std=c++17",
            "-shared",
            "-fPIC",
            "-w",
            f"-I{jax.ffi.include_dir()}",
            f"-I{mujoco_dir / 'include'}",
            str(SOURCE),
            "-o",
            str(built),
            str(shared[0]),
            f"-Wl,-rpath,{mujoco_dir}",
            "-pthread",
        ]
        result = subprocess.run(command, capture_output=True, text=True)
        if result.returncode != 0:
            raise FFIUnavailable(f"building {SOURCE.name} failed:\n{result.stderr[-2000:]}")
        os.replace(built, library)  # atomic: another process never sees half a library


def library_path() -> Path:
    """The compiled handler for this source, mujoco and jaxlib (the name changes when any of them does)."""
    key = hashlib.sha256(SOURCE.read_bytes() + f"{mujoco.__version__} {jaxlib.__version__}".encode()).hexdigest()
    return build_dir() / f"c_step-{key[:16]}.so"


def load() -> ctypes.CDLL:
    """The handler's library, compiled if needed (one process at a time) and registered with XLA once."""
    global _FAILURE
    if _LIBRARY is not None:
        return _LIBRARY
    if _FAILURE is not None:
        raise _FAILURE
    try:
        return _load()
    except FFIUnavailable as error:
        _FAILURE = error
        raise


def _load() -> ctypes.CDLL:
    global _LIBRARY
    library = library_path()
    if not library.is_file():
        try:
            library.parent.mkdir(parents=True, exist_ok=True)
            with open(library.parent / ".build.lock", "w") as lock:
                fcntl.flock(lock, fcntl.LOCK_EX)  # parallel test workers build it once
                if not library.is_file():
                    _compile(library)
        except OSError as error:  # e.g. a read-only home: set XDG_CACHE_HOME
            raise FFIUnavailable(f"building in {library.parent} failed: {error}") from error
    try:
        lib = ctypes.CDLL(str(library))
    except OSError as error:
        raise FFIUnavailable(f"loading {library} failed: {error}") from error
    lib.hopper_register.restype = ctypes.c_int64
    lib.hopper_register.argtypes = [ctypes.c_int64, ctypes.c_int]
    lib.hopper_widths.restype = None
    lib.hopper_widths.argtypes = [ctypes.c_int64, ctypes.POINTER(ctypes.c_int), ctypes.POINTER(ctypes.c_int)]
    jax.ffi.register_ffi_target(TARGET, jax.ffi.pycapsule(lib.HopperCStep), platform="cpu")
    _LIBRARY = lib
    return lib


def field_widths(lib: ctypes.CDLL, model: mujoco.MjModel) -> tuple[list[int], list[int]]:
    """The handler's per-lane width of each input and output field for `model`, in c_physics.py's order."""
    inputs, outputs = (ctypes.c_int * 9)(), (ctypes.c_int * 6)()
    lib.hopper_widths(model._address, inputs, outputs)
    return list(inputs), list(outputs)
