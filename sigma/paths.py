"""Checks of the output files a command line names, made before any work so that a long run
does not end in an unwritable path."""

from __future__ import annotations

from pathlib import Path


def check_output_file(path: Path | None, option: str) -> None:
    """Refuse (ValueError naming `option`) an output that could not be written: a folder, or a
    file in a folder that does not exist. None (the option not given) passes."""
    if path is None:
        return
    if path.is_dir():
        raise ValueError(f"{option} {path}: is a folder, expected a file name")
    if not path.parent.is_dir():
        raise ValueError(f"{option} {path}: folder {path.parent} does not exist")
