"""The command link, version 2: wire format, signatures, validation, replay protection, and
sender -> receiver over real loopback sockets, with an attacker on the same network."""

import hashlib
import hmac
import json
import logging
import math
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hw_bridge import receiver as receiver_cli
from hw_bridge.command_link import (
    FLAG_ESTOP,
    FLAG_RESUME,
    INSECURE,
    MAX_TTL_MS,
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
    load_key,
    write_key,
)

LOOPBACK = ("127.0.0.1", 0)
KEY = bytes(range(32))  # the documented test key: 00 01 02 ... 1f
OTHER_KEY = bytes(range(32, 64))
STAMP = 0x0102030405060708  # the example's stamp (microseconds)
SAME_CLOCK = {"start_margin_s": 0.0}
"""For a receiver whose sender stamps with this computer's clock: the fleet's stamps cannot
lead the robot's, so the start margin (PROTOCOL.md) can be 0 and a test can send at once."""

# The documented example packet (PROTOCOL.md): robot 3, stamp 0x0102030405060708, ttl 300 ms, no
# flags, vx 0.5, vy -0.25, wz 1.0, signed with the test key. Written out by hand, field by field.
EXAMPLE = bytes.fromhex(
    "53 47 43 4c"  # magic "SGCL"
    "02"  # version 2
    "00"  # flags
    "03 00"  # robot id 3
    "08 07 06 05 04 03 02 01"  # stamp 0x0102030405060708
    "2c 01"  # ttl 300 ms
    "00 00"  # reserved
    "00 00 00 3f"  # vx 0.5
    "00 00 80 be"  # vy -0.25
    "00 00 80 3f"  # wz 1.0
    "4a b1 79 43 13 86 51 cd ec 9c 5c 27 80 fe 85 b5"  # HMAC-SHA256(key, bytes 0..31)[:16]
)


def raw_packet(magic=b"SGCL", version=2, flags=0, robot_id=3, stamp=None, ttl_ms=300,
               reserved=0, twist=(0.0, 0.0, 0.0), key=KEY, tag=None) -> bytes:
    """Any field values, packed and signed independently of the module (the stamp defaults to
    now on the wall clock)."""
    stamp = time.time_ns() // 1000 if stamp is None else stamp
    body = struct.pack("<4sBBHQHH3f", magic, version, flags, robot_id, stamp, ttl_ms, reserved,
                       *twist)
    return body + (hmac.new(key, body, hashlib.sha256).digest()[:16] if tag is None else tag)


class FakeClock:
    def __init__(self, t: float = 100.0):
        self.t = t

    def __call__(self) -> float:
        return self.t


class FakeWall:
    """The wall clock in microseconds, set by hand."""

    def __init__(self, us: int):
        self.us = us

    def __call__(self) -> int:
        return self.us


def poll_until(rx: RobotReceiver, pred, timeout: float = 2.0):
    """Poll until ``pred(command)``; loopback delivery is immediate, but do not rely on it."""
    deadline = time.monotonic() + timeout
    while True:
        cmd = rx.poll()
        if pred(cmd) or time.monotonic() > deadline:
            return cmd
        time.sleep(0.001)


def handled(rx: RobotReceiver) -> int:
    return rx.accepted + sum(rx.rejected.values())


def drain(rx: RobotReceiver, expected_total: int, timeout: float = 2.0):
    """Poll until ``expected_total`` datagrams have been handled in all (an unsigned E-STOP
    counts once, as a rejection)."""
    return poll_until(rx, lambda _: handled(rx) >= expected_total, timeout)


@pytest.fixture
def clock():
    return FakeClock()


@pytest.fixture
def rx(clock):
    r = RobotReceiver(3, KEY, LOOPBACK, clock=clock, **SAME_CLOCK)
    yield r
    r.close()


@pytest.fixture
def tx_sock():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    yield s
    s.close()


def sender_for(rx: RobotReceiver, key=KEY, **kw) -> CommandSender:
    return CommandSender({rx.robot_id: ("127.0.0.1", rx.address[1])}, key, **kw)


# ----------------------------------------------------------------------------- wire format


def test_example_packet_is_the_documented_layout():
    packet = CommandPacket(robot_id=3, stamp=STAMP, vx=0.5, vy=-0.25, wz=1.0, ttl_ms=300)
    assert len(EXAMPLE) == PACKET_SIZE == 48
    assert raw_packet(stamp=STAMP, twist=(0.5, -0.25, 1.0)) == EXAMPLE
    assert encode(packet, KEY) == EXAMPLE
    assert encode_many([3], [STAMP], [[0.5, -0.25, 1.0]], 300, 0, KEY) == [EXAMPLE]
    assert decode(EXAMPLE, KEY) == packet
    assert decode(EXAMPLE, KEY).twist.tolist() == [0.5, -0.25, 1.0]


def test_estop_packet_layout():
    packet = encode(CommandPacket(robot_id=3, stamp=STAMP + 1, ttl_ms=300, flags=FLAG_ESTOP), KEY)
    assert packet.hex(" ") == (
        "53 47 43 4c 02 01 03 00 09 07 06 05 04 03 02 01 2c 01 00 00 00 00 00 00 00 00 00 00 "
        "00 00 00 00 10 e6 e9 50 e2 f1 17 da 79 0b 47 fa 61 fc 19 99")
    assert decode(packet, KEY).estop and not decode(packet, KEY).resume


packets = st.builds(
    CommandPacket,
    robot_id=st.integers(0, 0xFFFF),
    stamp=st.integers(0, 2**64 - 1),
    vx=st.floats(-10, 10, width=32),
    vy=st.floats(-10, 10, width=32),
    wz=st.floats(-10, 10, width=32),
    ttl_ms=st.integers(1, MAX_TTL_MS),
    flags=st.sampled_from([0, FLAG_ESTOP, FLAG_RESUME]),
)


