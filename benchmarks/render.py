"""The tables of README.md and docs/ rendered from benchmarks/results/*.json: no measured figure is typed.

A table in a page is a block between `<!-- table:NAME -->` and `<!-- /table -->`; this script replaces
what is between them with the table rendered from `benchmarks/results/<file>.json` and a line saying where,
when and on what (versions, MJCF sha256, commit) it was measured.

    python -m benchmarks.render            # rewrite the tables in README.md and docs/*.md
    python -m benchmarks.render --check    # exit 1 if a table differs from its JSON (the tests run this)
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from benchmarks.harness import REPO, RESULTS_DIR

DOCS = REPO / "docs"
BLOCK = re.compile(r"(<!-- table:(?P<name>[\w-]+) -->\n)(?P<body>.*?)(<!-- /table -->)", re.DOTALL)


def number(value: Any, digits: int = 0) -> str:
    """A figure as a table shows it: thousands separated, `digits` decimals, '-' when there is none."""
    if value is None or value == "":
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int | float):
        return f"{value:,.{digits}f}"
    return str(value)


def table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(row) + " |" for row in rows])


def provenance(payloads: list[dict[str, Any]], files: tuple[str, ...]) -> str:
    """Where, when and on what a table was measured: a line under it (one per differing file)."""
    lines: dict[str, list[str]] = {}
    for payload, file in zip(payloads, files, strict=True):
        lines.setdefault(_measured(payload), []).append(f"`benchmarks/results/{file}.json`")
        for added in payload.get("added", []):  # scenarios measured later and merged in (benchmarks.evaluation)
            named = f"`benchmarks/results/{file}.json`'s {', '.join(added['scenarios'])}"
            lines.setdefault(_measured({"machine": added["machine"]}), []).append(named)
    return "\n\n".join(f"_{', '.join(names)}: {said}_" for said, names in lines.items())  # a paragraph each


def _measured(payload: dict[str, Any]) -> str:
    m = payload["machine"]
    sha = (m.get("mjcf_sha256") or "unknown")[:12]
    when = f"{m['date_utc'][:10]}, commit {m.get('commit') or 'unknown'}"
    if "results_written_utc" in payload:  # eval.py's results kept afterwards (benchmarks.evaluation --from)
        when = f"eval.py results of {payload['results_written_utc'][:10]}, kept at commit {m.get('commit')}"
    cpu = f" of an {m['cpu']}" if m.get("cpu") else ""  # recorded from 2026-12-25
    return (
        f"{when}; {m.get('usable_cpus', m['cpu_count'])} cores{cpu}, mujoco {m['mujoco']} / mujoco-mjx "
        f"{m['mujoco_mjx']}, jax {m['jax']}, MJCF sha256 {sha}..."
    )


def _rows(payload: dict[str, Any], **match: Any) -> list[dict[str, Any]]:
    return [r for r in payload["results"] if all(r.get(k) == v for k, v in match.items())]


def _one(payload: dict[str, Any], **match: Any) -> dict[str, Any]:
    rows = _rows(payload, **match)
    return rows[0] if rows else {}


def _ratio(a: Any, b: Any) -> str:
    return f"{a / b:.2f}" if a and b else "-"


def physics(p: dict[str, Any]) -> str:
    lanes = sorted({r["lanes"] for r in p["results"] if r["lanes"] > 1})
    warp = any(r["backend"] == "mjx-warp" and not r.get("skipped") for r in p["results"])
    header = ["lanes", 'MJX `impl="jax"`'] + (['MJX `impl="warp"`'] if warp else [])
    callback = any(r["backend"] == "jax+mujoco-c-callback" for r in p["results"])
    jitted = ['`physics="mujoco-c"` (jitted, FFI)'] + (["(jitted, callback)"] if callback else [])
    paired = any(r["backend"] == "mjx-jax|mujoco-c" for r in p["results"])
    split = any(r["backend"] == "mjx-jax@2|mujoco-c" for r in p["results"])
    header += [*jitted, "MuJoCo C `mujoco.batch`, 2 threads", "MJX / C"] + (["MJX / C, paired"] if paired else [])
    header += ["MJX on 2 devices / C, paired"] if split else []
    header += (["MJX-Warp / C"] if warp else []) + ["jitted C / C"] + (["callback / C"] if callback else [])
    rows = []
    for n in lanes:
        mjx, wrp = _one(p, backend="mjx-jax", lanes=n), _one(p, backend="mjx-warp", lanes=n)
        jc, c = _one(p, backend="jax+mujoco-c", lanes=n), _one(p, backend="mujoco-c", lanes=n)
        cb = _one(p, backend="jax+mujoco-c-callback", lanes=n)
        rate = [number(mjx.get("steps_per_s"))] + ([number(wrp.get("steps_per_s"))] if warp else [])
        rate += [number(jc.get("steps_per_s"))] + ([number(cb.get("steps_per_s"))] if callback else [])
        rate += [number(c.get("steps_per_s"))]
        ratios = [_ratio(mjx.get("steps_per_s"), c.get("steps_per_s"))]
        for shown, backend in ((paired, "mjx-jax|mujoco-c"), (split, "mjx-jax@2|mujoco-c")):
            both = _one(p, backend=backend, lanes=n).get("ratio_paired")
            ratios += [f"{both:.2f}" if both else "-"] if shown else []
        ratios += [_ratio(wrp.get("steps_per_s"), c.get("steps_per_s"))] if warp else []
        ratios += [_ratio(jc.get("steps_per_s"), c.get("steps_per_s"))]
        ratios += [_ratio(cb.get("steps_per_s"), c.get("steps_per_s"))] if callback else []
        rows.append([str(n), *rate, *ratios])
    single = _one(p, backend="mujoco-c-single")
    bad = sum(r.get("nonfinite_lanes") or 0 for r in p["results"])
    hung = [f"{r['backend']} at {r['lanes']}" for r in p["results"] if r.get("hang")]
    skipped = sorted({r["backend"] for r in p["results"] if r.get("skipped")})
    notes = f"One `MjData` in a Python loop: {number(single.get('steps_per_s'))} steps/s. Non-finite lanes: {bad}."
    notes += f" Hung: {', '.join(hung) if hung else 'none'}."
    if skipped:
        notes += f" Not installed here, skipped: {', '.join(skipped)}."
    return table(header, rows) + "\n\n" + notes


def solver(p: dict[str, Any]) -> str:
    rows = []
    for r in p["results"]:
        depth = r.get("max_toe_depth_m")
        rows.append(
            [
                r["option"].replace("iterations=", "").replace(" ls=", " / "),
                number(r.get("steps_per_s")),
                f"{r['sim_s']:g} s" if r.get("sim_s") is not None else "-",
                number(r.get("nonfinite_lanes")),
                number(r.get("toe_sunk_lanes")),
                f"{1000 * depth:.1f} mm" if depth is not None else "-",
            ]
        )
    header = [
        "CG iterations / line search",
        "steps/s",
        "simulated",
        "non-finite lanes",
        "toe > 1 cm deep",
        "deepest toe",
    ]
    return table(header, rows)


def env(p: dict[str, Any]) -> str:
    rows = [
        [
            r["physics"],
            str(r["lanes"]),
            number(r.get("physics_steps_per_s")),
            number(r.get("env_steps_per_s")),
            f"{r['overhead_pct']:+.1f}%" if r.get("overhead_pct") is not None else "-",
        ]
        for r in p["results"]
    ]
    return table(["backend", "lanes", "bare physics", "env step", "overhead"], rows)


def substep(p: dict[str, Any]) -> str:
    """Per physics substep of mujoco-c, ms: MuJoCo's step inside the env, the host copies, the rest."""
    measured = [r for r in p["results"] if r.get("env_total_ms") is not None]
    ffi = all("env_ffi_total_ms" in r for r in measured)
    no_reset = all("env_ffi_no_reset_to_c_alone" in r for r in measured)  # recorded from 2026-12-25
    rows = []
    for r in measured:
        rows.append(
            [
                str(r["lanes"]),
                f"{r['c_alone_ms']:.3f}",
                f"{r['env_total_ms']:.3f}",
                f"{r['env_c_step_ms']:.3f}",
                f"{r['env_copy_in_ms'] + r['env_copy_out_ms']:.3f}",
                f"{r['env_outside_ms']:.3f}",
                f"{r['physics_total_ms']:.3f}",
                f"{r['physics_outside_ms']:.3f}",
                f"{r['env_to_c_alone']:.2f}",
                *([f"{r['env_ffi_total_ms']:.3f}", f"{r['env_ffi_to_c_alone']:.2f}"] if ffi else []),
                *(
                    [f"{r['env_ffi_no_reset_to_c_alone']:.2f}", f"{r['ended_per_control_step']:.1f}"]
                    if no_reset
                    else []
                ),
            ]
        )
    header = ["lanes", "C batch alone", "env step (callback)", "its C step", "host copies", "outside the callback",
              "bare physics", "its outside", "env speed / C"]  # fmt: skip
    header += ["env step (FFI)", "FFI env speed / C"] if ffi else []
    return table(header + (["FFI, no resets / C", "lanes ended per control step"] if no_reset else []), rows)


