"""What an evaluation runs on: test-set files resolved and loaded, their instances grouped into
settings (map kind and size, agent count) as the paper's results table groups them.

A test set is named by a path (project `.npz`, SIGMA/DHC `.pth`/`.pkl`/`.pickle`, MovingAI
`.scen`), by the short name of a shipped set (`room-40-8`), or by one of POGEMA's map families
(`pogema-random`, `pogema-mazes`: 128 maps each, the agents placed by POGEMA's own generator;
extra `pogema`); `suite_paths([20, 40])` lists the shipped sets of those map sizes. Bad input
raises `EvalError`, one line naming the file.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from sigma.grid import FormatError, Instance, InstanceError, MapError
from sigma.grid.formats import load_instances, read_testset
from sigma.grid.testsets import AGENT_COUNTS, TESTSET_DIR, settings, shipped_path

PACKAGE_ROOT = Path(__file__).resolve().parents[1]
"""The `sigma` package folder: paths under it are reported as `sigma/...` on any machine."""

INSTANCE_SUFFIXES = (".npz", ".pth", ".pkl", ".pickle", ".scen")
_SHORT_NAME = re.compile(r"^room-(\d+)-(\d+)(?:\.npz)?$")
_SCEN_SUFFIX = re.compile(r"-(?:random|even)-\d+$")
_POGEMA_FAMILY = re.compile(r"^pogema-(random|mazes)$")


class EvalError(ValueError):
    """Bad evaluation input (a test set, a checkpoint, an option); one line saying what and
    where."""


@dataclass(frozen=True, order=True)
class SettingKey:
    """One column of the results table: map size and kind, and agent count."""

    height: int
    """0 (as `width`) for a family of maps of several sizes; `maps` then says the sizes."""
    width: int
    maps: str
    """What the maps are: `room` for the project's room sets, the MovingAI map name for a
    scenario, `SIGMA/DHC pickle` for a pickle."""
    n_agents: int

    @property
    def group(self) -> str:
        """The table block this setting belongs to (one map size and kind)."""
        if self.height == 0:
            return self.maps
        return f"{self.height} x {self.width} {self.maps}"

    def __str__(self) -> str:
        return f"{self.group}, {self.n_agents} agents"


@dataclass(frozen=True)
class Case:
    """One instance to evaluate and where it came from (for per-episode records)."""

    instance: Instance
    source: str
    """The test-set file, as `display_path` writes it."""
    index: int
    """The instance's index in that file."""
    name: str = ""
    """The instance's name, with the file as `source` writes it (default: `instance.name`)."""

    def __post_init__(self) -> None:
        if not self.name:
            object.__setattr__(self, "name", self.instance.name)


def display_path(path: str | Path) -> str:
    """A path as reports write it: `sigma/...` inside the package, relative to the working
    folder below it, otherwise as given."""
    path = Path(path)
    resolved = path.resolve()
    for base, prefix in ((PACKAGE_ROOT, Path("sigma")), (Path.cwd().resolve(), Path())):
        try:
            return (prefix / resolved.relative_to(base)).as_posix()
        except ValueError:
            continue
    return str(path)


def resolve_testset(spec: str | Path) -> Path:
    """A test-set argument as a file: an existing path, or a shipped set's short name."""
    path = Path(spec)
    if path.is_dir():
        raise EvalError(f"{path}: is a folder; pass the test-set files in it")
    if path.is_file():
        return path
    m = _SHORT_NAME.match(str(spec))
    if m:
        try:
            return shipped_path(int(m.group(1)), int(m.group(2)))
        except FileNotFoundError as exc:
            raise EvalError(f"{spec}: {exc}") from None
    raise EvalError(f"{spec}: no such test-set file (nor the name of a shipped set, like "
                    f"room-40-8)")


def suite_paths(sizes: Iterable[int], agent_counts: Sequence[int] | None = None) -> list[Path]:
    """The shipped test sets of these map sizes (all shipped agent counts, or these)."""
    sizes = list(sizes)
    counts = tuple(agent_counts) if agent_counts else AGENT_COUNTS
    paths = [s.path for s in settings(sizes, counts) if s.path.is_file()]
    for size in sizes:
        if not any(s.size == size for s in settings([size], counts) if s.path.is_file()):
            have = sorted({int(p.stem.split("-")[1]) for p in TESTSET_DIR.glob("room-*.npz")})
            raise EvalError(f"--suite {size}: no shipped test set of size {size} with "
                            f"{', '.join(map(str, counts))} agents (shipped sizes: "
                            f"{', '.join(map(str, have)) or 'none'})")
    return paths


def is_pogema_family(spec: str | Path) -> bool:
    """Whether a test-set argument names one of POGEMA's map families (`pogema-mazes`)."""
    return bool(_POGEMA_FAMILY.match(str(spec)))


