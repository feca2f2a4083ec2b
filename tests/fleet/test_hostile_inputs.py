"""Hostile and faulty surroundings (issue 40): run logs crafted to exhaust or crash the review
(decompression bombs, deep JSON, content that does not fit the plan), outputs that are symbolic
links, writes that fail (the file size limit, a full disk), a log folder removed mid-run, an
unsupported MUJOCO_GL. Every log here is built by hand, a few KB."""

import base64
import json
import os
import struct
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import zstandard

from sigma.fleet.runlog.mcapfile import McapFile
from sigma.fleet.runlog.reader import MAX_CHUNK_BYTES, read_log
from sigma.paths import check_output_file, write_output

ROOT = Path(__file__).resolve().parents[2]
MAGIC = b"\x89MCAP0\r\n"


# -- MCAP by hand -------------------------------------------------------------------------


def record(opcode: int, content: bytes) -> bytes:
    return struct.pack("<BQ", opcode, len(content)) + content


def string(text: str) -> bytes:
    return struct.pack("<I", len(text.encode())) + text.encode()


def header() -> bytes:
    return record(0x01, string("sigma-fleet") + string("test"))


def channel(cid: int, topic: str, encoding: str = "json") -> bytes:
    return record(0x04, struct.pack("<HH", cid, 0) + string(topic) + string(encoding)
                  + struct.pack("<I", 0))


def message(cid: int, data: bytes) -> bytes:
    return record(0x05, struct.pack("<HIQQ", cid, 0, 0, 0) + data)


def chunk(compressed: bytes, size: int) -> bytes:
    return record(0x06, struct.pack("<QQQI", 0, 0, size, 0) + string("zstd")
                  + struct.pack("<Q", len(compressed)) + compressed)


def zstd_chunk(records: bytes) -> bytes:
    return chunk(zstandard.ZstdCompressor(level=19).compress(records), len(records))


# -- JSON logs (the format before December 2026) through the mcap writer ------------------


PLAN = {"cell_size": 0.3, "height": 3, "width": 3, "paths": [[[0, 0], [0, 1], [0, 2]]],
        "planner": "lacam", "grid_success": True, "makespan_steps": 2}


def tf(t: float, xs: list[float]) -> dict:
    sec, nsec = int(t), round((t - int(t)) * 1e9)
    return {"transforms": [{"timestamp": {"sec": sec, "nsec": nsec},
                            "translation": {"x": x, "y": 0.6, "z": 0.0},
                            "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}
                           for x in xs]}


def event(t: float, kind: str, robot: int, visit: int = 0, row: int = 0, col: int = 0) -> dict:
    return {"t": t, "kind": kind, "robot": robot, "visit": visit, "row": row, "col": col,
            "other": -1, "detail": ""}


def json_log(path: Path, plan: dict | str | None = None, frames=None, events=None,
             metadata: dict | None = None, finish: bool = True, grid: bool = False) -> Path:
    """A JSON run log: the plan, pose frames (t, xs), events, metadata records, a summary, the
    3 x 3 map where `grid` (chunks of 1 KB: a cut file keeps its first ones)."""
    from mcap.writer import Writer

    frames = [(0.1 * k, [0.3 * k]) for k in range(3)] if frames is None else frames
    events = [event(0.0, "allowed", 0, 1, 0, 1), event(0.1, "released", 0, 0),
              event(0.1, "allowed", 0, 2, 0, 2), event(0.2, "released", 0, 1),
              event(0.2, "arrived", 0, 2, 0, 2)] if events is None else events
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=1024)
        w.start(profile="sigma-fleet")
        ch = {}
        for topic, name in (("/plan", "sigma.Plan"), ("/tf", "foxglove.FrameTransforms"),
                            ("/executor/events", "sigma.ExecutorEvents")):
            ch[topic] = w.register_channel(topic, "json",
                                           w.register_schema(name, "jsonschema", b"{}"))
        if grid:
            cid = w.register_channel("/map", "json", w.register_schema("foxglove.Grid",
                                                                      "jsonschema", b"{}"))
            w.add_message(cid, log_time=0, publish_time=0, data=json.dumps(
                {"column_count": 3, "data": base64.b64encode(bytes(9)).decode()}).encode())
        text = plan if isinstance(plan, str) else json.dumps(PLAN if plan is None else plan)
        w.add_message(ch["/plan"], log_time=0, publish_time=0, data=text.encode())
        for t, xs in frames:
            w.add_message(ch["/tf"], log_time=int(t * 1e9), publish_time=0,
                          data=json.dumps(tf(t, xs)).encode())
        w.add_message(ch["/executor/events"], log_time=0, publish_time=0,
                      data=json.dumps({"t": 0.0, "events": events}).encode())
        for name, values in (metadata or {}).items():
            w.add_metadata(name, values)
        if finish:
            w.add_metadata("summary", {})
        w.finish()
    return path


