"""The command link: wire format, validation, and sender -> receiver over real loopback sockets."""

import logging
import math
import socket
import struct
import time
import zlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hw_bridge import receiver as receiver_cli
from hw_bridge.command_link import (
    FLAG_ESTOP,
    FLAG_RESUME,
    PACKET_SIZE,
    Command,
    CommandLinkError,
    CommandPacket,
    CommandSender,
    Reason,
    RobotReceiver,
    decode,
    encode,
    encode_many,
    seq_newer,
)

LOOPBACK = ("127.0.0.1", 0)

# The documented example packet (PROTOCOL.md): robot 3, seq 0x01020304, ttl 300 ms, no flags,
# vx 0.5, vy -0.25, wz 1.0. Written out by hand, field by field.
EXAMPLE = bytes.fromhex(
    "53 47 43 4c"  # magic "SGCL"
    "01"  # version 1
    "00"  # flags
    "03 00"  # robot id 3
    "04 03 02 01"  # seq 0x01020304
    "2c 01"  # ttl 300 ms
    "00 00"  # reserved
    "00 00 00 3f"  # vx 0.5
    "00 00 80 be"  # vy -0.25
    "00 00 80 3f"  # wz 1.0
    "71 ad b6 cd"  # CRC-32 0xcdb6ad71
)


def raw_packet(magic=b"SGCL", version=1, flags=0, robot_id=3, seq=1, ttl_ms=300, reserved=0,
               twist=(0.0, 0.0, 0.0), crc=None) -> bytes:
    """Any field values, packed independently of the module, with a correct CRC by default."""
    body = struct.pack("<4sBBHIHH3f", magic, version, flags, robot_id, seq, ttl_ms, reserved, *twist)
    return body + struct.pack("<I", zlib.crc32(body) if crc is None else crc)


class FakeClock:
    def __init__(self, t: float = 100.0):
        self.t = t

    def __call__(self) -> float:
        return self.t


def poll_until(rx: RobotReceiver, pred, timeout: float = 2.0):
    """Poll until ``pred(command)``; loopback delivery is immediate, but do not rely on it."""
    deadline = time.monotonic() + timeout
    while True:
        cmd = rx.poll()
        if pred(cmd) or time.monotonic() > deadline:
            return cmd
        time.sleep(0.001)


def drain(rx: RobotReceiver, expected_total: int, timeout: float = 2.0):
    """Poll until ``expected_total`` datagrams have been accepted or rejected in all."""
    return poll_until(rx, lambda _: rx.accepted + sum(rx.rejected.values()) >= expected_total,
                      timeout)


@pytest.fixture
def clock():
    return FakeClock()


@pytest.fixture
def rx(clock):
    r = RobotReceiver(3, LOOPBACK, clock=clock)
    yield r
    r.close()


@pytest.fixture
def tx_sock():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    yield s
    s.close()


def sender_for(rx: RobotReceiver, **kw) -> CommandSender:
    return CommandSender({rx.robot_id: ("127.0.0.1", rx.address[1])}, **kw)


# ----------------------------------------------------------------------------- wire format


def test_example_packet_is_the_documented_layout():
    packet = CommandPacket(robot_id=3, seq=0x01020304, vx=0.5, vy=-0.25, wz=1.0, ttl_ms=300)
    assert len(EXAMPLE) == PACKET_SIZE == 32
    assert zlib.crc32(EXAMPLE[:28]) == int.from_bytes(EXAMPLE[28:], "little")
    assert encode(packet) == EXAMPLE
    assert encode_many([3], [0x01020304], [[0.5, -0.25, 1.0]], 300, 0) == [EXAMPLE]
    assert decode(EXAMPLE) == packet
    assert decode(EXAMPLE).twist.tolist() == [0.5, -0.25, 1.0]


