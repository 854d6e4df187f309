"""Wire formats of the real-robot driver: RDT (force sensor) and simple_message (robot).

Property-based (hypothesis): round trips, every truncation / extension rejected, arbitrary bytes
only ever raise ProtocolError, and the stream framer gives the same messages however the stream
is split.
"""

from __future__ import annotations

import contextlib
import math
import struct

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from surftrack_env.driver import errors, rdt
from surftrack_env.driver import simple_message as sm
from surftrack_env.driver.errors import DriverConfigError, FramingError, ProtocolError

FAST = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])

u32 = st.integers(0, rdt.U32_MAX)
i32 = st.integers(rdt.I32_MIN, rdt.I32_MAX)
f32 = st.floats(width=32, allow_nan=False, allow_infinity=True)
f32_finite = st.floats(width=32, allow_nan=False, allow_infinity=False)


# =============================================================================================
# Errors


def test_errors_inherit_the_builtin_they_refine():
    assert issubclass(errors.DriverError, RuntimeError)
    assert issubclass(errors.ProtocolError, ValueError)
    assert issubclass(errors.FramingError, errors.ProtocolError)
    assert issubclass(errors.DriverConfigError, ValueError)
    assert issubclass(errors.SensorTimeout, TimeoutError)
    assert issubclass(errors.RobotTimeout, TimeoutError)
    assert issubclass(errors.RobotConnectionLost, ConnectionError)
    assert issubclass(errors.SensorUnreachable, ConnectionError)
    for cls in (
        errors.SensorStatusError,
        errors.RobotReplyError,
        errors.SafetyStop,
        errors.SensorTimeout,
        errors.RobotConnectionLost,
    ):
        assert issubclass(cls, errors.DriverError)


def test_a_link_failure_ends_a_run_with_the_stop_it_names():
    """Each link error declares its stop reason where it is defined; a run's stop is read from
    it, and an error of no declared reason is not mistaken for a link failure."""
    from surftrack_env.driver.safety import StopReason
    from surftrack_env.driver.stages import stop_reason_for

    named = {
        errors.SensorUnreachable("x"): StopReason.SENSOR_LOST,
        errors.RobotConnectionLost("x"): StopReason.ROBOT_LOST,
        errors.RobotTimeout("x"): StopReason.ROBOT_TIMEOUT,
        errors.RobotReplyError("x", reply_code=2, sequence=7): StopReason.ROBOT_FAILURE,
        errors.SafetyStop("x", status=None): StopReason.ROBOT_STATUS,
    }
    for exc, reason in named.items():
        assert stop_reason_for(exc) == (reason, "x")
    for name in errors.__all__:  # every declared reason is a StopReason
        declared = getattr(errors, name).stop_reason
        assert declared is None or StopReason(declared).value == declared
    assert stop_reason_for(errors.DriverConfigError("bad"))[0] is StopReason.CONTROLLER_ERROR
    with pytest.raises(errors.SensorTimeout):  # no reason of its own: not a run's stop
        stop_reason_for(errors.SensorTimeout("late"))


# =============================================================================================
# RDT


def test_rdt_request_bytes_are_big_endian():
    assert rdt.encode_request(rdt.RdtRequest.start()) == bytes.fromhex("1234000200000000")
    assert rdt.encode_request(rdt.RdtRequest.stop()) == bytes.fromhex("1234000000000000")
    assert rdt.encode_request(rdt.RdtRequest.bias(True)) == bytes.fromhex("12340042000000ff")
    assert rdt.encode_request(rdt.RdtRequest.set_filter(4)) == bytes.fromhex("1234008100000004")
    assert rdt.encode_request(rdt.RdtRequest.set_speed(10)) == bytes.fromhex("123400820000000a")


@pytest.mark.parametrize(
    ("command", "word", "argument"),
    [
        (rdt.RdtCommand.SET_SPEED, 0x000A000A, 10),
        (rdt.RdtCommand.SET_FILTER, 0x00040004, 4),
        (rdt.RdtCommand.BIAS, 0x00FF00FF, 0xFF),
        (rdt.RdtCommand.START, 0x00010002, 0x00010002),  # START keeps the whole count
    ],
)
def test_rdt_low_16_bits_decoding(command, word, argument):
    raw = struct.pack(">HHI", rdt.RDT_HEADER, command, word)
    req = rdt.decode_request(raw)
    assert req.command is command
    assert req.data == word
    assert req.argument == argument


