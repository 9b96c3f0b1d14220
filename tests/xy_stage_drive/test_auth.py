"""The drive link's authentication: key files, seals, the nonce handshake, replays."""
import hashlib
import hmac
import os
import random

import pytest

from xy_stage_drive import auth

HOST, STRANGER = ("127.0.0.1", 40000), ("127.0.0.1", 40001)


def counter_nonces(start: int):
    """Deterministic nonces, so a test can tell sessions apart."""
    state = [start]

    def nonce(size: int) -> bytes:
        state[0] += 1
        return state[0].to_bytes(size, "big")
    return nonce


@pytest.fixture
def key():
    return bytes(range(1, 33))


def handshake(key, drive: auth.DriveSessions, sender=HOST, nonce=None):
    host = auth.HostSession(key, nonce=nonce or counter_nonces(1000))
    welcome = drive.on_hello(host.hello(), sender)
    assert host.on_welcome(welcome) == drive.drive_id
    return host


# --- key files ---------------------------------------------------------------------------

def test_a_new_key_file_is_private_random_and_loads(tmp_path):
    path = tmp_path / "drive.key"
    auth.write_key_file(path)
    assert oct(path.stat().st_mode & 0o777) == "0o600"
    key = auth.load_key(path)
    assert len(key) == 32
    other = tmp_path / "other.key"
    auth.write_key_file(other)
    assert auth.load_key(other) != key
    with pytest.raises(FileExistsError):
        auth.write_key_file(path)                  # never replaced
    assert auth.load_key(path) == key


@pytest.mark.parametrize("mode", [0o640, 0o604, 0o620, 0o644, 0o660])
def test_a_key_file_others_can_access_is_refused(tmp_path, mode):
    path = tmp_path / "drive.key"
    auth.write_key_file(path)
    os.chmod(path, mode)
    with pytest.raises(auth.KeyFileError, match="group or others.*chmod 600"):
        auth.load_key(path)


@pytest.mark.parametrize("text", ["", "abc", "00" * 32, "zz" * 32, "11" * 31, "11" * 33])
def test_a_malformed_key_is_refused(tmp_path, text):
    path = tmp_path / "drive.key"
    path.write_text(text)
    os.chmod(path, 0o600)
    with pytest.raises(auth.KeyFileError):
        auth.load_key(path)


def test_a_missing_key_file_is_named(tmp_path):
    with pytest.raises(auth.KeyFileError, match="no such key file"):
        auth.load_key(tmp_path / "nope.key")


# --- seals ---------------------------------------------------------------------------------

def test_a_seal_is_the_hmac_sha256_of_the_body(key):
    body = b"any packet body"
    sealed = auth.seal(key, body)
    assert sealed == body + hmac.new(key, body, hashlib.sha256).digest()
    assert auth.unseal(key, sealed) == body


def test_every_changed_bit_and_another_key_fail_the_seal(key):
    sealed = auth.seal(key, b"\x00" * 20)
    for i in range(len(sealed)):
        for bit in (0x01, 0x80):
            forged = bytearray(sealed)
            forged[i] ^= bit
            with pytest.raises(auth.AuthError):
                auth.unseal(key, bytes(forged))
    with pytest.raises(auth.AuthError):
        auth.unseal(auth.LOOPBACK_KEY, sealed)
    with pytest.raises(auth.AuthError):
        auth.unseal(key, sealed[:auth.TAG_SIZE])


# --- handshake -----------------------------------------------------------------------------

def test_both_ends_derive_the_same_session_key_and_it_depends_on_both_nonces(key):
    drive = auth.DriveSessions(key, "xy-emulator", nonce=counter_nonces(0))
    host = handshake(key, drive)
    body, new = drive.open_command(host.seal_command(b"command 1"), HOST)
    assert (body, new) == (b"command 1", True)
    assert drive.current.key == host.session_key
    assert host.session_key == auth.session_key(key, host.client_nonce, (1).to_bytes(16, "big"))
    assert auth.session_key(key, b"a" * 16, b"b" * 16) != auth.session_key(key, b"a" * 16, b"c" * 16)


def test_a_stranger_without_the_key_can_neither_say_hello_nor_command(key):
    drive = auth.DriveSessions(key, "xy-emulator", nonce=counter_nonces(0))
    host = handshake(key, drive)
    drive.open_command(host.seal_command(b"session starts"), HOST)
    stranger = auth.HostSession(auth.LOOPBACK_KEY)
    with pytest.raises(auth.AuthError):
        drive.on_hello(stranger.hello(), STRANGER)
    for packet in (b"\x00" * 50, auth.seal(auth.LOOPBACK_KEY, b"enable"),
                   auth.seal(key, b"sealed with K, not Ks")):
        for sender in (STRANGER, HOST):
            with pytest.raises(auth.AuthError):
                drive.open_command(packet, sender)
    assert drive.current.address == HOST           # states still go to the host


def test_a_replayed_hello_earns_a_useless_welcome_and_keeps_the_session(key):
    drive = auth.DriveSessions(key, "xy-emulator", nonce=counter_nonces(0))
    host = auth.HostSession(key, nonce=counter_nonces(1000))
    hello = host.hello()
    host.on_welcome(drive.on_hello(hello, HOST))
    first = host.seal_command(b"command 1")
    drive.open_command(first, HOST)
    welcome = drive.on_hello(hello, STRANGER)      # the stranger replays the recorded HELLO
    # the WELCOME carries a fresh drive nonce: the stranger, without K, has no session key,
    # and the host's recorded command does not open the stranger's pending session
    _, drive_nonce, _ = auth.parse_welcome(key, welcome)
    assert drive_nonce != (1).to_bytes(16, "big")                  # a fresh nonce, ...
    assert drive.pending[-1].key != drive.current.key              # ... so another Ks
    with pytest.raises(auth.AuthError):
        drive.open_command(first, STRANGER)
    assert drive.current.address == HOST
    assert drive.seal_state(b"state")[1] == HOST


