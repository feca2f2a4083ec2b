"""Evaluation in the paper's protocol: a learned policy (SIGMA, DHC, the ablations) or a
classical planner (PIBT, LaCAM) over test sets, EL / AR / SR per map size and agent count, the
paper's results table, and every episode's record as JSON. `python -m sigma.eval` is the CLI.

    from sigma.eval import evaluate, format_table, load_suite, prepare_planner
    cases = load_suite(["room-40-8"], limit=20)          # {SettingKey: [Case, ...]}
    report = evaluate(prepare_planner("sigma", "policy.pt"), cases, workers=2, batch=16)
    print(format_table([report]))
"""

from .report import (
    check_output,
    format_table,
    notes,
    report_dict,
    to_dict,
    to_json,
    to_markdown,
    versions,
)
from .runner import (
    CLASSICAL,
    DEFAULT_BATCH,
    LEARNED,
    PLANNER_NAMES,
    CheckpointInfo,
    EpisodeRecord,
    EpisodeRunner,
    EvalReport,
    PlannerSpec,
    Progress,
    ProgressPrinter,
    evaluate,
    prepare_planner,
    shipped_checkpoint,
)
from .suite import (
    Case,
    EvalError,
    SettingKey,
    display_path,
    load_cases,
    load_suite,
    resolve_testset,
    suite_paths,
)

__all__ = [
    "CLASSICAL",
    "DEFAULT_BATCH",
    "LEARNED",
    "PLANNER_NAMES",
    "Case",
    "CheckpointInfo",
    "EpisodeRecord",
    "EpisodeRunner",
    "EvalError",
    "EvalReport",
    "PlannerSpec",
    "Progress",
    "ProgressPrinter",
    "SettingKey",
    "check_output",
    "display_path",
    "evaluate",
    "format_table",
    "load_cases",
    "load_suite",
    "notes",
    "prepare_planner",
    "report_dict",
    "resolve_testset",
    "shipped_checkpoint",
    "suite_paths",
    "to_dict",
    "to_json",
    "to_markdown",
    "versions",
]
