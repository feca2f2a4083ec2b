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
        ("type octile\nheight 3\nwidth 4\nmap\n.@..\n..X.\nG..S\n", r"m.map:6: row 1, col 2: unknown terrain character U\+0058"),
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


# -- hostile files: bounded, one-line errors, no contents quoted ------------------------------


def _npz_with(path, header: dict, **arrays):
    import json

    np.savez_compressed(path, header=np.array(json.dumps(header)), **arrays)


def test_an_npz_asking_for_gigabytes_is_refused_before_anything_is_decompressed(tmp_path):
    import json
    import time

    from sigma.grid.formats import TESTSET_FORMAT, read_testset

    # 10^4 maps of 1024 x 1024 claimed, and a maps member whose .npy header says the same:
    # compressed zeros are small on disk and 1.3 GB in memory.
    big = {"format": TESTSET_FORMAT, "shape": [1024, 1024], "n_agents": 8, "count": 10_000}
    _npz_with(tmp_path / "big.npz", big, maps=np.zeros((1, 1), np.uint8),
              starts=np.zeros((1, 1, 2), np.uint8), goals=np.zeros((1, 1, 2), np.uint8))
    t0 = time.perf_counter()
    with pytest.raises(FormatError, match="big.npz: header asks for 10000 maps of 1024 x 1024"):
        read_testset(tmp_path / "big.npz")
    # A header within the limits, but a member that claims 10^13 elements.
    ok = {"format": TESTSET_FORMAT, "shape": [4, 4], "n_agents": 1, "count": 1}
    _npz_with(tmp_path / "liar.npz", ok, maps=np.zeros((1, 2), np.uint8),
              starts=np.zeros((1, 1, 2), np.uint8), goals=np.zeros((1, 1, 2), np.uint8))
    import zipfile

    with zipfile.ZipFile(tmp_path / "liar.npz") as z:
        members = {n: z.read(n) for n in z.namelist()}
    header = members["maps.npy"]
    members["maps.npy"] = header.replace(b"(1, 2)", b"(100000, 100000000)")
    with zipfile.ZipFile(tmp_path / "liar.npz", "w", zipfile.ZIP_DEFLATED) as z:
        for n, data in members.items():
            z.writestr(n, data)
    with pytest.raises(FormatError, match=r"liar.npz: maps has shape \(100000, 100000000\), "
                                          r"the header implies \(1, 2\)"):
        read_testset(tmp_path / "liar.npz")
    for bad_shape in ([1e400, 4], ["x", 4], [10**30, 4]):
        (tmp_path / "h.npz").unlink(missing_ok=True)
        _npz_with(tmp_path / "h.npz", {**ok, "shape": bad_shape}, maps=np.zeros((1, 2), np.uint8),
                  starts=np.zeros((1, 1, 2), np.uint8), goals=np.zeros((1, 1, 2), np.uint8))
        with pytest.raises(FormatError, match="h.npz"):
            read_testset(tmp_path / "h.npz")
    assert time.perf_counter() - t0 < 10
    assert json.dumps(ok)  # the helper's header is plain JSON


def test_a_pickle_of_shared_references_cannot_expand_past_the_limits(tmp_path):
    import pickle

    grid = np.zeros((160, 160), np.int64)
    starts, goals = np.array([[0, 0]]), np.array([[1, 1]])
    item = (grid, starts, goals)
    with open(tmp_path / "many.pkl", "wb") as f:
        pickle.dump([item] * 20_000, f)  # a few hundred KB: every entry the same arrays
    assert (tmp_path / "many.pkl").stat().st_size < 500_000
    with pytest.raises(FormatError, match="20000 instances, more than 10000"):
        load_instances(tmp_path / "many.pkl")
    with open(tmp_path / "cells.pkl", "wb") as f:
        pickle.dump([(np.zeros((1024, 1024), np.int64)[:1024, :1024], starts, goals)] * 300, f)
    with pytest.raises(FormatError, match="more than 268435456 map cells in all"):
        load_instances(tmp_path / "cells.pkl")
    from sigma.grid.formats import FormatLimits

    few = load_instances(tmp_path / "many.pkl",
                         limits=FormatLimits(max_instances=20_000, max_total_cells=2**30))
    assert len(few) == 20_000  # overridable where a user means it


def test_a_scen_cannot_read_files_outside_its_folders_nor_quote_them(tmp_path):
    secret = tmp_path / "secret.txt"
    secret.write_text("xyzzy:x:0:0:the secret first line\n")
    (tmp_path / "a" / "b").mkdir(parents=True)
    for name in ("../../secret.txt", str(secret), "../secret.txt"):
        scen = tmp_path / "a" / "b" / "x.scen"
        scen.write_text(f"version 1\n0\t{name}\t4\t3\t0\t0\t1\t1\t1\n")
        with pytest.raises(FormatError, match="relative to the .scen's folder") as err:
            load_instances(scen)
        assert "the secret" not in str(err.value)
    # A map that is not a map: refused without its contents.
    (tmp_path / "a" / "b" / "m.map").write_text("xyzzy:x:0:0:the secret first line\nmap\n")
    scen.write_text("version 1\n0\tm.map\t4\t3\t0\t0\t1\t1\t1\n")
    with pytest.raises(FormatError) as err:
        load_instances(scen)
    assert "the secret" not in str(err.value) and "xyzzy" not in str(err.value)


def test_scen_coordinates_and_map_sides_are_bounded(tmp_path):
    (tmp_path / "m.map").write_text("type octile\nheight 3\nwidth 4\nmap\n....\n....\n....\n")
    (tmp_path / "x.scen").write_text(f"version 1\n0\tm.map\t4\t3\t{10**30}\t0\t1\t1\t1\n")
    with pytest.raises(FormatError, match=r"x.scen:2: width, height and coordinates must be "
                                          r"0..1024"):
        load_instances(tmp_path / "x.scen")
    (tmp_path / "huge.map").write_text("type octile\nheight 100000\nwidth 100000\nmap\n")
    from sigma.grid.formats import read_movingai_map

    with pytest.raises(FormatError, match=r"huge.map: height and width must be 1..1024"):
        read_movingai_map(tmp_path / "huge.map")