def test_estop_packet_layout():
    packet = encode(CommandPacket(robot_id=3, seq=0x01020305, ttl_ms=300, flags=FLAG_ESTOP))
    assert packet[5] == 0x01
    assert packet.hex(" ") == ("53 47 43 4c 01 01 03 00 05 03 02 01 2c 01 00 00 "
                               "00 00 00 00 00 00 00 00 00 00 00 00 3b 64 88 fe")
    assert decode(packet).estop and not decode(packet).resume


f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
packets = st.builds(
    CommandPacket,
    robot_id=st.integers(0, 0xFFFF),
    seq=st.integers(0, 2**32 - 1),
    vx=f32, vy=f32, wz=f32,
    ttl_ms=st.integers(1, 0xFFFF),
    flags=st.sampled_from([0, FLAG_ESTOP, FLAG_RESUME]),
)


@given(packets)
def test_round_trip(packet):
    data = encode(packet)
    assert len(data) == PACKET_SIZE
    assert data[:4] == b"SGCL" and data[4] == 1
    assert decode(data) == packet


@given(st.lists(st.tuples(st.integers(0, 0xFFFF), st.integers(0, 2**32 - 1),
                          st.floats(-1e3, 1e3), st.floats(-1e3, 1e3), st.floats(-1e3, 1e3)),
                max_size=20),
       st.integers(1, 0xFFFF), st.sampled_from([0, FLAG_ESTOP, FLAG_RESUME]))
def test_encode_many_equals_encode(rows, ttl_ms, flags):
    ids = np.array([r[0] for r in rows], dtype=np.int64)
    seqs = np.array([r[1] for r in rows], dtype=np.int64)
    twists = np.array([r[2:] for r in rows], dtype=np.float64).reshape(-1, 3)
    many = encode_many(ids, seqs, twists, ttl_ms, flags)
    one_by_one = [encode(CommandPacket(int(i), int(s), *map(float, t), ttl_ms, flags))
                  for i, s, t in zip(ids, seqs, twists, strict=True)]
    assert many == one_by_one
    for data, i, t in zip(many, ids, twists, strict=True):
        d = decode(data)
        assert d.robot_id == i and d.ttl_ms == ttl_ms and d.flags == flags
        np.testing.assert_array_equal(d.twist, t.astype(np.float32))


def test_encode_many_per_robot_ttl_and_flags():
    out = encode_many([1, 2], [10, 20], np.zeros((2, 3)), np.array([100, 200]),
                      np.array([0, FLAG_ESTOP]))
    assert [decode(p).ttl_ms for p in out] == [100, 200]
    assert [decode(p).estop for p in out] == [False, True]


@pytest.mark.parametrize("kwargs, reason", [
    ({"ttl_ms": 0}, Reason.TTL_ZERO),
    ({"ttl_ms": 70000}, Reason.OUT_OF_RANGE),
    ({"robot_id": 70000}, Reason.OUT_OF_RANGE),
    ({"seq": 2**32}, Reason.OUT_OF_RANGE),
    ({"seq": -1}, Reason.OUT_OF_RANGE),
    ({"flags": FLAG_ESTOP | FLAG_RESUME}, Reason.ESTOP_AND_RESUME),
    ({"flags": 0x80}, Reason.UNKNOWN_FLAGS),
    ({"vx": math.nan}, Reason.NON_FINITE_TWIST),
    ({"wz": math.inf}, Reason.NON_FINITE_TWIST),
    ({"vy": 1e39}, Reason.NON_FINITE_TWIST),  # overflows float32
])
def test_encode_refuses_what_decode_would_reject(kwargs, reason):
    fields = {"robot_id": 7, "seq": 1, "ttl_ms": 300} | kwargs
    with pytest.raises(CommandLinkError) as err:
        encode(CommandPacket(**fields))
    assert err.value.reason == reason
    with pytest.raises(CommandLinkError) as err:
        encode_many([fields["robot_id"]], [fields["seq"]],
                    [[fields.get("vx", 0.0), fields.get("vy", 0.0), fields.get("wz", 0.0)]],
                    fields["ttl_ms"], fields.get("flags", 0))
    assert err.value.reason == reason