def test_packets_of_an_earlier_session_fail_in_the_next(key):
    drive = auth.DriveSessions(key, "xy-emulator", nonce=counter_nonces(0))
    old = handshake(key, drive, nonce=counter_nonces(1000))
    recorded = old.seal_command(b"enable, 0.5 A")
    drive.open_command(recorded, HOST)
    new = handshake(key, drive, nonce=counter_nonces(2000))
    assert drive.open_command(new.seal_command(b"hello again"), HOST) == (b"hello again", True)
    with pytest.raises(auth.AuthError):
        drive.open_command(recorded, HOST)
    state, _ = drive.seal_state(b"state of the new session")
    with pytest.raises(auth.AuthError):
        old.open_state(state)
    assert new.open_state(state) == b"state of the new session"


def test_a_welcome_for_another_handshake_is_refused(key):
    drive = auth.DriveSessions(key, "xy-emulator", nonce=counter_nonces(0))
    host = auth.HostSession(key, nonce=counter_nonces(1000))
    stale = drive.on_hello(host.hello(), HOST)
    host.hello()                                   # a newer handshake
    with pytest.raises(auth.StaleWelcome, match="another handshake"):
        host.on_welcome(stale)
    assert not host.established
    with pytest.raises(auth.AuthError):
        host.seal_command(b"too early")


def test_sequence_numbers_reject_replays_within_a_session():
    session = auth.Session(HOST, b"k" * 32)
    session.accept_sequence(1)
    session.accept_sequence(5)
    for old in (5, 4, 0):
        with pytest.raises(auth.AuthError, match="replayed"):
            session.accept_sequence(old)
    session.accept_sequence(6)


def test_pending_handshakes_are_bounded_and_the_newest_per_address_wins(key):
    drive = auth.DriveSessions(key, "xy-emulator", nonce=counter_nonces(0))
    hosts = [auth.HostSession(key, nonce=counter_nonces(1000 * i)) for i in range(1, 7)]
    for i, host in enumerate(hosts):
        host.on_welcome(drive.on_hello(host.hello(), ("127.0.0.1", 41000 + i)))
    assert len(drive.pending) == auth.DriveSessions.PENDING
    with pytest.raises(auth.AuthError):            # the oldest was dropped
        drive.open_command(hosts[0].seal_command(b"x"), ("127.0.0.1", 41000))
    assert drive.open_command(hosts[5].seal_command(b"x"), ("127.0.0.1", 41005))[1]
    again = auth.HostSession(key, nonce=counter_nonces(9000))
    first = auth.HostSession(key, nonce=counter_nonces(8000))
    first.on_welcome(drive.on_hello(first.hello(), STRANGER))
    again.on_welcome(drive.on_hello(again.hello(), STRANGER))
    assert sum(s.address == STRANGER for s in drive.pending) == 1
    with pytest.raises(auth.AuthError):
        drive.open_command(first.seal_command(b"x"), STRANGER)


def test_handshake_packets_are_recognised_by_their_header(key):
    host = auth.HostSession(key)
    assert auth.is_handshake(host.hello())
    assert not auth.is_handshake(b"XYD1\x01" + b"\x00" * 40)
    with pytest.raises(auth.AuthError, match="not a HELLO"):
        auth.parse_hello(key, b"XYD2\x04" + b"\x00" * 48)
    with pytest.raises(ValueError, match="longer than 16"):
        auth.build_welcome(key, b"a" * 16, b"b" * 16, "a-very-long-drive-name")


@pytest.mark.parametrize("size", [1, 16, 32, 63, 64, 65, 200])
def test_the_sealer_is_hmac_sha256_for_any_key_and_body(size):
    rng = random.Random(size)
    key = bytes(rng.randrange(256) for _ in range(size))
    sealer = auth.Sealer(key)
    for length in (0, 1, 34, 55, 56, 64, 99, 1000):
        body = bytes(rng.randrange(256) for _ in range(length))
        assert sealer.tag(body) == hmac.new(key, body, hashlib.sha256).digest()
        assert sealer.seal(body) == auth.seal(key, body)
        assert sealer.unseal(auth.seal(key, body + b"x")) == body + b"x"
    assert sealer.tag(b"again") == sealer.tag(b"again")           # the pads are not consumed
    with pytest.raises(auth.AuthError):
        sealer.unseal(auth.seal(key + b"!", b"another key"))


def test_a_wrong_drive_or_a_repeated_welcome_opens_no_session(key):
    drive = auth.DriveSessions(key, "the-lab-x-axis", nonce=counter_nonces(0))
    host = auth.HostSession(key, nonce=counter_nonces(1000))
    welcome = drive.on_hello(host.hello(), HOST)
    with pytest.raises(auth.WrongDrive, match="it reports 'the-lab-x-axis', expected 'xy-emu"):
        host.on_welcome(welcome, expected_drive_id="xy-emulator")
    assert not host.established and host.sealer is None
    assert host.on_welcome(welcome, expected_drive_id="the-lab-x-axis") == "the-lab-x-axis"
    first = host.session_key
    with pytest.raises(auth.StaleWelcome, match="repeated"):
        host.on_welcome(welcome)
    assert host.session_key == first
    host.hello()                                   # a new handshake keeps the session ...
    assert host.session_key == first and host.established
    with pytest.raises(auth.AuthError):            # ... and refuses the old WELCOME
        host.on_welcome(welcome)