request_strategy = st.one_of(
    st.builds(rdt.RdtRequest, st.sampled_from([rdt.RdtCommand.STOP]), u32),
    st.builds(
        rdt.RdtRequest,
        st.sampled_from(
            [rdt.RdtCommand.START, rdt.RdtCommand.START_BUFFERED, rdt.RdtCommand.START_MULTI_UNIT]
        ),
        u32,
    ),
    st.builds(rdt.RdtRequest, st.just(rdt.RdtCommand.BIAS), u32),
    st.builds(
        rdt.RdtRequest,
        st.just(rdt.RdtCommand.SET_FILTER),
        st.tuples(st.integers(0, 0xFFFF), st.integers(0, 6)).map(lambda t: (t[0] << 16) | t[1]),
    ),
    st.builds(
        rdt.RdtRequest,
        st.just(rdt.RdtCommand.SET_SPEED),
        st.tuples(st.integers(0, 0xFFFF), st.integers(1, 0xFFFF)).map(
            lambda t: (t[0] << 16) | t[1]
        ),
    ),
)


@FAST
@given(request_strategy)
def test_rdt_request_round_trip(req):
    raw = rdt.encode_request(req)
    assert len(raw) == rdt.REQUEST_SIZE
    assert rdt.decode_request(raw) == req


@FAST
@given(request_strategy, st.data())
def test_rdt_request_every_truncation_and_extension_rejected(req, data):
    raw = rdt.encode_request(req)
    for n in range(len(raw)):
        with pytest.raises(ProtocolError, match="8 bytes"):
            rdt.decode_request(raw[:n])
    extra = data.draw(st.binary(min_size=1, max_size=40))
    with pytest.raises(ProtocolError, match="long by"):
        rdt.decode_request(raw + extra)


def test_rdt_request_rejects_bad_header_command_and_arguments():
    with pytest.raises(ProtocolError, match="header"):
        rdt.decode_request(bytes.fromhex("3412000200000000"))
    with pytest.raises(ProtocolError, match="unknown RDT command"):
        rdt.decode_request(bytes.fromhex("1234077700000000"))
    with pytest.raises(ProtocolError, match="filter code"):
        rdt.decode_request(bytes.fromhex("1234008100000007"))
    with pytest.raises(ProtocolError, match="speed period"):
        rdt.decode_request(bytes.fromhex("1234008200050000"))  # low 16 bits are 0


@FAST
@given(st.binary(max_size=64))
def test_rdt_garbage_only_raises_protocol_error(raw):
    for decode in (rdt.decode_request, rdt.decode_record):
        with contextlib.suppress(ProtocolError):
            decode(raw)


record_strategy = st.builds(
    rdt.RdtRecord.from_counts,
    u32,
    u32,
    u32,
    st.tuples(i32, i32, i32, i32, i32, i32),
)


@FAST
@given(record_strategy)
def test_rdt_record_round_trip(rec):
    raw = rdt.encode_record(rec)
    assert len(raw) == rdt.RECORD_SIZE
    assert rdt.decode_record(raw) == rec


@FAST
@given(st.binary(min_size=36, max_size=36))
def test_rdt_every_36_bytes_decode_and_re_encode_identically(raw):
    assert rdt.encode_record(rdt.decode_record(raw)) == raw


@FAST
@given(record_strategy, st.binary(min_size=1, max_size=64))
def test_rdt_record_every_truncation_and_extension_rejected(rec, extra):
    raw = rdt.encode_record(rec)
    for n in range(len(raw)):
        with pytest.raises(ProtocolError, match=f"got {n} "):
            rdt.decode_record(raw[:n])
    with pytest.raises(ProtocolError, match="long by"):
        rdt.decode_record(raw + extra)


