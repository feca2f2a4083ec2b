"""The NatNet protocol: our frames against the official SDK's Python sample client (an
independent implementation), for every version we claim; malformed input; the Y-up edge."""

from __future__ import annotations

import contextlib
import io
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hw_bridge import natnet
from hw_bridge.client import MAX_DROP_KEYS, NatNetClient
from hw_bridge.mocap import Calibration, y_up_to_z_up, yaw_of


@pytest.fixture
def sdk():
    """The SDK's sample client, for the tests that decode with it (the others need no SDK)."""
    return pytest.importorskip("natnetsdk.NatNetClient")


def random_bodies(rng: np.random.Generator, m: int) -> natnet.RigidBodies:
    q = rng.normal(size=(m, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return natnet.RigidBodies(rng.permutation(np.arange(1, 3 * m + 1))[:m].astype(np.int32),
                              rng.normal(size=(m, 3)), q, rng.random(m) * 1e-3,
                              rng.random(m) < 0.7)


def sample_frame(version, rng, m=6) -> tuple[bytes, natnet.RigidBodies]:
    bodies = random_bodies(rng, m)
    msg = natnet.build_frame(version, 4242, bodies, 123.456789,
                             marker_sets={"robot_01": rng.normal(size=(3, 3)),
                                          "all": rng.normal(size=(7, 3))},
                             labeled_markers=rng.normal(size=(5, 3)), clock_ticks=987654321,
                             transmit_ticks=987659999, timecode=17)
    return msg, bodies


def sdk_decode(sdk, payload: bytes, version):
    client = sdk.NatNetClient()
    with contextlib.redirect_stdout(io.StringIO()):
        used, data = client._NatNetClient__unpack_mocap_data(payload, len(payload), *version)
    return used, data


@pytest.mark.parametrize("version", natnet.SUPPORTED_VERSIONS)
def test_sdk_sample_client_decodes_our_frames_to_the_same_values(version, sdk):
    rng = np.random.default_rng(sum(version))
    msg, bodies = sample_frame(version, rng)
    m = natnet.split_message(msg)
    assert m.message_id == natnet.NAT_FRAMEOFDATA
    used, data = sdk_decode(sdk, m.payload, version)
    assert used == len(m.payload)  # it read exactly our frame, no more, no less
    rbs = data.rigid_body_data.rigid_body_list
    assert [r.id_num for r in rbs] == bodies.ids.tolist()
    f32 = np.float32
    np.testing.assert_array_equal(np.array([r.pos for r in rbs], f32),
                                  bodies.position.astype(f32))
    np.testing.assert_array_equal(np.array([r.rot for r in rbs], f32),
                                  bodies.quaternion.astype(f32))
    np.testing.assert_array_equal(np.array([r.error for r in rbs], f32),
                                  bodies.mean_error.astype(f32))
    assert [r.tracking_valid for r in rbs] == bodies.tracking_valid.tolist()
    assert data.prefix_data.frame_number == 4242
    assert data.suffix_data.timestamp == 123.456789
    assert data.suffix_data.timecode == 17
    assert data.suffix_data.stamp_transmit == 987659999
    assert data.labeled_marker_data.get_labeled_marker_count() == 5
    assert data.marker_set_data.get_marker_set_count() == 2

    ours = natnet.parse_frame(m.payload, version)
    assert ours.frame_number == 4242 and ours.timestamp == 123.456789
    np.testing.assert_array_equal(ours.rigid_bodies.ids, bodies.ids)
    np.testing.assert_array_equal(ours.rigid_bodies.position.astype(f32),
                                  bodies.position.astype(f32))
    np.testing.assert_array_equal(ours.rigid_bodies.quaternion.astype(f32),
                                  bodies.quaternion.astype(f32))
    np.testing.assert_array_equal(ours.rigid_bodies.tracking_valid, bodies.tracking_valid)
    assert ours.stamp_transmit == 987659999 and ours.labeled_markers == 5
    assert ours.marker_sets == 2


def test_41_byte_counts_are_what_the_sections_hold():
    rng = np.random.default_rng(0)
    msg, bodies = sample_frame((4, 1), rng, m=3)
    payload = natnet.split_message(msg).payload
    # frame number, then the marker sets' count and byte count
    count, size = struct.unpack_from("<ii", payload, 4)
    assert count == 2
    sets = payload[12:12 + size]
    assert sets.startswith(b"robot_01\0") and len(sets) == 9 + 4 + 36 + 4 + 4 + 84
    # the 3.x layout of the same frame is shorter by the byte counts (and the assets section)
    msg3, _ = sample_frame((3, 1), np.random.default_rng(0), m=3)
    # 8 byte counts (one per section, assets included), the assets count, the precision stamp
    assert len(msg) - len(msg3) == 4 * 8 + 4 + 8


@pytest.mark.parametrize("version", [(3, 0), (4, 1)])
def test_parsing_a_frame_as_the_wrong_version_is_refused(version):
    other = (4, 1) if version == (3, 0) else (3, 0)
    msg, _ = sample_frame(version, np.random.default_rng(1))
    # A frame does not carry its version: the wrong layout is caught by what it then reads
    # (a count or size the rest cannot hold), and the error says where.
    with pytest.raises(natnet.NatNetError, match=r"at byte \d+: .*(needs|not plausible)|"
                                                  r"at byte \d+ is not plausible"):
        natnet.parse_frame(natnet.split_message(msg).payload, other)


def test_server_info_round_trip_and_the_sdk_reads_it(sdk):
    info = natnet.ServerInfo("Motive", (3, 1, 2, 0), (4, 1, 0, 0), 10_000_000, 1511, False,
                             "239.255.42.99")
    msg = natnet.split_message(natnet.build_server_info(info))
    assert natnet.parse_server_info(msg.payload) == info
    client = sdk.NatNetClient()
    with contextlib.redirect_stdout(io.StringIO()):
        client._NatNetClient__unpack_server_info(msg.payload, len(msg.payload), 0, 0)
    assert client.get_application_name() == "Motive"
    assert client.get_server_version()[:2] == [3, 1]
    assert client.get_nat_net_version_server()[:2] == [4, 1]


def test_connect_carries_the_requested_version():
    msg = natnet.split_message(natnet.build_connect((3, 1)))
    assert msg.message_id == natnet.NAT_CONNECT and natnet.parse_connect(msg.payload) == (3, 1)


# -- malformed input ---------------------------------------------------------------------------


@pytest.mark.parametrize("version", natnet.SUPPORTED_VERSIONS)
def test_every_truncation_of_a_frame_is_refused_with_a_reason(version):
    msg, _ = sample_frame(version, np.random.default_rng(2), m=3)
    payload = natnet.split_message(msg).payload
    for cut in range(len(payload)):
        with pytest.raises(natnet.NatNetError,
                           match=r"^(truncated at byte \d+: \w|marker set name at byte \d+)"):
            natnet.parse_frame(payload[:cut], version)


def test_header_size_mismatch_and_short_datagrams():
    msg, _ = sample_frame((4, 1), np.random.default_rng(3))
    with pytest.raises(natnet.NatNetError, match="header says"):
        natnet.split_message(msg + b"\0")
    with pytest.raises(natnet.NatNetError, match="header says"):
        natnet.split_message(msg[:-1])
    with pytest.raises(natnet.NatNetError, match="shorter than the 4-byte header"):
        natnet.split_message(b"\x07")


@pytest.mark.parametrize("bad", [-1, 10**6, 2**31 - 1])
def test_implausible_counts_are_refused(bad):
    msg, _ = sample_frame((3, 1), np.random.default_rng(4), m=2)
    payload = bytearray(natnet.split_message(msg).payload)
    struct.pack_into("<i", payload, 4, bad)  # the marker-set count
    with pytest.raises(natnet.NatNetError, match="count"):
        natnet.parse_frame(bytes(payload), (3, 1))


def test_a_wrong_41_byte_count_is_refused():
    msg, _ = sample_frame((4, 1), np.random.default_rng(5), m=2)
    payload = bytearray(natnet.split_message(msg).payload)
    count, size = struct.unpack_from("<ii", payload, 4)
    # find the rigid-body section: after the marker sets and the legacy markers
    rb_at = 12 + size + 8
    struct.pack_into("<i", payload, rb_at + 4, 37)  # not 2 x 38
    with pytest.raises(natnet.NatNetError, match="rigid bodies: byte count"):
        natnet.parse_frame(bytes(payload), (4, 1))


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=600), st.sampled_from(natnet.SUPPORTED_VERSIONS))
def test_random_bytes_never_raise_anything_but_natnet_error(data, version):
    try:
        natnet.parse_frame(data, version)
    except natnet.NatNetError:
        pass
    try:
        natnet.split_message(data)
    except natnet.NatNetError:
        pass


