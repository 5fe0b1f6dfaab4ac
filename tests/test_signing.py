"""MAVLink 2 signing core (fofro_core.signing): key files, verdicts, replay table, state file.

Frames are signed by pymavlink itself (``MAVLink.signing``), the way any ground station using
pymavlink signs them, so these tests check our receiver against an independent signer.
"""

from __future__ import annotations

import os
import stat

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v10 import common as M1
from pymavlink.dialects.v20 import common as M

from fofro_core.mavlink_ext import CurrentMode, ProtocolVersion
from fofro_core.signing import (
    MAX_STREAMS,
    NEW_STREAM_WINDOW_TICKS,
    REDACTED_KEY,
    TICKS_PER_S,
    SignatureCheck,
    SigningKeyError,
    SigningState,
    SigningStore,
    Verdict,
    read_key_file,
    redact_secrets,
    sign_outgoing,
    timestamp_now,
    unsigned_frame,
)

KEY = bytes(range(1, 33))
OTHER_KEY = bytes(range(101, 133))
NOW = 300_000 * TICKS_PER_S  # an arbitrary "now" on the signing clock, far from 0


def gcs(key: bytes | None, timestamp: int = NOW, link_id: int = 0, system: int = 255) -> M.MAVLink:
    mav = M.MAVLink(None, srcSystem=system, srcComponent=190)
    sign_outgoing(mav, key, link_id, timestamp)
    return mav


def arm(mav: M.MAVLink) -> bytes:
    msg = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    return msg.pack(mav)


def heartbeat(mav: M.MAVLink) -> bytes:
    return M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3).pack(mav)


def check(key: bytes | None = KEY) -> SignatureCheck:
    return SignatureCheck(key, clock=lambda: NOW)


# -- key files -----------------------------------------------------------------------------


def test_key_file_holds_64_hex_characters(tmp_path):
    path = tmp_path / "k"
    path.write_text(KEY.hex().upper() + "\n")
    assert read_key_file(path) == KEY


@pytest.mark.parametrize(
    ("content", "problem"),
    [
        (b"abc\n", "holds 3 characters; a key is 64 hexadecimal characters"),
        (b"g" + b"0" * 63, "character 'g' at position 1 is not hexadecimal"),
        (b"0" * 64, "the all-zero key is MAVLink's 'signing off'"),
        (b"\xff\xfe" + b"0" * 62, "byte 1 is not ASCII text"),
        (b"0" * 5000, "larger than 4096 bytes"),
    ],
)
def test_bad_key_files_are_named_with_their_problem(tmp_path, content, problem):
    path = tmp_path / "bad.key"
    path.write_bytes(content)
    with pytest.raises(SigningKeyError) as err:
        read_key_file(path)
    assert str(err.value).startswith(f"signing key file {path}: ")
    assert problem in str(err.value)


def test_missing_key_file_and_directory(tmp_path):
    with pytest.raises(SigningKeyError, match="no such file"):
        read_key_file(tmp_path / "absent")
    with pytest.raises(SigningKeyError, match="is a directory"):
        read_key_file(tmp_path)


def test_signing_clock_counts_10_us_since_2015():
    assert timestamp_now(1_420_070_400.0) == 0
    assert timestamp_now(1_420_070_401.5) == 150_000
    assert timestamp_now(0.0) == 0  # a clock before 2015 does not go negative


# -- verdicts ------------------------------------------------------------------------------


def test_signed_frame_accepted_once_then_replayed():
    c = check()
    frame = arm(gcs(KEY))
    assert c.verdict(frame) is Verdict.ACCEPTED
    assert c.verdict(frame) is Verdict.REPLAYED
    assert c.counters.accepted == 1 and c.counters.replayed == 1


def test_newer_frames_of_a_stream_pass_older_ones_do_not():
    c = check()
    mav = gcs(KEY)
    first, second = arm(mav), arm(mav)
    assert c.verdict(second) is Verdict.ACCEPTED
    assert c.verdict(first) is Verdict.REPLAYED  # older than the stream's last
    # Streams are per (link id, system, component): another link id has its own clock.
    assert c.verdict(arm(gcs(KEY, timestamp=NOW - 10, link_id=1))) is Verdict.ACCEPTED