def pogema_family_cases(spec: str, n_agents: int, limit: int | None = None,
                        ) -> tuple[SettingKey, list[Case]]:
    """The setting and cases of a POGEMA map family with `n_agents` agents per map (its first
    `limit` maps)."""
    from sigma.interop import MissingExtraError

    family = _POGEMA_FAMILY.match(spec).group(1)
    try:
        from sigma.interop.pogema_env import FAMILY_SEED, family_instances, family_maps

        found = family_instances(family, n_agents, limit=limit)
    except MissingExtraError as exc:
        raise EvalError(f"{spec}: {exc}") from None
    except InstanceError as exc:
        raise EvalError(str(exc)) from None
    rows = [grid.split() for grid in family_maps(family).values()]  # the family, not the subset
    hs = sorted({len(r) for r in rows})
    ws = sorted({len(r[0]) for r in rows})
    kind = f"POGEMA {family} ({hs[0]}-{hs[-1]} x {ws[0]}-{ws[-1]})"
    cases = [Case(c.instance, spec, i, f"{spec}/{c.map_name} (seed {FAMILY_SEED})")
             for i, c in enumerate(found)]
    return SettingKey(0, 0, kind, n_agents), cases


def _read(path: Path, n_agents: int | None) -> tuple[str, list[Instance]]:
    """(maps kind, instances) of one file."""
    suffix = path.suffix.lower()
    if suffix == ".npz":
        instances, header = read_testset(path)
        generator = str(header.get("generator", ""))
        return ("room" if generator.startswith("room_map") else (generator or "test set"),
                instances)
    instances = load_instances(path, n_agents=n_agents if suffix == ".scen" else None)
    if suffix == ".scen":
        return _SCEN_SUFFIX.sub("", path.stem), instances
    return "SIGMA/DHC pickle", instances


def load_cases(path: Path, n_agents: int | None = None) -> tuple[str, list[Case]]:
    """(maps kind, the file's instances as cases); every failure is an `EvalError`."""
    is_scen = path.suffix.lower() == ".scen"
    if is_scen and n_agents is None:
        raise EvalError(f"{path}: a MovingAI scenario needs --agents N (how many of its agents "
                        f"to use)")
    if path.suffix.lower() not in INSTANCE_SUFFIXES:
        raise EvalError(f"{path}: unknown test-set format {path.suffix!r} (expected "
                        f"{', '.join(INSTANCE_SUFFIXES)})")
    try:
        kind, instances = _read(path, n_agents)
    except (FormatError, InstanceError, MapError) as exc:
        msg = str(exc)
        raise EvalError(msg if str(path) in msg else f"{path}: {msg}") from None
    except (OSError, ValueError, KeyError, EOFError) as exc:
        raise EvalError(f"{path}: unreadable test set ({type(exc).__name__}: {exc})") from None
    if not instances:
        raise EvalError(f"{path}: holds no instances")
    source = display_path(path)
    return kind, [Case(inst, source, i, inst.name.replace(str(path), source, 1))
                  for i, inst in enumerate(instances)]


def load_suite(
    testsets: Iterable[str | Path] = (),
    suite: Iterable[int] = (),
    agents: Sequence[int] | None = None,
    limit: int | None = None,
) -> dict[SettingKey, list[Case]]:
    """The cases of every test set, by setting, settings sorted (map size, kind, agents).

    `suite` adds the shipped sets of those map sizes (restricted to `agents` when given);
    `agents` is also how many agents of each `.scen` to use, one setting per count. `limit`
    keeps the first N instances of each setting, in the order the files were given.
    """
    if limit is not None and limit < 1:
        raise EvalError(f"--limit must be >= 1, got {limit}")
    if agents is not None and any(n < 1 for n in agents):
        raise EvalError(f"--agents must be >= 1, got {list(agents)}")
    testsets = list(testsets)
    families = list(dict.fromkeys(str(t) for t in testsets if is_pogema_family(t)))
    paths = [resolve_testset(t) for t in testsets if not is_pogema_family(t)] \
        + suite_paths(suite, agents)
    if not paths and not families:
        raise EvalError("no test set: pass --testset PATH... or --suite SIZE...")
    if families and not agents:
        raise EvalError(f"{families[0]}: a POGEMA map family needs --agents N... (how many "
                        f"agents per map)")
    seen: set[Path] = set()
    left_out: list[str] = []  # fixed-count sets --agents would have skipped
    by_setting: dict[SettingKey, list[Case]] = {}
    for family in families:
        for n in agents or ():
            key, cases = pogema_family_cases(family, n, limit)
            by_setting[key] = cases
    for path in paths:
        if path.resolve() in seen:
            continue
        seen.add(path.resolve())
        counts: Sequence[int | None] = (list(agents) if agents else [None]) \
            if path.suffix.lower() == ".scen" else [None]
        for n in counts:
            kind, cases = load_cases(path, n)
            for case in cases:
                h, w = case.instance.shape
                key = SettingKey(h, w, kind, case.instance.n_agents)
                by_setting.setdefault(key, []).append(case)
            fixed = sorted({c.instance.n_agents for c in cases} - set(agents or ()))
            if agents and n is None and fixed:
                left_out.append(f"{path.name} ({', '.join(map(str, fixed))} agents)")
    if agents and not suite and not families \
            and not any(p.suffix.lower() == ".scen" for p in paths):
        raise EvalError("--agents applies to .scen test sets, POGEMA families and --suite only")
    if left_out:
        raise EvalError(f"--agents {' '.join(map(str, agents))} leaves out the instances of "
                        f"{', '.join(left_out)}: add their counts to --agents or drop the sets")
    return {key: (cases[:limit] if limit else cases) for key, cases in sorted(by_setting.items())}