@settings(max_examples=200, deadline=None)
@given(st.data())
def test_flipped_bytes_in_a_frame_never_crash_the_client(data):
    version = data.draw(st.sampled_from(natnet.SUPPORTED_VERSIONS))
    msg, _ = sample_frame(version, np.random.default_rng(6), m=3)
    raw = bytearray(msg)
    for _ in range(data.draw(st.integers(1, 8))):
        k = data.draw(st.integers(0, len(raw) - 1))
        raw[k] = data.draw(st.integers(0, 255))
    client = NatNetClient(version=version)
    try:
        client.version = version
        client.handle(bytes(raw), 0.0)  # parsed or dropped, never raised
        assert client.stats["frames"] + sum(
            v for k, v in client.stats.items() if k.startswith(("dropped", "other"))) == 1
    finally:
        client.close()


def test_client_counts_drop_reasons():
    client = NatNetClient(version=(4, 1))
    client.version = (4, 1)
    try:
        msg, _ = sample_frame((4, 1), np.random.default_rng(7))
        assert client.handle(msg, 1.0) is not None
        assert client.handle(msg, 1.1) is None  # the same frame number again
        assert client.handle(msg[:40], 1.2) is None
        assert client.handle(b"garbage", 1.3) is None
        assert client.stats["frames"] == 1
        assert client.stats["dropped: out of order or repeated frame number"] == 1
        assert sum(v for k, v in client.stats.items() if k.startswith("dropped")) == 3
        assert len(client.take()) == 1 and client.take() == []
    finally:
        client.close()


