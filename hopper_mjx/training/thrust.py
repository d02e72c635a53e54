"""A policy with a thrust output, from one without (our extension, env.thrust_correction).

The same actor with a third output, the addition to the jump PD's T1, whose weights are zero: it acts exactly as
its source until the evolution (hopper_mjx.training.evolution) or DDPG trains that output. One step late after a
push the arms alone leave narrow basins, and authority over the leg's thrust widens them (docs/learning.md).

    python -m hopper_mjx.training.thrust --policy policies/beyond.npz --thrust-nm 36 --out runs/beyond_t36.npz
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import numpy as np

from hopper_mjx.config import ConfigError, config_from_dict, config_to_dict, replace
from hopper_mjx.env import ACTION_DIM, action_scale
from hopper_mjx.evaluation.setup import EvalError, load_policy


def with_thrust_output(policy: str | Path, thrust_nm: float, out: str | Path, command: str = "") -> Path:
    """Write `out`: `policy` (two actions, its training config in its metadata) with a zero third output that
    adds up to `thrust_nm` N*m to T1, its config's env.thrust_correction set so, and its source recorded."""
    source = Path(policy)
    loaded = load_policy(source)
    if loaded.action_dim != ACTION_DIM:
        raise EvalError(
            f"--policy {source}: has {loaded.action_dim} outputs, not {ACTION_DIM}; it has a thrust already"
        )
    metadata = dict(loaded.metadata) if isinstance(loaded.metadata, dict) else {}
    if not isinstance(metadata.get("config"), dict):
        raise EvalError(f"--policy {source}: carries no training config, so its thrust policy would have none")
    try:  # the source's cloning made it; its thrust output is not cloned (the source's config is kept in 'source')
        untaught = {"train": {"clone_steps": 0, "clone_demos": ""}, "ddpg": {"demo_weight": 0.0}}
        cfg = replace(config_from_dict(metadata["config"]), **untaught, env={"thrust_correction": float(thrust_nm)})
    except ConfigError as error:
        raise EvalError(f"--thrust-nm {thrust_nm}: {error}") from None
    if cfg.env.action_dim != ACTION_DIM + 1:
        raise EvalError(f"--thrust-nm must be above 0 N*m, got {thrust_nm}")
    with np.load(source, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    last = len(loaded.layers) - 1
    kernel, bias = arrays[f"kernel_{last}"], arrays[f"bias_{last}"]
    arrays[f"kernel_{last}"] = np.concatenate([kernel, np.zeros((kernel.shape[0], 1), kernel.dtype)], axis=1)
    arrays[f"bias_{last}"] = np.concatenate([bias, np.zeros(1, bias.dtype)])
    arrays["action_scale"] = np.asarray(action_scale(cfg), np.float32)
    metadata["source"] = {
        "policy": str(source),
        "sha256": hashlib.sha256(source.read_bytes()).hexdigest(),
        "command": metadata.get("command"),
        "config": metadata["config"],
    }
    metadata["config"] = config_to_dict(cfg)
    metadata["command"] = command
    arrays["metadata"] = np.asarray(json.dumps(metadata))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez(out, **arrays)
    load_policy(out)  # what was written must read back
    return out


def main(argv: list[str] | None = None) -> int:
    from hopper_mjx.cli import OneLineParser

    p = OneLineParser(prog="python -m hopper_mjx.training.thrust", description=__doc__.splitlines()[0])
    p.add_argument("--policy", required=True, help="the two-action policy.npz to start from")
    p.add_argument("--thrust-nm", type=float, required=True, help="N*m added to T1 at a full third action")
    p.add_argument("--out", required=True, help="the policy with a thrust output (.npz)")
    args = p.parse_args(argv)
    if not args.out.endswith(".npz"):
        print(f"error: --out must name a .npz file, got {args.out!r}", file=sys.stderr)
        return 2
    command = "python -m hopper_mjx.training.thrust " + " ".join(sys.argv[1:] if argv is None else argv)
    try:
        out = with_thrust_output(args.policy, args.thrust_nm, args.out, command)
    except EvalError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
