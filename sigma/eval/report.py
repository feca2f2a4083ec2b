"""Evaluation reports as the paper's results table (plain text or markdown) and as JSON.

The table follows the paper's Table I: one row per method, the columns EL, AR and SR, each
split by agent count, in one block of rows per map size (and kind), with the mean makespan
lower bound of the block's instances as an extra row under EL. A setting a block lacks is "-".

The JSON holds the run's configuration, package versions and, per planner, its checkpoint (path,
sha256, config, meta), the summary of every setting and every episode's record.
"""

from __future__ import annotations

import json
import platform
import time
from collections.abc import Sequence
from dataclasses import asdict
from importlib import metadata
from pathlib import Path

import numpy as np

from sigma.grid.metrics import Metrics
from sigma.paths import check_output_file

from .runner import EvalReport
from .suite import EvalError, SettingKey

JSON_FORMAT = "sigma-eval/1"
METRICS = ("EL", "AR", "SR")
LOWER_BOUND_ROW = "makespan LB"


def _pct(value: float, decimals: int) -> str:
    x = 100 * value
    if abs(x - round(x)) < 1e-9 and (decimals == 0 or round(x) == 100):
        return f"{round(x)}%"
    return f"{x:.{max(decimals, 1)}f}%"


def _blocks(reports: Sequence[EvalReport]) -> tuple[list[int], dict[str, list[SettingKey]]]:
    """(the agent-count columns, the settings of each block in order)."""
    settings: list[SettingKey] = sorted({s for r in reports for s in r.settings})
    blocks: dict[str, list[SettingKey]] = {}
    for s in settings:
        blocks.setdefault(s.group, []).append(s)
    return sorted({s.n_agents for s in settings}), blocks


def _labels(reports: Sequence[EvalReport]) -> list[str]:
    labels = [r.planner.label for r in reports]
    return [f"{lab} #{i + 1}" if labels.count(lab) > 1 else lab for i, lab in enumerate(labels)]


def _table(reports: Sequence[EvalReport]) -> tuple[list[int], list[tuple[str, object]]]:
    """The agent columns and the rows: ("block", title) or ("row", [label, *cells])."""
    if not reports:
        raise ValueError("no reports to tabulate")
    counts, blocks = _blocks(reports)
    summaries = [r.summary() for r in reports]
    rows: list[tuple[str, object]] = []
    for group, block in blocks.items():
        by_n = {s.n_agents: s for s in block}
        episodes = []
        for s in block:
            m = next(summ[s] for summ in summaries if s in summ)
            episodes.append(m.episodes)
        each = (f"{episodes[0]} instance{'s' if episodes[0] != 1 else ''} each"
                if len(set(episodes)) == 1
                else f"{', '.join(map(str, episodes))} instances")
        rows.append(("block", f"{group} maps with {', '.join(str(s.n_agents) for s in block)} "
                              f"agents ({each})"))
        for label, summ in zip(_labels(reports), summaries, strict=True):
            cells = [label]
            for metric in ("EL", "AR", "SR"):
                for n in counts:
                    m = summ.get(by_n[n]) if n in by_n else None
                    cells.append(_cell(metric, m))
            rows.append(("row", cells))
        lb = [LOWER_BOUND_ROW]
        for n in counts:
            m = next((summ[by_n[n]] for summ in summaries if n in by_n and by_n[n] in summ), None)
            lb.append("-" if m is None else f"{m.makespan_lower_bound:.2f}")
        lb += ["-"] * (2 * len(counts))
        rows.append(("row", lb))
    return counts, rows


def _cell(metric: str, m: Metrics | None) -> str:
    if m is None:
        return "-"
    if metric == "EL":
        return f"{m.episode_length:.2f}"
    if metric == "AR":
        return _pct(m.arrival_rate, 2)
    return _pct(m.success_rate, 0)


def notes(reports: Sequence[EvalReport]) -> list[str]:
    """What a reader of the table must know: the protocol, and AR counted without data."""
    first = reports[0]
    out = [f"EL (lower is better): episode length in steps, {first.max_steps} for an unsolved "
           f"episode; AR (higher is better): fraction of agents on their goals at the end; SR "
           f"(higher is better): fraction of episodes solved within {first.max_steps} steps; "
           f"{LOWER_BOUND_ROW}: mean longest shortest path (no plan can finish sooner)."]
    for label, r in zip(_labels(reports), reports, strict=True):
        unknown = [e for e in r.episodes if not e.arrived_known]
        if unknown:
            kinds = ", ".join(sorted({e.status for e in unknown}))
            out.append(f"{label}: {len(unknown)} of {len(r.episodes)} episodes ended with no "
                       f"plan and no arrival count ({kinds}); AR counts 0 agents arrived in "
                       f"them.")
    return out


