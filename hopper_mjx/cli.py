"""Command-line flags generated from the config dataclasses: `--section.field VALUE`, field docstrings as help."""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import os
import sys
import typing
from typing import Any, NoReturn

from hopper_mjx import config as config_module
from hopper_mjx.config import PRESETS, Config, ConfigError


class OneLineParser(argparse.ArgumentParser):
    """argparse that reports a bad flag or value in one line (plus a pointer to --help) and exits 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def field_docs(cls: type) -> dict[str, str]:
    """The docstring under each field of a dataclass (the convention used in config.py)."""
    tree = ast.parse(inspect.getsource(cls))
    body = tree.body[0].body  # type: ignore[attr-defined]
    docs: dict[str, str] = {}
    for node, following in zip(body, body[1:], strict=False):
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            if isinstance(following, ast.Expr) and isinstance(following.value, ast.Constant):
                docs[node.target.id] = " ".join(str(following.value.value).split())
    return docs


def _parser_for(kind: Any, name: str) -> Any:
    """A string -> value converter for a field's type, with a clear error."""
    origin = typing.get_origin(kind)
    if kind is bool:

        def to_bool(text: str) -> bool:
            lowered = text.lower()
            if lowered in ("true", "1", "yes", "on"):
                return True
            if lowered in ("false", "0", "no", "off"):
                return False
            raise argparse.ArgumentTypeError(f"{name} expects true or false, got {text!r}")

        return to_bool
    if origin is tuple:
        item = typing.get_args(kind)[0]

        def to_tuple(text: str) -> tuple:
            try:
                return tuple(item(part) for part in text.split(",") if part.strip())
            except ValueError:
                raise argparse.ArgumentTypeError(
                    f"{name} expects comma-separated {item.__name__}s, got {text!r}"
                ) from None

        return to_tuple

    def convert(text: str) -> Any:
        try:
            return kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} expects a {kind.__name__}, got {text!r}") from None

    return convert


def add_config_flags(parser: argparse.ArgumentParser) -> None:
    """One flag per config field, grouped by section, defaulting to 'not given'."""
    hints = typing.get_type_hints(Config)
    for section in dataclasses.fields(Config):
        section_type = hints[section.name]
        docs = field_docs(section_type)
        group = parser.add_argument_group(f"{section.name} ({section_type.__doc__.splitlines()[0]})")
        field_hints = typing.get_type_hints(section_type, vars(config_module))
        for f in dataclasses.fields(section_type):
            flag = f"--{section.name}.{f.name.replace('_', '-')}"
            default = f.default if f.default is not dataclasses.MISSING else None
            group.add_argument(
                flag,
                dest=f"{section.name}.{f.name}",
                type=_parser_for(field_hints[f.name], flag),
                default=argparse.SUPPRESS,
                metavar=type(default).__name__.upper() if default is not None else "VALUE",
                help=f"{docs.get(f.name, '')} [default: {default}]".replace("%", "%%"),  # argparse formats help with %
            )


def overrides(args: argparse.Namespace) -> dict[str, dict[str, Any]]:
    """{section: {field: value}} for the config flags given on the command line."""
    result: dict[str, dict[str, Any]] = {}
    for key, value in vars(args).items():
        if "." in key:
            section, name = key.split(".", 1)
            result.setdefault(section, {})[name] = value
    return result


def build_config(preset: str, changes: dict[str, dict[str, Any]]) -> Config:
    """The preset with the command-line changes applied (validated by the dataclasses)."""
    if preset not in PRESETS:
        raise ConfigError(f"unknown preset {preset!r}; choose from {', '.join(PRESETS)}")
    return config_module.replace(PRESETS[preset], **changes)


def _flag(section: str, name: str) -> str:
    return f"--{section}.{name.replace('_', '-')}"


def resume_config(
    stored: Config, preset: str | None, changes: dict[str, dict[str, Any]], resumable: frozenset[str]
) -> Config:
    """The config a `--resume` continues: the stored one, with only the `resumable` train fields changed.

    A job script re-runs its own command with --resume added, so the run's own flags (and its --preset) may be
    repeated when they give the stored values; a flag that would change the run is refused by name."""
    fixed = {s: {k: v for k, v in f.items() if not (s == "train" and k in resumable)} for s, f in changes.items()}
    for section, fields in fixed.items():
        for name, value in fields.items():
            if getattr(getattr(stored, section), name) != value:
                raise ConfigError(
                    f"--resume continues the stored config: {_flag(section, name)} {value!r} differs from the "
                    f"run's {getattr(getattr(stored, section), name)!r} (only "
                    f"{', '.join(_flag('train', n) for n in sorted(resumable))} may change)"
                )
    if preset is not None:
        asked = build_config(preset, fixed)
        for section in dataclasses.fields(Config):
            mine, theirs = getattr(asked, section.name), getattr(stored, section.name)
            for f in dataclasses.fields(mine):
                if section.name == "train" and f.name in resumable:
                    continue
                if getattr(mine, f.name) != getattr(theirs, f.name):
                    raise ConfigError(
                        f"--resume continues the stored config: --preset {preset} gives "
                        f"{_flag(section.name, f.name)} {getattr(mine, f.name)!r}, the run has "
                        f"{getattr(theirs, f.name)!r}"
                    )
    kept = {k: v for k, v in changes.get("train", {}).items() if k in resumable}
    return config_module.replace(stored, train=kept) if kept else stored


def fail(prog: str, message: str) -> NoReturn:
    """Exit 2 with a one-line message (for errors found after parsing, e.g. a bad config value)."""
    sys.stderr.write(f"{prog}: error: {message}\n")
    raise SystemExit(2)


DEVICE_COUNT_FLAG = "--xla_force_host_platform_device_count"


def usable_cores() -> int:
    """CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def split_over_cpu_cores(cfg: Config, asked: int | None) -> int | None:
    """Before JAX starts: give the CPU one XLA device per core for MJX (or as many as --devices asks), since XLA
    runs one CPU device's program mostly on one thread. Returns the CPU devices to split over, None to leave
    JAX's own count (an XLA_FLAGS device count the user set, the C backend, which has its own threads).

    The count is the largest one up to the cores that divides train.lanes and ddpg.batch_size, so the
    default never fails on an odd core count."""
    flags = os.environ.get("XLA_FLAGS", "")
    if DEVICE_COUNT_FLAG in flags or (asked is None and cfg.robot.physics != "mjx"):
        return None
    wanted = asked or usable_cores()
    if asked is None:
        wanted = max(n for n in range(1, wanted + 1) if cfg.train.lanes % n == 0 and cfg.ddpg.batch_size % n == 0)
    if wanted > 1:
        os.environ["XLA_FLAGS"] = f"{flags} {DEVICE_COUNT_FLAG}={wanted}".strip()
    return wanted


def training_devices(asked: int | None, cpu_split: int | None, backend: str, available: int) -> int:
    """The devices to split the lanes over, once JAX runs: --devices if given; else the CPU split that
    `split_over_cpu_cores` set up, but only when JAX really runs on the CPU (on a GPU or TPU the host's
    device count says nothing about the accelerators); else every device JAX sees."""
    return asked or (cpu_split if backend == "cpu" else None) or available
