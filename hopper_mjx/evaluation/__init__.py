"""The evaluation layer: the paper's tests and ours as data (scenarios), one compiled rollout per config
(rollout), many seeds run and measured (runner), recorded lanes (traces), reports, figures and learning curves.

`from hopper_mjx import evaluation as ev` gives the public API below.
"""

from hopper_mjx.evaluation.reports import format_table, write_results
from hopper_mjx.evaluation.rollout import (
    MAX_BATCH,
    RECORD_LANES,
    Rollout,
    get_rollout,
    lanes_that_fit,
    rollout_bytes,
    schedule_for,
)
from hopper_mjx.evaluation.runner import Evaluator, evaluate, outcome
from hopper_mjx.evaluation.setup import (
    CONTROLLERS,
    FIRST_EVAL_SEED,
    LEARNED,
    EvalError,
    check_policy,
    check_seeds,
    config_from_policy,
    enable_compilation_cache,
    eval_config,
    load_policy,
    policy_params,
)
from hopper_mjx.evaluation.traces import Trace

__all__ = [
    "CONTROLLERS",
    "FIRST_EVAL_SEED",
    "LEARNED",
    "MAX_BATCH",
    "RECORD_LANES",
    "EvalError",
    "Evaluator",
    "Rollout",
    "Trace",
    "check_policy",
    "check_seeds",
    "config_from_policy",
    "enable_compilation_cache",
    "eval_config",
    "evaluate",
    "format_table",
    "get_rollout",
    "lanes_that_fit",
    "load_policy",
    "outcome",
    "policy_params",
    "rollout_bytes",
    "schedule_for",
    "write_results",
]