def test_encode_many_names_the_robot_with_a_bad_twist():
    with pytest.raises(ValueError, match="robot 42"):
        encode_many([41, 42], [0, 0], [[0, 0, 0], [0, math.nan, 0]], 300)


def test_seq_newer_is_serial_number_arithmetic():
    assert seq_newer(1, 0) and not seq_newer(0, 1) and not seq_newer(5, 5)
    assert seq_newer(0, 2**32 - 1) and seq_newer(3, 2**32 - 2)
    assert not seq_newer(2**32 - 1, 0)
    assert seq_newer(2**31 - 1, 0) and not seq_newer(2**31, 0)


# ----------------------------------------------------------------------------- malformed input


@pytest.mark.parametrize("length", range(PACKET_SIZE))
def test_truncated_packet_is_wrong_size(length):
    with pytest.raises(CommandLinkError, match=f"wrong size: {length} bytes") as err:
        decode(EXAMPLE[:length])
    assert err.value.reason == Reason.WRONG_SIZE


def test_long_packet_is_wrong_size():
    with pytest.raises(CommandLinkError, match="wrong size: 33 bytes") as err:
        decode(EXAMPLE + b"\0")
    assert err.value.reason == Reason.WRONG_SIZE


@given(st.integers(0, PACKET_SIZE - 1), st.integers(1, 255))
def test_flipped_byte_is_detected(offset, mask):
    data = bytearray(EXAMPLE)
    data[offset] ^= mask
    expected = (Reason.BAD_MAGIC if offset < 4 else
                Reason.UNSUPPORTED_VERSION if offset == 4 else Reason.CRC_MISMATCH)
    with pytest.raises(CommandLinkError) as err:
        decode(bytes(data))
    assert err.value.reason == expected


@pytest.mark.parametrize("data, reason, message", [
    (raw_packet(magic=b"SGCM"), Reason.BAD_MAGIC, "bad magic"),
    (raw_packet(version=2), Reason.UNSUPPORTED_VERSION, "unsupported version 2"),
    (raw_packet(version=0), Reason.UNSUPPORTED_VERSION, "unsupported version 0"),
    (raw_packet(crc=0), Reason.CRC_MISMATCH, "CRC mismatch"),
    (raw_packet(flags=FLAG_ESTOP | FLAG_RESUME), Reason.ESTOP_AND_RESUME, "both E-STOP and RESUME"),
    (raw_packet(flags=0x04), Reason.UNKNOWN_FLAGS, "unknown flag bits 0x04"),
    (raw_packet(reserved=1), Reason.RESERVED_NONZERO, "reserved"),
    (raw_packet(ttl_ms=0), Reason.TTL_ZERO, "ttl 0"),
    (raw_packet(twist=(math.nan, 0.0, 0.0)), Reason.NON_FINITE_TWIST, "non-finite twist"),
    (raw_packet(twist=(0.0, 0.0, -math.inf)), Reason.NON_FINITE_TWIST, "non-finite twist"),
])
def test_decode_names_what_is_wrong(data, reason, message):
    assert len(data) == PACKET_SIZE
    with pytest.raises(CommandLinkError, match=message) as err:
        decode(data)
    assert err.value.reason == reason
    assert isinstance(err.value, ValueError)


def test_raw_packet_helper_makes_valid_packets():
    assert decode(raw_packet(robot_id=9, seq=5, twist=(1.0, 2.0, 3.0))).twist.tolist() == [1, 2, 3]


@given(st.one_of(st.binary(max_size=64),
                 st.binary(min_size=PACKET_SIZE - 5, max_size=PACKET_SIZE - 5)
                 .map(lambda b: b"SGCL\x01" + b)))
def test_random_bytes_raise_only_command_link_error(data):
    with pytest.raises(CommandLinkError) as err:
        decode(data)
    assert err.value.reason in set(Reason)


