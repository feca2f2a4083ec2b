"""Instance files: round trips, the real layouts of MovingAI and SIGMA/DHC files, and bad input."""

import os
import pickle
import zipfile

import numpy as np
import pytest

from sigma.grid import Instance, room_map, sample_instance
from sigma.grid.formats import (
    FormatError,
    load_instances,
    read_movingai_map,
    read_movingai_scen,
    read_sigma_pickle,
    read_testset,
    write_movingai_map,
    write_movingai_scen,
    write_sigma_pickle,
    write_testset,
)


def same(a: Instance, b: Instance) -> bool:
    return (np.array_equal(a.map, b.map) and np.array_equal(a.starts, b.starts)
            and np.array_equal(a.goals, b.goals))


@pytest.fixture
def inst():
    return sample_instance(room_map(20, seed=4), 12, seed=4)


# ----------------------------------------------------------------------------- MovingAI

MAP_TEXT = "type octile\nheight 3\nwidth 4\nmap\n.@..\n..T.\nG..S\n"


def test_reads_a_movingai_map_with_its_terrain_letters(tmp_path):
    (tmp_path / "m.map").write_text(MAP_TEXT)
    grid = read_movingai_map(tmp_path / "m.map")
    assert grid.tolist() == [[0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 0]]


def test_reads_a_movingai_scen_and_finds_its_map_one_folder_up(tmp_path):
    (tmp_path / "maps").mkdir()
    (tmp_path / "scen").mkdir()
    (tmp_path / "maps" / "m.map").write_text(MAP_TEXT)
    # Benchmark files name the map by its folder-relative path; x is the column, y the row.
    (tmp_path / "scen" / "m.scen").write_text(
        "version 1\n"
        "0\tmaps/m.map\t4\t3\t0\t0\t3\t2\t5.00000000\n"
        "0\tmaps/m.map\t4\t3\t3\t0\t0\t1\t4.00000000\n"
        "0\tmaps/m.map\t4\t3\t2\t2\t0\t2\t2.00000000\n"
    )
    inst = read_movingai_scen(tmp_path / "scen" / "m.scen")
    assert inst.starts.tolist() == [[0, 0], [0, 3], [2, 2]]
    assert inst.goals.tolist() == [[2, 3], [1, 0], [2, 0]]
    two = load_instances(tmp_path / "scen" / "m.scen", n_agents=2)
    assert two[0].n_agents == 2


def test_movingai_round_trip(tmp_path, inst):
    write_movingai_map(tmp_path / "room.map", inst.map)
    write_movingai_scen(tmp_path / "room.scen", inst, "room.map")
    back = load_instances(tmp_path / "room.scen")[0]
    assert same(back, inst)
    lengths = [float(line.split("\t")[8]) for line in
               (tmp_path / "room.scen").read_text().splitlines()[1:]]
    assert lengths == inst.path_lengths.tolist()


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("type octile\nheight 3\nwidth 4\nmap\n.@..\n..X.\nG..S\n", r"m.map:6: row 1, col 2: unknown terrain 'X'"),
        ("type octile\nheight 4\nwidth 4\nmap\n.@..\n....\nG..S\n", "height 4 but the map has 3 rows"),
        ("type octile\nheight 3\nwidth 4\nmap\n.@..\n...\nG..S\n", "m.map:6: row 1 has 3 cells"),
        ("type octile\nheight x\nwidth 4\nmap\n", "must be integers"),
        ("type octile\nwidth 4\nmap\n", "lacks 'height'"),
        ("type octile\nheight 1\nwidth 1\n", "no 'map' line"),
        ("colour red\nmap\n", r"m.map:1: unknown header line"),
    ],
)
def test_bad_movingai_maps_name_file_line_and_cell(tmp_path, text, message):
    (tmp_path / "m.map").write_text(text)
    with pytest.raises(FormatError, match=message):
        read_movingai_map(tmp_path / "m.map")


@pytest.mark.parametrize(
    ("body", "message"),
    [
        ("0\tm.map\t4\t3\t0\t0\n", r"m.scen:2: expected 9 fields"),
        ("0\tm.map\t4\t3\tA\t0\t3\t2\t5\n", r"m.scen:2: .* must be integers"),
        ("0\tm.map\t5\t3\t0\t0\t3\t2\t5\n", r"m.scen:2: says the map is 5 x 3"),
        ("0\tother.map\t4\t3\t0\t0\t3\t2\t5\n", "map 'other.map' not found"),
        ("0\tm.map\t4\t3\t1\t0\t3\t2\t5\n", r"agent 0: start \(0, 1\) is an obstacle"),
        ("", "no scenario lines"),
    ],
)
def test_bad_movingai_scens_are_reported(tmp_path, body, message):
    (tmp_path / "m.map").write_text(MAP_TEXT)
    (tmp_path / "m.scen").write_text("version 1\n" + body)
    with pytest.raises(ValueError, match=message):
        read_movingai_scen(tmp_path / "m.scen")


def test_scen_without_version_line_and_binary_files_are_rejected(tmp_path):
    (tmp_path / "a.scen").write_text("0\tm.map\t4\t3\t0\t0\t3\t2\t5\n")
    with pytest.raises(FormatError, match="expected 'version 1'"):
        read_movingai_scen(tmp_path / "a.scen")
    (tmp_path / "b.scen").write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(FormatError, match="not a text file"):
        read_movingai_scen(tmp_path / "b.scen")


# ----------------------------------------------------------------------------- SIGMA / DHC