def train(p: dict[str, Any]) -> str:
    rows = []
    for r in p["results"]:
        if "preset" not in r:
            continue  # a failed case
        share = [f"{100 * r[k]:.0f}%" if r.get(k) is not None else "-" for k in ("share_physics",
                 "share_env_beyond_physics", "share_updates")]  # fmt: skip
        to_c = f"{r['ratio_to_c']:.3f} (C: {number(r['c_batch_control_steps_per_s'])})" if "ratio_to_c" in r else "-"
        rows.append(
            [
                r["physics"],
                str(r["lanes"]),
                number(r.get("env_only_steps_per_s")),
                number(r.get("train_steps_per_s")),
                f"{r['ratio']:.2f}" if r.get("ratio") is not None else "-",
                to_c,
                *share,
            ]
        )
    header = ["backend", "lanes", "env only", "training", "training / env only", "training / C batch"]
    return table(header + ["physics", "env + actor", "updates"], rows)


def scaling(p: dict[str, Any]) -> str:
    rows = [
        [str(r["lanes"])]
        + [
            number(r.get(k), 2 if "efficiency" in k else 0)
            for k in (
                "env_steps_per_s_1dev",
                "env_steps_per_s_2dev",
                "env_scaling_efficiency",
                "train_steps_per_s_1dev",
                "train_steps_per_s_2dev",
                "train_scaling_efficiency",
            )
        ]
        for r in p["results"]
    ]
    header = ["lanes", "env 1 device", "env 2 devices", "efficiency", "train 1 device", "train 2 devices", "efficiency"]
    return table(header, rows)


