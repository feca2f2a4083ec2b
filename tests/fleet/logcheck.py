"""Checks a run log message by message against the published schemas of its types: every
`foxglove.*` message decoded with the classes of `foxglove-schemas-protobuf` (Foxglove's
published .proto files, installed; not the recorder's source of them, the SDK), the schema
record in the file compared with them, every `sigma.*` message with the project's descriptor.
Also: nothing undecoded left over, every timestamp set and inside the run, every frame and
entity named, every declared channel used, the profile and the start time set."""

from __future__ import annotations

import importlib
import time
from collections import Counter

from google.protobuf import descriptor_pb2
from google.protobuf.descriptor import FieldDescriptor
from google.protobuf.unknown_fields import UnknownFieldSet
from mcap.reader import make_reader

from sigma.fleet.runlog import schema as logschema

NAMED = {"frame_id", "parent_frame_id", "child_frame_id", "id"}


def official_class(schema_name: str):
    name = schema_name.removeprefix("foxglove.")
    return getattr(importlib.import_module(f"foxglove_schemas_protobuf.{name}_pb2"), name)


def _messages_of(fds: descriptor_pb2.FileDescriptorSet) -> dict[str, tuple]:
    out = {}
    for f in fds.file:
        for m in f.message_type:
            out[f"{f.package}.{m.name}"] = tuple(sorted(
                (d.name, d.number, d.type, d.label, d.type_name.lstrip(".")) for d in m.field))
    return out


def _official_messages(cls) -> dict[str, tuple]:
    fds, seen = descriptor_pb2.FileDescriptorSet(), set()

    def add(fd) -> None:
        if fd.name in seen:
            return
        seen.add(fd.name)
        for dep in fd.dependencies:
            add(dep)
        fd.CopyToProto(fds.file.add())

    add(cls.DESCRIPTOR.file)
    return _messages_of(fds)


def _walk(msg, start_ns: int, end_ns: int, where: str) -> None:
    assert len(UnknownFieldSet(msg)) == 0, f"{where}: fields the schema does not have"
    for field, value in msg.ListFields():
        if field.type == FieldDescriptor.TYPE_MESSAGE:
            items = value if field.is_repeated else [value]
            for k, item in enumerate(items):
                if item.DESCRIPTOR.full_name == "google.protobuf.Timestamp":
                    ns = item.seconds * 1_000_000_000 + item.nanos
                    assert start_ns <= ns <= end_ns, f"{where}.{field.name}: {ns} outside the run"
                else:
                    _walk(item, start_ns, end_ns, f"{where}.{field.name}[{k}]")
    for name in NAMED & {f.name for f in msg.DESCRIPTOR.fields}:
        if msg.DESCRIPTOR.full_name.startswith("foxglove."):
            assert getattr(msg, name), f"{where}: {name} is empty"
    for name in ("timestamp",):
        if name in msg.DESCRIPTOR.fields_by_name:
            assert msg.HasField(name), f"{where}: no {name}"


def check_log(path) -> Counter:
    """Every message of the log at `path` checked; the message count per topic."""
    counts: Counter = Counter()
    with open(path, "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "sigma-fleet"
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        start = int(meta["run"]["start_time_ns"])
        assert abs(start - time.time_ns()) < 24 * 3600 * 10**9, "start time is not wall clock"
        # a simulated run's clock runs ahead of the wall clock: the run ends at start + sim_s
        end = start + int((float(meta["summary"]["sim_s"]) + 1.0) * 1e9)
        checked: set[str] = set()
        for schema, channel, message in reader.iter_messages():
            assert channel.message_encoding == "protobuf" and schema.encoding == "protobuf"
            if schema.name.startswith("foxglove."):
                cls = official_class(schema.name)
                if schema.name not in checked:
                    carried = _messages_of(descriptor_pb2.FileDescriptorSet.FromString(
                        schema.data))
                    official = _official_messages(cls)
                    assert carried == official, f"{schema.name}: not Foxglove's schema"
                    checked.add(schema.name)
            else:
                assert schema.data == logschema.descriptor_set()
                cls = logschema.message_class(schema.name)
            msg = cls.FromString(message.data)
            assert start <= message.log_time <= end, f"{channel.topic}: log time outside"
            _walk(msg, start, end, channel.topic)
            counts[channel.topic] += 1
        declared = {c.topic for c in reader.get_summary().channels.values()}
    assert declared == set(counts), f"declared but never written: {declared - set(counts)}"
    return counts