def review(*args, env=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "sigma.fleet.review", *map(str, args)],
                          capture_output=True, text=True, timeout=120, cwd=ROOT, env=env)


def no_traceback(proc: subprocess.CompletedProcess) -> None:
    assert "Traceback" not in proc.stderr + proc.stdout, proc.stderr[-3000:]


MEASURE = textwrap.dedent("""
    import json, resource, sys, time
    from sigma.fleet.runlog.reader import read_log

    def peak_mb():
        # VmHWM: this process's peak RSS. ru_maxrss counts the forked parent's too (Linux
        # keeps it across exec), so it is the fallback only.
        try:
            with open("/proc/self/status") as f:
                return next(int(l.split()[1]) for l in f if l.startswith("VmHWM")) / 1024
        except (OSError, StopIteration):
            return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

    base = peak_mb()
    t = time.perf_counter()
    log = read_log(sys.argv[1])
    wall = time.perf_counter() - t
    print(json.dumps({"wall_s": wall, "base_mb": base, "peak_mb": peak_mb(),
                      "complete": log.complete, "problem": log.problem}))
""")


def measured_read(path: Path) -> dict:
    """read_log of `path` in a fresh process: its wall time and peak RSS (imports apart)."""
    proc = subprocess.run([sys.executable, "-c", MEASURE, str(path)], capture_output=True,
                          text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    print(f"{path.name}: {path.stat().st_size} bytes, read in {out['wall_s']:.3f} s, peak RSS "
          f"{out['peak_mb']:.0f} MB ({out['peak_mb'] - out['base_mb']:.0f} MB over the imports)")
    return out


# -- finding 3: logs that exhaust or crash the review ----------------------------------------


def test_a_67_kb_log_of_zstd_chunks_of_zeros_is_refused_in_a_second(tmp_path):
    """The tester's bomb: many small zstd chunks, each a compressed run of zeros as large as
    a chunk may claim (64 MiB: 2 KB compressed): 66 KB on disk, 2 GB decompressed."""
    zeros = zstandard.ZstdCompressor(level=19).compress(bytes(MAX_CHUNK_BYTES))
    count = 67_000 // (len(zeros) + 50)
    path = tmp_path / "bomb.mcap"
    path.write_bytes(MAGIC + header() + chunk(zeros, MAX_CHUNK_BYTES) * count)
    assert 60_000 < path.stat().st_size <= 67_000 and count * MAX_CHUNK_BYTES > 2 * 10**9
    out = measured_read(path)
    assert not out["complete"] and "opcode 0x00" in out["problem"]
    # reading stops at the first record of zeros: nothing of a chunk is held whole
    assert out["wall_s"] < 1.0 and out["peak_mb"] - out["base_mb"] < 40 and out["peak_mb"] < 200
    proc = review(path)
    no_traceback(proc)
    assert proc.returncode == 2 and f"{path}: no usable plan" in proc.stderr


def test_a_67_kb_log_of_valid_records_stops_at_the_log_expansion_limit(tmp_path):
    """The same bomb made of valid records (one 64 MiB message of a channel the review does not
    decode per chunk): the whole log's budget stops it, not the per-chunk cap, and the skipped
    messages are read a MB at a time."""
    body = bytes(MAX_CHUNK_BYTES - 9 - 22)
    one = record(0x05, struct.pack("<HIQQ", 1, 0, 0, 0) + body)
    compressed = zstandard.ZstdCompressor(level=19).compress(one)
    path = tmp_path / "bomb.mcap"
    path.write_bytes(MAGIC + header() + zstd_chunk(channel(1, "/scene"))
                     + chunk(compressed, len(one)) * (66_000 // (len(compressed) + 50)))
    out = measured_read(path)
    assert not out["complete"] and "decompresses to more than" in out["problem"]
    assert out["wall_s"] < 1.0 and out["peak_mb"] - out["base_mb"] < 40 and out["peak_mb"] < 200


def test_a_log_of_millions_of_tiny_messages_stops_at_the_record_limit(tmp_path):
    tiny = message(1, b"") * 1_000_000
    path = tmp_path / "tiny.mcap"
    path.write_bytes(MAGIC + header() + zstd_chunk(channel(1, "/scene")) + zstd_chunk(tiny) * 10)
    assert path.stat().st_size < 40_000
    out = measured_read(path)
    assert not out["complete"] and "records in a file of" in out["problem"]
    assert out["wall_s"] < 2.0


def test_a_log_past_the_byte_limit_is_reviewed_up_to_it_and_exits_non_zero(tmp_path):
    frames = [(0.1 * k, [0.3 * min(k, 2)]) for k in range(4000)]
    path = json_log(tmp_path / "long.mcap", frames=frames)
    assert read_log(path).complete
    log = read_log(path, max_bytes=200_000)
    assert not log.complete and "decompresses to more than" in log.problem
    proc = review(path, "--max-log-mb", "0.2")
    no_traceback(proc)
    assert proc.returncode == 3 and "incomplete" in proc.stderr and str(path) in proc.stderr
    assert review(path, "--max-log-mb", "-1").returncode == 2


def test_deeply_nested_json_is_refused_before_it_is_decoded(tmp_path):
    deep = '{"paths": ' + "[" * 100_000 + "]" * 100_000 + "}"
    path = json_log(tmp_path / "deep.mcap", plan=deep)
    log = read_log(path)
    assert not log.complete and "/plan: a message nests 100001 deep" in log.problem
    proc = review(path)
    no_traceback(proc)
    assert proc.returncode == 2 and f"{path}: no usable plan" in proc.stderr \
        and "nests 100001 deep" in proc.stderr
    # brackets inside strings do not count, a nested value in a metadata record is skipped
    ok = json_log(tmp_path / "strings.mcap", plan={**PLAN, "planner": "]" * 50 + "[" * 50},
                  metadata={"spacing": {"margin": "[" * 5000 + "]" * 5000}})
    log = read_log(ok)
    assert log.complete and log.plan["planner"].startswith("]]]")
    assert "spacing" not in log.metadata and "nests more than 32 deep" in log.warnings[0]


def test_an_event_for_a_robot_the_plan_does_not_have_is_skipped_with_a_warning(tmp_path):
    events = [event(0.2, "arrived", 0, 2, 0, 2), event(0.5, "arrived", 7, 2, 0, 2),
              event(0.6, "released", -3, 1)]
    path = json_log(tmp_path / "robot7.mcap", events=events)
    log = read_log(path)
    assert [e["robot"] for e in log.events] == [0]
    assert "2 executor events name a robot the plan does not have (the first: arrived of " \
        "robot 7 of 1" in log.warnings[0]
    proc = review(path)
    no_traceback(proc)
    assert proc.returncode == 3 and "robot 7 of 1" in proc.stdout and "damaged" in proc.stderr


def test_events_with_missing_fields_or_wrong_types_are_skipped(tmp_path):
    events = [event(0.2, "arrived", 0, 2, 0, 2), {"kind": "arrived"},
              {**event(0.3, "allowed", 0), "robot": "zero"}, "not an event"]
    log = read_log(json_log(tmp_path / "types.mcap", events=events))
    assert len(log.events) == 1 and "3 executor events lack fields" in log.warnings[0]


@pytest.mark.parametrize("plan, problem", [
    ({"paths": [[[0, 0]]]}, "missing keys ['planner', 'grid_success', 'makespan_steps', "
                            "'cell_size']"),
    ({**PLAN, "paths": [[[0, 0], [0, 1]], [[1, 1]]]}, "ragged paths"),
    ({**PLAN, "paths": []}, "the plan has no robot"),
    ({**PLAN, "paths": [[["a", "b"]]]}, "integer cells"),
    ({**PLAN, "cell_size": "wide"}, "cell_size = 'wide' is not a positive number"),
    ({**PLAN, "makespan_steps": None}, "makespan_steps = None is not an integer"),
    ([1, 2], "a list, not an object"),
])
def test_a_plan_the_review_cannot_use_is_refused_naming_what_is_wrong(tmp_path, plan, problem):
    path = json_log(tmp_path / "plan.mcap", plan=plan)
    log = read_log(path)
    assert log.plan is None and problem in log.problem
    proc = review(path)
    no_traceback(proc)
    assert proc.returncode == 2 and f"{path}: no usable plan" in proc.stderr \
        and problem in proc.stderr


def test_a_robot_count_changing_mid_log_skips_those_frames_with_a_warning(tmp_path):
    frames = [(0.0, [0.0]), (0.1, [0.3]), (0.2, [0.6, 0.0, 0.3]), (0.3, [0.6]), (0.4, [])]
    path = json_log(tmp_path / "count.mcap", frames=frames)
    log = read_log(path)
    assert [t for t, _ in log.states] == pytest.approx([0.0, 0.1, 0.3])
    assert "the robot count changes mid-log: 2 of 5 pose frames hold 0, 3 robots, not the " \
        "plan's 1 (the first at t = 0.20 s)" in log.warnings[0]
    proc = review(path, "--json", tmp_path / "r.json")
    no_traceback(proc)
    assert proc.returncode == 3 and "robot count changes mid-log" in proc.stdout
    assert json.loads((tmp_path / "r.json").read_text())["log_warnings"] == log.warnings


def test_poses_that_are_not_finite_positions_are_skipped_with_a_warning(tmp_path):
    """inf, NaN and 1e308 m: the plot and the video would turn them into pixels (an
    OverflowError); the frames are skipped and said."""
    frames = [(0.0, [0.0]), (0.1, [float("inf")]), (0.2, [float("nan")]), (0.3, [1e308]),
              (0.4, [0.6])]
    path = json_log(tmp_path / "inf.mcap", frames=frames, grid=True)
    log = read_log(path)
    assert [t for t, _ in log.states] == pytest.approx([0.0, 0.4])
    assert "3 of 5 pose frames hold a position or time that is not a finite number within " \
        "1e+06 m (the first at t = 0.10 s)" in log.warnings[0]
    proc = review(path, "--plot", tmp_path / "p.png")
    no_traceback(proc)
    assert proc.returncode == 3 and (tmp_path / "p.png").stat().st_size > 0


def test_the_review_exits_non_zero_on_a_log_it_calls_incomplete(tmp_path):
    whole = json_log(tmp_path / "whole.mcap",
                     frames=[(0.1 * k, [0.3 * min(k, 2)]) for k in range(50)])
    proc = review(whole)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "warning" not in proc.stdout and not proc.stderr
    unfinished = json_log(tmp_path / "unfinished.mcap", finish=False)  # no summary record
    from mcap.reader import make_reader

    with open(whole, "rb") as f:  # the cut inside the last chunk: the plan is in the first
        last = make_reader(f).get_summary().chunk_indexes[-1]
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(whole.read_bytes()[:last.chunk_start_offset + last.chunk_length // 2])
    for path, why in ((unfinished, "no summary record"), (cut, "incomplete")):
        proc = review(path)
        no_traceback(proc)
        assert proc.returncode == 3, proc.stdout + proc.stderr
        assert why in proc.stderr and f"error: {path}: the log is incomplete" in proc.stderr


def test_mixed_protobuf_and_json_log_lines_do_not_crash_the_reader(tmp_path):
    """A JSON /log line in a log with protobuf messages (stamps made relative to the run's
    start): the JSON line has its time as `t` as a protobuf one has."""
    from mcap.writer import Writer

    path = tmp_path / "mixed.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="sigma-fleet")
        w.add_metadata("run", {"start_time_ns": "1000000000"})
        log_ch = w.register_channel("/log", "json", w.register_schema("foxglove.Log",
                                                                      "jsonschema", b"{}"))
        w.add_message(log_ch, log_time=0, publish_time=0,
                      data=b'{"timestamp": {"sec": 3, "nsec": 0}, "message": "hi"}')
        scene = w.register_channel("/scene", "protobuf", w.register_schema(
            "foxglove.SceneUpdate", "protobuf", b""))
        w.add_message(scene, log_time=0, publish_time=0, data=b"")
        w.add_metadata("summary", {})
        w.finish()
    log = read_log(path)
    assert log.complete and log.logs[0]["t"] == pytest.approx(2.0)


# -- finding 6: outputs through symbolic links --------------------------------------------


def test_an_output_that_is_a_symbolic_link_is_refused_and_its_target_kept(tmp_path):
    target = tmp_path / "precious.txt"
    target.write_text("keep me")
    link = tmp_path / "out.json"
    link.symlink_to(target)
    with pytest.raises(ValueError, match="--json .*out.json: is a symbolic link"):
        check_output_file(link, "--json")
    with pytest.raises(ValueError, match="--json .*out.json: cannot write it .*symbolic link"):
        write_output(link, "{}", "--json")  # O_NOFOLLOW: a link made after the check too
    with pytest.raises(ValueError, match="run.mcap: cannot write the run log .*symbolic link"):
        (tmp_path / "run.mcap").symlink_to(target)
        McapFile(tmp_path / "run.mcap", {}, 1_800_000_000_000_000_000)
    proc = review(json_log(tmp_path / "ok.mcap"), "--json", link)
    assert proc.returncode == 2 and "--json" in proc.stderr and "symbolic link" in proc.stderr
    assert target.read_text() == "keep me"


def fleet_sim(*args, env=None, preexec_fn=None, timeout=240) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "sigma.fleet_sim", "--quiet", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout, cwd=ROOT,
                          env={**os.environ, "MUJOCO_GL": "egl", **(env or {})},
                          preexec_fn=preexec_fn)


def test_fleet_sim_refuses_a_symbolic_link_at_its_log_or_summary_before_the_run(tmp_path):
    target = tmp_path / "precious.txt"
    target.write_text("keep me")
    out = tmp_path / "out"
    out.mkdir()
    (out / "run.mcap").symlink_to(target)
    proc = fleet_sim("--out", out, "--robots", "2", "--map-size", "8", timeout=120)
    assert proc.returncode == 2 and "--out" in proc.stderr and "symbolic link" in proc.stderr
    (tmp_path / "s.json").symlink_to(target)
    proc = fleet_sim("--out", tmp_path / "o2", "--summary-json", tmp_path / "s.json",
                     timeout=120)
    assert proc.returncode == 2 and "--summary-json" in proc.stderr
    assert "symbolic link" in proc.stderr and not (tmp_path / "o2").exists()
    assert target.read_text() == "keep me"


# -- finding 7: writes that fail, a folder removed mid-run, MUJOCO_GL ---------------------


FAKE_RUN = textwrap.dedent("""
    import contextlib, io, resource, shutil, sys
    from pathlib import Path
    import sigma.fleet_sim as fleet_sim
    from sigma.fleet.runlog.recorder import Recorder
    from tests.fleet.fake_backend import FakeFactory

    out, mode = Path(sys.argv[1]), sys.argv[2]
    fleet_sim.make_backend = lambda name, config: FakeFactory(None)
    if mode == "fsize":  # the file size limit: the log passes it, the summary does not
        # a run first without the limit: numba writes its cache of the loop's kernels (files
        # larger than the limit) in a fresh checkout, which is not what this test is about
        warm = out.parent / "warm"
        m = out.parent / "open.map"
        m.write_text("type octile\\nheight 5\\nwidth 6\\nmap\\n" + "......\\n" * 5)
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            fleet_sim.main(["--quiet", "--out", str(warm), "--map", str(m), "--robots", "3",
                            "--planner", "lacam"])
        resource.setrlimit(resource.RLIMIT_FSIZE, (16384, 16384))
    if mode == "removed":  # the log's folder removed before the log is closed
        close = Recorder.close

        def removing(self, summary=None):
            shutil.rmtree(out)
            close(self, summary)

        Recorder.close = removing
    m = out.parent / "open.map"
    m.write_text("type octile\\nheight 5\\nwidth 6\\nmap\\n" + "......\\n" * 5)
    sys.exit(fleet_sim.main(["--quiet", "--out", str(out), "--map", str(m), "--robots", "3",
                             "--planner", "lacam", "--summary-json",
                             str(out.parent / "summary.json")]))
""")


def fake_run(out: Path, mode: str) -> subprocess.CompletedProcess:
    """`sigma.fleet_sim` on the kinematic fake backend (a run of a second), in a process of
    its own: `mode` 'fsize' sets a 16 KB file size limit, 'removed' removes the output folder
    before the log is closed."""
    return subprocess.run([sys.executable, "-c", FAKE_RUN, str(out), mode], capture_output=True,
                          text=True, timeout=180, cwd=ROOT, env={**os.environ, "MUJOCO_GL": "egl"})


def test_past_the_file_size_limit_the_log_fails_in_one_line_and_the_summary_still_comes(
        tmp_path):
    proc = fake_run(tmp_path / "out", "fsize")
    no_traceback(proc)
    assert proc.returncode == 2, proc.stderr[-2000:]
    log = tmp_path / "out" / "run.mcap"
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error: ")]
    assert errors[0] == (f"error: {log}: the run log cannot be written (file too large: the "
                         f"file size limit (ulimit -f) is reached); the run goes on without it")
    assert "success            True" in proc.stdout  # the printed summary
    assert f"log                not written ({log}: file too large" in proc.stdout
    # the summary JSON (its own write checked: it is under the limit) names no log
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["log"] is None and "file size limit" in summary["log_error"]
    assert errors[-1].startswith("error: the run log could not be written: ")


def test_a_log_folder_removed_mid_run_is_said_and_the_summary_names_no_log(tmp_path):
    proc = fake_run(tmp_path / "out", "removed")
    no_traceback(proc)
    assert proc.returncode == 2 and not (tmp_path / "out").exists()
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["log"] is None and "removed during the run" in summary["log_error"]
    assert "log                not written (" in proc.stdout


def test_a_full_disk_is_a_one_line_error_naming_the_file(tmp_path, capsys):
    if not Path("/dev/full").exists():
        pytest.skip("no /dev/full here")
    with pytest.raises(ValueError, match="--json /dev/full: cannot write it .no space left"):
        write_output(Path("/dev/full"), "x" * 100_000, "--json")
    log = McapFile("/dev/full", {"scenario": {"robots": "2"}}, 1_800_000_000_000_000_000)
    for k in range(2000):
        log.write("/log", 1_800_000_000_000_000_000 + k, os.urandom(64))
    summary = {"log": "/dev/full"}
    log.finish(summary)
    assert summary == {"log": None, "log_error": "/dev/full: no space left on the device (or "
                                                 "the quota is used up)"}
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["error: /dev/full: the run log cannot be written (no space left on the "
                   "device (or the quota is used up)); the run goes on without it"]
    from sigma.fleet_sim import _report

    fake = {"success": True, "grid_success": True, "planner": "lacam", "makespan_steps": 3,
            "makespan_lower_bound": 3, "makespan_s": 1.0, "arrival_s": [1.0],
            "tracking_error_mean_m": 0.0, "tracking_error_max_m": 0.0,
            "robot_robot_contacts": 0, "robot_wall_contacts": 0, "sim_s": 1.0, "wall_s": 1.0,
            "realtime_factor": 1.0, "log": str(tmp_path / "gone.mcap"), "fidelity": "planar"}
    assert _report(fake, Path("/dev/full")) == 2
    out, err = capsys.readouterr()
    assert "success            True" in out and "gone.mcap: the file no longer exists" in out
    assert "error: --summary-json /dev/full: cannot write it (no space left" in err


@pytest.mark.parametrize("command", [["sigma.fleet_sim", "--help"],
                                     ["sigma.fleet.review", "x.mcap"]])
def test_an_unsupported_mujoco_gl_is_the_documented_one_line_error(command):
    proc = subprocess.run([sys.executable, "-m", *command], capture_output=True, text=True,
                          timeout=120, cwd=ROOT, env={**os.environ, "MUJOCO_GL": "bogus"})
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert lines[0].startswith("error: cannot render offscreen with MUJOCO_GL=bogus (MuJoCo "
                               "takes glfw, glx, egl, osmesa or disable here, not 'bogus')")
    assert "set MUJOCO_GL=egl or MUJOCO_GL=osmesa" in lines[0]