def peers(p: dict[str, Any]) -> str:
    names = {"ddpg": "our DDPG", "sac": "Brax SAC", "ppo": "Brax PPO"}
    threshold = p.get("threshold") or (p["results"][0].get("threshold") if p["results"] else None)
    rows = []
    for r in p["results"]:
        if r.get("hang") or "error" in r:
            rows.append([names[r["agent"]], "hung" if r.get("hang") else r["error"], "-", "-", "-", "-"])
            continue
        reached = r.get("train_s_to_threshold")
        to_goal = f"{reached:.0f} ({r['env_steps_to_threshold'] / 1000:,.0f} k steps)" if reached else "not reached"
        returns = f"{r['final_return']:.0f} / {r['best_return']:.0f}"
        rows.append(
            [
                names[r["agent"]],
                number(r.get("steps_per_s")),
                number(r.get("compile_s")),
                number(r.get("train_s")),
                returns,
                to_goal,
            ]  # fmt: skip
        )
    header = ["agent", "env steps/s", "compile s", "training s", "final / best eval return"]
    text = table(header + [f"training s to return {threshold:g}"], rows)
    goal = p.get("goal_result")
    if goal:
        verdict = "met" if goal["meets_goal"] else "not met"
        text += f"\n\nOur env steps/s over Brax SAC's: {goal['ddpg_over_sac_steps_per_s']:.2f}x ({verdict})."
    return text


AGENT_NAMES = {
    "ddpg": "our DDPG (MJX)",
    "ddpg-c": "our DDPG (mujoco-c)",
    "ppo": "Brax PPO",
    "sac": "Brax SAC",
}


