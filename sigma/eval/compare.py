"""Compare evaluation runs instance by instance (`python -m sigma.eval.compare A.json B.json`).

Every episode record of a `sigma.eval --json` report names its test set and index, so runs of
the same test sets pair up episode by episode. Per setting, on the instances both runs played:
SR, AR and EL of each; the SR difference with an exact McNemar test on the instances that only
one of the two solved; the AR and EL differences with paired-bootstrap 95 % intervals. Pairing
takes out the instance-to-instance spread that makes two separately quoted SRs hard to compare.
Reads JSON only; never runs an episode.

    python -m sigma.eval.compare runs/eval/sigma.json runs/eval/dhc.json [--markdown OUT]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import zlib
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from .report import JSON_FORMAT, check_output
from .suite import EvalError, SettingKey

COMPARE_FORMAT = "sigma-eval-compare/1"
InstanceKey = tuple[str, int, int]
_EPISODE_FIELDS: dict[str, tuple[type, ...]] = {
    "testset": (str,), "index": (int,), "maps": (str,), "height": (int,), "width": (int,),
    "n_agents": (int,), "success": (bool,), "episode_length": (int, float),
    "arrival_rate": (int, float), "makespan_lower_bound": (int, float), "max_steps": (int,),
}
# Fields two records of one instance must agree on: a difference means another test set behind
# the same file name, or another step limit (which changes what SR and EL mean).
_IDENTITY = ("maps", "height", "width", "makespan_lower_bound", "max_steps")
# Bootstrap index draws per chunk: bounds memory whatever the resamples x instances.
_CHUNK = 1 << 21


@dataclass(frozen=True)
class Run:
    """One planner's report out of a `sigma.eval --json` file."""

    name: str
    """How tables name it: the report's label, with the file's stem where labels repeat."""
    path: str
    label: str
    episodes: dict[InstanceKey, dict]
    """(test set, index, agents) -> the episode record (a MovingAI scenario is one instance
    played with several agent counts)."""


@dataclass(frozen=True)
class Side:
    """SR / AR / EL of one run on the paired instances of a setting."""

    success_rate: float
    arrival_rate: float
    episode_length: float


@dataclass(frozen=True)
class SettingComparison:
    """`other` against `base` on the instances of one setting that both played."""

    setting: SettingKey | None
    """None for the row over all settings."""
    instances: int
    base: Side
    other: Side
    solved_only_by_base: int
    solved_only_by_other: int
    sr_p_value: float
    """Exact two-sided McNemar test of equal SR (1.0 when no instance is discordant)."""
    ar_ci: tuple[float, float]
    """Paired-bootstrap 95 % interval of mean(other AR - base AR)."""
    el_ci: tuple[float, float]
    """The same for EL."""

    @property
    def title(self) -> str:
        return "all settings" if self.setting is None else str(self.setting)


@dataclass(frozen=True)
class Comparison:
    base: Run
    other: Run
    settings: list[SettingComparison]
    only_in_base: int
    """Instances of `base` that `other` did not play (left out of every row)."""
    only_in_other: int


# --------------------------------------------------------------------------------------------
# Loading.


def _episode_error(where: str, record: object) -> str | None:
    if not isinstance(record, dict):
        return f"{where}: expected an object, got {type(record).__name__}"
    for key, types in _EPISODE_FIELDS.items():
        if key not in record:
            return f"{where}: missing {key!r}"
        value = record[key]
        # bool is an int in Python: only "success" may be one
        if not isinstance(value, types) or (bool not in types and isinstance(value, bool)):
            names = " or ".join(t.__name__ for t in types)
            return f"{where}: {key!r} should be {names}, got {value!r}"
        if isinstance(value, float) and not math.isfinite(value):
            return f"{where}: {key!r} is {value!r}"
    for key in ("index", "episode_length", "makespan_lower_bound"):
        if record[key] < 0:
            return f"{where}: {key!r} is negative ({record[key]!r})"
    for key in ("n_agents", "max_steps"):
        if record[key] < 1:
            return f"{where}: {key!r} should be >= 1, got {record[key]!r}"
    for key in ("height", "width"):  # 0 and 0: a family of maps of several sizes (SettingKey)
        if record[key] < 0 or (record[key] == 0) != (record["height"] == record["width"] == 0):
            return (f"{where}: {key!r} should be >= 1 (or 0 with the other one, for a family "
                    f"of map sizes), got {record[key]!r}")
    if not 0.0 <= record["arrival_rate"] <= 1.0:
        return f"{where}: 'arrival_rate' {record['arrival_rate']!r} is outside [0, 1]"
    if record["success"] and record["arrival_rate"] != 1.0:
        return (f"{where}: solved ('success' true) with 'arrival_rate' "
                f"{record['arrival_rate']!r} (a solved episode has every agent on its goal)")
    return None


