"""Instance files: MovingAI `.map` / `.scen`, SIGMA/DHC test-set pickles, and the project's
own compact `.npz` test sets. `load_instances(path)` reads any of them.

Untrusted bytes are never executed: pickles go through an unpickler that admits numpy arrays
and nothing else, and `.npz` files are read with `allow_pickle=False`. Nothing is allocated
beyond `LIMITS` (map side, agents, instances, file and array bytes; pass your own
`FormatLimits` to read bigger files): an `.npz` member's shape is checked from its header
before it is decompressed. Errors name the file and the place, never its contents, and a
`.scen` finds its map only beside itself or one folder up.
"""

from __future__ import annotations

import io
import json
import pickle
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .instance import Instance, InstanceError
from .maps import MapError, as_map


class FormatError(ValueError):
    """A file that does not hold what its format says; the message names the file and place."""


@dataclass(frozen=True)
class FormatLimits:
    """The most an instance file may ask for; a file beyond them is refused in one line."""

    max_side: int = 1024
    """Cells along either side of a map."""
    max_agents: int = 4096
    max_instances: int = 10_000
    max_file_bytes: int = 256 * 2**20
    max_total_cells: int = 2**28
    """Map cells over all instances of a file (a pickle's shared references count each time)."""


LIMITS = FormatLimits()


# --------------------------------------------------------------------------------------------
# MovingAI (https://movingai.com/benchmarks/formats.html): x is the column, y the row.

_PASSABLE = frozenset(".GS")  # ground, ground, swamp
_BLOCKED = frozenset("@OTW")  # out of bounds, out of bounds, trees, water


def read_movingai_map(path: str | Path, limits: FormatLimits = LIMITS) -> np.ndarray:
    """Read a MovingAI `.map` file into an (H, W) uint8 map, 1 = obstacle."""
    path = Path(path)
    lines = _read_text(path, limits).splitlines()
    header: dict[str, str] = {}
    body_start = None
    for lineno, raw in enumerate(lines, start=1):
        line = raw.strip()
        if not line:
            continue
        if line.lower() == "map":
            body_start = lineno
            break
        key, _, value = line.partition(" ")
        if key.lower() not in ("type", "height", "width"):
            raise FormatError(f"{path}:{lineno}: unknown header line (expected 'type', "
                              f"'height', 'width' or 'map'): not a MovingAI .map file?")
        header[key.lower()] = value.strip()
    if body_start is None:
        raise FormatError(f"{path}: no 'map' line: not a MovingAI .map file")
    for key in ("height", "width"):
        if key not in header:
            raise FormatError(f"{path}: header lacks '{key}'")
    try:
        h, w = int(header["height"]), int(header["width"])
    except ValueError:
        raise FormatError(f"{path}: height and width must be integers") from None
    if not (1 <= h <= limits.max_side and 1 <= w <= limits.max_side):
        raise FormatError(f"{path}: height and width must be 1..{limits.max_side} (FormatLimits"
                          f".max_side), got {h} x {w}")
    rows = [ln.rstrip("\r\n") for ln in lines[body_start:]]
    while rows and not rows[-1].strip():
        rows.pop()
    if len(rows) != h:
        raise FormatError(f"{path}: header says height {h} but the map has {len(rows)} rows")
    grid = np.zeros((h, w), dtype=np.uint8)
    for r, row in enumerate(rows):
        lineno = body_start + 1 + r
        if len(row) != w:
            raise FormatError(f"{path}:{lineno}: row {r} has {len(row)} cells, header says "
                              f"width {w}")
        for c, ch in enumerate(row):
            if ch in _BLOCKED:
                grid[r, c] = 1
            elif ch not in _PASSABLE:
                raise FormatError(f"{path}:{lineno}: row {r}, col {c}: unknown terrain "
                                  f"character U+{ord(ch):04X} (passable "
                                  f"{''.join(sorted(_PASSABLE))}, blocked "
                                  f"{''.join(sorted(_BLOCKED))})")
    return grid


