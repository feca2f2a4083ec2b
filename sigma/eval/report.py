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
SOC = "SoC"
"""The extra column group: mean sum of costs (shown for POGEMA's map families, whose protocol
reports it, or when asked for)."""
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


def metrics_of(reports: Sequence[EvalReport], sum_of_costs: bool | None = None) -> tuple[str, ...]:
    """The column groups: EL, AR, SR, and SoC where asked for (`None`: where any setting is on
    one of POGEMA's map families)."""
    if sum_of_costs is None:
        sum_of_costs = any(s.maps.startswith("POGEMA") for r in reports for s in r.settings)
    return METRICS + ((SOC,) if sum_of_costs else ())


def _table(reports: Sequence[EvalReport], metrics: Sequence[str] = METRICS,
           ) -> tuple[list[int], list[tuple[str, object]]]:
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
            for metric in metrics:
                for n in counts:
                    m = summ.get(by_n[n]) if n in by_n else None
                    cells.append(_cell(metric, m))
            rows.append(("row", cells))
        lb = [LOWER_BOUND_ROW]
        for n in counts:
            m = next((summ[by_n[n]] for summ in summaries if n in by_n and by_n[n] in summ), None)
            lb.append("-" if m is None else f"{m.makespan_lower_bound:.2f}")
        lb += ["-"] * ((len(metrics) - 1) * len(counts))
        rows.append(("row", lb))
    return counts, rows


def _cell(metric: str, m: Metrics | None) -> str:
    if m is None:
        return "-"
    if metric == "EL":
        return f"{m.episode_length:.2f}"
    if metric == "AR":
        return _pct(m.arrival_rate, 2)
    if metric == SOC:
        return "-" if m.sum_of_costs is None else f"{m.sum_of_costs:.1f}"
    return _pct(m.success_rate, 0)


def notes(reports: Sequence[EvalReport], metrics: Sequence[str] = METRICS) -> list[str]:
    """What a reader of the table must know: the protocol, and AR counted without data."""
    first = reports[0]
    out = [f"EL (lower is better): episode length in steps, {first.max_steps} for an unsolved "
           f"episode; AR (higher is better): fraction of agents on their goals at the end; SR "
           f"(higher is better): fraction of episodes solved within {first.max_steps} steps; "
           f"{LOWER_BOUND_ROW}: mean longest shortest path (no plan can finish sooner)."]
    if SOC in metrics:
        out.append(f"SoC (lower is better): mean sum of costs, each agent's last arrival on its "
                   f"goal or {first.max_steps} if it is not there at the end; POGEMA's SoC "
                   f"except that an agent starting on its goal costs 0 here, 1 there. SR is "
                   f"POGEMA's CSR and AR its ISR.")
        for label, r in zip(_labels(reports), reports, strict=True):
            unknown = sum(e.sum_of_costs is None for e in r.episodes)
            if unknown:
                out.append(f"{label}: {unknown} of {len(r.episodes)} episodes have no plan to "
                           f"cost; SoC is the mean over the others.")
    for label, r in zip(_labels(reports), reports, strict=True):
        unknown = [e for e in r.episodes if not e.arrived_known]
        if unknown:
            kinds = ", ".join(sorted({e.status for e in unknown}))
            out.append(f"{label}: {len(unknown)} of {len(r.episodes)} episodes ended with no "
                       f"plan and no arrival count ({kinds}); AR counts 0 agents arrived in "
                       f"them.")
    return out


def format_table(reports: Sequence[EvalReport], sum_of_costs: bool | None = None) -> str:
    """The results table as aligned plain text (`sum_of_costs`: as `metrics_of`)."""
    metrics = metrics_of(reports, sum_of_costs)
    g_n = len(metrics)
    counts, rows = _table(reports, metrics)
    cells = [body for kind, body in rows if kind == "row"]
    k = len(counts)
    label_w = max(len("Method"), *(len(c[0]) for c in cells))
    col_w = [max(len(str(counts[j % k])), *(len(c[1 + j]) for c in cells))
             for j in range(g_n * k)]
    group_w = [sum(col_w[g * k:(g + 1) * k]) + 2 * (k - 1) for g in range(g_n)]

    def line(first: str, parts: Sequence[str]) -> str:
        return f"{first:<{label_w}} | " + " || ".join(
            "  ".join(f"{p:>{w}}" for p, w in zip(parts[g * k:(g + 1) * k],
                                                  col_w[g * k:(g + 1) * k], strict=True))
            for g in range(g_n))

    header1 = f"{'':<{label_w}} | " + " || ".join(
        metric.center(w) for metric, w in zip(metrics, group_w, strict=True))
    header2 = line("Method", [str(n) for n in counts] * g_n)
    width = len(header2)
    out = [header1.rstrip(), header2]
    for kind, body in rows:
        if kind == "block":
            out += ["=" * width, str(body), "-" * width]
        else:
            out.append(line(body[0], body[1:]))
    out.append("=" * width)
    return "\n".join(out + notes(reports, metrics)) + "\n"


def to_markdown(reports: Sequence[EvalReport], sum_of_costs: bool | None = None) -> str:
    """The results table as a markdown table, a bold row opening each map-size block."""
    metrics = metrics_of(reports, sum_of_costs)
    counts, rows = _table(reports, metrics)
    cols = len(metrics) * len(counts)
    head = ["Method"] + [f"{metric} {n}" for metric in metrics for n in counts]
    out = ["| " + " | ".join(head) + " |", "|:---|" + "---:|" * cols]
    for kind, body in rows:
        if kind == "block":
            out.append(f"| **{body}** |" + " |" * cols)
        else:
            out.append("| " + " | ".join(body) + " |")
    return ("\n".join(out) + "\n\n" + "\n".join(f"- {n}" for n in notes(reports, metrics))
            + "\n")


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
             "shield_changed": e.shield_changed, "sum_of_costs": e.sum_of_costs,
             "wall_s": round(e.wall_s, 4)}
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