@given(packets)
def test_round_trip(packet):
    data = encode(packet, KEY)
    assert len(data) == PACKET_SIZE
    assert decode(data, KEY) == packet


@given(st.lists(st.tuples(st.integers(0, 0xFFFF), st.integers(0, 2**64 - 1),
                          st.floats(-5, 5, width=32)), min_size=1, max_size=8,
                unique_by=lambda r: r[0]),
       st.integers(1, MAX_TTL_MS), st.sampled_from([0, FLAG_ESTOP, FLAG_RESUME]))
def test_encode_many_equals_encode(rows, ttl_ms, flags):
    ids = np.array([r[0] for r in rows])
    stamps = np.array([r[1] for r in rows], dtype=np.uint64)
    twists = np.array([[r[2], -r[2], 0.5 * r[2]] for r in rows])
    many = encode_many(ids, stamps, twists, ttl_ms, flags, KEY)
    one_by_one = [encode(CommandPacket(int(i), int(s), *map(float, t), ttl_ms, flags), KEY)
                  for i, s, t in zip(ids, stamps, twists, strict=True)]
    assert many == one_by_one


def test_encode_many_signs_each_robot_with_its_own_key():
    out = encode_many([1, 2], [10, 20], np.zeros((2, 3)), 300, 0, {1: KEY, 2: OTHER_KEY})
    assert decode(out[0], KEY).robot_id == 1 and decode(out[1], OTHER_KEY).robot_id == 2
    with pytest.raises(CommandLinkError) as err:
        decode(out[1], KEY)
    assert err.value.reason == Reason.BAD_TAG


@pytest.mark.parametrize("kwargs, reason", [
    ({"robot_id": 70000}, Reason.OUT_OF_RANGE),
    ({"stamp": 2**64}, Reason.OUT_OF_RANGE),
    ({"stamp": -1}, Reason.OUT_OF_RANGE),
    ({"ttl_ms": 0}, Reason.TTL_ZERO),
    ({"ttl_ms": 70000}, Reason.OUT_OF_RANGE),
    ({"ttl_ms": 1001}, Reason.TTL_TOO_LONG),
    ({"flags": FLAG_ESTOP | FLAG_RESUME}, Reason.ESTOP_AND_RESUME),
    ({"flags": 0x10}, Reason.UNKNOWN_FLAGS),
    ({"vx": math.nan}, Reason.NON_FINITE_TWIST),
    ({"wz": 1e39}, Reason.NON_FINITE_TWIST),
])
def test_encode_refuses_what_decode_would_reject(kwargs, reason):
    fields = {"robot_id": 7, "stamp": 1, "ttl_ms": 300} | kwargs
    with pytest.raises(CommandLinkError) as err:
        encode(CommandPacket(**fields), KEY)
    assert err.value.reason == reason


def test_keys_are_32_bytes_or_the_explicit_insecure_empty_key():
    with pytest.raises(ValueError, match="32 bytes"):
        encode(CommandPacket(1, 1), b"short")
    unsigned = encode(CommandPacket(1, 1), INSECURE)
    assert decode(unsigned, INSECURE).robot_id == 1
    with pytest.raises(CommandLinkError) as err:
        decode(unsigned, KEY)  # a keyed robot refuses an unsigned packet
    assert err.value.reason == Reason.BAD_TAG


# ----------------------------------------------------------------------------- malformed input


@pytest.mark.parametrize("length", range(PACKET_SIZE))
def test_truncated_packet_is_wrong_size(length):
    with pytest.raises(CommandLinkError, match=f"wrong size: {length} bytes") as err:
        decode(EXAMPLE[:length], KEY)
    assert err.value.reason == Reason.WRONG_SIZE


def test_long_packet_is_wrong_size():
    with pytest.raises(CommandLinkError, match="wrong size: 49 bytes") as err:
        decode(EXAMPLE + b"\0", KEY)
    assert err.value.reason == Reason.WRONG_SIZE


@given(st.integers(0, PACKET_SIZE - 1), st.integers(1, 255))
def test_flipped_byte_is_detected(offset, mask):
    data = bytearray(EXAMPLE)
    data[offset] ^= mask
    expected = (Reason.BAD_MAGIC if offset < 4 else
                Reason.UNSUPPORTED_VERSION if offset == 4 else Reason.BAD_TAG)
    with pytest.raises(CommandLinkError) as err:
        decode(bytes(data), KEY)
    assert err.value.reason == expected


@pytest.mark.parametrize("data, reason, message", [
    (raw_packet(magic=b"SGCM"), Reason.BAD_MAGIC, "bad magic"),
    (raw_packet(version=1), Reason.UNSUPPORTED_VERSION, "unsupported version 1"),
    (raw_packet(version=3), Reason.UNSUPPORTED_VERSION, "unsupported version 3"),
    (raw_packet(tag=bytes(16)), Reason.BAD_TAG, "bad tag"),
    (raw_packet(key=OTHER_KEY), Reason.BAD_TAG, "bad tag"),
    (raw_packet(flags=FLAG_ESTOP | FLAG_RESUME), Reason.ESTOP_AND_RESUME, "both E-STOP and RESUME"),
    (raw_packet(flags=0x04), Reason.UNKNOWN_FLAGS, "unknown flag bits 0x04"),
    (raw_packet(reserved=1), Reason.RESERVED_NONZERO, "reserved"),
    (raw_packet(ttl_ms=0), Reason.TTL_ZERO, "ttl 0"),
    (raw_packet(ttl_ms=1001), Reason.TTL_TOO_LONG, "ttl 1001 ms"),
    (raw_packet(ttl_ms=65535), Reason.TTL_TOO_LONG, "ttl 65535 ms"),
    (raw_packet(twist=(math.nan, 0.0, 0.0)), Reason.NON_FINITE_TWIST, "non-finite twist"),
    (raw_packet(twist=(0.0, 0.0, -math.inf)), Reason.NON_FINITE_TWIST, "non-finite twist"),
])
def test_decode_names_what_is_wrong(data, reason, message):
    assert len(data) == PACKET_SIZE
    with pytest.raises(CommandLinkError, match=message) as err:
        decode(data, KEY)
    assert err.value.reason == reason
    assert isinstance(err.value, ValueError)