def time_to_target(p: dict[str, Any]) -> str:
    target = p.get("target", 0.9)
    rows = []
    for r in p["results"]:
        name = AGENT_NAMES.get(r["agent"], r["agent"])
        if r.get("hang") or "error" in r:
            rows.append([name, "hung" if r.get("hang") else r["error"], "-", "-"])
            continue
        if r.get("reached"):
            when = f"{number(r['train_s_to_target'])} ({r['env_steps_to_target'] / 1000:,.0f} k steps)"
        else:
            when = f"not reached in {number(r['train_s'])} s ({r['env_steps'] / 1000:,.0f} k steps)"
        rows.append([name, when, f"{100 * r['best_survival']:.0f}%", number(r.get("wall_s"))])
    header = ["agent", f"training s to {100 * target:.0f}% survival", "best survival", "wall s (with validations)"]
    text = table(header, rows)
    from benchmarks.time_to_target import goal  # light: no JAX at import

    result = goal(p["results"])  # from the rows, so every results file renders the same way
    if result:
        bound = "at most " if result["upper_bound"] else ""
        ratios = ", ".join(
            f"{AGENT_NAMES.get(a, a)} {bound}{x:.2f}x" for a, x in result["ours_over_fastest_peer"].items()
        )
        met = ", ".join(AGENT_NAMES.get(a, a) for a in result["met_by"])
        peer = AGENT_NAMES.get(result["fastest_peer"], result["fastest_peer"])
        text += (
            f"\n\nOurs over the fastest peer ({peer}, {number(result['fastest_peer_s'])} s): {ratios}; "
            f"goal <= 0.5x: {'met by ' + met if met else 'not met'}."
        )
    return text


def headline(train_payload: dict[str, Any], physics_payload: dict[str, Any]) -> str:
    """The README's: training throughput per backend and its ratio to C batch stepping, and raw physics."""
    rows = [r for r in train_payload["results"] if "preset" in r and "train_steps_per_s" in r]
    lanes = sorted({r["lanes"] for r in rows})
    header = ["training, control steps/s"] + [f"{n} lanes" for n in lanes] + [f"/ C batch, {n} lanes" for n in lanes]
    body = []
    for backend in dict.fromkeys(r["physics"] for r in rows):
        at = {r["lanes"]: r for r in rows if r["physics"] == backend}
        rates = [number(at.get(n, {}).get("train_steps_per_s")) for n in lanes]
        ratios = [  # each case times its own C reference (its process, its rounds): the one its ratio divides by
            f"{at[n]['ratio_to_c']:.2f} (C: {number(at[n]['c_batch_control_steps_per_s'])})"
            if "ratio_to_c" in at.get(n, {})
            else "-"
            for n in lanes
        ]
        body.append([f"`{backend}`", *rates, *ratios])
    at_1024 = {r["backend"]: r.get("steps_per_s") for r in physics_payload["results"] if r["lanes"] in (1, 1024)}
    through = at_1024.get("jax+mujoco-c-callback")
    callback = f" (through the FFI handler; {number(through)} through the callback)" if through else ""
    paired = {r["backend"]: r.get("ratio_paired") for r in physics_payload["results"] if r["lanes"] == 1024}
    split = paired.get("mjx-jax@2|mujoco-c")
    both = f"; MJX / C timed in turn in one process {paired.get('mjx-jax|mujoco-c') or 0:.2f}" if paired else ""
    both += f", MJX's lanes over both cores {split:.2f}" if split else ""
    line = (
        f"Physics alone at 1024 lanes, steps/s: MJX {number(at_1024.get('mjx-jax'))}, MuJoCo C inside the jitted "
        f"step {number(at_1024.get('jax+mujoco-c'))}{callback}, MuJoCo's C batch {number(at_1024.get('mujoco-c'))}; "
        f"one `MjData` in a Python loop {number(at_1024.get('mujoco-c-single'))}{both}."
    )
    shares = [
        f"`{r['physics']}` at {r['lanes']} lanes: physics {r['share_physics']:.0%}, env and actor beyond it "
        f"{r['share_env_beyond_physics']:.0%}, the {r['updates_per_iter']} updates {r['share_updates']:.0%}"
        for r in rows
        if r["physics"].startswith("mujoco-c") and r.get("share_physics") is not None
    ]
    if shares:
        line += f" Where a `mujoco-c` iteration goes (each part timed alone): {'; '.join(shares)}."
    return table(header, body) + "\n\n" + line


EVALUATIONS = ("eval_none", "eval_baseline", "eval_paper", "eval_robust", "eval_beyond")


def results(*payloads: dict[str, Any]) -> str:
    """The results table: every scenario, the paper's outcome, one column per controller (eval.py's own)."""
    from hopper_mjx.evaluation.compare import comparison_table

    return comparison_table({p["column"]: p["results"] for p in payloads})