def test_receiver_drops_and_counts_malformed_datagrams(rx, tx_sock):
    bad = [
        (b"", Reason.WRONG_SIZE),
        (EXAMPLE[:31], Reason.WRONG_SIZE),
        (b"x" * 2000, Reason.WRONG_SIZE),
        (raw_packet(magic=b"ABCD"), Reason.BAD_MAGIC),
        (raw_packet(version=9), Reason.UNSUPPORTED_VERSION),
        (raw_packet(crc=1), Reason.CRC_MISMATCH),
        (raw_packet(flags=3), Reason.ESTOP_AND_RESUME),
        (raw_packet(ttl_ms=0), Reason.TTL_ZERO),
        (raw_packet(twist=(0.0, math.nan, 0.0)), Reason.NON_FINITE_TWIST),
        (raw_packet(robot_id=4), Reason.OTHER_ROBOT),
    ]
    for data, _ in bad:
        tx_sock.sendto(data, rx.address)
    cmd = drain(rx, len(bad))
    expected = {}
    for _, reason in bad:
        expected[str(reason)] = expected.get(str(reason), 0) + 1
    assert dict(rx.rejected) == expected
    assert rx.accepted == 0
    assert cmd.state == "idle" and cmd.seq is None and cmd.twist.tolist() == [0, 0, 0]


@settings(max_examples=30, deadline=None)
@given(st.lists(st.binary(max_size=40), min_size=1, max_size=5))
def test_receiver_survives_random_datagrams(datagrams):
    with RobotReceiver(3, LOOPBACK) as r, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for d in datagrams:
            s.sendto(d, r.address)
        cmd = drain(r, len(datagrams))
        assert sum(r.rejected.values()) == len(datagrams)
        assert cmd.state == "idle"


def test_poll_does_not_block_on_an_empty_socket(rx):
    t0 = time.monotonic()
    for _ in range(100):
        cmd = rx.poll()
    assert time.monotonic() - t0 < 0.5
    assert cmd.state == "idle" and math.isinf(cmd.age_s)


def test_rejections_are_logged_at_debug(rx, tx_sock, caplog):
    with caplog.at_level(logging.DEBUG, logger="hw_bridge.command_link"):
        tx_sock.sendto(raw_packet(crc=5), rx.address)
        drain(rx, 1)
    assert any("CRC mismatch" in r.getMessage() and r.levelno == logging.DEBUG
               for r in caplog.records)


# ----------------------------------------------------------------------------- sender -> receiver


def test_twists_arrive(rx, clock):
    with sender_for(rx, ttl_s=0.25, first_seq=10) as tx:
        assert tx.send([3], [[0.5, -0.2, 0.1]]) == 1
        cmd = poll_until(rx, lambda c: c.state == "active")
        assert cmd.state == "active" and cmd.seq == 10 and cmd.age_s == 0.0
        np.testing.assert_array_equal(cmd.twist, np.float32([0.5, -0.2, 0.1]))
        tx.send(np.array([3]), np.array([[0.0, 0.3, 0.0]]))
        cmd = poll_until(rx, lambda c: c.seq == 11)
        assert cmd.twist.tolist() == pytest.approx([0.0, 0.3, 0.0])
        assert tx.sent == 2 and tx.send_errors == 0 and tx.next_seq(3) == 12


def test_ttl_expires_with_the_fake_clock(rx, clock):
    with sender_for(rx, ttl_s=0.3, first_seq=0) as tx:
        tx.send([3], [[1.0, 0.0, 0.0]])
        assert poll_until(rx, lambda c: c.state == "active").twist.tolist() == [1.0, 0.0, 0.0]
        clock.t += 0.299
        cmd = rx.poll()
        assert cmd.state == "active" and cmd.twist[0] == 1.0 and cmd.age_s == pytest.approx(0.299)
        clock.t += 0.002
        cmd = rx.poll()
        assert cmd.state == "expired" and cmd.twist.tolist() == [0.0, 0.0, 0.0]
        assert cmd.seq == 0 and cmd.age_s == pytest.approx(0.301)
        # A new command revives it; its ttl counts from its own reception.
        tx.send([3], [[0.0, 0.0, 2.0]])
        cmd = poll_until(rx, lambda c: c.state == "active")
        assert cmd.twist.tolist() == [0.0, 0.0, 2.0] and cmd.seq == 1