@pytest.mark.parametrize("protocol", [2, 4, 5])
def test_reads_sigma_test_set_pickles_as_their_code_writes_them(tmp_path, protocol):
    # SIGMA's room maps are float64 (np.zeros), DHC's random maps int; positions int.
    a = sample_instance(room_map(20, seed=1), 8, seed=1)
    b = sample_instance(room_map(20, seed=2), 8, seed=2)
    items = [(a.map.astype(np.float64), a.starts.copy(), a.goals.copy()),
             (b.map.astype(int), b.starts.astype(np.int32), b.goals.astype(np.int32))]
    path = tmp_path / "40length_8agents_0.3density.pth"
    path.write_bytes(pickle.dumps(items, protocol=protocol))
    got = load_instances(path)
    assert len(got) == 2 and same(got[0], a) and same(got[1], b)


def test_sigma_pickle_round_trip(tmp_path, inst):
    write_sigma_pickle(tmp_path / "t.pth", [inst, inst])
    got = read_sigma_pickle(tmp_path / "t.pth")
    assert len(got) == 2 and same(got[1], inst)


class _Exploit:
    def __reduce__(self):
        return (os.system, ("touch pwned",))


def test_a_pickle_that_would_run_code_is_refused_and_nothing_runs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "evil.pth"
    path.write_bytes(pickle.dumps([(np.zeros((2, 2)), _Exploit(), np.zeros((1, 2)))]))
    with pytest.raises(FormatError, match="refusing to load (posix|nt).system"):
        read_sigma_pickle(path)
    assert not (tmp_path / "pwned").exists()


@pytest.mark.parametrize(
    ("payload", "message"),
    [
        ({"map": 1}, "expected a list of"),
        ([(np.zeros((2, 2)), np.zeros((1, 2)))], r"evil.pth\[0\]: expected a \(map, starts, goals\) triple"),
        ([(np.zeros((2, 2)), [[0, 0]], np.zeros((1, 2)))], r"\[0\]: starts must be a numeric numpy array"),
        ([(np.zeros((2, 2)), np.zeros((1, 2)), np.array([[5, 5]]))], r"\[0\]: agent 0: goal \(5, 5\) is outside"),
        ([(np.array([[0, 0]], dtype=object), np.zeros((1, 2)), np.zeros((1, 2)))], "numeric numpy array"),
    ],
)
def test_malformed_sigma_pickles_are_reported_by_index(tmp_path, payload, message):
    path = tmp_path / "evil.pth"
    path.write_bytes(pickle.dumps(payload))
    with pytest.raises(FormatError, match=message):
        read_sigma_pickle(path)


def test_truncated_pickles_and_torch_archives_are_reported(tmp_path, inst):
    write_sigma_pickle(tmp_path / "t.pth", [inst])
    data = (tmp_path / "t.pth").read_bytes()
    (tmp_path / "cut.pth").write_bytes(data[: len(data) // 2])
    with pytest.raises(FormatError, match="cut.pth: .*truncated"):
        read_sigma_pickle(tmp_path / "cut.pth")
    with zipfile.ZipFile(tmp_path / "model.pth", "w") as z:
        z.writestr("archive/data.pkl", b"x")
    with pytest.raises(FormatError, match="zip archive"):
        read_sigma_pickle(tmp_path / "model.pth")


# ----------------------------------------------------------------------------- project .npz


def test_testset_round_trip_keeps_every_instance_and_the_header(tmp_path):
    instances = [sample_instance(room_map(40, seed=s), 32, seed=s) for s in range(5)]
    write_testset(tmp_path / "t.npz", instances, {"seed": 3})
    got, header = read_testset(tmp_path / "t.npz")
    assert header["seed"] == 3 and header["count"] == 5 and header["n_agents"] == 32
    assert all(same(a, b) for a, b in zip(got, instances, strict=True))


def test_testset_holds_one_setting(tmp_path):
    a = sample_instance(room_map(20, seed=0), 4, seed=0)
    b = sample_instance(room_map(20, seed=0), 5, seed=0)
    with pytest.raises(ValueError, match="instance 1"):
        write_testset(tmp_path / "t.npz", [a, b])


def test_corrupt_testsets_are_reported(tmp_path, inst):
    write_testset(tmp_path / "t.npz", [inst])
    data = (tmp_path / "t.npz").read_bytes()
    (tmp_path / "cut.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(FormatError, match="cut.npz: unreadable"):
        read_testset(tmp_path / "cut.npz")
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(FormatError, match="lacks"):
        read_testset(tmp_path / "other.npz")
    np.savez(tmp_path / "objects.npz", header=np.array(["{}"], dtype=object), maps=np.zeros(1),
             starts=np.zeros(1), goals=np.zeros(1))
    with pytest.raises(FormatError, match="objects.npz"):
        read_testset(tmp_path / "objects.npz")
    with np.load(tmp_path / "t.npz") as z:
        arrays = dict(z)
    arrays["starts"] = arrays["starts"][:, :-1]
    np.savez(tmp_path / "short.npz", **arrays)
    with pytest.raises(FormatError, match="starts has shape"):
        read_testset(tmp_path / "short.npz")


def test_load_instances_dispatches_and_names_unknown_formats(tmp_path):
    (tmp_path / "x.yaml").write_text("a: 1")
    with pytest.raises(FormatError, match="unknown instance format '.yaml'"):
        load_instances(tmp_path / "x.yaml")
    (tmp_path / "m.map").write_text(MAP_TEXT)
    with pytest.raises(FormatError, match="holds no agents"):
        load_instances(tmp_path / "m.map")
    with pytest.raises(FormatError, match="no such file"):
        load_instances(tmp_path / "missing.npz")