def headings(*payloads: dict[str, Any]) -> str:
    """Survival per push heading (0, 45, ..., 315 deg) of the scenarios that push from several."""

    def by_heading(r: dict[str, Any]) -> bool:
        return r["params"]["kind"] == "directions"

    runs = [p for p in payloads if any(by_heading(r) for r in p["results"])]
    scenarios = list(dict.fromkeys(r["scenario"] for p in runs for r in p["results"] if by_heading(r)))
    rows = []
    for scenario in scenarios:
        cells = []
        for p in runs:
            r = next((r for r in p["results"] if r["scenario"] == scenario), None)
            cells.append(" / ".join(f"{g['survival_rate']:.0%}" for g in r["groups"]) if r else "-")
        rows.append([scenario, *cells])
    return table(["scenario", *(p["column"] for p in runs)], rows)


def _lever_text(name: str, defined: dict[str, dict[str, Any]], options: dict[str, Any] | None = None) -> str:
    """A lever as its option change, e.g. `ls_iterations=3`, `disable WARMSTART`; the default as the options it
    ran (older files, which do not record them, ran Newton with line search 3)."""
    base, _, devices = name.partition("@")
    change = defined.get(base, {})
    said = [f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in change.items() if k != "disable"]
    said += [f"disable {'|'.join(change['disable'])}"] if "disable" in change else []
    ran = "Newton, line search 3"
    if options:
        solver = {0: "PGS", 1: "CG", 2: "Newton"}.get(options["solver"], options["solver"])
        ran = f"{solver} {options['iterations']}, line search {options['ls_iterations']}, tol {options['tolerance']:g}"
    text = f"`{', '.join(said)}`" if said else f"MJX's default ({ran})"
    return text + (", lanes split over 2 devices" if devices == "2" else "")


def mjx_stages(p: dict[str, Any]) -> str:
    """benchmarks.mjx_profile's stages: ms per call of each stage of mjx.step, one device and two."""
    r = _one(p, part="stages")
    rows = []
    for s in r.get("stages", []):
        share = [f"{100 * s[k]:.0f}%" if k in s else "" for k in ("share_1dev", "share_2dev")]
        rows.append([s["stage"], number(s["ms_1dev"], 2), share[0], number(s["ms_2dev"], 2), share[1]])
    header = ["stage (lanes vmapped, one jit each)", "ms, 1 device", "share", "ms, 2 devices", "share"]
    efc = r.get("efc_rows_by_type", {})
    notes = (
        f"{r.get('lanes')} lanes after {r.get('warmup_steps')} steps ({r.get('contact_lanes')} in contact); sum of "
        f"the stages {number(r.get('sum_of_stages_ms_1dev'), 1)} ms on 1 device, "
        f"{number(r.get('sum_of_stages_ms_2dev'), 1)} ms on 2. Constraint rows MJX allocates per lane: "
        f"{r.get('efc_rows')} ({efc.get('equality')} equality, {efc.get('limit')} limit, {efc.get('contact')} "
        f"contact, {efc.get('friction_loss')} friction loss). Data dtypes: {', '.join(r.get('dtypes', []))}."
    )
    return table(header, rows) + "\n\n" + notes


def mjx_levers(p: dict[str, Any]) -> str:
    """benchmarks.mjx_profile's levers: each against the default and MuJoCo C's batch of the same child."""
    defined = p.get("levers_defined", {})
    rows = []
    for r in p["results"]:
        if r.get("part") not in ("levers", "newton"):
            continue
        if r.get("hang") or "levers" not in r:
            what = f"hang ({r.get('hang_reason')})" if r.get("hang") else f"error: {r.get('error')}"
            dev = ", lanes split over 2 devices" if r.get("devices") == 2 else ""
            rows.append([f"Newton and CG, own child{dev}", str(r["lanes"]), what, "-", "-", "-", "-"])
            continue
        c = r["c_batch_steps_per_s"]
        for v in r["levers"]:
            rows.append([_lever_text(v["lever"], defined, v.get("options")), str(r["lanes"]), number(v["steps_per_s"]),
                         f"{v.get('ratio_to_default', 0):.2f}", number(c), f"{v['ratio_to_c_batch']:.3f}",
                         number(v["nonfinite_lanes"])])  # fmt: skip
    header = ["lever (alone)", "lanes", "MJX steps/s", "/ default", "MuJoCo C batch steps/s", "MJX / C",
              "non-finite lanes"]  # fmt: skip
    return table(header, rows)