def test_rdt_record_golden_bytes_and_scaling():
    raw = struct.pack(">III6i", 7, 70, 0, 12_345, -20_000, 5, 100_000, -1, 0)
    rec = rdt.decode_record(raw)  # OptoForce defaults: 10 000 counts/N, 100 000 counts/N·m
    assert (rec.rdt_sequence, rec.ft_sequence, rec.status) == (7, 70, 0)
    assert rec.force_n == pytest.approx((1.2345, -2.0, 0.0005))
    assert rec.torque_nm == pytest.approx((1.0, -1e-5, 0.0))
    assert rec.ok
    assert len(rec.wrench) == 6
    ati = rdt.decode_record(raw, counts_per_n=1e6, counts_per_nm=1e6)
    assert ati.force_n[0] == pytest.approx(0.012345)


@FAST
@given(st.tuples(*[st.floats(-2e4, 2e4)] * 6))  # inside the i32 range
def test_rdt_from_wrench_quantises_to_counts(wrench):
    rec = rdt.RdtRecord.from_wrench(1, 1, 0, wrench)
    for value, got in zip(wrench[:3], rec.force_n, strict=True):
        assert abs(got - value) <= 0.5 / rdt.DEFAULT_COUNTS_PER_N + 1e-12
    for value, got in zip(wrench[3:], rec.torque_nm, strict=True):
        assert abs(got - value) <= 0.5 / rdt.DEFAULT_COUNTS_PER_NM + 1e-12


def test_rdt_encoding_saturates_at_i32():
    rec = rdt.RdtRecord.from_wrench(1, 1, 0, (1e9, -1e9, math.inf, -math.inf, math.nan, 0.0))
    assert rec.counts == (rdt.I32_MAX, rdt.I32_MIN, rdt.I32_MAX, rdt.I32_MIN, 0, 0)
    raw = rdt.encode_record(rec)
    assert rdt.decode_record(raw).counts == rec.counts
    with pytest.raises(ProtocolError, match="u32"):
        rdt.encode_record(rdt.RdtRecord.from_counts(2**32, 0, 0, (0,) * 6))
    with pytest.raises(DriverConfigError):
        rdt.RdtRecord.from_wrench(1, 1, 0, (0.0,) * 5)
    with pytest.raises(DriverConfigError):
        rdt.decode_record(raw, counts_per_n=0)


def test_rdt_filter_codes_map_to_cutoffs():
    assert rdt.cutoff_for_filter_code(4) == 15.0
    assert rdt.cutoff_for_filter_code(0) is None
    for code, hz in rdt.FILTER_CUTOFF_HZ.items():
        assert rdt.filter_code_for_cutoff(hz) == code
    with pytest.raises(DriverConfigError):
        rdt.cutoff_for_filter_code(7)
    with pytest.raises(DriverConfigError):
        rdt.filter_code_for_cutoff(20.0)
    with pytest.raises(DriverConfigError):
        rdt.RdtRequest.set_speed(0)
    with pytest.raises(DriverConfigError):
        rdt.RdtRequest.set_filter(9)


def test_rdt_sequence_newer_wraps():
    assert rdt.sequence_newer(2, 1)
    assert not rdt.sequence_newer(1, 1)
    assert not rdt.sequence_newer(1, 2)
    assert rdt.sequence_newer(0, rdt.U32_MAX)  # wrap-around
    assert rdt.sequence_newer(3, rdt.U32_MAX - 2)


# =============================================================================================
# simple_message

joints_strategy = st.lists(f32, min_size=0, max_size=sm.MAX_JOINTS)
tri = st.sampled_from(list(sm.TriState))

payload_strategy = st.one_of(
    st.builds(sm.JointPosition, i32, joints_strategy),
    st.builds(sm.JointTrajPt, i32, joints_strategy, f32, f32),
    st.builds(sm.RobotStatus, tri, tri, i32, tri, tri, i32, tri),
    st.builds(sm.JointFeedback, i32, i32, f32, joints_strategy, joints_strategy, joints_strategy),
)