def write_movingai_map(path: str | Path, grid: np.ndarray) -> None:
    grid = as_map(grid, where=str(path))
    h, w = grid.shape
    body = "\n".join("".join("@" if v else "." for v in row) for row in grid)
    Path(path).write_text(f"type octile\nheight {h}\nwidth {w}\nmap\n{body}\n")


def read_movingai_scen(
    path: str | Path, n_agents: int | None = None, map_path: str | Path | None = None,
    limits: FormatLimits = LIMITS,
) -> Instance:
    """Read a MovingAI `.scen` as one instance from its first `n_agents` lines (all by default).

    The map is the file the scenario names, looked up beside the `.scen` and one folder up (a
    name that climbs out of those, or an absolute one, is refused), unless `map_path` is given.
    """
    path = Path(path)
    lines = _read_text(path, limits).splitlines()
    if not lines or not lines[0].strip().lower().startswith("version"):
        raise FormatError(f"{path}:1: expected 'version 1' first: not a MovingAI .scen file?")
    entries: list[tuple[int, str, int, int, int, int, int, int]] = []
    for lineno, raw in enumerate(lines[1:], start=2):
        if not raw.strip():
            continue
        fields = raw.split("\t") if "\t" in raw else raw.split()
        if len(fields) != 9:
            raise FormatError(f"{path}:{lineno}: expected 9 fields (bucket, map, width, height, "
                              f"start x, start y, goal x, goal y, length), got {len(fields)}")
        try:
            nums = [int(fields[i]) for i in (2, 3, 4, 5, 6, 7)]
            float(fields[8])
        except ValueError:
            raise FormatError(f"{path}:{lineno}: width, height and coordinates must be "
                              f"integers, length a number") from None
        if not all(0 <= v <= limits.max_side for v in nums):
            raise FormatError(f"{path}:{lineno}: width, height and coordinates must be "
                              f"0..{limits.max_side} (FormatLimits.max_side)")
        entries.append((lineno, fields[1], *nums))
        if n_agents is None and len(entries) > limits.max_agents:
            raise FormatError(f"{path}: more than {limits.max_agents} agents (FormatLimits"
                              f".max_agents); pass n_agents to read the first ones")
    if not entries:
        raise FormatError(f"{path}: no scenario lines")
    if n_agents is not None:
        if n_agents < 1 or n_agents > len(entries):
            raise FormatError(f"{path}: asked for {n_agents} agents, the file has {len(entries)}")
        entries = entries[:n_agents]
    map_names = {e[1] for e in entries}
    if len(map_names) != 1:
        raise FormatError(f"{path}: lines name several maps {sorted(map_names)}")
    if map_path is None:
        name = Path(entries[0][1])
        if name.is_absolute() or ".." in name.parts or not name.parts:
            raise FormatError(f"{path}: the map must be named relative to the .scen's folder "
                              f"(no absolute path, no '..'); pass map_path")
        tried = [path.parent / name, path.parent.parent / name, path.parent / name.name]
        found = next((p for p in tried if p.is_file()), None)
        if found is None:
            raise FormatError(f"{path}: map {str(name)!r} not found (tried "
                              f"{', '.join(str(p) for p in tried)}); pass map_path")
        map_path = found
    grid = read_movingai_map(map_path, limits)
    h, w = grid.shape
    for lineno, _, sw, sh, *_ in entries:
        if (sw, sh) != (w, h):
            raise FormatError(f"{path}:{lineno}: says the map is {sw} x {sh}, {map_path} is "
                              f"{w} x {h}")
    cells = np.array([e[4:8] for e in entries], dtype=np.int64)  # sx, sy, gx, gy
    starts, goals = cells[:, [1, 0]], cells[:, [3, 2]]
    return Instance(grid, starts, goals, name=f"{path}[:{len(entries)}]")