def format_table(reports: Sequence[EvalReport]) -> str:
    """The results table as aligned plain text."""
    counts, rows = _table(reports)
    cells = [body for kind, body in rows if kind == "row"]
    k = len(counts)
    label_w = max(len("Method"), *(len(c[0]) for c in cells))
    col_w = [max(len(str(counts[j % k])), *(len(c[1 + j]) for c in cells)) for j in range(3 * k)]
    group_w = [sum(col_w[g * k:(g + 1) * k]) + 2 * (k - 1) for g in range(3)]

    def line(first: str, parts: Sequence[str]) -> str:
        return f"{first:<{label_w}} | " + " || ".join(
            "  ".join(f"{p:>{w}}" for p, w in zip(parts[g * k:(g + 1) * k],
                                                  col_w[g * k:(g + 1) * k], strict=True))
            for g in range(3))

    header1 = f"{'':<{label_w}} | " + " || ".join(
        metric.center(w) for metric, w in zip(METRICS, group_w, strict=True))
    header2 = line("Method", [str(n) for n in counts] * 3)
    width = len(header2)
    out = [header1.rstrip(), header2]
    for kind, body in rows:
        if kind == "block":
            out += ["=" * width, str(body), "-" * width]
        else:
            out.append(line(body[0], body[1:]))
    out.append("=" * width)
    return "\n".join(out + notes(reports)) + "\n"


def to_markdown(reports: Sequence[EvalReport]) -> str:
    """The results table as a markdown table, a bold row opening each map-size block."""
    counts, rows = _table(reports)
    head = ["Method"] + [f"{metric} {n}" for metric in METRICS for n in counts]
    out = ["| " + " | ".join(head) + " |", "|:---|" + "---:|" * (3 * len(counts))]
    for kind, body in rows:
        if kind == "block":
            out.append(f"| **{body}** |" + " |" * (3 * len(counts)))
        else:
            out.append("| " + " | ".join(body) + " |")
    return "\n".join(out) + "\n\n" + "\n".join(f"- {n}" for n in notes(reports)) + "\n"


def check_output(path: Path | None, option: str) -> None:
    """`sigma.paths.check_output_file`, as an EvalError."""
    try:
        check_output_file(path, option)
    except ValueError as exc:
        raise EvalError(str(exc)) from None


# --------------------------------------------------------------------------------------------
# JSON.


def versions() -> dict[str, str]:
    """Python, the platform and the packages an evaluation's numbers depend on."""
    out = {"python": platform.python_version(), "platform": platform.platform()}
    for dist in ("sigma-fleet", "numpy", "torch", "scipy", "numba"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out


def _setting_dict(s: SettingKey) -> dict:
    return {"group": s.group, "maps": s.maps, "height": s.height, "width": s.width,
            "n_agents": s.n_agents}


def report_dict(report: EvalReport) -> dict:
    spec = report.planner
    info = spec.checkpoint_info
    return {
        "planner": spec.name,
        "label": spec.label,
        "kind": "learned" if spec.learned else "classical",
        "checkpoint": asdict(info) if info is not None else None,
        "precision": spec.precision if spec.learned else None,
        "shield": spec.shield if spec.learned else None,
        "time_limit_s": None if spec.learned else spec.time_limit,
        "max_steps": report.max_steps,
        "seed": report.seed,
        "workers": report.workers,
        "wall_s": round(report.wall_s, 3),
        "episodes_per_s": round(report.episodes_per_s, 3),
        "summary": [{**_setting_dict(s), **asdict(m)} for s, m in report.summary().items()],
        "episodes": [
            {"testset": e.testset, "index": e.index, "instance": e.instance,
             **_setting_dict(e.setting), "success": e.success, "steps": e.steps,
             "episode_length": e.episode_length, "arrived": e.arrived,
             "arrival_rate": e.result.arrival_rate, "max_steps": e.max_steps,
             "makespan_lower_bound": e.makespan_lower_bound, "status": e.status,
             "makespan": e.makespan, "arrived_known": e.arrived_known, "message": e.message,
             "shield_changed": e.shield_changed, "wall_s": round(e.wall_s, 4)}
            for e in report.episodes
        ],
    }


def to_dict(reports: Sequence[EvalReport], config: dict | None = None) -> dict:
    """One JSON-ready object: configuration, versions, and every report in full."""
    return {
        "format": JSON_FORMAT,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "config": dict(config or {}),
        "versions": versions(),
        "reports": [report_dict(r) for r in reports],
    }


def _jsonable(obj: object) -> object:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return obj.as_posix()
    return str(obj)


def to_json(reports: Sequence[EvalReport], config: dict | None = None) -> str:
    return json.dumps(to_dict(reports, config), indent=1, default=_jsonable) + "\n"