@st.composite
def messages(draw):
    payload = draw(payload_strategy)
    comm = draw(st.sampled_from([sm.CommType.TOPIC, sm.CommType.SERVICE_REQUEST]))
    msg = sm.Message(payload.MSG_TYPE, comm, sm.ReplyCode.INVALID, payload)
    if draw(st.booleans()):
        code = draw(st.sampled_from(list(sm.ReplyCode)))
        msg = msg.reply(code, echo=draw(st.booleans()))
    if draw(st.integers(0, 9)) == 0:
        msg = sm.PING_REQUEST
    return msg


@FAST
@given(messages())
def test_simple_message_round_trip(msg):
    raw = sm.encode_message(msg)
    (length,) = struct.unpack_from("<i", raw)
    assert length == len(raw) - 4
    assert sm.decode_message(raw) == msg
    assert sm.encode_message(sm.decode_message(raw)) == raw


def test_simple_message_golden_bytes_little_endian():
    pt = sm.JointTrajPt(5, (0.5, -1.0), 0.25, 0.01)
    raw = sm.encode_message(sm.Message.request(pt))
    assert len(raw) == 4 + 12 + 52
    assert raw[:16] == struct.pack("<iiii", 64, 11, 2, 0)
    seq, *rest = struct.unpack("<i10fff", raw[16:])
    assert seq == 5
    assert rest[:3] == [0.5, -1.0, 0.0]
    assert rest[10] == pytest.approx(0.25)
    assert rest[11] == pytest.approx(0.01)
    assert sm.BODY_SIZE == {
        sm.MsgType.PING: 0,
        sm.MsgType.JOINT_POSITION: 44,
        sm.MsgType.JOINT_TRAJ_PT: 52,
        sm.MsgType.STATUS: 28,
        sm.MsgType.JOINT_FEEDBACK: 132,
    }
    assert [int(s) for s in sm.SpecialSequence] == [-1, -2, -3, -4]


def test_payloads_store_float32_and_pad_to_ten_joints():
    jp = sm.JointPosition(1, [0.1] * 6)
    assert len(jp.joints_rad) == 10
    assert jp.joints_rad[0] == struct.unpack("<f", struct.pack("<f", 0.1))[0]
    assert jp.joints_rad[6:] == (0.0,) * 4
    with pytest.raises(DriverConfigError):
        sm.JointPosition(1, [0.0] * 11)
    with pytest.raises(DriverConfigError):
        sm.JointPosition(2**31, [])
    with pytest.raises(DriverConfigError):
        sm.JointTrajPt(0, [1e39], 0.5, 0.01)  # not a float32
    with pytest.raises(DriverConfigError):
        sm.Message(sm.MsgType.STATUS, sm.CommType.TOPIC, sm.ReplyCode.INVALID, jp)
    with pytest.raises(DriverConfigError):
        sm.Message(sm.MsgType.JOINT_TRAJ_PT, sm.CommType.SERVICE_REQUEST)  # needs a body


@FAST
@given(messages(), st.binary(min_size=1, max_size=32))
def test_simple_message_every_truncation_and_extension_rejected(msg, extra):
    raw = sm.encode_message(msg)
    for n in range(len(raw)):
        with pytest.raises(ProtocolError):
            sm.decode_message(raw[:n])
    with pytest.raises(ProtocolError):
        sm.decode_message(raw + extra)


@pytest.mark.parametrize("msg_type", [10, 11, 13, 15])
@pytest.mark.parametrize("delta", [-4, -1, 1, 4])
def test_simple_message_body_size_must_match_type(msg_type, delta):
    """A consistent LENGTH with a body of the wrong size for the type is rejected."""
    body = b"\x00" * (sm.BODY_SIZE[sm.MsgType(msg_type)] + delta)
    raw = struct.pack("<iiii", 12 + len(body), msg_type, sm.CommType.TOPIC, 0) + body
    with pytest.raises(ProtocolError, match="body must be"):
        sm.decode_message(raw)