def test_unsigned_dropped_except_heartbeat_and_radio_status():
    c = check()
    plain = gcs(None)
    assert c.verdict(arm(plain)) is Verdict.UNSIGNED
    assert c.verdict(heartbeat(plain)) is Verdict.EXEMPT
    radio = M.MAVLink_radio_status_message(1, 2, 3, 4, 5, 6, 7).pack(plain)
    assert c.verdict(radio) is Verdict.EXEMPT
    assert c.counters.unsigned == 1 and c.counters.exempt == 2 and c.counters.dropped == 1


def test_wrong_key_is_a_bad_signature():
    c = check()
    assert c.verdict(arm(gcs(OTHER_KEY))) is Verdict.BAD_SIGNATURE
    # A heartbeat is accepted however it is signed, as PX4 does, but it moves no stream clock.
    assert c.verdict(heartbeat(gcs(OTHER_KEY))) is Verdict.EXEMPT
    assert c.streams == {}


def test_forged_future_timestamp_does_not_lock_out_the_real_sender():
    """pymavlink's check_signature records the timestamp before checking the signature; here
    a wrong-key frame a day in the future must leave the genuine stream untouched."""
    c = check()
    forged = arm(gcs(OTHER_KEY, timestamp=NOW + 86_400 * TICKS_PER_S))
    genuine = gcs(KEY)
    assert c.verdict(arm(genuine)) is Verdict.ACCEPTED
    assert c.verdict(forged) is Verdict.BAD_SIGNATURE
    assert c.verdict(arm(genuine)) is Verdict.ACCEPTED
    # The same on a stream not heard before the forgery.
    fresh = check()
    assert fresh.verdict(forged) is Verdict.BAD_SIGNATURE
    assert fresh.verdict(arm(gcs(KEY))) is Verdict.ACCEPTED


def test_new_stream_may_start_at_most_one_minute_behind_us():
    c = check()
    assert c.verdict(arm(gcs(KEY, timestamp=NOW - NEW_STREAM_WINDOW_TICKS - 1))) is Verdict.REPLAYED
    assert c.verdict(arm(gcs(KEY, timestamp=NOW - NEW_STREAM_WINDOW_TICKS + 1))) is Verdict.ACCEPTED


def test_mavlink1_dropped_while_signing_is_on():
    frame = M1.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(M1.MAVLink(None, 255, 190))
    assert check().verdict(frame) is Verdict.MAVLINK1
    assert check(None).verdict(frame) is Verdict.ACCEPTED


def test_without_a_key_unsigned_passes_and_signed_cannot_verify():
    c = check(None)
    assert c.verdict(arm(gcs(None))) is Verdict.ACCEPTED
    assert c.verdict(arm(gcs(KEY))) is Verdict.BAD_SIGNATURE
    assert c.verdict(heartbeat(gcs(KEY))) is Verdict.BAD_SIGNATURE  # signed: it must verify


def test_without_a_key_setup_signing_may_prove_the_key_it_carries():
    def setup(signer: bytes, carried: bytes) -> bytes:
        return M.MAVLink_setup_signing_message(1, 1, list(carried), NOW).pack(gcs(signer))

    assert check(None).verdict(setup(KEY, KEY)) is Verdict.ACCEPTED
    assert check(None).verdict(setup(OTHER_KEY, KEY)) is Verdict.BAD_SIGNATURE
    assert check(None).verdict(setup(KEY, bytes(32))) is Verdict.BAD_SIGNATURE


def test_new_key_forgets_the_old_streams():
    c = check()
    c.verdict(arm(gcs(KEY)))
    c.key = OTHER_KEY
    assert c.streams == {}
    with pytest.raises(SigningKeyError):
        c.key = b"short"


