"""Packaging (issue 41): every file the code reads at run time is in the wheel, and each console
script names a callable that exists. Nothing is built here; .ci/run builds the wheel, installs it
into a fresh venv and runs the fleet, a video and the emulator demo from outside the repository."""

import fnmatch
import importlib
import inspect
import tomllib
from importlib import resources
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
PACKAGE_DATA: dict[str, list[str]] = PYPROJECT["tool"]["setuptools"]["package-data"]
TOP_LEVEL = ("sigma", "robots", "scenes", "hw_bridge")
# Files in the packages that the code never reads: documentation and the README's picture.
NOT_READ = ("*.md", "robots/mecanum/mecanum.png")


def _runtime_files() -> list[Path]:
    """The data files the code reads, each by the path the code itself uses."""
    from robots.mecanum.params import DEFAULT_PARAMS
    from sigma.fleet.runlog.layout import LAYOUT_FILE
    from sigma.grid.testsets import TESTSET_DIR
    from sigma.policy.policy import SHIPPED_CHECKPOINT, shipped_checkpoint
    from sigma.train.solutions import RECIPE

    files = [DEFAULT_PARAMS, LAYOUT_FILE, SHIPPED_CHECKPOINT, shipped_checkpoint("dhc"), RECIPE]
    files += sorted(TESTSET_DIR.glob("room-*.npz"))
    files += sorted(RECIPE.parent.glob("*.yaml"))  # `--config sigma/train/recipes/...`
    maps = resources.files("sigma.interop").joinpath("maps")
    files += [Path(str(maps.joinpath(f"pogema-{family}.yaml"))) for family in ("random", "mazes")]
    return files


def _shipped(path: Path) -> bool:
    """Whether a package-data pattern of pyproject.toml ships this file, as setuptools globs it:
    relative to the package's folder."""
    path = path.resolve()
    for package, patterns in PACKAGE_DATA.items():
        folder = ROOT.joinpath(*package.split("."))
        if not (folder / "__init__.py").is_file():
            continue
        if any(path in {p.resolve() for p in folder.glob(pattern)} for pattern in patterns):
            return True
    return False


def _package_files() -> list[Path]:
    """Every file in the packages that is neither Python nor documentation."""
    out = []
    for top in TOP_LEVEL:
        for p in sorted((ROOT / top).rglob("*")):
            rel = p.relative_to(ROOT)
            if (not p.is_file() or "__pycache__" in rel.parts or p.suffix in (".py", ".pyc")
                    or any(rel.match(pattern) for pattern in NOT_READ)):
                continue
            out.append(p)
    return out


def test_runtime_files_exist_in_the_repository():
    missing = [str(p) for p in _runtime_files() if not p.is_file()]
    assert not missing, missing


@pytest.mark.parametrize("path", _package_files(), ids=lambda p: p.relative_to(ROOT).as_posix())
def test_each_data_file_has_a_package_data_pattern(path):
    assert _shipped(path), (f"{path.relative_to(ROOT)}: no [tool.setuptools.package-data] "
                            f"pattern ships it; a non-editable install would lack it")


def test_each_file_the_code_reads_is_shipped():
    unshipped = [str(p.relative_to(ROOT)) for p in _runtime_files() if not _shipped(p)]
    assert not unshipped, unshipped


def test_package_data_names_real_packages():
    found = PYPROJECT["tool"]["setuptools"]["packages"]["find"]["include"]
    for package in PACKAGE_DATA:
        assert (ROOT.joinpath(*package.split(".")) / "__init__.py").is_file(), package
        assert any(fnmatch.fnmatchcase(package, pattern) for pattern in found), package


SCRIPTS = PYPROJECT["project"]["scripts"]


def test_main_entry_points_have_console_scripts():
    assert {"sigma-fleet-sim", "sigma-review", "sigma-train", "sigma-eval",
            "sigma-bridge-emulator", "sigma-estop"} <= set(SCRIPTS)


@pytest.mark.parametrize("name", sorted(SCRIPTS))
def test_console_script_points_at_a_main(name):
    module, _, attr = SCRIPTS[name].partition(":")
    func = getattr(importlib.import_module(module), attr)
    assert callable(func)
    argv = inspect.signature(func).parameters.get("argv")
    assert argv is not None and argv.default is None, f"{SCRIPTS[name]}: main(argv=None) expected"
