"""Message authentication with the run key, which never leaves the run's processes.

Every payload on the wire is ``header || body || tag``:

* header: ``u8 len(sender) | sender | u8 len(channel) | channel | u64 seq`` (big endian);
* tag: the first TAG_BYTES of HMAC-SHA256(key, run_id || header || body).

The run id is authenticated but not sent, so a message cannot be replayed into another
run; the channel (the zenoh key it was published on, inside the run's namespace) is
authenticated, so it cannot be replayed on another key; the sequence number counts per
(sender, channel), so a replay on the same key is refused by the receiver's window.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets
import struct

TAG_BYTES = 16
_SEQ = struct.Struct(">Q")


class AuthError(ValueError):
    pass


def new_run_key() -> bytes:
    return secrets.token_bytes(32)


def key_from_env(value: str) -> bytes:
    """The run key as the launcher hands it to its children: hex text."""
    try:
        key = bytes.fromhex(value)
    except ValueError:
        raise AuthError("DECTRIG_RUN_KEY: expected hex text (as the launcher writes it)") from None
    if len(key) < 16:
        raise AuthError(f"DECTRIG_RUN_KEY: expected at least 16 bytes of key, got {len(key)}")
    return key


def _header(sender: str, channel: str, seq: int) -> bytes:
    s, c = sender.encode(), channel.encode()
    return bytes([len(s)]) + s + bytes([len(c)]) + c + _SEQ.pack(seq)


class Sealer:
    """One sender's side: seals its messages with increasing sequence numbers per channel."""

    def __init__(self, key: bytes, run_id: str, sender: str) -> None:
        if len(sender.encode()) > 255:
            raise AuthError("sender name longer than 255 bytes")
        self._mac = hmac.new(key, run_id.encode(), hashlib.sha256)
        self.sender = sender
        self._seq: dict[str, int] = {}

    def seal(self, channel: str, body: bytes) -> bytes:
        seq = self._seq.get(channel, 0)
        self._seq[channel] = seq + 1
        head = _header(self.sender, channel, seq)
        mac = self._mac.copy()
        mac.update(head)
        mac.update(body)
        return head + body + mac.digest()[:TAG_BYTES]


class Verifier:
    """A receiver's side: authentic and fresh messages only; everything else is counted."""

    def __init__(self, key: bytes, run_id: str, window: int = 4096) -> None:
        self._mac = hmac.new(key, run_id.encode(), hashlib.sha256)
        self.window = window
        self.refused = 0
        # (sender, channel) -> (lowest seq not yet seen, seqs seen above it)
        self._seen: dict[tuple[str, str], tuple[int, set[int]]] = {}

    def open(self, channel: str, payload: bytes) -> tuple[str, int, bytes] | None:
        parsed = self._parse(payload)
        if parsed is None:
            self.refused += 1
            return None
        sender, chan, seq, head_len = parsed
        mac = self._mac.copy()
        mac.update(payload[: len(payload) - TAG_BYTES])
        if not hmac.compare_digest(mac.digest()[:TAG_BYTES], payload[-TAG_BYTES:]):
            self.refused += 1
            return None
        if chan != channel or not self._fresh((sender, chan), seq):
            self.refused += 1
            return None
        return sender, seq, payload[head_len : len(payload) - TAG_BYTES]

    @staticmethod
    def _parse(p: bytes) -> tuple[str, str, int, int] | None:
        try:
            ls = p[0]
            sender = p[1 : 1 + ls].decode()
            lc = p[1 + ls]
            channel = p[2 + ls : 2 + ls + lc].decode()
            at = 2 + ls + lc
            (seq,) = _SEQ.unpack_from(p, at)
        except (IndexError, UnicodeDecodeError, struct.error):
            return None
        head_len = at + _SEQ.size
        if len(p) < head_len + TAG_BYTES:
            return None
        return sender, channel, seq, head_len

    def _fresh(self, stream: tuple[str, str], seq: int) -> bool:
        """Each seq once; a stream arrives almost in order, so a window above the lowest
        gap suffices (a far-ahead seq is refused: it would shift the window)."""
        base, ahead = self._seen.get(stream, (0, set()))
        if seq < base or seq in ahead or seq >= base + self.window:
            return False
        ahead.add(seq)
        while base in ahead:
            ahead.discard(base)
            base += 1
        self._seen[stream] = (base, ahead)
        return True