@given(st.one_of(st.binary(max_size=64),
                 st.binary(min_size=PACKET_SIZE - 5, max_size=PACKET_SIZE - 5)
                 .map(lambda b: b"SGCL\x02" + b)))
def test_random_bytes_raise_only_command_link_error(data):
    with pytest.raises(CommandLinkError) as err:
        decode(data, KEY)
    assert err.value.reason in set(Reason)


def test_receiver_drops_and_counts_malformed_datagrams(rx, tx_sock):
    bad = [
        (b"", Reason.WRONG_SIZE),
        (EXAMPLE[:47], Reason.WRONG_SIZE),
        (b"x" * 2000, Reason.WRONG_SIZE),
        (raw_packet(magic=b"ABCD"), Reason.BAD_MAGIC),
        (raw_packet(version=9), Reason.UNSUPPORTED_VERSION),
        (raw_packet(tag=b"\x01" * 16), Reason.BAD_TAG),
        (raw_packet(flags=3), Reason.ESTOP_AND_RESUME),
        (raw_packet(ttl_ms=0), Reason.TTL_ZERO),
        (raw_packet(ttl_ms=5000), Reason.TTL_TOO_LONG),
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
    assert cmd.state == "idle" and cmd.stamp is None and cmd.twist.tolist() == [0, 0, 0]


@settings(max_examples=30, deadline=None)
@given(st.lists(st.binary(max_size=60), min_size=1, max_size=5))
def test_receiver_survives_random_datagrams(datagrams):
    with RobotReceiver(3, KEY, LOOPBACK, **SAME_CLOCK) as r, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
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
        tx_sock.sendto(raw_packet(tag=bytes(16)), rx.address)
        drain(rx, 1)
    assert any("bad tag" in r.getMessage() and r.levelno == logging.DEBUG
               for r in caplog.records)


# ----------------------------------------------------------------------------- sender -> receiver


def test_twists_arrive(rx, clock):
    with sender_for(rx, ttl_s=0.25) as tx:
        assert tx.signed
        assert tx.send([3], [[0.5, -0.2, 0.1]]) == 1
        cmd = poll_until(rx, lambda c: c.state == "active")
        first = int(tx.last_stamps([3])[0])
        assert cmd.state == "active" and cmd.stamp == first and cmd.age_s == 0.0
        assert abs(first - time.time_ns() // 1000) < 1_000_000  # the wall clock, in us
        np.testing.assert_array_equal(cmd.twist, np.float32([0.5, -0.2, 0.1]))
        tx.send(np.array([3]), np.array([[0.0, 0.3, 0.0]]))
        cmd = poll_until(rx, lambda c: c.stamp != first)
        assert cmd.twist.tolist() == pytest.approx([0.0, 0.3, 0.0]) and cmd.stamp > first
        assert tx.sent == 2 and tx.send_errors == 0


def test_stamps_increase_per_robot_even_within_one_microsecond():
    wall = FakeWall(1_000_000)
    sock = FlakySocket(down=False)
    tx = CommandSender({1: ("10.0.0.1", 9), 2: ("10.0.0.2", 9)}, KEY, sock=sock, clock_us=wall)
    tx.send([1, 2], np.zeros((2, 3)))
    tx.send([1], np.zeros((1, 3)))
    tx.estop(repeat=2)
    stamps = [(decode(d, KEY).robot_id, decode(d, KEY).stamp) for d, _ in sock.packets]
    assert [s for r, s in stamps if r == 1] == [1_000_000, 1_000_001, 1_000_002, 1_000_003]
    assert [s for r, s in stamps if r == 2] == [1_000_000, 1_000_001, 1_000_002]


def test_ttl_expires_with_the_fake_clock(rx, clock):
    with sender_for(rx, ttl_s=0.3) as tx:
        tx.send([3], [[1.0, 0.0, 0.0]])
        assert poll_until(rx, lambda c: c.state == "active").twist.tolist() == [1.0, 0.0, 0.0]
        clock.t += 0.299
        cmd = rx.poll()
        assert cmd.state == "active" and cmd.twist[0] == 1.0 and cmd.age_s == pytest.approx(0.299)
        clock.t += 0.002
        cmd = rx.poll()
        assert cmd.state == "expired" and cmd.twist.tolist() == [0.0, 0.0, 0.0]
        assert cmd.age_s == pytest.approx(0.301)
        # A new command revives it; its ttl counts from its own reception.
        tx.send([3], [[0.0, 0.0, 2.0]])
        cmd = poll_until(rx, lambda c: c.state == "active")
        assert cmd.twist.tolist() == [0.0, 0.0, 2.0]


def test_ttl_expires_in_real_time():
    with RobotReceiver(3, KEY, LOOPBACK, **SAME_CLOCK) as r, sender_for(r, ttl_s=0.05) as tx:
        tx.send([3], [[0.2, 0.0, 0.0]])
        assert poll_until(r, lambda c: c.state == "active").state == "active"
        time.sleep(0.08)
        cmd = r.poll()
        assert cmd.state == "expired" and not cmd.twist.any()


def test_old_and_duplicate_stamps_are_dropped(rx, tx_sock):
    now = time.time_ns() // 1000

    def send(stamp, vx):
        tx_sock.sendto(raw_packet(stamp=stamp, twist=(vx, 0, 0)), rx.address)

    send(now, 1.0)
    send(now, 2.0)  # duplicate
    send(now - 1, 3.0)  # old
    send(now + 1, 4.0)
    send(now - 500, 5.0)  # old
    cmd = drain(rx, 5)
    assert rx.rejected == {"duplicate_stamp": 1, "old_stamp": 2}
    assert rx.accepted == 2
    assert cmd.stamp == now + 1 and cmd.twist[0] == 4.0


def test_packet_for_another_robot_is_rejected(rx):
    with CommandSender({4: ("127.0.0.1", rx.address[1])}, KEY) as tx:
        tx.send([4], [[1.0, 0.0, 0.0]])
        cmd = drain(rx, 1)
    assert rx.rejected == {"other_robot": 1} and cmd.state == "idle"


def test_estop_latches_until_resume(rx, clock):
    with sender_for(rx) as tx:
        tx.send([3], [[1.0, 0.0, 0.0]])
        assert poll_until(rx, lambda c: c.state == "active").state == "active"
        assert tx.estop() == 3
        cmd = poll_until(rx, lambda c: c.state == "estop")
        assert cmd.state == "estop" and cmd.twist.tolist() == [0, 0, 0] and rx.estopped
        drain(rx, 4)
        assert rx.accepted == 4 and not rx.rejected  # the three repeats have their own stamps
        # Ordinary commands do not clear it, however new, and time does not either.
        for _ in range(3):
            tx.send([3], [[0.7, 0.0, 0.0]])
        cmd = drain(rx, 7)
        assert cmd.state == "estop" and not cmd.twist.any()
        assert cmd.stamp == int(tx.last_stamps([3])[0])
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
    now = time.time_ns() // 1000
    tx_sock.sendto(raw_packet(stamp=now, flags=FLAG_ESTOP), rx.address)
    tx_sock.sendto(raw_packet(stamp=now + 1, twist=(1.0, 0.0, 0.0)), rx.address)
    tx_sock.sendto(raw_packet(stamp=now + 2, flags=FLAG_RESUME), rx.address)
    cmd = drain(rx, 3)
    assert cmd.state == "active" and cmd.stamp == now + 2 and not cmd.twist.any()


def test_a_late_estop_is_still_obeyed(rx, tx_sock):
    # Stopping is always safe: an E-STOP overtaken by a newer command still latches.
    now = time.time_ns() // 1000
    tx_sock.sendto(raw_packet(stamp=now + 11, twist=(1.0, 0.0, 0.0)), rx.address)
    tx_sock.sendto(raw_packet(stamp=now + 10, flags=FLAG_ESTOP), rx.address)
    cmd = drain(rx, 2)
    assert cmd.state == "estop" and cmd.stamp == now + 11 and not rx.rejected
    # ...but an old RESUME is dropped like any old packet.
    tx_sock.sendto(raw_packet(stamp=now + 9, flags=FLAG_RESUME), rx.address)
    cmd = drain(rx, 3)
    assert cmd.state == "estop" and rx.rejected == {"old_stamp": 1}


# ----------------------------------------------------------------------------- an attacker


def test_forged_and_wrongly_signed_packets_never_move_the_robot(rx, tx_sock):
    for forged in (raw_packet(twist=(0.5, 0, 0), key=OTHER_KEY),
                   raw_packet(twist=(0.5, 0, 0), tag=bytes(16)),
                   raw_packet(twist=(0.5, 0, 0), key=INSECURE)):
        tx_sock.sendto(forged, rx.address)
    cmd = drain(rx, 3)
    assert cmd.state == "idle" and rx.accepted == 0 and rx.rejected == {"bad_tag": 3}


def test_a_replayed_packet_never_moves_the_robot_even_after_a_receiver_restart(clock):
    """A captured packet: replayed at once (old), and to a restarted robot (no memory of the
    stamps), 50 ms or 2.1 s after the restart (issue 40, finding 7: right after a restart it
    was obeyed for its TTL): it is stamped before the receiver's start plus its margin. The
    fleet's own packets, stamped after the restart, get through."""
    wall = FakeWall(time.time_ns() // 1000)
    sniffed: list[bytes] = []

    class Tap:  # the fleet's socket, as a sniffer on the network sees it
        def __init__(self):
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

        def sendto(self, data, address):
            sniffed.append(data)
            return self.sock.sendto(data, address)

    tap = Tap()
    with RobotReceiver(3, KEY, LOOPBACK, clock=clock, clock_us=wall, **SAME_CLOCK) as r, \
            sender_for(r, sock=tap, clock_us=wall) as tx, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as attacker:
        wall.us += 1000
        tx.send([3], [[0.5, 0, 0]])
        tx.send([3], [[0.0, 0, 0]])  # the fleet stopped the robot
        cmd = drain(r, 2)
        assert cmd.twist.tolist() == [0, 0, 0]
        attacker.sendto(sniffed[0], r.address)  # replay the moving command
        cmd = drain(r, 3)
        assert not cmd.twist.any() and r.rejected == {"old_stamp": 1}
    for later_us in (50_000, 2_100_000):
        wall.us += later_us  # the robot restarts: a clean state, the default start margin
        with RobotReceiver(3, KEY, LOOPBACK, clock=clock, clock_us=wall) as restarted, \
                socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as attacker:
            assert restarted.not_before_us == wall.us + 250_000
            for packet in sniffed:
                attacker.sendto(packet, restarted.address)
            cmd = drain(restarted, len(sniffed))
            assert cmd.state == "idle" and restarted.accepted == 0
            assert restarted.rejected == {"before_start": len(sniffed)}, later_us
            # The fleet goes on: its packets are stamped after the restart and its margin.
            wall.us += 300_000
            with sender_for(restarted, clock_us=wall) as fleet:
                fleet.send([3], [[0.2, 0, 0]])
                cmd = drain(restarted, len(sniffed) + 1)
            assert cmd.state == "active" and cmd.twist[0] == pytest.approx(0.2)
    tap.sock.close()


def test_a_far_future_packet_locks_nobody_out(clock):
    """v1: one forged packet with seq 'now + 2^30' made the robot reject the fleet for good.
    Forged, it fails the tag; even signed (a sender whose clock is far off), it is outside the
    window and moves no stamp: the fleet's next packets get through."""
    with RobotReceiver(3, KEY, LOOPBACK, clock=clock, **SAME_CLOCK) as r, sender_for(r) as tx, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as attacker:
        far = time.time_ns() // 1000 + 2**40
        attacker.sendto(raw_packet(stamp=far, twist=(0.5, 0, 0), ttl_ms=1000, key=OTHER_KEY),
                        r.address)
        attacker.sendto(raw_packet(stamp=far, twist=(0.5, 0, 0), ttl_ms=1000), r.address)
        cmd = drain(r, 2)
        assert cmd.state == "idle"
        assert r.rejected == {"bad_tag": 1, "outside_window": 1}
        for _ in range(3):
            tx.send([3], [[0.1, 0, 0]])
        cmd = drain(r, 5)
        assert r.accepted == 3 and cmd.state == "active" and cmd.twist[0] == pytest.approx(0.1)


def test_an_unsigned_estop_is_obeyed_but_only_a_signed_resume_clears_it(rx, tx_sock):
    """Fail-safe: anyone may stop a robot (stopping is always safe), nobody but the fleet may
    make it move again."""
    with sender_for(rx) as tx:
        tx.send([3], [[0.3, 0, 0]])
        assert poll_until(rx, lambda c: c.state == "active").state == "active"
        tx_sock.sendto(raw_packet(flags=FLAG_ESTOP, key=OTHER_KEY), rx.address)
        cmd = drain(rx, 2)
        assert cmd.state == "estop" and rx.unsigned_estops == 1
        tx_sock.sendto(raw_packet(flags=FLAG_RESUME, key=OTHER_KEY), rx.address)  # refused
        tx_sock.sendto(raw_packet(twist=(0.5, 0, 0), key=OTHER_KEY), rx.address)
        cmd = drain(rx, 4)
        assert cmd.state == "estop" and rx.rejected == {"bad_tag": 3}
        # An unsigned E-STOP moved no stamp: the fleet's RESUME is not 'old'.
        tx.resume(repeat=1)
        cmd = poll_until(rx, lambda c: c.state != "estop")
        assert cmd.state == "active" and not rx.estopped
        # An unsigned E-STOP for another robot is not this robot's business.
        tx_sock.sendto(raw_packet(robot_id=4, flags=FLAG_ESTOP, key=OTHER_KEY), rx.address)
        cmd = drain(rx, 6)
        assert cmd.state != "estop"


def test_an_insecure_receiver_takes_unsigned_packets_and_says_so(caplog, clock):
    with caplog.at_level(logging.WARNING, logger="hw_bridge.command_link"):
        with RobotReceiver(3, INSECURE, LOOPBACK, clock=clock, **SAME_CLOCK) as r, \
                sender_for(r, key=INSECURE) as tx:
            assert not tx.signed
            tx.send([3], [[0.2, 0, 0]])
            assert poll_until(r, lambda c: c.state == "active").twist[0] == pytest.approx(0.2)
    warnings = [rec.getMessage() for rec in caplog.records if rec.levelno == logging.WARNING]
    assert any("INSECURE" in w and "robot 3" in w for w in warnings)
    assert any("INSECURE" in w and "[3]" in w for w in warnings)


# ----------------------------------------------------------------------------- the sender


def test_sender_validates_its_input():
    with CommandSender({1: ("127.0.0.1", 9), 2: ("127.0.0.1", 9)}, KEY) as tx:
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
        assert tx.sent == 0 and tx.last_stamps([1, 2]).tolist() == [0, 0]  # nothing consumed
        assert tx.send([], np.zeros((0, 3))) == 0
    with pytest.raises(ValueError, match="ttl_s"):
        CommandSender({1: ("127.0.0.1", 9)}, KEY, ttl_s=0.0)
    with pytest.raises(ValueError, match="ttl_s"):
        CommandSender({1: ("127.0.0.1", 9)}, KEY, ttl_s=70.0)
    with pytest.raises(ValueError, match=r"no key for robot\(s\) \[2\]"):
        CommandSender({1: ("127.0.0.1", 9), 2: ("127.0.0.1", 9)}, {1: KEY})


def test_send_to_a_closed_port_does_not_raise():
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(LOOPBACK)
    closed_port = probe.getsockname()[1]
    probe.close()
    with CommandSender({1: ("127.0.0.1", closed_port)}, KEY) as tx:
        for _ in range(5):  # ICMP port-unreachable replies come back between sends
            tx.send([1], [[0.1, 0.0, 0.0]])
            time.sleep(0.005)
        assert tx.estop() == 3
        assert tx.sent + tx.send_errors == 8


def test_failed_sends_are_counted_and_logged_not_raised(caplog):
    # Broadcasting without SO_BROADCAST fails with EACCES on a real socket.
    with CommandSender({1: ("255.255.255.255", 9), 2: ("127.0.0.1", 9)}, KEY) as tx:
        with caplog.at_level(logging.DEBUG, logger="hw_bridge.command_link"):
            assert tx.send([1, 2], np.zeros((2, 3))) == 1
            assert tx.send([1, 2], np.zeros((2, 3))) == 1
            assert tx.estop(repeat=2) == 2
    assert tx.send_errors == 4 and tx.sent == 4
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "robot 1" in warnings[0].getMessage()  # once per failure streak


class FlakySocket:
    """A socket whose sends fail while ``down``."""

    def __init__(self, down: bool = True):
        self.down = down
        self.packets: list[tuple[bytes, tuple]] = []

    def sendto(self, data, address):
        if self.down:
            raise ConnectionRefusedError("robot gone")
        self.packets.append((data, address))
        return len(data)


def test_injected_socket_and_recovery(caplog):
    sock = FlakySocket()
    wall = FakeWall(5_000_000)
    tx = CommandSender({7: ("10.0.0.7", 9007)}, KEY, ttl_s=0.1, sock=sock, clock_us=wall)
    with caplog.at_level(logging.INFO, logger="hw_bridge.command_link"):
        assert tx.send([7], [[0.1, 0.2, 0.3]]) == 0
        sock.down = False
        assert tx.send([7], [[0.1, 0.2, 0.3]]) == 1
    assert tx.send_errors == 1 and tx.sent == 1
    assert any("works again" in r.getMessage() for r in caplog.records)
    data, address = sock.packets[0]
    assert address == ("10.0.0.7", 9007)
    packet = decode(data, KEY)
    assert packet.robot_id == 7 and packet.stamp == 5_000_001 and packet.ttl_ms == 100


# ----------------------------------------------------------------------------- keys


def test_keygen_writes_a_private_key_and_refuses_to_replace_one(tmp_path):
    path = tmp_path / "fleet.key"
    proc = subprocess.run([sys.executable, "-m", "hw_bridge.keygen", str(path)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    key = load_key(path)
    assert len(key) == 32 and path.stat().st_mode & 0o777 == 0o600
    again = subprocess.run([sys.executable, "-m", "hw_bridge.keygen", str(path)],
                           capture_output=True, text=True, timeout=60)
    assert again.returncode == 2 and "exists" in again.stderr and load_key(path) == key
    assert write_key(path, force=True) != key and load_key(path) != key


@pytest.mark.parametrize("text, message", [
    ("", "64 hexadecimal digits"),
    ("zz" * 32, "64 hexadecimal digits"),
    ("ab" * 31, "64 hexadecimal digits"),
])
def test_a_bad_key_file_is_refused_without_quoting_it(tmp_path, text, message):
    path = tmp_path / "k"
    path.write_text(text)
    with pytest.raises(ValueError, match=message) as err:
        load_key(path)
    assert str(path) in str(err.value) and (not text or text not in str(err.value))
    with pytest.raises(ValueError, match="no such key file"):
        load_key(tmp_path / "missing.key")


# ----------------------------------------------------------------------------- CLI


def key_file(tmp_path) -> str:
    path = tmp_path / "fleet.key"
    path.write_text(KEY.hex() + "\n")
    path.chmod(0o600)
    return str(path)


def test_cli_runs_and_prints(capsys, tmp_path):
    assert receiver_cli.main(["--robot-id", "3", "--port", "0", "--host", "127.0.0.1",
                              "--key-file", key_file(tmp_path), "--rate", "200",
                              "--duration", "0.05"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("robot 3 listening on 127.0.0.1:")
    assert "idle" in out[1] and "rejected: none" in out[1]
    assert out[-1] == "accepted 0 packets, rejected 0"


def test_cli_json_reports_what_got_in_over_a_real_socket(tmp_path):
    """The receiver as its own process: a forged, a replayed and a far-future packet, then the
    fleet's; its JSON line says what it accepted and the last twist it applied."""
    port = _free_port()
    proc = subprocess.Popen([sys.executable, "-m", "hw_bridge.receiver", "--robot-id", "3",
                             "--port", str(port), "--host", "127.0.0.1", "--key-file",
                             key_file(tmp_path), "--rate", "200", "--duration", "2.0", "--json"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(0.6)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as attacker, \
                CommandSender({3: ("127.0.0.1", port)}, KEY) as tx:
            attacker.sendto(raw_packet(twist=(0.9, 0, 0), key=OTHER_KEY), ("127.0.0.1", port))
            attacker.sendto(raw_packet(stamp=time.time_ns() // 1000 + 2**40, twist=(0.9, 0, 0)),
                            ("127.0.0.1", port))
            tx.send([3], [[0.25, 0.0, 0.0]])
            sniffed = raw_packet(twist=(0.7, 0, 0))
            time.sleep(0.05)
            tx.send([3], [[0.0, 0.0, 0.5]])
            attacker.sendto(sniffed, ("127.0.0.1", port))  # older than the fleet's last
        out, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    report = json.loads(out.strip().splitlines()[-1])
    assert report["accepted"] == 2 and report["signed"]
    assert report["rejected"] == {"bad_tag": 1, "old_stamp": 1, "outside_window": 1}
    assert report["last_twist"] == [0.0, 0.0, 0.5]


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("args, message", [
    (["--robot-id", "70000", "--port", "0", "--insecure"], "robot id 70000 out of range"),
    (["--robot-id", "3", "--port", "70000", "--insecure"], "--port 70000: out of range"),
    (["--robot-id", "3", "--port", "0", "--host", "192.0.2.1", "--insecure"],
     "cannot listen on 192.0.2.1:0"),
    (["--robot-id", "3", "--port", "0"], "one of the arguments --key-file --insecure"),
    (["--robot-id", "3", "--port", "0", "--key-file", "/nonexistent/k"], "no such key file"),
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
                                  "--host", "127.0.0.1", "--insecure"]) == 2
    assert f"cannot listen on 127.0.0.1:{port}" in capsys.readouterr().err


def test_cli_ctrl_c_exits_zero(monkeypatch, capsys):
    def interrupt(_):
        raise KeyboardInterrupt

    monkeypatch.setattr(receiver_cli.RobotReceiver, "wait", lambda self, timeout: interrupt(0))
    assert receiver_cli.main(["--robot-id", "3", "--port", "0", "--host", "127.0.0.1",
                              "--insecure"]) == 0
    assert capsys.readouterr().out.splitlines()[-1].startswith("accepted 0")


def test_format_command_line():
    line = receiver_cli.format_command(
        1.5, Command(np.array([0.5, 0.0, -1.0]), "active", 12, 0.004), {"bad_tag": 2}
    )
    assert line == ("[    1.500] active  vx=+0.500 vy=+0.000 wz=-1.000 stamp=12 age=0.004s "
                    "rejected: bad_tag=2")


# ----------------------------------------------------------------------------- issue 40: floods,
# key files, the TTL cap

FLOODER = r"""
import hashlib, hmac, socket, struct, sys, time
port, rate, seconds, sources = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4])
socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(sources)]
for s in socks:
    s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
body = struct.pack("<4sBBHQHH3f", b"SGCL", 2, 0, 3, time.time_ns() // 1000 + 1000, 1000, 0,
                   0.9, 0.0, 0.0)
forged = body + hmac.new(bytes(range(32, 64)), body, hashlib.sha256).digest()[:16]  # not the key
target, sent, k = ("127.0.0.1", port), 0, 0
print("ready", flush=True)
t0 = time.monotonic()
end = t0 + seconds
while True:
    now = time.monotonic()
    if now >= end:
        break
    if sent > (now - t0) * rate:
        time.sleep(0.0002)
        continue
    for _ in range(50):
        try:
            socks[k % sources].sendto(forged, target)
            sent += 1
        except OSError:
            pass
        k += 1
print(sent, time.monotonic() - t0, flush=True)
"""


def flood(receiver: RobotReceiver, rate: float, seconds: float, *, sources: int = 1,
          wait: bool = True, hz: float = 50.0) -> dict:
    """The fleet sends robot 3 a command at `hz` while another process floods its port with
    forged commands (vx 0.9, signed with another key) at up to `rate` packets a second from
    `sources` sockets; the robot polls at `hz`, waiting on its socket between polls (the
    reference receiver) or sleeping. Returns what arrived and what was obeyed."""
    proc = subprocess.Popen([sys.executable, "-c", FLOODER, str(receiver.address[1]), str(rate),
                             str(seconds), str(sources)], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        sent = applied_forged = not_active = 0
        before = receiver.accepted
        with sender_for(receiver) as fleet:
            period = 1.0 / hz
            start = tick = time.monotonic()
            while time.monotonic() - start < seconds - 0.2:
                fleet.send([3], [[0.1, 0.0, 0.0]])
                sent += 1
                tick += period
                delay = tick - time.monotonic()
                if delay > 0:
                    (receiver.wait if wait else time.sleep)(delay)
                cmd = receiver.poll()
                applied_forged += bool(cmd.twist[0] > 0.5)
                not_active += cmd.state != "active"
        out, _ = proc.communicate(timeout=30)
    finally:
        proc.kill()
    time.sleep(0.05)
    receiver.poll()
    flooded, took = out.split()
    return {"sent": sent, "arrived": receiver.accepted - before, "forged_obeyed": applied_forged,
            "not_active": not_active, "flood_pps": int(flooded) / float(took),
            "rate_limited": receiver.rejected["rate_limited"],
            "bad_tag": receiver.rejected["bad_tag"], "rcvbuf": receiver.rcvbuf}


@pytest.mark.parametrize("wait, rcvbuf, sources", [
    (True, None, 1),            # the reference receiver: drains while it waits
    (False, None, 1),           # polls only, 50 Hz: the 4 MiB buffer carries the flood
    (True, 212992, 1),          # a stock Linux buffer (rmem_max 208 KiB), draining while waiting
    (True, None, 16),           # the flood spread over 16 sources
])
def test_real_commands_get_through_a_flood_of_forged_packets(wait, rcvbuf, sources, capsys):
    """Issue 40, finding 5: at 70k to 80k forged packets a second the kernel's buffer filled
    between two polls, 86 of 300 real commands arrived and the robot's command lapsed. Now each
    source has a budget (datagrams over it dropped before the HMAC), the buffer is larger and
    the receiver drains while it waits: at up to 100k forged packets a second (what this
    machine's flooder manages, reported), nearly every real command arrives, the command never
    lapses for long, and no forged one is obeyed."""
    kwargs = {} if rcvbuf is None else {"rcvbuf": rcvbuf}
    with RobotReceiver(3, KEY, LOOPBACK, **SAME_CLOCK, **kwargs) as r:
        if not wait and r.rcvbuf < 4 << 20:
            pytest.skip(f"a {r.rcvbuf}-byte receive buffer (net.core.rmem_max) cannot hold 20 ms "
                        f"of a 100k packets/s flood: only a receiver that drains while it "
                        f"waits keeps up")
        got = flood(r, 100_000, 2.0, sources=sources, wait=wait)
    with capsys.disabled():
        print(f"\nflood {got['flood_pps']:,.0f} pkt/s from {sources} source(s), "
              f"{'wait+poll' if wait else 'poll only'}, rcvbuf {got['rcvbuf']}: "
              f"{got['arrived']}/{got['sent']} real commands arrived "
              f"({got['arrived'] / got['sent']:.1%}), {got['rate_limited']:,} dropped unread, "
              f"{got['bad_tag']:,} refused by the tag")
    assert got["flood_pps"] > 20_000, got  # the flood happened (a loaded machine sends less)
    assert got["forged_obeyed"] == 0 and got["arrived"] <= got["sent"]
    assert got["arrived"] >= 0.9 * got["sent"], got
    assert got["not_active"] <= 0.05 * got["sent"], got  # the TTL (0.3 s) never lapsed for long
    assert got["rate_limited"] > 0


def test_a_source_over_its_budget_is_dropped_unread_and_others_are_not(clock):
    with RobotReceiver(3, KEY, LOOPBACK, clock=clock, source_rate=100, source_burst=10,
                       **SAME_CLOCK) as r, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as attacker, sender_for(r) as fleet:
        for _ in range(50):
            attacker.sendto(raw_packet(twist=(0.9, 0, 0), key=OTHER_KEY), r.address)
        fleet.send([3], [[0.1, 0, 0]])
        cmd = drain(r, 51)
        assert r.rejected == {"bad_tag": 10, "rate_limited": 40}  # 10 verified, 40 not read
        assert cmd.state == "active" and cmd.twist[0] == pytest.approx(0.1)
        clock.t += 0.0501  # 0.05 s at 100/s: five more for that source
        for _ in range(8):
            attacker.sendto(raw_packet(twist=(0.9, 0, 0), key=OTHER_KEY), r.address)
        drain(r, 59)
        assert r.rejected == {"bad_tag": 15, "rate_limited": 43}


def test_the_ttl_is_capped_at_one_second_in_the_protocol_and_the_config(tmp_path):
    """Issue 40, finding 7: `command.ttl_s` took up to 65 s, so a replayed or last command
    could drive a robot for a minute. The protocol now allows 1..1000 ms."""
    from hw_bridge.config import BridgeConfig

    assert MAX_TTL_MS == 1000
    with pytest.raises(CommandLinkError) as err:
        encode(CommandPacket(3, 1, ttl_ms=1001), KEY)
    assert err.value.reason == Reason.TTL_TOO_LONG
    with pytest.raises(CommandLinkError, match="ttl 65535 ms") as err:
        decode(raw_packet(ttl_ms=65535), KEY)
    assert err.value.reason == Reason.TTL_TOO_LONG
    with pytest.raises(ValueError, match="ttl_s"):
        CommandSender({3: ("127.0.0.1", 9)}, KEY, ttl_s=1.5)
    base = {"robots": [{"rigid_body": 1, "address": ["127.0.0.1", 9101]}],
            "command": {"insecure": True}}
    assert BridgeConfig.from_dict({**base, "command": {"insecure": True, "ttl_s": 1.0}}).ttl_s == 1.0
    for ttl in (1.5, 65.0):
        with pytest.raises(ValueError, match=f"command.ttl_s = {ttl}: between 0.02 and 1 s"):
            BridgeConfig.from_dict({**base, "command": {"insecure": True, "ttl_s": ttl}})


def _in_thread(fn, timeout: float = 5.0):
    """fn() in a thread; its exception, or a failure if it does not return in time (a FIFO
    that blocks the reader)."""
    import threading

    result: list = []

    def run():
        try:
            result.append(("ok", fn()))
        except BaseException as exc:  # noqa: BLE001
            result.append(("raised", exc))

    t = threading.Thread(target=run, daemon=True)
    t.start()
    t.join(timeout)
    assert result, f"{fn} did not return within {timeout} s"
    return result[0]


@pytest.mark.parametrize("kind", ["dev-zero", "fifo", "directory", "symlink-to-dev-zero",
                                  "symlink-to-fifo", "huge", "binary"])
def test_key_files_are_read_capped_from_regular_files_only(tmp_path, kind, capsys):
    """Issue 40, finding 6: `--key-file /dev/zero` raised MemoryError and a FIFO hung. Now a
    key file must be a regular file of at most 4 KiB; anything else is refused at once with one
    line naming the file, by the library and by the receiver's command line."""
    import os

    path = tmp_path / "k"
    if kind == "dev-zero":
        if not os.path.exists("/dev/zero"):
            pytest.skip("no /dev/zero")
        path = Path("/dev/zero")
    elif kind in ("fifo", "symlink-to-fifo"):
        fifo = tmp_path / "fifo"
        os.mkfifo(fifo)
        path = fifo if kind == "fifo" else tmp_path / "link"
        if kind == "symlink-to-fifo":
            path.symlink_to(fifo)
    elif kind == "directory":
        path.mkdir()
    elif kind == "symlink-to-dev-zero":
        path.symlink_to("/dev/zero")
    elif kind == "huge":
        path.write_text("ab" * 1_000_000)
    else:
        path.write_bytes(b"\xff\xfe" * 32)
    expected = {"dev-zero": "a character device", "fifo": "a FIFO", "directory": "a directory",
                "symlink-to-dev-zero": "a character device", "symlink-to-fifo": "a FIFO",
                "huge": "2000000 bytes", "binary": "64 hexadecimal digits"}[kind]
    how, exc = _in_thread(lambda: load_key(path))
    assert how == "raised" and isinstance(exc, ValueError), exc
    message = str(exc)
    assert message.startswith(f"{path}: ") and expected in message and "\n" not in message
    code = _in_thread(lambda: receiver_cli.main(["--robot-id", "3", "--port", "0", "--host",
                                                 "127.0.0.1", "--key-file", str(path)]))
    assert code == ("ok", 2)
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0] == f"error: {message}"
