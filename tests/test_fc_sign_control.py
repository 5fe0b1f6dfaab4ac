"""The FC's signing control (fofro_fc.sign_control): start key, SETUP_SIGNING policy, state
file, verdicts for the log. Frames come from pymavlink signers; the end-to-end behaviour over
UDP is in test_e2e_signing.py."""

from __future__ import annotations

import os
import stat

from pymavlink.dialects.v20 import common as M

from fofro_core.signing import (
    REDACTED_KEY,
    SignatureCheck,
    SigningState,
    SigningStore,
    Verdict,
    sign_outgoing,
    timestamp_now,
)
from fofro_fc.sign_control import SignControl, replay_start_key

KEY = bytes(range(1, 33))
NEW_KEY = bytes(range(50, 82))


def packer() -> M.MAVLink:
    return M.MAVLink(None, srcSystem=1, srcComponent=1)


def gcs(key: bytes | None, link_id: int = 3) -> M.MAVLink:
    mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
    sign_outgoing(mav, key, link_id, timestamp_now())
    return mav


def setup_signing(sender: M.MAVLink, key: bytes) -> M.MAVLink_message:
    frame = M.MAVLink_setup_signing_message(1, 1, list(key), timestamp_now()).pack(sender)
    return M.MAVLink(None).decode(bytearray(frame))


def arm_frame(sender: M.MAVLink) -> bytes:
    return M.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(sender)


def signed_by(frame: bytes, key: bytes) -> bool:
    return SignatureCheck(key).verdict(frame) is Verdict.ACCEPTED


def heartbeat(mav: M.MAVLink) -> bytes:
    return M.MAVLink_heartbeat_message(29, 0, 0, 0, 3, 3).pack(mav)


def test_first_key_may_come_unsigned_then_everything_is_signed(tmp_path):
    store = SigningStore(tmp_path / "fc.signing")
    p = packer()
    control = SignControl(p, store=store)
    assert not control.enabled and not signed_by(heartbeat(p), KEY)
    accepted, text = control.setup_signing(setup_signing(gcs(None), KEY), armed=False)
    assert accepted and text == "signing on: key set by SETUP_SIGNING"
    assert control.enabled and signed_by(heartbeat(p), KEY)
    assert store.load().key == KEY
    assert stat.S_IMODE(os.stat(store.path).st_mode) == 0o600


def test_change_needs_the_current_key_and_never_while_armed():
    p = packer()
    control = SignControl(p, key=KEY)
    assert control.setup_signing(setup_signing(gcs(None), NEW_KEY), armed=False) == (
        False,
        "SETUP_SIGNING refused: signing is on, so the change must be signed with the key",
    )
    assert control.setup_signing(setup_signing(gcs(KEY), NEW_KEY), armed=True) == (
        False,
        "SETUP_SIGNING refused: armed; disarm to change signing",
    )
    assert signed_by(heartbeat(p), KEY)  # neither changed anything
    accepted, text = control.setup_signing(setup_signing(gcs(KEY), NEW_KEY), armed=False)
    assert accepted and text == "signing on: key set by SETUP_SIGNING"
    assert signed_by(heartbeat(p), NEW_KEY)


def test_all_zero_key_signed_with_the_key_turns_signing_off():
    p = packer()
    control = SignControl(p, key=KEY)
    assert control.setup_signing(setup_signing(gcs(KEY), bytes(32)), armed=False)[0]
    assert not control.enabled
    frame = heartbeat(p)
    assert frame[2] == 0  # unsigned again
    assert control.setup_signing(setup_signing(gcs(None), bytes(32)), armed=False) == (
        True,
        "signing is off already",
    )


def test_state_survives_a_restart_streams_included(tmp_path):
    store = SigningStore(tmp_path / "fc.signing")
    first = SignControl(packer(), key=KEY, store=store)
    sender = gcs(KEY)
    command = arm_frame(sender)
    assert first.verify_signed(command)
    first_clock = first._packer.signing.timestamp
    assert first.close() is None

    again = SignControl(packer(), store=store)  # no --signing-key: the stored key
    assert again.enabled and again.source == "state file"
    assert not again.verify_signed(command)  # the stream's clock came back too: a replay
    assert again.counters.replayed == 1
    assert again.verify_signed(arm_frame(sender))
    assert again._packer.signing.timestamp >= first_clock


def test_command_line_key_wins_over_the_stored_one(tmp_path):
    store = SigningStore(tmp_path / "fc.signing")
    store.save(SigningState(NEW_KEY, 5, {(3, 255, 190): 7}))
    control = SignControl(packer(), key=KEY, store=store)
    assert control.replaced_stored_key and control.source == "--signing-key"
    assert control.check.key == KEY and control.check.streams == {}
    assert store.load().key == KEY


def decoded(frame: bytes) -> M.MAVLink_message:
    return M.MAVLink(None).decode(bytearray(frame))


def test_verdicts_on_signed_frames_are_kept_for_the_log():
    off = SignControl(packer())
    assert off.admits(decoded(arm_frame(gcs(None))))
    assert off.take_verdicts() is None  # nothing signed: replay judges it alone
    assert not off.verify_signed(arm_frame(gcs(KEY)))  # no key to check it against
    assert off.take_verdicts() == bytes([Verdict.BAD_SIGNATURE])
    on = SignControl(packer(), key=KEY)
    assert on.verify_signed(arm_frame(gcs(KEY)))
    assert not on.admits(decoded(arm_frame(gcs(None))))
    assert on.admits(decoded(heartbeat(gcs(None))))
    assert on.take_verdicts() == bytes([Verdict.ACCEPTED])
    assert (on.counters.unsigned, on.counters.exempt) == (1, 1)


def test_the_link_refuses_mavlink1_exactly_while_signing_is_on():
    from fofro_core.udp_link import MavlinkCodec

    link = MavlinkCodec(1, 1)
    control = SignControl(link.mav)
    control.install(link)
    assert link.accept_mavlink1 and link.verify_signature == control.verify_signed
    control.setup_signing(setup_signing(gcs(None), KEY), armed=False)
    assert not link.accept_mavlink1
    control.setup_signing(setup_signing(gcs(KEY), bytes(32)), armed=False)
    assert link.accept_mavlink1


def test_replay_takes_the_logged_verdicts_and_signs_nothing():
    p = packer()
    control = SignControl(p, key=replay_start_key(True), replay=True)
    assert control.enabled and control.check.key == REDACTED_KEY
    control.use_logged_verdicts(bytes([Verdict.ACCEPTED, Verdict.REPLAYED]))
    frame = arm_frame(gcs(KEY))  # the replay cannot check it: the log's verdicts decide
    assert [control.verify_signed(frame), control.verify_signed(frame)] == [True, False]
    assert control.counters.accepted == 1 and control.counters.replayed == 1
    assert heartbeat(p)[2] == 0


def test_housekeeping_keeps_the_clock_at_now():
    p = packer()
    control = SignControl(p, key=KEY)
    p.signing.timestamp = 1
    control.housekeeping(0.0)
    assert abs(p.signing.timestamp - timestamp_now()) < 100_000  # within a second