def test_ttl_expires_in_real_time():
    with RobotReceiver(3, LOOPBACK) as r, sender_for(r, ttl_s=0.05) as tx:
        tx.send([3], [[0.2, 0.0, 0.0]])
        assert poll_until(r, lambda c: c.state == "active").state == "active"
        time.sleep(0.08)
        cmd = r.poll()
        assert cmd.state == "expired" and not cmd.twist.any()


def test_old_and_duplicate_seq_are_dropped(rx, tx_sock):
    send = lambda seq, vx: tx_sock.sendto(raw_packet(seq=seq, twist=(vx, 0, 0)), rx.address)  # noqa: E731
    send(100, 1.0)
    send(100, 2.0)  # duplicate
    send(99, 3.0)  # old
    send(101, 4.0)
    send(50, 5.0)  # old
    cmd = drain(rx, 5)
    assert rx.rejected == {"duplicate_seq": 1, "old_seq": 2}
    assert rx.accepted == 2
    assert cmd.seq == 101 and cmd.twist[0] == 4.0


def test_newest_packet_of_a_batch_wins(rx, tx_sock):
    for seq in (7, 9, 8):
        tx_sock.sendto(raw_packet(seq=seq, twist=(float(seq), 0, 0)), rx.address)
    cmd = drain(rx, 3)
    assert cmd.seq == 9 and cmd.twist[0] == 9.0 and rx.rejected == {"old_seq": 1}


def test_first_packet_may_have_any_seq_and_wrap_around_is_accepted(rx, clock):
    with sender_for(rx, first_seq=2**32 - 2) as tx:
        for k in range(4):
            tx.send([3], [[float(k), 0.0, 0.0]])
        cmd = drain(rx, 4)
        assert rx.accepted == 4 and not rx.rejected
        assert cmd.seq == 1 and cmd.twist[0] == 3.0
        assert tx.next_seq(3) == 2


def test_packet_for_another_robot_is_rejected(rx):
    with CommandSender({4: ("127.0.0.1", rx.address[1])}, first_seq=0) as tx:
        tx.send([4], [[1.0, 0.0, 0.0]])
        cmd = drain(rx, 1)
    assert rx.rejected == {"other_robot": 1} and cmd.state == "idle"


def test_estop_latches_until_resume(rx, clock):
    with sender_for(rx, first_seq=0) as tx:
        tx.send([3], [[1.0, 0.0, 0.0]])
        assert poll_until(rx, lambda c: c.state == "active").state == "active"
        assert tx.estop() == 3
        cmd = poll_until(rx, lambda c: c.state == "estop")
        assert cmd.state == "estop" and cmd.twist.tolist() == [0, 0, 0] and rx.estopped
        drain(rx, 4)
        assert rx.accepted == 4 and not rx.rejected  # the three repeats have their own seqs
        # Ordinary commands do not clear it, however new, and time does not either.
        for _ in range(3):
            tx.send([3], [[0.7, 0.0, 0.0]])
        cmd = drain(rx, 7)
        assert cmd.state == "estop" and not cmd.twist.any() and cmd.seq == 6
        clock.t += 10.0
        assert rx.poll().state == "estop"
        # RESUME clears it; the robot stays still (resume carries zero) until a new command.
        assert tx.resume(repeat=1) == 1
        cmd = poll_until(rx, lambda c: c.state != "estop")
        assert cmd.state == "active" and not cmd.twist.any() and not rx.estopped
        tx.send([3], [[0.4, 0.0, 0.0]])
        cmd = poll_until(rx, lambda c: c.twist[0] != 0.0)
        assert cmd.state == "active" and cmd.twist[0] == pytest.approx(0.4)