# -- Motive's Y-up frame -> the grid's z-up world ------------------------------------------


def test_y_up_axes_map_to_z_up():
    p, q = y_up_to_z_up(np.array([[1.0, 2.0, 3.0]]), np.array([[0.0, 0.0, 0.0, 1.0]]))
    np.testing.assert_allclose(p, [[1.0, -3.0, 2.0]])  # Motive's up (y) is our z
    np.testing.assert_allclose(np.abs(q), [[0, 0, 0, 1]], atol=1e-12)


@pytest.mark.parametrize("theta", [0.3, -1.2, 2.9])
def test_rotation_about_motives_up_axis_is_yaw(theta):
    # A rigid body turned by theta about Motive's +y (up) is turned by theta about our +z.
    q_motive = np.array([[0.0, np.sin(theta / 2), 0.0, np.cos(theta / 2)]])
    _, q = y_up_to_z_up(np.zeros((1, 3)), q_motive)
    np.testing.assert_allclose(yaw_of(q), [theta], atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(st.floats(-5, 5), st.floats(-5, 5), st.floats(-3.1, 3.1), st.floats(-180, 180),
       st.floats(-3, 3), st.floats(-3, 3), st.sampled_from(["y", "z"]), st.floats(-1, 1))
def test_calibration_round_trip(x, y, yaw, cal_yaw, ox, oy, up, yaw_offset):
    cal = Calibration(offset=(ox, oy, 0.1), yaw_deg=cal_yaw, up_axis=up)
    pose = np.array([[x, y, yaw]])
    p, q = cal.to_mocap(pose, z=0.07, yaw_offset=yaw_offset)
    back = cal.to_world(p, q, yaw_offset=yaw_offset)
    np.testing.assert_allclose(back[:, :2], pose[:, :2], atol=1e-9)
    assert abs(np.angle(np.exp(1j * (back[0, 2] - yaw)))) < 1e-9


def test_calibration_rejects_bad_values():
    with pytest.raises(ValueError, match="up_axis"):
        Calibration(up_axis="x")
    with pytest.raises(ValueError, match="offset"):
        Calibration(offset=(0.0, float("nan"), 0.0))


def _numbered(number: int, version=(4, 1), x: float = 0.0) -> bytes:
    bodies = natnet.RigidBodies(np.array([1], np.int32), np.array([[x, 0.0, 0.0]]),
                                np.array([[0.0, 0.0, 0.0, 1.0]]), np.zeros(1), np.ones(1, bool))
    return natnet.build_frame(version, number, bodies, 0.0)


def test_one_frame_number_far_ahead_costs_no_real_frame_and_raises_the_alarm():
    """A forged (or glitched) frame numbered 999 ahead used to make the client drop the next
    999 real frames (the watchdog held every robot for 8.3 s); then it followed the odd one
    after 3 frames. Now a number further ahead than time allows is dropped, never followed,
    and it raises the alarm: a forger cannot hold the real stream back, and is seen."""
    client = NatNetClient(version=(4, 1))
    client.version = (4, 1)
    try:
        assert client.handle(_numbered(100), 0.00) is not None
        assert client.handle(_numbered(1099), 0.01) is None  # 999 ahead in 10 ms
        assert client.alarm.startswith("NatNet frame number jumped from 100 to 1099 in 10.0 ms")
        kept = [client.handle(_numbered(n), 0.01 * (n - 100)) is not None
                for n in range(101, 110)]
        assert all(kept) and client.stats["dropped: frame number too far ahead"] == 1
        # An ordinary reordering drops only the late frame, and raises nothing by itself.
        quiet = NatNetClient(version=(4, 1))
        quiet.version = (4, 1)
        try:
            for n, t in ((1, 0.0), (3, 0.01), (2, 0.011), (4, 0.02)):
                quiet.handle(_numbered(n), t)
            assert quiet.stats["frames"] == 3 and not quiet.alarm
            # After a blackout, the numbers may run ahead as far as time allows.
            assert quiet.handle(_numbered(4 + 240), 2.02) is not None and not quiet.alarm
        finally:
            quiet.close()
    finally:
        client.close()


def test_a_second_stream_from_the_servers_own_address_and_port_raises_the_alarm():
    """Issue 40, finding 1, with a forger who can spoof the server's address and port (raw
    sockets): copies of one frame, numbered just ahead of the real stream, interleave with it.
    The real frames then go back in number (or repeat a number with other contents): two
    streams, the alarm, within a few frames."""
    real = [_numbered(n, x=0.001 * n) for n in range(1000, 1010)]
    for forged_numbers, expected in (
            (range(1001, 1011), "second NatNet stream: two different frames numbered"),
            (range(1005, 1015), "second NatNet stream: frame numbers went back 3 times")):
        client = NatNetClient(version=(4, 1))
        client.version = (4, 1)
        try:
            t = 0.0
            for k, n in enumerate(forged_numbers):
                client.handle(real[k], t, ("127.0.0.1", 1511))
                client.handle(_numbered(n, x=5.0), t + 0.002, ("127.0.0.1", 1511))
                t += 1 / 120
                if client.alarm:
                    break
            assert client.alarm.startswith(expected), client.alarm
            assert k <= 4, k  # within 5 real frames (40 ms at 120 Hz)
        finally:
            client.close()


def test_datagrams_from_anywhere_but_the_servers_data_port_are_dropped():
    """Issue 40, finding 1: a local process with no key sent copies of a frame from
    127.0.0.1 on another port; the client checked the address only, and followed it. Frames now
    come from the server's data port only (Motive streams from it, unicast and multicast;
    replies come from its command port); a few from anywhere else raise the alarm, naming the
    source."""
    client = NatNetClient(server="127.0.0.1", version=(4, 1))
    client.version = (4, 1)
    try:
        assert client.expected_source == ("127.0.0.1", 1511)
        assert client.handle(_numbered(5), 0.0, ("10.0.0.66", 1511)) is None
        assert client.handle(_numbered(6), 0.0, ("127.0.0.1", 1511)) is not None
        assert client.handle(_numbered(7), 0.01, ("127.0.0.1", 1510)) is None  # command port
        assert client.stats["dropped: not from the configured server"] == 2 and not client.alarm
        # Replies (not frames) from the command port are the server's.
        client.handle(natnet.build_response("Bitstream,4.1"), 0.02, ("127.0.0.1", 1510))
        assert client.stats["other messages (3)"] == 1
        assert client.handle(_numbered(8), 0.03, ("127.0.0.1", 40123)) is None
        assert client.alarm == ("spoofed or second NatNet stream: 3 frames from 10.0.0.66:1511 "
                                "and 2 more sources, not the server's 127.0.0.1:1511: tracking "
                                "is not trusted")
        assert client.foreign == {("10.0.0.66", 1511): 1, ("127.0.0.1", 1510): 1,
                                  ("127.0.0.1", 40123): 1}
    finally:
        client.close()
    by_name = NatNetClient(server="localhost", version=(4, 1))  # a host name, resolved once
    try:
        assert by_name.source == "127.0.0.1"
    finally:
        by_name.close()
    multicast_from_elsewhere = NatNetClient(server="10.0.0.2", source="10.0.0.3",
                                            source_port=4000, version=(4, 1))
    multicast_from_elsewhere.version = (4, 1)
    try:
        assert multicast_from_elsewhere.handle(_numbered(5), 0.0, ("10.0.0.2", 1511)) is None
        assert multicast_from_elsewhere.handle(_numbered(6), 0.0, ("10.0.0.3", 1511)) is None
        assert multicast_from_elsewhere.handle(_numbered(7), 0.0, ("10.0.0.3", 4000)) is not None
        # The server info's data port does not override an explicit source_port.
        multicast_from_elsewhere._use(natnet.ServerInfo("Motive", (3, 1, 0, 0), (4, 1, 0, 0),
                                                        data_port=1999))
        assert multicast_from_elsewhere.expected_source == ("10.0.0.3", 4000)
    finally:
        multicast_from_elsewhere.close()
    announced = NatNetClient(version=(4, 1))
    try:  # Motive streaming from another data port says so in its server info
        announced._use(natnet.ServerInfo("Motive", (3, 1, 0, 0), (4, 1, 0, 0), data_port=1999))
        assert announced.expected_source == ("127.0.0.1", 1999)
    finally:
        announced.close()


def test_drop_counters_stay_bounded_whatever_arrives():
    client = NatNetClient(version=(4, 1))
    client.version = (4, 1)
    rng = np.random.default_rng(11)
    try:
        for k in range(3000):
            kind = k % 3
            if kind == 0:
                data = rng.bytes(int(rng.integers(0, 200)))
            elif kind == 1:  # a valid header with any message id and a lying size
                data = struct.pack("<HH", int(rng.integers(0, 65536)), int(rng.integers(0, 65536)))
                data += rng.bytes(int(rng.integers(0, 64)))
            else:  # a frame cut anywhere
                msg, _ = sample_frame((4, 1), rng, m=3)
                data = msg[: int(rng.integers(4, len(msg)))]
            client.handle(data, 0.0, ("127.0.0.1", 1511))
        keys = [k for k in client.stats if k != "frames"]
        assert len(keys) <= MAX_DROP_KEYS + 16, keys
        assert not any(any(c.isdigit() for c in k.split("(")[0]) for k in keys), keys
        assert sum(client.stats.values()) == 3000
    finally:
        client.close()


def test_a_body_whose_quaternion_is_no_rotation_is_not_tracked():
    """Issue 40, finding 7: an all-zero quaternion was a valid pose. A body whose quaternion is
    not of unit length (within 1 %), or NaN, is not tracked, whatever its flag says; `no_pose`
    tells it from a body the server itself reported lost."""
    q = np.array([[0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 2.0],
                  [np.nan, 0.0, 0.0, 1.0], [0.0, 0.6, 0.0, 0.795], [0.0, 0.0, 0.0, 1.0]])
    flags = np.array([True, True, True, True, True, False])
    bodies = natnet.RigidBodies(np.arange(1, 7, dtype=np.int32), np.zeros((6, 3)), q,
                                np.zeros(6), flags)
    for version in natnet.SUPPORTED_VERSIONS:
        msg = natnet.split_message(natnet.build_frame(version, 1, bodies, 0.0))
        parsed = natnet.parse_frame(msg.payload, version).rigid_bodies
        assert parsed.tracking_valid.tolist() == [True, False, False, False, True, False]
        assert parsed.no_pose.tolist() == [False, True, True, True, False, False]
