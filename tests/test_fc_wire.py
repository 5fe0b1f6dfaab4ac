"""The lockstep fast codec (fofro_core.wire) against pymavlink, both ways; ESC_STATUS against a
dialect pymavlink's generator builds from its MAVLink XML."""

from __future__ import annotations

import functools
import math
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as M
from pymavlink.dialects.v20 import development

from fofro_core.wire import ESC_STATUS, HIL_ACTUATOR_CONTROLS, ODOMETRY, EscStatusFormat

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
    from fofro_core.udp_link import MavlinkCodec

    link = MavlinkCodec(1, 1)
    heartbeat = M.MAVLink_heartbeat_message(29, 0, 0, 0, 3, 3)
    seqs = [M.MAVLink(None).decode(bytearray(link.pack(heartbeat))).get_seq() for _ in range(3)]
    frame = HIL_ACTUATOR_CONTROLS.pack(link.mav, 0, 0, *([0.0] * 16), 0)
    seqs.append(M.MAVLink(None).decode(bytearray(frame)).get_seq())
    assert seqs == [0, 1, 2, 3]


# ESC_STATUS (291) as MAVLink's common.xml defines it (descriptions shortened). pymavlink 2.4.50's
# common dialect lacks it, so pymavlink's own generator builds a dialect of it here, and the
# hand-written format of fofro_core.wire is checked against that.
ESC_STATUS_XML = """<?xml version="1.0"?>
<mavlink><version>3</version><dialect>0</dialect><messages>
  <message id="291" name="ESC_STATUS">
    <description>ESC information for higher rate streaming.</description>
    <field type="uint8_t" name="index" instance="true">Index of the first ESC in this message.</field>
    <field type="uint64_t" name="time_usec" units="us">Timestamp.</field>
    <field type="int32_t[4]" name="rpm" units="rpm">Reported motor RPM from each ESC.</field>
    <field type="float[4]" name="voltage" units="V">Voltage measured from each ESC.</field>
    <field type="float[4]" name="current" units="A">Current measured from each ESC.</field>
  </message>
</messages></mavlink>
"""


