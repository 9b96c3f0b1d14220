"""Authentication of the drive link: a per-drive secret key, a nonce handshake, HMAC-SHA256 on
every packet (no ROS, no sockets).

The threat is another process on the host or the network that can send UDP datagrams to
the drive or to the bridge: without the key it must not open a session, enable, reset,
disable or move the drive, or make the drive send its state packets elsewhere; a packet
recorded earlier must not work again.

Key
    A file holding 32 random bytes as 64 hex digits (``write_key_file`` makes one). It is
    refused when its mode lets the group or others read or write it (as ssh refuses a
    private key), when it is not 64 hex digits, or when it is all zeros.

Handshake (two datagrams, both sealed with the long-term key K)
    HELLO    host -> drive: magic, kind 3, client_nonce (16 random bytes)
    WELCOME  drive -> host: magic, kind 4, client_nonce (echoed), drive_nonce (16 random
             bytes), drive_id (16 bytes ASCII)
    Both ends then derive the session key Ks = HMAC-SHA256(K, "xy-stage session" ||
    client_nonce || drive_nonce). Every STATE and COMMAND of the session is sealed with Ks,
    so a packet of an earlier session (another nonce pair) fails its check, and a sequence
    number not above the last one is a replay within the session.

    The drive answers every valid HELLO but keeps its current session until the first
    COMMAND sealed with the new Ks arrives: a replayed HELLO earns the replayer a WELCOME
    it cannot use (it cannot compute Ks), and the drive's state packets keep going where
    they went.

Seal
    ``seal(key, body) = body || HMAC-SHA256(key, body)`` (32 bytes), checked with
    ``hmac.compare_digest``. It replaces the CRC-32 of the unauthenticated protocol: it
    detects corruption as well. On the 1 kHz path a ``Sealer`` hashes the key's inner and
    outer pads once, and each packet costs ~0.9 us instead of ~2 us for ``hmac.digest``,
    which hashes them anew.

Without a key file the link uses ``LOOPBACK_KEY``, a well-known key: the same packets and
handshake, no secret. It is meant for an emulator on this machine; the emulator refuses a
non-loopback address without a key file.
"""
from __future__ import annotations

import hashlib
import hmac
import os
import secrets
import stat
from dataclasses import dataclass, field
from pathlib import Path

MAGIC = b"XYD2"
HELLO, WELCOME = 3, 4
TAG_SIZE = 32                       # HMAC-SHA256
NONCE_SIZE = 16
KEY_SIZE = 32
LOOPBACK_KEY = hashlib.sha256(b"xy-stage loopback drive link: no secret").digest()
SESSION_LABEL = b"xy-stage session"
HELLO_SIZE = 4 + 1 + NONCE_SIZE + TAG_SIZE
WELCOME_SIZE = 4 + 1 + 2 * NONCE_SIZE + 16 + TAG_SIZE


class AuthError(ValueError):
    """A packet that fails its HMAC, is not a handshake packet, or replays an old one."""


class KeyFileError(ValueError):
    """A key file that cannot be used: missing, readable by others, or malformed."""


class StaleWelcome(AuthError):
    """An authentic WELCOME, but for an earlier HELLO (said again since) or a second copy:
    late or replayed, never used."""


class WrongDrive(ValueError):
    """An authentic WELCOME from a drive that reports another drive_id than the expected."""


def load_key(path: str | os.PathLike) -> bytes:
    """The 32-byte key in ``path`` (64 hex digits), refused unless only its owner can read
    and write it."""
    path = Path(path)
    try:
        mode = path.stat().st_mode
        text = path.read_text(encoding="ascii").strip()
    except FileNotFoundError:
        raise KeyFileError(f"{path}: no such key file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise KeyFileError(f"{path}: cannot read the key file ({exc})") from None
    if not stat.S_ISREG(mode):
        raise KeyFileError(f"{path}: not a regular file")
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise KeyFileError(f"{path}: the key file is accessible by group or others "
                           f"(mode {stat.S_IMODE(mode):04o}); chmod 600 {path}")
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) != KEY_SIZE:
        raise KeyFileError(f"{path}: a key file holds {2 * KEY_SIZE} hex digits "
                           f"(make one with `xystage drive-key PATH`)")
    if key == bytes(KEY_SIZE):
        raise KeyFileError(f"{path}: the key is all zeros")
    return key