def test_simple_message_header_checks():
    def frame(msg_type, comm, code, body=b""):
        return struct.pack("<iiii", 12 + len(body), msg_type, comm, code) + body

    with pytest.raises(ProtocolError, match="comm_type"):
        sm.decode_message(frame(1, 9, 0))
    with pytest.raises(ProtocolError, match="comm_type 0"):
        sm.decode_message(frame(1, 0, 0))
    with pytest.raises(ProtocolError, match="reply_code"):
        sm.decode_message(frame(1, 2, 5))
    with pytest.raises(ProtocolError, match="unknown simple_message msg_type"):
        sm.decode_message(frame(1600, 1, 0, b"abcd"))
    raw = sm.decode_message(frame(1600, 1, 0, b"abcd"), allow_unknown=True)
    assert raw.payload == sm.RawBody(b"abcd")
    assert sm.encode_message(raw) == frame(1600, 1, 0, b"abcd")
    bad_status = struct.pack("<7i", 1, 0, 0, 0, 0, 2, 5)  # motion_possible = 5
    with pytest.raises(ProtocolError, match="tri-state"):
        sm.decode_message(frame(13, 1, 0, bad_status))
    # A reply may omit the body; a request may not.
    assert sm.decode_message(frame(11, 3, 1)).payload is None
    with pytest.raises(ProtocolError):
        sm.decode_message(frame(11, 2, 0))


# ---------------------------------------------------------------------------------------------
# Framer


@settings(max_examples=30, deadline=None)
@given(st.lists(messages(), min_size=1, max_size=6))
def test_framer_split_at_every_byte_boundary_gives_the_same_messages(msgs):
    stream = b"".join(sm.encode_message(m) for m in msgs)
    for cut in range(len(stream) + 1):
        framer = sm.MessageFramer()
        got = framer.feed(stream[:cut]) + framer.feed(stream[cut:])
        assert got == msgs
        assert framer.buffered == 0
    framer = sm.MessageFramer()
    got = []
    for i in range(len(stream)):
        got += framer.feed(stream[i : i + 1])
    assert got == msgs


@FAST
@given(st.lists(messages(), min_size=1, max_size=5), st.data())
def test_framer_random_chunking(msgs, data):
    stream = b"".join(sm.encode_message(m) for m in msgs)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=8)))
    framer = sm.MessageFramer()
    got, start = [], 0
    for cut in [*cuts, len(stream)]:
        got += framer.feed(stream[start:cut])
        start = cut
    assert got == msgs


@pytest.mark.parametrize("length", [-1, -(2**31), 0, 11, sm.MAX_LENGTH + 1, 2**31 - 1])
def test_framer_rejects_absurd_length_at_once_and_stays_desynchronised(length):
    good = sm.encode_message(sm.PING_REQUEST)
    framer = sm.MessageFramer()
    with pytest.raises(FramingError) as info:
        framer.feed(good + struct.pack("<i", length))  # only the prefix: not waited on
    assert info.value.desynchronized
    assert info.value.messages == (sm.PING_REQUEST,)
    assert framer.desynchronized
    with pytest.raises(FramingError, match="desynchronised"):
        framer.feed(good)
    framer.reset()
    assert framer.feed(good) == [sm.PING_REQUEST]


def test_framer_skips_a_frame_with_bad_content():
    good = sm.encode_message(sm.PING_REQUEST)
    bad = struct.pack("<iiii", 12 + 3, 10, 1, 0) + b"abc"  # JOINT_POSITION with a 3 B body
    framer = sm.MessageFramer()
    with pytest.raises(FramingError) as info:
        framer.feed(good + bad + good)
    assert not info.value.desynchronized
    assert info.value.messages == (sm.PING_REQUEST,)
    assert framer.feed(b"") == [sm.PING_REQUEST]  # the frame after the bad one was kept
    messages, skipped = sm.MessageFramer().feed_skip_bad(good + bad + good + bad)
    assert messages == [sm.PING_REQUEST, sm.PING_REQUEST]
    assert len(skipped) == 2


@FAST
@given(st.binary(max_size=300), st.integers(1, 50))
def test_framer_garbage_only_raises_protocol_error(garbage, chunk):
    for allow_unknown in (False, True):
        framer = sm.MessageFramer(allow_unknown=allow_unknown)
        for i in range(0, len(garbage), chunk):
            try:
                framer.feed_skip_bad(garbage[i : i + chunk])
            except ProtocolError:
                break
    with contextlib.suppress(ProtocolError):
        sm.decode_message(garbage)