def load_runs(paths: Sequence[str | Path]) -> list[Run]:
    """Every report of every `sigma.eval --json` file, in order. Raises EvalError naming the
    file, the report and the record at fault."""
    loaded: list[tuple[str, dict]] = []
    for path in map(Path, paths):
        try:
            doc = json.loads(path.read_text())
        except FileNotFoundError:
            raise EvalError(f"{path}: no such file") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise EvalError(f"{path}: cannot read: {exc}") from None
        except json.JSONDecodeError as exc:
            raise EvalError(f"{path}: not JSON (line {exc.lineno}, column {exc.colno}: "
                            f"{exc.msg})") from None
        if not isinstance(doc, dict) or doc.get("format") != JSON_FORMAT:
            found = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
            raise EvalError(f"{path}: not a sigma.eval report (format {found!r}, expected "
                            f"{JSON_FORMAT!r}; write one with python -m sigma.eval --json)")
        reports = doc.get("reports")
        if not isinstance(reports, list) or not reports:
            raise EvalError(f"{path}: 'reports' should be a non-empty list")
        for r, report in enumerate(reports):
            if not isinstance(report, dict) or not isinstance(report.get("label"), str) \
                    or not isinstance(report.get("episodes"), list):
                raise EvalError(f"{path}: reports[{r}] needs a 'label' and an 'episodes' list")
            loaded.append((path.as_posix(), report))
    labels = [report["label"] for _, report in loaded]
    stems = [Path(path).stem for path, _ in loaded]
    runs = []
    for (path, report), label, stem in zip(loaded, labels, stems, strict=True):
        if labels.count(label) == 1:
            name = label
        else:  # the file tells them apart: its stem, or its path where stems repeat too
            twins = [s for s, lab in zip(stems, labels, strict=True) if lab == label]
            name = f"{stem if twins.count(stem) == 1 else path}:{label}"
        episodes: dict[InstanceKey, dict] = {}
        for e, record in enumerate(report["episodes"]):
            where = f"{path}: report {label!r}, episodes[{e}]"
            error = _episode_error(where, record)
            if error:
                raise EvalError(error)
            key = (record["testset"], record["index"], record["n_agents"])
            if key in episodes:
                raise EvalError(f"{where}: instance {_show(key)} appears twice")
            episodes[key] = record
        runs.append(Run(name, path, label, episodes))
    names = [r.name for r in runs]
    if len(set(names)) != len(names):
        twice = next(n for n in names if names.count(n) > 1)
        raise EvalError(f"two reports are both named {twice!r} (the same file given twice)")
    return runs


def _show(key: InstanceKey) -> str:
    return f"{key[0]}[{key[1]}] with {key[2]} agents"


# --------------------------------------------------------------------------------------------
# Statistics.


def mcnemar_exact(b: int, c: int) -> float:
    """Two-sided exact McNemar p-value for b and c discordant pairs: twice the smaller binomial
    tail of Bin(b + c, 1/2), capped at 1."""
    n = b + c
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, k) for k in range(min(b, c) + 1))
    return min(1.0, 2 * tail / 2 ** n)  # integer division into a float: exact for any n