def test_commands_sent_while_latched_are_not_replayed_by_resume(rx, tx_sock):
    tx_sock.sendto(raw_packet(seq=1, flags=FLAG_ESTOP), rx.address)
    tx_sock.sendto(raw_packet(seq=2, twist=(1.0, 0.0, 0.0)), rx.address)
    tx_sock.sendto(raw_packet(seq=3, flags=FLAG_RESUME), rx.address)
    cmd = drain(rx, 3)
    assert cmd.state == "active" and cmd.seq == 3 and not cmd.twist.any()


def test_a_late_estop_is_still_obeyed(rx, tx_sock):
    # Stopping is always safe: an E-STOP overtaken by a newer command still latches.
    tx_sock.sendto(raw_packet(seq=11, twist=(1.0, 0.0, 0.0)), rx.address)
    tx_sock.sendto(raw_packet(seq=10, flags=FLAG_ESTOP), rx.address)
    cmd = drain(rx, 2)
    assert cmd.state == "estop" and cmd.seq == 11 and not rx.rejected
    # ...but an old RESUME is dropped like any old packet.
    tx_sock.sendto(raw_packet(seq=9, flags=FLAG_RESUME), rx.address)
    cmd = drain(rx, 3)
    assert cmd.state == "estop" and rx.rejected == {"old_seq": 1}


def test_sender_validates_its_input():
    with CommandSender({1: ("127.0.0.1", 9), 2: ("127.0.0.1", 9)}, first_seq=0) as tx:
        with pytest.raises(ValueError, match="robot 2"):
            tx.send([1, 2], [[0, 0, 0], [math.inf, 0, 0]])
        with pytest.raises(ValueError, match="robot 2"):
            tx.send([1, 2], [[0, 0, 0], [0, 0, 1e39]])
        with pytest.raises(ValueError, match=r"no address for robot\(s\) \[5\]"):
            tx.send([5], [[0, 0, 0]])
        with pytest.raises(ValueError, match="repeated"):
            tx.send([1, 1], np.zeros((2, 3)))
        with pytest.raises(ValueError, match=r"\(n, 3\)"):
            tx.send([1], [0, 0, 0])
        assert tx.sent == 0 and tx.next_seq(1) == 0 and tx.next_seq(2) == 0  # nothing consumed
        assert tx.send([], np.zeros((0, 3))) == 0
    with pytest.raises(ValueError, match="ttl_s"):
        CommandSender({1: ("127.0.0.1", 9)}, ttl_s=0.0)
    with pytest.raises(ValueError, match="ttl_s"):
        CommandSender({1: ("127.0.0.1", 9)}, ttl_s=70.0)


def test_default_first_seq_follows_the_wall_clock():
    before = int(time.time() * 1000) % 2**32
    with CommandSender({1: ("127.0.0.1", 9)}) as tx:
        after = int(time.time() * 1000) % 2**32
        assert not seq_newer(before, tx.next_seq(1)) and not seq_newer(tx.next_seq(1), after)


def test_send_to_a_closed_port_does_not_raise():
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(LOOPBACK)
    closed_port = probe.getsockname()[1]
    probe.close()
    with CommandSender({1: ("127.0.0.1", closed_port)}, first_seq=0) as tx:
        for _ in range(5):  # ICMP port-unreachable replies come back between sends
            tx.send([1], [[0.1, 0.0, 0.0]])
            time.sleep(0.005)
        assert tx.estop() == 3
        assert tx.sent + tx.send_errors == 8