def write_movingai_scen(path: str | Path, instance: Instance, map_name: str) -> None:
    """Write an instance as a MovingAI `.scen`; the length column is the 4-connected shortest
    path (bucket = length // 4, as the benchmark sets do)."""
    h, w = instance.shape
    out = ["version 1"]
    for (sr, sc), (gr, gc), length in zip(instance.starts.tolist(), instance.goals.tolist(),
                                          instance.path_lengths.tolist(), strict=True):
        out.append(f"{length // 4}\t{map_name}\t{w}\t{h}\t{sc}\t{sr}\t{gc}\t{gr}\t{length:.8f}")
    Path(path).write_text("\n".join(out) + "\n")


# --------------------------------------------------------------------------------------------
# SIGMA / DHC test sets: a pickled list of (map, starts, goals) numpy arrays.

_NUMPY_GLOBALS = frozenset(
    {
        (module, name)
        for module in ("numpy.core.multiarray", "numpy._core.multiarray")
        for name in ("_reconstruct", "scalar")
    }
    | {(m, "_frombuffer") for m in ("numpy.core.numeric", "numpy._core.numeric")}
    | {("numpy", "ndarray"), ("numpy", "dtype")}
    # Protocol 2 has no bytes type: array buffers arrive as latin-1 text re-encoded by this.
    | {("_codecs", "encode")}
)


class _ArraysOnlyUnpickler(pickle.Unpickler):
    """Admits numpy arrays (and the dtype objects they carry), nothing else."""

    def find_class(self, module: str, name: str) -> object:
        if (module, name) in _NUMPY_GLOBALS:
            return super().find_class(module, name)
        raise pickle.UnpicklingError(
            f"refusing to load {module}.{name}: a test-set pickle may hold only numpy arrays"
        )

    def persistent_load(self, pid: object) -> object:
        raise pickle.UnpicklingError("refusing persistent ids in a test-set pickle")


def read_sigma_pickle(path: str | Path, limits: FormatLimits = LIMITS) -> list[Instance]:
    """Read a SIGMA/DHC test set (`.pth`, a plain pickle of [(map, starts, goals), ...])."""
    path = Path(path)
    _check_size(path, limits)
    data = path.read_bytes()
    if data[:2] == b"PK":
        raise FormatError(f"{path}: is a zip archive (a torch.save checkpoint?), not a "
                          f"SIGMA/DHC test-set pickle")
    try:
        items = _ArraysOnlyUnpickler(io.BytesIO(data)).load()
    except pickle.UnpicklingError as exc:
        raise FormatError(f"{path}: {exc}") from None
    except Exception as exc:  # noqa: BLE001 - only numpy constructors can run; any failure
        # here means malformed bytes, reported as such
        raise FormatError(f"{path}: not a readable pickle ({type(exc).__name__}: {exc})") from None
    if not isinstance(items, list | tuple):
        raise FormatError(f"{path}: expected a list of (map, starts, goals), got "
                          f"{type(items).__name__}")
    if len(items) > limits.max_instances:
        raise FormatError(f"{path}: {len(items)} instances, more than {limits.max_instances} "
                          f"(FormatLimits.max_instances)")
    instances = []
    cells = 0
    for i, item in enumerate(items):
        where = f"{path}[{i}]"
        if not isinstance(item, list | tuple) or len(item) != 3:
            got = type(item).__name__
            if isinstance(item, list | tuple):
                got += f" of length {len(item)}"
            raise FormatError(f"{where}: expected a (map, starts, goals) triple, got {got}")
        for part, name in zip(item, ("map", "starts", "goals"), strict=True):
            if not isinstance(part, np.ndarray) or part.dtype.hasobject:
                raise FormatError(f"{where}: {name} must be a numeric numpy array, got "
                                  f"{type(part).__name__}")
        grid, starts = item[0], item[1]
        if grid.ndim != 2 or max(grid.shape, default=0) > limits.max_side:
            raise FormatError(f"{where}: map of shape {grid.shape}: expected 2-D, sides at most "
                              f"{limits.max_side} (FormatLimits.max_side)")
        if starts.ndim != 2 or starts.shape[0] > limits.max_agents:
            raise FormatError(f"{where}: starts of shape {starts.shape}: at most "
                              f"{limits.max_agents} agents (FormatLimits.max_agents)")
        cells += grid.size
        if cells > limits.max_total_cells:
            raise FormatError(f"{path}: more than {limits.max_total_cells} map cells in all "
                              f"(FormatLimits.max_total_cells)")
        try:
            instances.append(Instance(item[0], item[1], item[2], name=where))
        except InstanceError as exc:
            raise FormatError(str(exc)) from None
    return instances