def bootstrap_means(diff: np.ndarray, resamples: int, rng: np.random.Generator) -> np.ndarray:
    """The mean of `diff` over each of `resamples` resamples (with replacement) of its
    instances, drawn in chunks so that memory stays bounded."""
    n = len(diff)
    out = np.empty(resamples)
    step = max(1, _CHUNK // n)
    for start in range(0, resamples, step):
        stop = min(resamples, start + step)
        out[start:stop] = diff[rng.integers(0, n, size=(stop - start, n))].mean(axis=1)
    return out


def percentile_interval(means: np.ndarray, level: float = 0.95) -> tuple[float, float]:
    alpha = (1.0 - level) / 2.0
    lo, hi = np.quantile(means, [alpha, 1.0 - alpha])
    return float(lo), float(hi)


def paired_bootstrap_ci(diff: np.ndarray, resamples: int, rng: np.random.Generator,
                        level: float = 0.95) -> tuple[float, float]:
    """Percentile interval of the mean of `diff` over resamples of its instances."""
    return percentile_interval(bootstrap_means(diff, resamples, rng), level)


@dataclass
class _Paired:
    """The paired columns of one setting and its bootstrap means of the AR and EL differences."""

    success: tuple[np.ndarray, np.ndarray]
    arrival: tuple[np.ndarray, np.ndarray]
    length: tuple[np.ndarray, np.ndarray]
    ar_means: np.ndarray
    el_means: np.ndarray


def _paired(base: list[dict], other: list[dict], resamples: int,
            rng: np.random.Generator) -> _Paired:
    def columns(key: str) -> tuple[np.ndarray, np.ndarray]:
        return (np.array([r[key] for r in base], dtype=np.float64),
                np.array([r[key] for r in other], dtype=np.float64))

    arrival, length = columns("arrival_rate"), columns("episode_length")
    return _Paired(columns("success"), arrival, length,
                   bootstrap_means(arrival[1] - arrival[0], resamples, rng),
                   bootstrap_means(length[1] - length[0], resamples, rng))


def _row(setting: SettingKey | None, parts: list[_Paired]) -> SettingComparison:
    """One row from the settings' paired columns. Over several settings the bootstrap is
    stratified: each resample keeps every setting's instance count."""
    def cat(field: str, side: int) -> np.ndarray:
        return np.concatenate([getattr(p, field)[side] for p in parts])

    sb, so = cat("success", 0).astype(bool), cat("success", 1).astype(bool)
    weights = np.array([len(p.success[0]) for p in parts], dtype=np.float64)
    weights /= weights.sum()
    ar_means = sum(w * p.ar_means for w, p in zip(weights, parts, strict=True))
    el_means = sum(w * p.el_means for w, p in zip(weights, parts, strict=True))
    only_base, only_other = int((sb & ~so).sum()), int((so & ~sb).sum())
    return SettingComparison(
        setting=setting, instances=len(sb),
        base=Side(float(sb.mean()), float(cat("arrival", 0).mean()),
                  float(cat("length", 0).mean())),
        other=Side(float(so.mean()), float(cat("arrival", 1).mean()),
                   float(cat("length", 1).mean())),
        solved_only_by_base=only_base, solved_only_by_other=only_other,
        sr_p_value=mcnemar_exact(only_base, only_other),
        ar_ci=percentile_interval(ar_means), el_ci=percentile_interval(el_means),
    )


def _setting(record: dict) -> SettingKey:
    return SettingKey(record["height"], record["width"], record["maps"], record["n_agents"])


def _setting_rng(seed: int, s: SettingKey) -> np.random.Generator:
    """A stream of its own per setting: a setting's interval does not change when other
    settings join or leave the comparison."""
    return np.random.default_rng([seed, s.height, s.width, s.n_agents,
                                  zlib.crc32(s.maps.encode())])


def compare(base: Run, other: Run, *, resamples: int = 10_000, seed: int = 0) -> Comparison:
    """`other` against `base` on their common instances, per setting and over all of them.
    Deterministic for a given seed. Raises EvalError when the runs share no instance or when
    one instance differs between them."""
    if resamples < 1:
        raise EvalError(f"resamples must be >= 1, got {resamples}")
    if seed < 0:
        raise EvalError(f"seed must be >= 0, got {seed}")
    common = [k for k in base.episodes if k in other.episodes]
    if not common:
        raise EvalError(f"{other.name} and {base.name} share no instance (test set and index): "
                        f"evaluate both on the same test sets")
    for key in common:
        b, o = base.episodes[key], other.episodes[key]
        for field in _IDENTITY:
            if b[field] != o[field]:
                raise EvalError(f"instance {_show(key)} differs between {base.name} "
                                f"({field} {b[field]!r}) and {other.name} ({field} "
                                f"{o[field]!r}): not the same test set and protocol")
    by_setting: dict[SettingKey, list[InstanceKey]] = {}
    for key in common:
        by_setting.setdefault(_setting(base.episodes[key]), []).append(key)
    parts = {s: _paired([base.episodes[k] for k in keys], [other.episodes[k] for k in keys],
                        resamples, _setting_rng(seed, s))
             for s, keys in sorted(by_setting.items())}
    rows = [_row(s, [p]) for s, p in parts.items()]
    if len(rows) > 1:
        rows.append(_row(None, list(parts.values())))
    return Comparison(base, other, rows, only_in_base=len(base.episodes) - len(common),
                      only_in_other=len(other.episodes) - len(common))


# --------------------------------------------------------------------------------------------
# Output.

_HEAD = ("setting", "n", "SR base", "SR other", "dSR", "solved by one (base/other)", "p",
         "AR base", "AR other", "dAR [95% CI]", "EL base", "EL other", "dEL [95% CI]")


def _cells(row: SettingComparison) -> list[str]:
    b, o = row.base, row.other
    dar = [100 * x for x in row.ar_ci]
    return [
        row.title, str(row.instances),
        f"{100 * b.success_rate:.1f}%", f"{100 * o.success_rate:.1f}%",
        f"{100 * (o.success_rate - b.success_rate):+.1f}",
        f"{row.solved_only_by_base}/{row.solved_only_by_other}", f"{row.sr_p_value:.2g}",
        f"{100 * b.arrival_rate:.1f}%", f"{100 * o.arrival_rate:.1f}%",
        f"{100 * (o.arrival_rate - b.arrival_rate):+.1f} [{dar[0]:+.1f}, {dar[1]:+.1f}]",
        f"{b.episode_length:.1f}", f"{o.episode_length:.1f}",
        f"{o.episode_length - b.episode_length:+.1f} [{row.el_ci[0]:+.1f}, {row.el_ci[1]:+.1f}]",
    ]


def _caption(c: Comparison) -> list[str]:
    out = [f"{c.other.name} ({c.other.path}) against base {c.base.name} ({c.base.path}), "
           f"paired on {sum(r.instances for r in c.settings if r.setting is not None)} "
           f"common instances"]
    if c.only_in_base or c.only_in_other:
        out.append(f"left out: {c.only_in_base} instances only in {c.base.name}, "
                   f"{c.only_in_other} only in {c.other.name}")
    return out


NOTE = ("d = other - base (percentage points for SR and AR, steps for EL; EL lower is better); "
        "p: exact McNemar test of equal SR on the instances solved by one run only; intervals: "
        "paired bootstrap over instances.")


def format_comparison(comparisons: Sequence[Comparison]) -> str:
    """Aligned plain-text tables, one per compared run."""
    out = []
    for c in comparisons:
        rows = [list(_HEAD)] + [_cells(r) for r in c.settings]
        widths = [max(len(row[j]) for row in rows) for j in range(len(_HEAD))]
        lines = ["  ".join(cell.ljust(w) if j == 0 else cell.rjust(w)
                           for j, (cell, w) in enumerate(zip(row, widths, strict=True))).rstrip()
                 for row in rows]
        out += _caption(c) + [lines[0], "-" * len(lines[0])] + lines[1:] + [""]
    return "\n".join(out + [NOTE]) + "\n"


def to_markdown(comparisons: Sequence[Comparison]) -> str:
    out = []
    for c in comparisons:
        out += [" ".join(_caption(c)), "", "| " + " | ".join(_HEAD) + " |",
                "|:---|" + "---:|" * (len(_HEAD) - 1)]
        out += ["| " + " | ".join(_cells(r)) + " |" for r in c.settings] + [""]
    return "\n".join(out + [NOTE]) + "\n"


def to_dict(comparisons: Sequence[Comparison], resamples: int, seed: int) -> dict:
    def row(r: SettingComparison) -> dict:
        d = asdict(r)
        d["setting"] = None if r.setting is None else {
            "group": r.setting.group, **asdict(r.setting)}
        return d

    return {"format": COMPARE_FORMAT, "resamples": resamples, "seed": seed, "comparisons": [
        {"base": {"name": c.base.name, "path": c.base.path, "label": c.base.label},
         "other": {"name": c.other.name, "path": c.other.path, "label": c.other.label},
         "only_in_base": c.only_in_base, "only_in_other": c.only_in_other,
         "settings": [row(r) for r in c.settings]}
        for c in comparisons]}


# --------------------------------------------------------------------------------------------
# CLI.


class _UsageError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:
        raise _UsageError(message)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="python -m sigma.eval.compare", description=__doc__,
                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("reports", nargs="+", type=Path, metavar="JSON",
                   help="sigma.eval --json files; every report in them is a run")
    p.add_argument("--base", metavar="NAME",
                   help="the run the others are compared with (default: the first)")
    p.add_argument("--resamples", type=int, default=10_000,
                   help="bootstrap resamples (default 10000)")
    p.add_argument("--seed", type=int, default=0, help="bootstrap seed (default 0)")
    p.add_argument("--markdown", type=Path, metavar="OUT", help="also write markdown tables")
    p.add_argument("--json", type=Path, metavar="OUT", help="also write the numbers as JSON")
    return p


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        if args.resamples < 1:
            raise EvalError(f"--resamples must be >= 1, got {args.resamples}")
        if args.seed < 0:
            raise EvalError(f"--seed must be >= 0, got {args.seed}")
        check_output(args.markdown, "--markdown")
        check_output(args.json, "--json")
        runs = load_runs(args.reports)
        if len(runs) < 2:
            raise EvalError(f"{len(runs)} report in {', '.join(map(str, args.reports))}: "
                            f"need two runs to compare")
        names = [r.name for r in runs]
        if args.base is not None and args.base not in names:
            raise EvalError(f"--base {args.base!r}: no such run (runs: {', '.join(names)})")
        base = next(r for r in runs if r.name == (args.base or names[0]))
        comparisons = [compare(base, r, resamples=args.resamples, seed=args.seed)
                       for r in runs if r is not base]
    except (_UsageError, EvalError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(format_comparison(comparisons), end="")
    try:
        if args.markdown:
            args.markdown.write_text(to_markdown(comparisons))
        if args.json:
            args.json.write_text(json.dumps(to_dict(comparisons, args.resamples, args.seed),
                                            indent=1) + "\n")
    except OSError as exc:
        print(f"error: cannot write {exc.filename}: {exc.strerror}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