@functools.cache
def esc_dialect():
    """The generated dialect module (built once, in a directory kept for the session)."""
    import importlib.util
    import tempfile

    from pymavlink.generator import mavgen

    where = Path(tempfile.mkdtemp(prefix="esc_dialect"))
    (where / "esc.xml").write_text(ESC_STATUS_XML)
    opts = mavgen.Opts(str(where / "escdialect.py"), wire_protocol="2.0", language="Python3", validate=False)
    assert mavgen.mavgen(opts, [str(where / "esc.xml")])
    spec = importlib.util.spec_from_file_location("escdialect", where / "escdialect.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_esc_status_format_is_the_generated_one():
    generated = esc_dialect().MAVLink_esc_status_message
    assert (EscStatusFormat.id, EscStatusFormat.crc_extra) == (generated.id, generated.crc_extra) == (291, 10)
    assert EscStatusFormat.unpacker.format == generated.unpacker.format
    assert EscStatusFormat.unpacker.size == 57


@settings(max_examples=200, deadline=None)
@given(u64, st.lists(st.integers(-(2**31), 2**31 - 1), min_size=4, max_size=4),
       st.lists(f32 | st.just(math.nan), min_size=8, max_size=8), st.sampled_from((0, 4, 8)), u8)  # fmt: skip
def test_esc_status_frames_equal_the_generated_dialect_both_ways(time_usec, rpm, electrics, index, seq):
    dialect = esc_dialect()
    theirs = dialect.MAVLink(None, srcSystem=1, srcComponent=25)
    ours = M.MAVLink(None, srcSystem=1, srcComponent=25)
    theirs.seq = ours.seq = seq
    voltage, current = electrics[:4], electrics[4:]
    frame = ESC_STATUS.pack(ours, time_usec, *rpm, *voltage, *current, index)
    expected = dialect.MAVLink_esc_status_message(index, time_usec, rpm, voltage, current).pack(theirs)
    assert frame == expected
    fields = ESC_STATUS.unpack(frame)
    assert fields[0] == time_usec and list(fields[1:5]) == rpm and fields[13] == index
    decoded = dialect.MAVLink(None).decode(bytearray(frame))
    assert decoded.rpm == rpm and decoded.index == index and decoded.time_usec == time_usec


# -- the generated codec, for every message of the dialect ----------------------------------

_INTS = {
    "uint8_t": (0, 2**8 - 1), "int8_t": (-(2**7), 2**7 - 1), "uint16_t": (0, 2**16 - 1),
    "int16_t": (-(2**15), 2**15 - 1), "uint32_t": (0, 2**32 - 1), "int32_t": (-(2**31), 2**31 - 1),
    "uint64_t": (0, 2**64 - 1), "int64_t": (-(2**63), 2**63 - 1), "uint8_t_mavlink_version": (0, 255),
}  # fmt: skip


def _value(kind: str, length: int) -> st.SearchStrategy[object]:
    if kind == "char":
        return st.binary(max_size=length)
    if kind in _INTS:
        element: st.SearchStrategy[object] = st.integers(*_INTS[kind])
    elif kind == "float":
        element = f32 | st.just(math.nan) | st.just(0.0)
    else:  # double
        element = st.floats(allow_nan=False) | st.just(0.0)
    return st.lists(element, min_size=length, max_size=length) if length else element


# The development dialect is a superset of common; the FC speaks some of its messages
# (fofro_core.mavlink_ext: the standard modes protocol).
DIALECT = sorted(development.mavlink_map.values(), key=lambda c: c.id)


@st.composite
def messages(draw: st.DrawFn) -> M.MAVLink_message:
    cls = draw(st.sampled_from(DIALECT))
    return cls(*(draw(_value(kind, n)) for kind, n in _fields(cls)))


def _fields(cls: type[M.MAVLink_message]) -> list[tuple[str, int]]:
    """(type, array length) of each constructor argument (pymavlink lists the types in
    declaration order, the lengths in wire order)."""
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    return [(kind, lengths[name]) for name, kind in zip(cls.fieldnames, cls.fieldtypes)]


@settings(max_examples=1500, deadline=None)
@given(messages(), u8, u8, u8)
def test_the_generated_codec_packs_every_message_as_pymavlink(msg, seq, system, component):
    from fofro_core.wire import pack_message

    ours, theirs = M.MAVLink(None, system, component), M.MAVLink(None, system, component)
    ours.seq = theirs.seq = seq
    assert pack_message(ours, msg) == msg.pack(theirs)
    assert ours.seq == (seq + 1) % 256


def test_every_message_class_of_the_dialect_compiles():
    from fofro_core.wire import pack_message

    mav = M.MAVLink(None, 1, 1)
    for cls in DIALECT:
        zeros = [(b"" if kind == "char" else [0] * n) if n else 0 for kind, n in _fields(cls)]
        msg = cls(*zeros)
        assert pack_message(mav, msg)[7:10] == bytes((cls.id & 0xFF, (cls.id >> 8) & 0xFF, cls.id >> 16))


def test_odometry_state_decodes_the_state_and_session_only():
    from fofro_core.wire import ODOMETRY_STATE

    mav = M.MAVLink(None, 1, 1)
    covariance = [math.nan] + [0.0] * 20
    # wire order after the covariances: frame_id, child_frame_id, reset_counter, estimator_type, quality
    frame = ODOMETRY.pack(mav, 7, *range(13), *covariance, *covariance, 1, 8, 5, 1, 100)
    assert ODOMETRY_STATE.unpack(frame) == (7, *(float(v) for v in range(13)), 5)
    assert ODOMETRY_STATE.unpack(frame) == tuple(ODOMETRY.unpack(frame)[i] for i in (*range(14), 58))
    truncated = ODOMETRY.pack(mav, 7, 1.0, *([0.0] * 54), 0, 0, 0, 0, 0)
    assert len(truncated) < 12 + 56
    assert ODOMETRY_STATE.unpack(truncated) == (7, 1.0, *([0.0] * 12), 0)


def test_value_selection_is_checked():
    from fofro_core.wire import WireCodec, value_indices

    assert value_indices(M.MAVLink_odometry_message, "q", "reset_counter") == (4, 5, 6, 7, 58)
    with pytest.raises(ValueError, match="no field nope"):
        value_indices(M.MAVLink_odometry_message, "nope")
    with pytest.raises(ValueError, match="ascending"):
        WireCodec(M.MAVLink_odometry_message, values=(3, 1))


def test_a_signed_link_is_packed_by_pymavlink():
    from fofro_core.wire import pack_message

    ours, theirs = M.MAVLink(None, 1, 1), M.MAVLink(None, 1, 1)
    for mav in (ours, theirs):
        mav.signing.secret_key = bytes(range(32))
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = 1000
        mav.signing.link_id = 3
    msg = M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)
    frame = pack_message(ours, msg)
    assert frame == msg.pack(theirs) and frame[2] & 0x01  # the signed flag
    assert ours.seq == 1
