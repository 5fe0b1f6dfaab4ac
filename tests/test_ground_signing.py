"""The ground client's MAVLink 2 signing, against a peer that signs with pymavlink, over UDP.

The peer plays the vehicle only as far as signing needs: it beats, answers COMMAND_LONG with a
COMMAND_ACK, and records the raw frames it received so the test can check their signatures
with an independent receiver.
"""

from __future__ import annotations

import socket
import threading
import time

import pytest
from pymavlink.dialects.v20 import common as M

from fofro.cli import main
from fofro.stack import free_udp_port
from fofro_core.signing import SignatureCheck, Verdict, sign_outgoing, timestamp_now
from ground import GroundClient
from ground.errors import GroundError, VehicleTimeout

pytestmark = pytest.mark.timeout(30)

KEY = bytes(range(1, 33))
OTHER_KEY = bytes(range(101, 133))


class SigningPeer:
    """System 1, component 1 on a loopback socket, sending to ``gcs_port``."""

    def __init__(self, gcs_port: int, key: bytes | None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.02)
        self.gcs = ("127.0.0.1", gcs_port)
        self.mav = M.MAVLink(None, 1, 1)
        sign_outgoing(self.mav, key, 0, timestamp_now())
        self.parser = M.MAVLink(None)
        self.frames: list[bytes] = []
        self.beating = True
        self.refuse_setup: str | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def send(self, msg: M.MAVLink_message) -> None:
        self.sock.sendto(msg.pack(self.mav), self.gcs)
        self.mav.seq = (self.mav.seq + 1) % 256

    def _run(self) -> None:
        next_beat = 0.0
        while not self._stop.is_set():
            if self.beating and time.monotonic() >= next_beat:
                next_beat = time.monotonic() + 0.1
                self.send(
                    M.MAVLink_heartbeat_message(M.MAV_TYPE_DODECAROTOR, M.MAV_AUTOPILOT_GENERIC, 0, 0, 3, 3)
                )
            try:
                data, _ = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            for msg in self.parser.parse_buffer(data) or ():
                self.frames.append(bytes(msg.get_msgbuf()))
                if msg.get_type() == "COMMAND_LONG":
                    self.send(
                        M.MAVLink_command_ack_message(msg.command, M.MAV_RESULT_ACCEPTED, 0, 0, 255, 190)
                    )
                elif msg.get_type() == "SETUP_SIGNING":
                    if self.refuse_setup:
                        self.send(M.MAVLink_statustext_message(4, self.refuse_setup.encode()))
                    else:
                        key = bytes(msg.secret_key)
                        sign_outgoing(self.mav, key if any(key) else None, 0, timestamp_now())

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()


@pytest.fixture
def gcs_port() -> int:
    return free_udp_port()


def test_signed_client_signs_commands_and_takes_signed_answers(gcs_port):
    peer = SigningPeer(gcs_port, KEY)
    try:
        with GroundClient.connect(f"udpin:127.0.0.1:{gcs_port}", heartbeat_timeout_s=5, signing_key=KEY) as c:
            c.arm()  # the ACK is signed with KEY, so it counts
            assert c.signing_counters.accepted >= 2
        check = SignatureCheck(KEY)
        verdicts = [check.verdict(frame) for frame in peer.frames]
        assert verdicts and all(v is Verdict.ACCEPTED for v in verdicts), verdicts
    finally:
        peer.close()


def test_signed_client_ignores_what_the_vehicle_did_not_sign(gcs_port):
    peer = SigningPeer(gcs_port, OTHER_KEY)  # the "vehicle" has another key: its ACK is forged
    try:
        with GroundClient.connect(
            f"udpin:127.0.0.1:{gcs_port}", heartbeat_timeout_s=5, signing_key=KEY, request_retries=0
        ) as c:
            with pytest.raises(VehicleTimeout, match="no COMMAND_ACK"):
                c.arm()
            assert c.signing_counters.bad_signature >= 1
            assert c.signing_counters.exempt >= 1  # its heartbeats still show it
    finally:
        peer.close()


