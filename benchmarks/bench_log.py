"""What the run log's per-tick messages cost, by encoding: the poses (`foxglove.FrameTransforms`,
one transform per robot) and the robot states (`sigma.RobotStates`), encoded and written to
an MCAP file through the Foxglove SDK, compared side by side in one process:

- protobuf, vectorized (`sigma.fleet.runlog.wire.Records`: what the recorder does);
- protobuf, the SDK's typed messages (one `FrameTransform` object per robot, `encode()`);
- JSON, the same fields (`json.dumps`, on a JSON channel of the same SDK writer).

Per message: the median of several repeats of the wall time to build, encode and hand the
message to the writer (zstd in the caller's thread, as the recorder runs it; for the recorder,
its batches included). Per robot-minute: the file size of a minute of poses at 25 Hz and states
at 5 Hz (the recorder's defaults), on random-walk poses.

    python benchmarks/bench_log.py [--robots 32 128] [--repeats 7]
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import tempfile
import time
from pathlib import Path

import foxglove
import numpy as np
from foxglove import Channel
from foxglove import messages as fm
from foxglove.mcap import MCAPWriteOptions

from sigma.fleet.runlog.channels import frame_names
from sigma.fleet.runlog.recorder import Recorder


def _median_us(fn, count: int, repeats: int) -> float:
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for k in range(count):
            fn(k)
        runs.append((time.perf_counter() - t0) / count * 1e6)
    return float(np.median(runs))


def _inputs(n: int, rng: np.random.Generator):
    poses = rng.uniform(0, 10, (n, 3))
    twists = rng.normal(0, 0.3, (n, 3))
    return poses, twists, rng.normal(0, 5, (n, 4)), rng.uniform(0, 10, (n, 2))


def bench(n: int, repeats: int, out: Path) -> dict:
    rng = np.random.default_rng(0)
    poses, twists, wheels, targets = _inputs(n, rng)
    held = np.arange(n)
    flags = np.zeros(n, dtype=bool)
    err = rng.uniform(0, 0.02, n)
    count = 200
    # The recorder gathers a tick's message and encodes a batch of them every BATCH_S of
    # the run (`tick`): both are in the time per message.
    rec = Recorder.to_file(out / "records.mcap", {})
    clock = iter(range(10**9))

    def tf_records(_k: int) -> None:
        t = next(clock) * 0.04
        rec.write_transforms(t, poses)
        rec.tick(t)

    tf_vec = _median_us(tf_records, count, repeats)
    rec.close()
    rec = Recorder.to_file(out / "states.mcap", {})
    clock = iter(range(10**9))

    def st_records(_k: int) -> None:
        t = next(clock) * 0.2
        rec.write_state(t, poses, twists, wheels, targets, held, held + 1, flags, err, flags)
        rec.tick(t)

    st_vec = _median_us(st_records, count, repeats)
    rec.close()

    ctx = foxglove.Context()
    writer = foxglove.open_mcap(out / "typed.mcap", allow_overwrite=True, context=ctx,
                                writer_options=MCAPWriteOptions(compression_threads=0))
    typed = foxglove.channels.FrameTransformsChannel("/tf", context=ctx)
    names = frame_names(n)
    start = time.time_ns()

    def tf_typed(k: int) -> None:
        ns = start + k * 40_000_000
        stamp = fm.Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)
        half = poses[:, 2] / 2
        qz, qw = np.sin(half).tolist(), np.cos(half).tolist()
        x, y = poses[:, 0].tolist(), poses[:, 1].tolist()
        typed.log(fm.FrameTransforms(transforms=[fm.FrameTransform(
            timestamp=stamp, parent_frame_id="world", child_frame_id=names[i],
            translation=fm.Vector3(x=x[i], y=y[i], z=0.0),
            rotation=fm.Quaternion(x=0.0, y=0.0, z=qz[i], w=qw[i])) for i in range(n)]),
            log_time=ns)

    tf_sdk = _median_us(tf_typed, count, repeats)
    writer.close()

    ctx = foxglove.Context()
    writer = foxglove.open_mcap(out / "json.mcap", allow_overwrite=True, context=ctx,
                                writer_options=MCAPWriteOptions(compression_threads=0))
    tf_channel = Channel("/tf", message_encoding="json", context=ctx)
    st_channel = Channel("/robots/state", message_encoding="json", context=ctx)

    def tf_json(k: int) -> None:
        ns = start + k * 40_000_000
        stamp = {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}
        half = poses[:, 2] / 2
        qz, qw = np.sin(half).tolist(), np.cos(half).tolist()
        x, y = poses[:, 0].tolist(), poses[:, 1].tolist()
        tf_channel.log(json.dumps({"transforms": [
            {"timestamp": stamp, "parent_frame_id": "world", "child_frame_id": names[i],
             "translation": {"x": x[i], "y": y[i], "z": 0.0},
             "rotation": {"x": 0.0, "y": 0.0, "z": qz[i], "w": qw[i]}} for i in range(n)]},
            separators=(",", ":")).encode(), log_time=ns)

    def st_json(k: int) -> None:
        ns = start + k * 200_000_000  # 5 Hz
        cols = {"x": poses[:, 0], "y": poses[:, 1], "yaw": poses[:, 2], "vx": twists[:, 0],
                "vy": twists[:, 1], "wz": twists[:, 2], "speed": np.hypot(*twists[:, :2].T),
                "tracking_error": err, "target_x": targets[:, 0], "target_y": targets[:, 1]}
        lists = {key: v.tolist() for key, v in cols.items()}
        w = wheels.tolist()
        robots = [{**{key: v[i] for key, v in lists.items()}, "id": i, "wheels": w[i],
                   "held_from": i, "held_to": i + 1, "arrived": False, "stopped": False}
                  for i in range(n)]
        st_channel.log(json.dumps({"t": k * 0.2, "robots": robots},
                                  separators=(",", ":")).encode(), log_time=ns)

    tf_js = _median_us(tf_json, count, repeats)
    st_js = _median_us(st_json, count, repeats)
    writer.close()

    # File size of one minute at the recorder's rates (poses 25 Hz, states 10 Hz).
    sizes = {}
    for label in ("protobuf", "json"):
        path = out / f"minute-{label}.mcap"
        if label == "protobuf":
            rec = Recorder.to_file(path, {})
            for k in range(25 * 60):
                poses[:, :2] += rng.normal(0, 0.01, (n, 2))
                rec.write_transforms(k / 25, poses)
                if k % 5 == 0:
                    rec.write_state(k / 25, poses, twists, wheels, targets, held, held + 1,
                                    flags, err, flags)
                rec.tick(k / 25)
            rec.close()
        else:
            ctx = foxglove.Context()
            writer = foxglove.open_mcap(path, allow_overwrite=True, context=ctx,
                                        writer_options=MCAPWriteOptions(compression_threads=0))
            tf_channel = Channel("/tf", message_encoding="json", context=ctx)
            st_channel = Channel("/robots/state", message_encoding="json", context=ctx)
            for k in range(25 * 60):
                poses[:, :2] += rng.normal(0, 0.01, (n, 2))
                tf_json(k)
                if k % 5 == 0:
                    st_json(k // 5)
            writer.close()
        sizes[label] = path.stat().st_size / n / 1024
    return {"robots": n, "tf_records_us": tf_vec, "tf_sdk_typed_us": tf_sdk,
            "tf_json_us": tf_js, "state_records_us": st_vec, "state_json_us": st_js,
            "kib_per_robot_minute_protobuf": sizes["protobuf"],
            "kib_per_robot_minute_json": sizes["json"]}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robots", type=int, nargs="+", default=[32, 128])
    p.add_argument("--repeats", type=int, default=7)
    args = p.parse_args()
    print(f"# bench_log: {time.strftime('%Y-%m-%d')}, foxglove-sdk "
          f"{importlib.metadata.version('foxglove-sdk')}, medians of {args.repeats} repeats")
    print("| robots | /tf protobuf, vectorized (us) | /tf protobuf, SDK objects (us) "
          "| /tf JSON (us) "
          "| state protobuf, vectorized (us) | state JSON (us) | KiB / robot-minute protobuf "
          "| KiB / robot-minute JSON |")
    print("|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.robots:
            r = bench(n, args.repeats, Path(tmp))
            print(f"| {n} | {r['tf_records_us']:.1f} | {r['tf_sdk_typed_us']:.1f} | "
                  f"{r['tf_json_us']:.1f} | {r['state_records_us']:.1f} | "
                  f"{r['state_json_us']:.1f} | {r['kib_per_robot_minute_protobuf']:.1f} | "
                  f"{r['kib_per_robot_minute_json']:.1f} |", flush=True)


if __name__ == "__main__":
    main()
