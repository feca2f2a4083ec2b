"""A fleet run's summary (the dict `run_fleet` returns and the log keeps) in words."""

from __future__ import annotations


def _shield_words(summary: dict) -> str:
    """' in the pibt shield (3.9 % of actions changed)' for a learned plan that ran in one."""
    shield = summary.get("shield")
    if not shield or summary.get("learned_planner_failed") or shield == "none":
        return ""
    return f" in the {shield} shield ({100 * summary['shield_changed']:.1f} % of actions changed)"


def describe(summary: dict) -> str:
    """The run's summary (`run_fleet`'s) as the lines `python -m sigma.fleet_sim` prints."""
    lines = [f"note               {summary['note']}"] if summary.get("note") else []
    lines += [
        f"success            {summary['success']} (grid plan "
        f"{'solved' if summary['grid_success'] else 'not solved'}, planner "
        f"{summary['planner']}{_shield_words(summary)}, "
        + (f"{summary['fidelity']} robots in MuJoCo)" if summary.get("fidelity")
           else "real robots)"),
        f"makespan           {summary['makespan_steps']} steps (lower bound "
        f"{summary['makespan_lower_bound']}), "
        + (f"{summary['makespan_s']:.2f} s" if summary["makespan_s"] is not None
           else "not finished")
        + (f" (no execution under the spacing rule takes less than "
           f"{summary['execution_bound_s']:.1f} s)" if summary.get("execution_bound_s")
           else ""),
        "arrivals (s)       " + " ".join("-" if a is None else f"{a:.1f}"
                                         for a in summary["arrival_s"]),
        f"tracking error     mean {100 * summary['tracking_error_mean_m']:.1f} cm, max "
        f"{100 * summary['tracking_error_max_m']:.1f} cm",
        f"contacts           robot-robot {summary['robot_robot_contacts']}, robot-wall "
        + (str(summary["robot_wall_contacts"]) if summary["robot_wall_contacts"] is not None
           else "not measured (poses only)"),
        f"time               {summary['sim_s']:.1f} sim s in {summary['wall_s']:.1f} wall s "
        f"(real-time factor {summary['realtime_factor']:.1f})",
        "log                " + (f"not written ({summary['log_error']})"
                                 if not summary.get("log") and summary.get("log_error")
                                 else f"{summary['log']}"),
    ]
    if summary.get("estop"):
        lines.insert(1, f"E-STOP             {summary['estop']}")
    lines += summary.get("backend_report", [])  # the backend's own lines (`Backend.report`)
    if "video" in summary:
        lines.append(f"video              {summary['video']}")
    if summary.get("layout"):
        lines.append(f"layout             {summary['layout']} (Lichtblick, Foxglove: "
                     "Import layout from file)")
    return "\n".join(lines)