def test_unsigned_heartbeat_cannot_divert_a_signed_client(gcs_port):
    peer = SigningPeer(gcs_port, KEY)
    intruder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        with GroundClient.connect(f"udpin:127.0.0.1:{gcs_port}", heartbeat_timeout_s=5, signing_key=KEY) as c:
            c.arm()
            peer.beating = False  # from now on only the intruder beats
            time.sleep(0.15)
            exempt_before = c.signing_counters.exempt
            forged = M.MAVLink_heartbeat_message(M.MAV_TYPE_DODECAROTOR, M.MAV_AUTOPILOT_GENERIC, 0, 0, 3, 3)
            intruder.sendto(forged.pack(M.MAVLink(None, 1, 1)), ("127.0.0.1", gcs_port))
            c.wait_until(lambda t: c.signing_counters.exempt > exempt_before, 2.0, what="forged heartbeat")
            c.arm()  # still answered: the command went to the real vehicle
        intruder.settimeout(0.1)
        with pytest.raises(TimeoutError):
            intruder.recvfrom(65535)
    finally:
        intruder.close()
        peer.close()


def test_client_without_key_still_hears_a_signing_vehicle(gcs_port):
    peer = SigningPeer(gcs_port, KEY)
    try:
        with GroundClient.connect(f"udpin:127.0.0.1:{gcs_port}", heartbeat_timeout_s=5) as c:
            c.arm()
            assert c.signing_counters is None
    finally:
        peer.close()


def test_fofro_gcs_signs_with_its_key_file(gcs_port, tmp_path, capsys):
    key_file = tmp_path / "fofro.key"
    key_file.write_text(KEY.hex() + "\n")
    peer = SigningPeer(gcs_port, KEY)
    try:
        code = main(
            ["gcs", "arm", "--connect", f"udpin:127.0.0.1:{gcs_port}", "--signing-key", str(key_file)]
        )
        assert code == 0, capsys.readouterr().err
        commands = [f for f in peer.frames if f[7] == M.MAVLINK_MSG_ID_COMMAND_LONG]
        assert commands and all(SignatureCheck(KEY).verdict(f) is Verdict.ACCEPTED for f in commands)
    finally:
        peer.close()


def test_fofro_gcs_bad_key_file_is_exit_2(tmp_path, capsys):
    key_file = tmp_path / "fofro.key"
    key_file.write_bytes(b"\x00\xff not a key")
    assert main(["gcs", "status", "--signing-key", str(key_file)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"fofro gcs: error: signing key file {key_file}: byte 2 is not ASCII text"]


def test_setup_signing_moves_vehicle_and_client_to_the_new_key(gcs_port):
    peer = SigningPeer(gcs_port, KEY)
    try:
        with GroundClient.connect(f"udpin:127.0.0.1:{gcs_port}", heartbeat_timeout_s=5, signing_key=KEY) as c:
            c.setup_signing(OTHER_KEY)
            setup = [f for f in peer.frames if f[7:10] == bytes((0, 1, 0))]
            assert len(setup) == 1 and SignatureCheck(KEY).verdict(setup[0]) is Verdict.ACCEPTED
            start = len(peer.frames)
            c.arm()
            assert all(SignatureCheck(OTHER_KEY).verdict(f) is Verdict.ACCEPTED for f in peer.frames[start:])
            c.setup_signing(None)
            c.arm()  # unsigned both ways now
            assert peer.frames[-1][2] == 0
    finally:
        peer.close()


def test_setup_signing_refusal_names_the_reason(gcs_port):
    peer = SigningPeer(gcs_port, KEY)
    peer.refuse_setup = "SETUP_SIGNING refused: armed; disarm to change signing"
    try:
        with GroundClient.connect(f"udpin:127.0.0.1:{gcs_port}", heartbeat_timeout_s=5, signing_key=KEY) as c:
            with pytest.raises(GroundError, match="setup signing: SETUP_SIGNING refused: armed"):
                c.setup_signing(OTHER_KEY)
            c.arm()  # still on the old key
    finally:
        peer.close()


def test_fofro_gcs_setup_signing_rotates_the_key(gcs_port, tmp_path, capsys):
    old, new = tmp_path / "old.key", tmp_path / "new.key"
    old.write_text(KEY.hex())
    new.write_text(OTHER_KEY.hex())
    peer = SigningPeer(gcs_port, KEY)
    try:
        connect = ["--connect", f"udpin:127.0.0.1:{gcs_port}"]
        code = main(["gcs", "setup-signing", *connect, "--signing-key", str(old), "--new-key", str(new)])
        assert code == 0, capsys.readouterr().err
        assert capsys.readouterr().out.strip() == f"signing on with the key in {new}"
        assert main(["gcs", "arm", *connect, "--signing-key", str(new)]) == 0
    finally:
        peer.close()