def test_stream_table_is_bounded():
    c = check()
    for i in range(MAX_STREAMS + 10):
        assert c.verdict(arm(gcs(KEY, link_id=i % 256, system=1 + i // 256))) is Verdict.ACCEPTED
    assert len(c.streams) == MAX_STREAMS


@settings(max_examples=300, deadline=None)
@given(st.data())
def test_any_changed_byte_breaks_the_signature(data):
    """Whatever byte of a signed command is changed, the command is not accepted."""
    frame = bytearray(arm(gcs(KEY)))
    index = data.draw(st.integers(0, len(frame) - 1))
    value = data.draw(st.integers(0, 255).filter(lambda v: v != frame[index]))
    frame[index] = value
    assert check().verdict(bytes(frame)) is not Verdict.ACCEPTED


# -- state file ----------------------------------------------------------------------------


def test_state_file_round_trip_mode_0600(tmp_path):
    store = SigningStore(tmp_path / "fc.signing")
    assert store.load() is None
    state = SigningState(KEY, NOW, {(0, 255, 190): NOW - 5})
    store.save(state)
    assert store.load() == state
    assert stat.S_IMODE(os.stat(store.path).st_mode) == 0o600
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fc.signing"]  # no temporary left
    store.save(SigningState(None, NOW + 1, {}))
    assert store.load() == SigningState(None, NOW + 1, {})


@pytest.mark.parametrize(
    ("content", "problem"),
    [
        ("{", "not JSON"),
        ('{"key": null}', "expected {'key'"),
        ('{"key": "zz", "timestamp": 0}', "holds 2 characters"),
        ('{"key": null, "timestamp": -1}', "timestamp -1 is outside"),
    ],
)
def test_bad_state_file_is_named(tmp_path, content, problem):
    path = tmp_path / "fc.signing"
    path.write_text(content)
    with pytest.raises(SigningKeyError) as err:
        SigningStore(path).load()
    assert str(err.value).startswith(f"signing state file {path}: ")
    assert problem in str(err.value)


# -- what a log may keep -------------------------------------------------------------------


def test_redaction_hides_the_key_and_keeps_the_frame_decodable():
    setup = M.MAVLink_setup_signing_message(1, 1, list(KEY), NOW).pack(gcs(None))
    clear = M.MAVLink_setup_signing_message(1, 1, [0] * 32, 0).pack(gcs(None))
    signed = M.MAVLink_setup_signing_message(1, 1, list(OTHER_KEY), NOW).pack(gcs(KEY))
    other = arm(gcs(None))
    datagram = setup + other + signed + clear
    redacted = redact_secrets(datagram)
    assert KEY not in redacted and OTHER_KEY not in redacted
    messages = M.MAVLink(None).parse_buffer(redacted)
    assert [m.get_type() for m in messages] == [
        "SETUP_SIGNING",
        "COMMAND_LONG",
        "SETUP_SIGNING",
        "SETUP_SIGNING",
    ]
    assert bytes(messages[0].secret_key) == REDACTED_KEY and messages[0].initial_timestamp == NOW
    assert bytes(messages[2].secret_key) == REDACTED_KEY
    assert bytes(messages[3].secret_key) == bytes(32)  # "signing off" stays readable as such
    assert redacted[len(setup) :].startswith(other)
    assert redact_secrets(other) is other  # nothing to hide: the same object, no copy


def test_unsigned_frame_is_what_an_unsigned_sender_packs():
    assert unsigned_frame(arm(gcs(KEY))) == arm(gcs(None))
    plain = heartbeat(gcs(None))
    assert unsigned_frame(plain) is plain


@pytest.mark.parametrize(
    "message",
    [CurrentMode(2, 0x00040000, 0x00040000), ProtocolVersion(200, 100, 200, [0] * 8, [0] * 8)],
    ids=["CURRENT_MODE", "PROTOCOL_VERSION"],
)
def test_unsigned_frame_knows_the_messages_common_lacks(message):
    """The vehicle signs its standard-modes messages and PROTOCOL_VERSION too, which pymavlink's
    common dialect does not define; replay compared them by their signed bytes (a divergence)."""
    assert unsigned_frame(message.pack(gcs(KEY))) == message.pack(gcs(None))