def test_failed_sends_are_counted_and_logged_not_raised(caplog):
    # Broadcasting without SO_BROADCAST fails with EACCES on a real socket.
    with CommandSender({1: ("255.255.255.255", 9), 2: ("127.0.0.1", 9)}, first_seq=0) as tx:
        with caplog.at_level(logging.DEBUG, logger="hw_bridge.command_link"):
            assert tx.send([1, 2], np.zeros((2, 3))) == 1
            assert tx.send([1, 2], np.zeros((2, 3))) == 1
            assert tx.estop(repeat=2) == 2
    assert tx.send_errors == 4 and tx.sent == 4
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "robot 1" in warnings[0].getMessage()  # once per failure streak


class FlakySocket:
    """A socket whose sends fail while ``down``."""

    def __init__(self):
        self.down = True
        self.packets: list[tuple[bytes, tuple]] = []

    def sendto(self, data, address):
        if self.down:
            raise ConnectionRefusedError("robot gone")
        self.packets.append((data, address))
        return len(data)


def test_injected_socket_and_recovery(caplog):
    sock = FlakySocket()
    tx = CommandSender({7: ("10.0.0.7", 9007)}, ttl_s=0.1, sock=sock, first_seq=5)
    with caplog.at_level(logging.INFO, logger="hw_bridge.command_link"):
        assert tx.send([7], [[0.1, 0.2, 0.3]]) == 0
        sock.down = False
        assert tx.send([7], [[0.1, 0.2, 0.3]]) == 1
    assert tx.send_errors == 1 and tx.sent == 1
    assert any("works again" in r.getMessage() for r in caplog.records)
    data, address = sock.packets[0]
    assert address == ("10.0.0.7", 9007)
    packet = decode(data)
    assert packet.robot_id == 7 and packet.seq == 6 and packet.ttl_ms == 100  # seq 5 was lost


# ----------------------------------------------------------------------------- CLI


def test_cli_runs_and_prints(capsys):
    assert receiver_cli.main(["--robot-id", "3", "--port", "0", "--host", "127.0.0.1",
                              "--rate", "200", "--duration", "0.05"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("robot 3 listening on 127.0.0.1:")
    assert "idle" in out[1] and "rejected: none" in out[1]
    assert out[-1] == "accepted 0 packets, rejected 0"


@pytest.mark.parametrize("args, message", [
    (["--robot-id", "70000", "--port", "0"], "robot id 70000 out of range"),
    (["--robot-id", "3", "--port", "70000"], "--port 70000: out of range"),
    (["--robot-id", "3", "--port", "0", "--host", "192.0.2.1"], "cannot listen on 192.0.2.1:0"),
])
def test_cli_bad_arguments_exit_2_in_one_line(capsys, args, message):
    try:  # argparse's errors exit, the others return
        code = receiver_cli.main(["--host", "127.0.0.1", *args])
    except SystemExit as exc:
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_cli_port_in_use_exits_2(capsys):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        assert receiver_cli.main(["--robot-id", "3", "--port", str(port),
                                  "--host", "127.0.0.1"]) == 2
    assert f"cannot listen on 127.0.0.1:{port}" in capsys.readouterr().err


def test_cli_ctrl_c_exits_zero(monkeypatch, capsys):
    def interrupt(_):
        raise KeyboardInterrupt

    monkeypatch.setattr(receiver_cli.time, "sleep", interrupt)
    assert receiver_cli.main(["--robot-id", "3", "--port", "0", "--host", "127.0.0.1"]) == 0
    assert capsys.readouterr().out.splitlines()[-1].startswith("accepted 0")


def test_format_command_line():
    line = receiver_cli.format_command(
        1.5, poll_state("active", [0.5, 0.0, -1.0], 12, 0.004), {"crc_mismatch": 2}
    )
    assert line == ("[    1.500] active  vx=+0.500 vy=+0.000 wz=-1.000 seq=12 age=0.004s "
                    "rejected: crc_mismatch=2")


def poll_state(state, twist, seq, age):
    return Command(np.array(twist, dtype=float), state, seq, age)