def write_sigma_pickle(path: str | Path, instances: Sequence[Instance]) -> None:
    """Write instances as the SIGMA/DHC code reads them (map int64, starts/goals int64)."""
    items = [(inst.map.astype(np.int64), inst.starts.copy(), inst.goals.copy())
             for inst in instances]
    with open(path, "wb") as f:
        pickle.dump(items, f)


# --------------------------------------------------------------------------------------------
# The project's own test sets: one .npz per setting, maps bit-packed.

TESTSET_FORMAT = "sigma-testset/1"


def write_testset(
    path: str | Path, instances: Sequence[Instance], meta: dict | None = None
) -> None:
    """Write instances of one map shape and one agent count as a compressed `.npz`."""
    if not instances:
        raise ValueError("write_testset: no instances")
    shape, n = instances[0].shape, instances[0].n_agents
    for i, inst in enumerate(instances):
        if inst.shape != shape or inst.n_agents != n:
            raise ValueError(f"write_testset: instance {i} is {inst.shape} with {inst.n_agents} "
                             f"agents; a test set holds one shape ({shape}) and one count ({n})")
    cell_dtype = np.uint8 if max(shape) <= 256 else np.uint16
    header = {"format": TESTSET_FORMAT, "shape": list(shape), "n_agents": n,
              "count": len(instances), **(meta or {})}
    np.savez_compressed(
        path,
        header=np.array(json.dumps(header, sort_keys=True)),
        maps=np.stack([np.packbits(inst.map.ravel()) for inst in instances]),
        starts=np.stack([inst.starts for inst in instances]).astype(cell_dtype),
        goals=np.stack([inst.goals for inst in instances]).astype(cell_dtype),
    )


def _member(npz, name: str) -> tuple[tuple[int, ...], np.dtype]:
    """An `.npz` member's shape and dtype, read from its `.npy` header (nothing decompressed
    beyond it)."""
    with npz.zip.open(f"{name}.npy") as f:
        version = np.lib.format.read_magic(f)
        read = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                else np.lib.format.read_array_header_2_0)
        shape, _, dtype = read(f)
    return tuple(int(v) for v in shape), dtype