# table name -> (results files, renderer of their payloads)
TABLES: dict[str, tuple[tuple[str, ...], Callable[..., str]]] = {
    "physics": (("physics",), physics),
    "solver": (("solver",), solver),
    "env": (("env",), env),
    "train": (("train",), train),
    "substep": (("substep",), substep),
    "scaling": (("scaling",), scaling),
    "peers": (("peers",), peers),
    "time_to_target": (("time_to_target",), time_to_target),
    "mjx_stages": (("mjx_profile",), mjx_stages),
    "mjx_levers": (("mjx_profile",), mjx_levers),
    "headline": (("train", "physics"), headline),
    "results": (EVALUATIONS, results),
    "headings": (EVALUATIONS, headings),
}


def _rerun(file: str) -> str:
    """The command that writes a results file."""
    if file.startswith("eval_"):
        return f"python -m benchmarks.evaluation --only {file.removeprefix('eval_')}"
    return f"python -m benchmarks.{file}"


def render_table(name: str, results_dir: Path = RESULTS_DIR) -> str:
    """The block's new body: the table, then where each of its files was measured."""
    if name not in TABLES:
        raise KeyError(f"no table named {name!r}; known: {', '.join(TABLES)}")
    files, renderer = TABLES[name]
    missing = [f for f in files if not (results_dir / f"{f}.json").is_file()]
    if missing:
        raise FileNotFoundError(f"table {name!r} needs benchmarks/results/{missing[0]}.json: {_rerun(missing[0])}")
    payloads = [json.loads((results_dir / f"{file}.json").read_text()) for file in files]
    return renderer(*payloads) + "\n\n" + provenance(payloads, files) + "\n"


def render_text(text: str, results_dir: Path = RESULTS_DIR) -> str:
    """`text` with every table block re-rendered."""
    return BLOCK.sub(lambda m: m.group(1) + render_table(m.group("name"), results_dir) + m.group(4), text)


def render_docs(check: bool = False, docs: Path = DOCS, results_dir: Path = RESULTS_DIR) -> list[Path]:
    """Rewrite (or with `check`, only compare) README.md and every docs page; the pages that differ."""
    changed = []
    for page in [docs.parent / "README.md", *sorted(docs.glob("*.md"))]:
        text = page.read_text()
        new = render_text(text, results_dir)
        if new != text:
            changed.append(page)
            if not check:
                page.write_text(new)
    return changed


def plot_time_to_target(results_dir: Path = RESULTS_DIR, out: Path = DOCS / "time_to_target.png") -> Path | None:
    """Validation survival against training seconds, one line per agent (None without the results file)."""
    source = results_dir / "time_to_target.json"
    if not source.is_file():
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    payload = json.loads(source.read_text())
    fig, ax = plt.subplots(figsize=(7.0, 3.6), dpi=110)
    for r in payload["results"]:
        curve = r.get("curve") or []
        seconds = [point["train_s"] for point in curve]
        ax.plot(seconds, [100 * point["survival"] for point in curve], marker="o", ms=3,
                label=AGENT_NAMES.get(r["agent"], r["agent"]))  # fmt: skip
    ax.axhline(100 * payload.get("target", 0.9), color="0.5", ls="--", lw=1, label="target")
    ax.set_xlabel("training seconds (compiles included, validations excluded)")
    ax.set_ylabel("validation survival, %")
    ax.set_title("flat ground for 40 s, 32 validation seeds, 128 lanes, 2-core CPU", fontsize=9)
    ax.set_ylim(-3, 103)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="center right")
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.render", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    parser.add_argument("--check", action="store_true", help="change nothing; exit 1 if a table is stale")
    args = parser.parse_args(argv)
    changed = render_docs(check=args.check)
    for page in changed:
        verb = "differs from its results JSON" if args.check else "re-rendered"
        print(f"{page.relative_to(REPO)}: {verb}")
    if not args.check and (figure := plot_time_to_target()):
        print(f"drew {figure.relative_to(REPO)}")
    if args.check and changed:
        print("run: python -m benchmarks.render", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
