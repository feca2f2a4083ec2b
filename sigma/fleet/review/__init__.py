"""Reviewing a run from its log alone: the checks (`checks`), the pictures (`plot`) and the
command (`cli`, `python -m sigma.fleet.review RUN.mcap`). The log itself is read by
`sigma.fleet.runlog.reader`."""

from ..runlog.reader import RunLog, read_log
from .checks import (
    Check,
    exclusivity_violations,
    footprint_margin,
    footprint_violations,
    spacing_checks,
    spacing_rule,
    summarize_log,
)
from .cli import main
from .plot import plot, rerender

__all__ = ["Check", "RunLog", "exclusivity_violations", "footprint_margin",
           "footprint_violations", "main", "plot", "read_log", "rerender", "spacing_checks",
           "spacing_rule", "summarize_log"]