def read_testset(path: str | Path,
                 limits: FormatLimits = LIMITS) -> tuple[list[Instance], dict]:
    """Read a project test set: (instances, header). Every member's shape is checked against
    the header, and the header against `limits`, before any array is decompressed."""
    path = Path(path)
    _check_size(path, limits)
    try:
        with np.load(path, allow_pickle=False) as npz:
            missing = {"header", "maps", "starts", "goals"} - set(npz.files)
            if missing:
                raise FormatError(f"{path}: not a SIGMA test set: lacks {sorted(missing)}")
            shape, dtype = _member(npz, "header")
            if shape != () or dtype.kind != "U" or dtype.itemsize > 4 * 65536:
                raise FormatError(f"{path}: header is not a short text")
            header = json.loads(str(npz["header"]))
            if not isinstance(header, dict) or header.get("format") != TESTSET_FORMAT:
                found = header.get("format") if isinstance(header, dict) else type(header).__name__
                raise FormatError(f"{path}: header format is {found!r}, expected "
                                  f"{TESTSET_FORMAT!r}")
            try:
                h, w = (int(v) for v in header["shape"])
                n, count = int(header["n_agents"]), int(header["count"])
            except (KeyError, TypeError, ValueError, OverflowError) as exc:
                raise FormatError(f"{path}: header lacks or garbles {exc}") from None
            if not (1 <= h <= limits.max_side and 1 <= w <= limits.max_side
                    and 1 <= n <= limits.max_agents and 1 <= count <= limits.max_instances
                    and count * h * w <= limits.max_total_cells):
                raise FormatError(f"{path}: header asks for {count} maps of {h} x {w} with {n} "
                                  f"agents, beyond FormatLimits ({limits})")
            expect = {"maps": (count, (h * w + 7) // 8), "starts": (count, n, 2),
                      "goals": (count, n, 2)}
            for name in ("maps", "starts", "goals"):
                shape, dtype = _member(npz, name)
                if dtype.kind != "u" or dtype.itemsize > 2:
                    raise FormatError(f"{path}: {name} has dtype {dtype}, expected unsigned "
                                      f"8- or 16-bit integers")
                if shape != expect[name]:
                    raise FormatError(f"{path}: {name} has shape {shape}, the header implies "
                                      f"{expect[name]}")
            maps, starts, goals = npz["maps"], npz["starts"], npz["goals"]
    except (OSError, zipfile.BadZipFile, ValueError, EOFError, KeyError, OverflowError,
            SyntaxError) as exc:
        if isinstance(exc, FormatError):
            raise
        raise FormatError(f"{path}: unreadable test set ({type(exc).__name__})") from None
    instances = []
    for i in range(count):
        grid = np.unpackbits(maps[i], count=h * w).reshape(h, w)
        try:
            instances.append(Instance(grid, starts[i], goals[i], name=f"{path}[{i}]"))
        except InstanceError as exc:
            raise FormatError(str(exc)) from None
    return instances, header


# --------------------------------------------------------------------------------------------


def load_instances(path: str | Path, n_agents: int | None = None,
                   limits: FormatLimits = LIMITS) -> list[Instance]:
    """Every instance in a file, whatever its format (by extension):

    `.npz` project test set; `.pth` / `.pkl` / `.pickle` SIGMA/DHC test set; `.scen` MovingAI
    scenario (one instance, its first `n_agents` agents, all by default). Files beyond
    `limits` are refused (`FormatLimits`; pass bigger ones to read bigger files).
    """
    path = Path(path)
    if not path.is_file():
        raise FormatError(f"{path}: no such file")
    suffix = path.suffix.lower()
    if n_agents is not None and suffix != ".scen":
        raise FormatError(f"{path}: n_agents applies to MovingAI .scen files only")
    if suffix == ".npz":
        return read_testset(path, limits)[0]
    if suffix in (".pth", ".pkl", ".pickle"):
        return read_sigma_pickle(path, limits)
    if suffix == ".scen":
        return [read_movingai_scen(path, n_agents=n_agents, limits=limits)]
    if suffix == ".map":
        raise FormatError(f"{path}: a .map holds no agents; load its .scen instead")
    raise FormatError(f"{path}: unknown instance format {suffix!r} (expected .npz, .pth, .pkl, "
                      f".pickle or .scen)")


def _check_size(path: Path, limits: FormatLimits) -> None:
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise FormatError(f"{path}: no such file") from None
    if size > limits.max_file_bytes:
        raise FormatError(f"{path}: {size} bytes, more than {limits.max_file_bytes} "
                          f"(FormatLimits.max_file_bytes)")


def _read_text(path: Path, limits: FormatLimits = LIMITS) -> str:
    _check_size(path, limits)
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise FormatError(f"{path}: not a text file ({exc.reason} at byte {exc.start})") from None
    except FileNotFoundError:
        raise FormatError(f"{path}: no such file") from None


__all__ = [
    "LIMITS",
    "FormatError",
    "FormatLimits",
    "MapError",
    "load_instances",
    "read_movingai_map",
    "read_movingai_scen",
    "read_sigma_pickle",
    "read_testset",
    "write_movingai_map",
    "write_movingai_scen",
    "write_sigma_pickle",
    "write_testset",
]
