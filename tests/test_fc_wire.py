"""The lockstep fast codec (fofro_fc.wire) against pymavlink, both ways."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as M

from fofro_fc.wire import HIL_ACTUATOR_CONTROLS, ODOMETRY

f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
u64 = st.integers(0, 2**64 - 1)
u8 = st.integers(0, 255)


def _same(a: float, b: float) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))


@settings(max_examples=200, deadline=None)
@given(
    u64,
    st.lists(f32, min_size=13, max_size=13),
    st.lists(f32 | st.just(math.nan), min_size=42, max_size=42),
    u8,
    u8,
    u8,
    u8,
    st.integers(-128, 127),
    u8,
)
def test_odometry_frames_equal_pymavlink(
    time_usec, floats, covariances, frame_id, child, reset, estimator, quality, seq
):
    ours, theirs = M.MAVLink(None, 1, 25), M.MAVLink(None, 1, 25)
    ours.seq = theirs.seq = seq
    pos, q, vel, rates = floats[0:3], floats[3:7], floats[7:10], floats[10:13]
    frame = ODOMETRY.pack(
        ours, time_usec, *pos, *q, *vel, *rates, *covariances, frame_id, child, reset, estimator, quality
    )
    ref = M.MAVLink_odometry_message(
        time_usec,
        frame_id,
        child,
        *pos,
        q,
        *vel,
        *rates,
        covariances[:21],
        covariances[21:],
        reset,
        estimator,
        quality,
    ).pack(theirs)
    assert frame == ref
    assert ours.seq == (seq + 1) % 256  # pymavlink's pack() leaves counting to send()
    fields = ODOMETRY.unpack(ref)
    assert fields is not None and fields[0] == time_usec
    decoded = M.MAVLink(None).decode(bytearray(frame))
    assert all(_same(a, b) for a, b in zip(fields[1:4], (decoded.x, decoded.y, decoded.z)))
    assert all(_same(a, b) for a, b in zip(fields[4:8], decoded.q))
    assert fields[-5:] == (frame_id, child, reset, estimator, quality)


@settings(max_examples=200, deadline=None)
@given(u64, u64, st.lists(f32, min_size=16, max_size=16), u8)
def test_hil_actuator_controls_round_trip(time_usec, flags, controls, mode):
    mav = M.MAVLink(None, 1, 1)
    frame = HIL_ACTUATOR_CONTROLS.pack(mav, time_usec, flags, *controls, mode)
    msg = M.MAVLink(None).decode(bytearray(frame))
    assert (msg.time_usec, msg.flags, msg.mode) == (time_usec, flags, mode)
    assert msg.controls == controls
    assert HIL_ACTUATOR_CONTROLS.unpack(frame) == (time_usec, flags, *controls, mode)
    assert HIL_ACTUATOR_CONTROLS.source(frame) == (1, 1)


def test_anything_else_is_left_to_pymavlink():
    mav = M.MAVLink(None, 1, 1)
    good = HIL_ACTUATOR_CONTROLS.pack(mav, 5, 1, *([0.5] * 16), 128)
    bad_crc = good[:-1] + bytes([good[-1] ^ 0xFF])
    assert HIL_ACTUATOR_CONTROLS.unpack(good) is not None
    assert HIL_ACTUATOR_CONTROLS.unpack(bad_crc) is None
    assert HIL_ACTUATOR_CONTROLS.unpack(good[:-3]) is None  # truncated
    assert HIL_ACTUATOR_CONTROLS.unpack(good + good) is None  # two frames: the general path
    assert ODOMETRY.unpack(good) is None  # another message
    heartbeat = M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mav)
    assert HIL_ACTUATOR_CONTROLS.unpack(heartbeat) is None
    assert HIL_ACTUATOR_CONTROLS.unpack(b"") is None


def test_every_frame_on_a_link_gets_the_next_sequence_number():
    """Ground stations count gaps in ``seq`` as lost packets; pymavlink's pack() alone
    would send every frame with the same number."""
    from fofro_fc.udp_link import MavlinkCodec

    link = MavlinkCodec(1, 1)
    heartbeat = M.MAVLink_heartbeat_message(29, 0, 0, 0, 3, 3)
    seqs = [M.MAVLink(None).decode(bytearray(link.pack(heartbeat))).get_seq() for _ in range(3)]
    frame = HIL_ACTUATOR_CONTROLS.pack(link.mav, 0, 0, *([0.0] * 16), 0)
    seqs.append(M.MAVLink(None).decode(bytearray(frame)).get_seq())
    assert seqs == [0, 1, 2, 3]