def write_key_file(path: str | os.PathLike) -> None:
    """A new random key in a new file of mode 0600 (an existing file is never replaced)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w", encoding="ascii") as f:
        f.write(secrets.token_hex(KEY_SIZE) + "\n")


def seal(key: bytes, body: bytes) -> bytes:
    """``body`` followed by its HMAC-SHA256 under ``key``."""
    return body + hmac.digest(key, body, "sha256")


def unseal(key: bytes, data: bytes) -> bytes:
    """The body of a sealed packet; ``AuthError`` when its tag does not match."""
    if len(data) <= TAG_SIZE:
        raise AuthError("packet too short to carry an HMAC")
    body, tag = data[:-TAG_SIZE], data[-TAG_SIZE:]
    if not hmac.compare_digest(hmac.digest(key, body, "sha256"), tag):
        raise AuthError("HMAC mismatch (another key, another session, or a corrupted packet)")
    return body


class Sealer:
    """``seal``/``unseal`` under one key, its HMAC state computed once: what every STATE and
    COMMAND of a session goes through.

    HMAC-SHA256 as RFC 2104 defines it, H((K ^ opad) || H((K ^ ipad) || body)), with the two
    padded key blocks hashed once here: a packet then costs two copies of a SHA-256 state,
    two updates and two digests (~0.9 us), where ``hmac.digest`` hashes the pads anew every
    time (~2 us) and a copied ``hmac.HMAC`` costs ~1.5 us. The tests check it against
    ``hmac``."""
    __slots__ = ("key", "_inner", "_outer")
    BLOCK = 64                          # SHA-256's block size [bytes]

    def __init__(self, key: bytes):
        self.key = key
        block = hashlib.sha256(key).digest() if len(key) > self.BLOCK else key
        block = block.ljust(self.BLOCK, b"\0")
        self._inner = hashlib.sha256(bytes(b ^ 0x36 for b in block))
        self._outer = hashlib.sha256(bytes(b ^ 0x5C for b in block))

    def tag(self, body) -> bytes:
        inner = self._inner.copy()
        inner.update(body)
        outer = self._outer.copy()
        outer.update(inner.digest())
        return outer.digest()

    def seal(self, body: bytes) -> bytes:
        return body + self.tag(body)

    def check(self, data: bytes) -> None:
        """``AuthError`` unless the last TAG_SIZE bytes of ``data`` are the tag of the rest."""
        if len(data) <= TAG_SIZE:
            raise AuthError("packet too short to carry an HMAC")
        if not hmac.compare_digest(self.tag(data[:-TAG_SIZE]), data[-TAG_SIZE:]):
            raise AuthError("HMAC mismatch (another key, another session, or a corrupted packet)")

    def unseal(self, data: bytes) -> bytes:
        self.check(data)
        return data[:-TAG_SIZE]


def session_key(key: bytes, client_nonce: bytes, drive_nonce: bytes) -> bytes:
    """Ks = HMAC-SHA256(K, "xy-stage session" || client_nonce || drive_nonce)."""
    return hmac.digest(key, SESSION_LABEL + client_nonce + drive_nonce, "sha256")


def build_hello(key: bytes, client_nonce: bytes) -> bytes:
    return seal(key, MAGIC + bytes([HELLO]) + client_nonce)


def parse_hello(key: bytes, data: bytes) -> bytes:
    """The client nonce of a valid HELLO."""
    if len(data) != HELLO_SIZE or data[:4] != MAGIC or data[4] != HELLO:
        raise AuthError("not a HELLO")
    return unseal(key, data)[5:]


def build_welcome(key: bytes, client_nonce: bytes, drive_nonce: bytes, drive_id: str) -> bytes:
    name = drive_id.encode("ascii")
    if len(name) > 16:
        raise ValueError(f"drive_id {drive_id!r} is longer than 16 bytes")
    return seal(key, MAGIC + bytes([WELCOME]) + client_nonce + drive_nonce + name.ljust(16, b"\0"))


def parse_welcome(key: bytes, data: bytes) -> tuple[bytes, bytes, str]:
    """(client_nonce, drive_nonce, drive_id) of a valid WELCOME."""
    if len(data) != WELCOME_SIZE or data[:4] != MAGIC or data[4] != WELCOME:
        raise AuthError("not a WELCOME")
    body = unseal(key, data)
    client_nonce = body[5:5 + NONCE_SIZE]
    drive_nonce = body[5 + NONCE_SIZE:5 + 2 * NONCE_SIZE]
    try:
        drive_id = body[5 + 2 * NONCE_SIZE:].rstrip(b"\0").decode("ascii")
    except UnicodeDecodeError:
        raise AuthError("WELCOME: drive_id is not ASCII") from None
    return client_nonce, drive_nonce, drive_id


def is_handshake(data: bytes) -> bool:
    return len(data) > 4 and data[:4] == MAGIC and data[4] in (HELLO, WELCOME)


@dataclass
class Session:
    """One authenticated session: its peer address, key and the last sequence received."""
    address: tuple
    key: bytes
    last_sequence: int = -1
    sealer: Sealer = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        self.sealer = Sealer(self.key)

    def accept_sequence(self, sequence: int) -> None:
        """A sequence number must rise within a session: an equal or older one is a
        replay (``AuthError``)."""
        if sequence <= self.last_sequence:
            raise AuthError(f"replayed or reordered packet: sequence {sequence} after "
                            f"{self.last_sequence}")
        self.last_sequence = sequence


class DriveSessions:
    """The drive's side: answers HELLOs, and switches to a new session only when the first
    COMMAND sealed with its session key arrives.

    ``on_hello(data, sender)`` returns the WELCOME to send back (``AuthError`` if the HELLO is
    not valid); ``open_command(data, sender)`` returns ``(body, new_session)`` for a COMMAND
    that passes its HMAC under the current session's key, or under a pending handshake's
    key from the same address (``new_session`` is then True: the caller starts the session
    afresh, drive disabled). Anything else raises ``AuthError`` and changes nothing.
    """
    PENDING = 4          # handshakes kept waiting for their first command (newest kept)

    def __init__(self, key: bytes, drive_id: str, nonce=secrets.token_bytes):
        self.key = key
        self.drive_id = drive_id
        self.nonce = nonce
        self.current: Session | None = None
        self.pending: list[Session] = []

    def on_hello(self, data: bytes, sender) -> bytes:
        client_nonce = parse_hello(self.key, data)
        drive_nonce = self.nonce(NONCE_SIZE)
        self.pending = [s for s in self.pending if s.address != sender][-(self.PENDING - 1):]
        self.pending.append(Session(sender, session_key(self.key, client_nonce, drive_nonce)))
        return build_welcome(self.key, client_nonce, drive_nonce, self.drive_id)

    def open_command(self, data: bytes, sender) -> tuple[bytes, bool]:
        if self.current is not None and sender == self.current.address:
            try:
                return self.current.sealer.unseal(data), False
            except AuthError:
                pass                  # perhaps the first command of a new handshake
        for session in self.pending:
            if session.address == sender:
                body = session.sealer.unseal(data)
                self.current = session
                self.pending = [s for s in self.pending if s is not session]
                return body, True
        raise AuthError("a packet from outside the session")

    def seal_state(self, body: bytes) -> tuple[bytes, tuple] | None:
        """A STATE body sealed for the current session, and where to send it (None before a
        session exists)."""
        if self.current is None:
            return None
        return self.current.sealer.seal(body), self.current.address


class HostSession:
    """The host's (bridge's) side: ``hello()`` starts a handshake with a fresh nonce,
    ``on_welcome(data)`` completes it, then ``seal_command`` / ``open_state`` (or
    ``sealer`` directly) protect the session's packets. A WELCOME for another nonce, or any
    packet without the key, raises ``AuthError`` and changes nothing; so does an authentic
    WELCOME from another drive than ``expected_drive_id`` (``WrongDrive``). A new handshake
    keeps the session it replaces until its WELCOME arrives."""

    def __init__(self, key: bytes, nonce=secrets.token_bytes):
        self.key = key
        self.nonce = nonce
        self.client_nonce: bytes | None = None
        self.session_key: bytes | None = None
        self.sealer: Sealer | None = None
        self.drive_id: str | None = None
        self.answered = False             # the WELCOME of the newest HELLO has come

    def hello(self) -> bytes:
        self.client_nonce = self.nonce(NONCE_SIZE)
        self.answered = False
        return build_hello(self.key, self.client_nonce)

    def on_welcome(self, data: bytes, expected_drive_id: str | None = None) -> str:
        client_nonce, drive_nonce, drive_id = parse_welcome(self.key, data)
        if client_nonce != self.client_nonce:
            raise StaleWelcome("WELCOME for another handshake (replayed or late)")
        if self.answered:
            raise StaleWelcome("WELCOME repeated: this handshake is complete")
        if expected_drive_id is not None and drive_id != expected_drive_id:
            raise WrongDrive(f"wrong drive: it reports {drive_id!r}, expected "
                             f"{expected_drive_id!r}")
        self.session_key = session_key(self.key, client_nonce, drive_nonce)
        self.sealer = Sealer(self.session_key)
        self.answered = True              # a second copy of this WELCOME is refused
        self.drive_id = drive_id
        return drive_id

    @property
    def established(self) -> bool:
        return self.session_key is not None

    def seal_command(self, body: bytes) -> bytes:
        if self.sealer is None:
            raise AuthError("no session yet: the drive has not answered the HELLO")
        return self.sealer.seal(body)

    def open_state(self, data: bytes) -> bytes:
        if self.sealer is None:
            raise AuthError("no session yet")
        return self.sealer.unseal(data)
