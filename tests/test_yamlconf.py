"""`sigma.yamlconf.read_mapping` on hostile configuration files (issue 40, finding 4): the node
count and the depth are enforced while the file is parsed, so a 10 MB flow list is refused in
a second, not after minutes and gigabytes, and a 50 000-deep document names the file and the
limit instead of "maximum recursion depth exceeded". Both loaders: libyaml's parser (the
default where PyYAML has it) and PyYAML's own."""

import json
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import yaml

from sigma import yamlconf
from sigma.yamlconf import MAX_DEPTH, MAX_NODES, read_mapping

ROOT = Path(__file__).resolve().parents[1]
LOADERS = ["default", "python"]


@pytest.fixture(params=LOADERS)
def loader(request, monkeypatch):
    if request.param == "python":
        monkeypatch.setattr(yamlconf, "_BoundedLoader", yamlconf._PyBoundedLoader)
    return request.param


def flow_list(path: Path) -> Path:
    """A 10 MB flow list: 3.3 million entries."""
    path.write_text("checkpoint: [" + "0, " * (10_000_000 // 3 - 10) + "0]\n")
    assert 9_900_000 < path.stat().st_size <= yamlconf.MAX_BYTES
    return path


def test_a_10_mb_flow_list_is_refused_in_seconds(tmp_path, loader):
    path = flow_list(tmp_path / "s.yaml")
    t = time.perf_counter()
    with pytest.raises(ValueError, match=rf"s.yaml: more than {MAX_NODES} nodes \(at line 1, "
                                         rf"column \d+\), more than a scenario file may"):
        read_mapping(path, "scenario")
    wall = time.perf_counter() - t
    print(f"{loader} loader: refused in {wall:.2f} s")
    # libyaml's scanner: about half a second; PyYAML's own (the fallback where PyYAML was
    # built without libyaml) scans the first 100 000 entries in Python, 2 to 4 s
    assert wall < (5.0 if loader == "default" else 10.0)


MEASURE = textwrap.dedent("""
    import json, sys, time
    from sigma.yamlconf import read_mapping

    def peak_mb():  # VmHWM: this process's own peak (ru_maxrss keeps the forked parent's)
        with open("/proc/self/status") as f:
            return next(int(l.split()[1]) for l in f if l.startswith("VmHWM")) / 1024

    base, t = peak_mb(), time.perf_counter()
    try:
        read_mapping(sys.argv[1], "scenario")
        error = None
    except ValueError as exc:
        error = str(exc)
    print(json.dumps({"wall_s": time.perf_counter() - t, "base_mb": base, "peak_mb": peak_mb(),
                      "error": error}))
""")


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="Linux /proc needed")
def test_the_flow_list_is_refused_without_gigabytes(tmp_path):
    path = flow_list(tmp_path / "s.yaml")
    proc = subprocess.run([sys.executable, "-c", MEASURE, str(path)], capture_output=True,
                          text=True, timeout=120, cwd=ROOT)
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    print(f"refused in {out['wall_s']:.2f} s, peak RSS {out['peak_mb']:.0f} MB "
          f"({out['peak_mb'] - out['base_mb']:.0f} MB over the imports)")
    assert "more than 100000 nodes" in out["error"]
    # the file's bytes and their text (10 MB each) and the first 100 000 nodes, no more
    assert out["peak_mb"] - out["base_mb"] < 150 and out["wall_s"] < 5.0


@pytest.mark.parametrize("text", [
    "checkpoint: " + "[" * 50_000 + "]" * 50_000 + "\n",  # flow sequences
    "a: " + "{b: " * 50_000 + "1" + "}" * 50_000 + "\n",  # flow mappings
    "".join(" " * i + "-\n" for i in range(0, 2_000)),  # block sequences, one per line
    "".join(" " * i + "k:\n" for i in range(0, 2_000)),  # block mappings
])
def test_a_document_nested_past_the_limit_names_the_file_and_the_limit(tmp_path, loader, text):
    path = tmp_path / "deep.yaml"
    path.write_text(text)
    t = time.perf_counter()
    with pytest.raises(ValueError) as err:
        read_mapping(path, "scenario")
    message = str(err.value)
    assert message.startswith(f"{path}: nested more than {MAX_DEPTH} levels deep (at line ")
    assert f"more than a scenario file may (at most {MAX_NODES} nodes, {MAX_DEPTH} levels)" \
        in message and "recursion" not in message
    assert time.perf_counter() - t < 5.0


def test_aliases_that_nest_past_the_limit_are_refused(tmp_path, loader):
    """Each anchor 40 deep, each the next one's innermost value: 4 of them nest 160 deep once
    followed, though no part of the file is deeper than 41."""
    lines = ["a0: &a0 " + "[" * 40 + "1" + "]" * 40]
    lines += [f"a{k}: &a{k} " + "[" * 40 + f"*a{k - 1}" + "]" * 40 for k in range(1, 4)]
    path = tmp_path / "aliases.yaml"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=f"nests more than {MAX_DEPTH} levels deep, its "
                                         f"aliases followed"):
        read_mapping(path, "scenario")


def test_the_limits_leave_ordinary_files_alone(tmp_path, loader):
    data = {"faults": [{"kind": "stop", "robot": r, "at_s": 1.0} for r in range(2000)],
            "nested": json.loads("[" * (MAX_DEPTH - 1) + "]" * (MAX_DEPTH - 1)),
            "anchors": None}
    text = yaml.safe_dump(data) + "x: &x [1, 2]\ny: [*x, *x]\n"
    path = tmp_path / "ok.yaml"
    path.write_text(text)
    assert read_mapping(path, "scenario") == {**data, "x": [1, 2], "y": [[1, 2], [1, 2]]}


def test_every_shipped_yaml_file_loads_as_pyyaml_loads_it(loader):
    files = subprocess.run(["git", "ls-files", "*.yaml", "*.yml"], capture_output=True,
                           text=True, cwd=ROOT).stdout.split()
    assert files
    for name in files:
        text = (ROOT / name).read_text()
        expected = yaml.safe_load(text)
        if isinstance(expected, dict):
            assert read_mapping(ROOT / name, "config") == expected, name


def test_the_old_alias_errors_still_name_the_file(tmp_path, loader):
    path = tmp_path / "s.yaml"
    path.write_text("checkpoint: &a [*a]\n")
    with pytest.raises(ValueError, match="s.yaml: not valid YAML .a recursive alias"):
        read_mapping(path, "scenario")
    path.write_text("a: &a [x, x, x, x, x, x, x, x, x]\n"
                    + "".join(f"{c}: &{c} [{', '.join(['*' + p] * 9)}]\n"
                              for p, c in zip("abcde", "bcdef", strict=True))
                    + "g: [*f, *f, *f, *f, *f, *f, *f, *f, *f]\n")
    with pytest.raises(ValueError, match=f"expands to more than {MAX_NODES} nodes"):
        read_mapping(path, "scenario")
