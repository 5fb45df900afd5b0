"""Framing of the sync-device protocol (PROTOCOL.md section 3).

A frame on the wire is ``COBS(payload || crc16_le(payload)) || 0x00``. COBS
comes from the maintained ``cobs`` package and the CRC-16/CCITT-FALSE from the
standard library (``binascii.crc_hqx`` with initial value 0xFFFF).

:class:`FrameDecoder` turns an arbitrary byte stream into payloads. It never
raises on bad input: every discarded frame increments a counter in
:class:`DecoderCounters`, and decoding resumes after the next delimiter, so
the receiver resyncs within one frame. :class:`SeqTracker` counts lost and
duplicated messages from the ``seq`` byte.
"""

from __future__ import annotations

import binascii
from dataclasses import dataclass

from cobs import cobs

from vpigeon.errors import DeviceError

DELIMITER = 0x00
#: largest payload (type + seq + body) a sender may put in one frame, bytes
MAX_PAYLOAD_BYTES = 64
#: a frame with more encoded bytes than this (delimiter excluded) is an overrun
MAX_ENCODED_BYTES = 128
#: payload + CRC shortest legal frame: type, seq, crc16
MIN_DECODED_BYTES = 4
CRC_INIT = 0xFFFF


class FrameError(DeviceError):
    """A frame could not be encoded or decoded.

    ``reason`` is one of ``"cobs"``, ``"short"``, ``"crc"``, ``"overrun"``,
    ``"too_long"``.
    """

    default_hint = "check the cable and baud rate; the device and host must speak protocol version 1"

    def __init__(self, message: str, reason: str, hint: str | None = None):
        super().__init__(message, hint)
        self.reason = reason


def crc16(payload: bytes) -> int:
    """CRC-16/CCITT-FALSE of ``payload`` (poly 0x1021, init 0xFFFF, no reflection)."""
    return binascii.crc_hqx(payload, CRC_INIT)


def encode_frame(payload: bytes) -> bytes:
    """Return the wire bytes of one frame, trailing ``0x00`` delimiter included.

    Parameters
    ----------
    payload : bytes
        ``type || seq || body``, at most :data:`MAX_PAYLOAD_BYTES` bytes.
    """
    if not 2 <= len(payload) <= MAX_PAYLOAD_BYTES:
        raise FrameError(
            f"payload of {len(payload)} bytes is outside 2..{MAX_PAYLOAD_BYTES}", "too_long"
        )
    body = bytes(payload) + crc16(payload).to_bytes(2, "little")
    return cobs.encode(body) + b"\x00"


def cobs_encode_into(src, dst: bytearray, offset: int = 0) -> int:
    """COBS-encode ``src`` (fewer than 254 bytes) into ``dst`` at ``offset``, delimiter included.

    Returns the number of bytes written (``len(src) + 2``). The allocation-free
    twin of ``cobs.encode(src) + b"\\x00"`` for the real-time path
    (:class:`firmware_bridge.messages.PulseEncoder`).
    """
    code_at, out, code = offset, offset + 1, 1
    for b in src:
        if b:
            dst[out] = b
            out += 1
            code += 1
        else:
            dst[code_at] = code
            code_at, out, code = out, out + 1, 1
    dst[code_at] = code
    dst[out] = 0
    return out + 1 - offset


def decode_frame(encoded: bytes) -> bytes:
    """Decode one frame's encoded bytes (delimiter excluded) to its payload.

    Raises
    ------
    FrameError
        With ``reason`` ``"overrun"``, ``"cobs"``, ``"short"`` or ``"crc"``.
    """
    if len(encoded) > MAX_ENCODED_BYTES:
        raise FrameError(f"frame of {len(encoded)} encoded bytes exceeds {MAX_ENCODED_BYTES}", "overrun")
    try:
        decoded = cobs.decode(bytes(encoded))
    except cobs.DecodeError as exc:
        raise FrameError(f"COBS decoding failed: {exc}", "cobs") from None
    if len(decoded) < MIN_DECODED_BYTES:
        raise FrameError(f"frame of {len(decoded)} decoded bytes is shorter than {MIN_DECODED_BYTES}", "short")
    payload, crc_le = decoded[:-2], decoded[-2:]
    expected = crc16(payload)
    got = int.from_bytes(crc_le, "little")
    if got != expected:
        raise FrameError(f"CRC mismatch: frame says 0x{got:04X}, payload gives 0x{expected:04X}", "crc")
    return payload


@dataclass
class DecoderCounters:
    """What a :class:`FrameDecoder` has seen, as running totals.

    Attributes
    ----------
    frames : int
        Good frames delivered.
    cobs_errors, short_frames, crc_errors, overruns : int
        Frames discarded for each reason (PROTOCOL.md section 3).
    partial : int
        Bytes-before-the-first-delimiter fragments discarded after start-up.
    empty : int
        Empty frames (``0x00 0x00``), ignored (used as a resync prefix).
    bytes_in : int
        All bytes fed.
    """

    frames: int = 0
    cobs_errors: int = 0
    short_frames: int = 0
    crc_errors: int = 0
    overruns: int = 0
    partial: int = 0
    empty: int = 0
    bytes_in: int = 0

    @property
    def discarded(self) -> int:
        """Frames discarded for any reason (empty frames excluded)."""
        return self.cobs_errors + self.short_frames + self.crc_errors + self.overruns + self.partial


_REASON_COUNTER = {"cobs": "cobs_errors", "short": "short_frames", "crc": "crc_errors", "overrun": "overruns"}


class FrameDecoder:
    """Streaming frame decoder with resync and counters.

    Parameters
    ----------
    synced : bool
        False (the default, a receiver that has just started) discards the
        bytes before the first delimiter as a partial frame; True treats the
        first bytes as the start of a frame.

    Examples
    --------
    >>> dec = FrameDecoder(synced=True)
    >>> dec.feed(encode_frame(b"\\x01\\x00"))
    [b'\\x01\\x00']
    """

    def __init__(self, synced: bool = False):
        self.counters = DecoderCounters()
        self._buf = bytearray()
        self._synced = synced
        self._overrun = False

    def reset(self, synced: bool = False) -> None:
        """Forget any partial frame (e.g. after a reconnect); counters are kept."""
        self._buf.clear()
        self._synced = synced
        self._overrun = False

    def feed(self, data: bytes) -> list[bytes]:
        """Consume ``data`` and return the payloads of the complete good frames in it."""
        self.counters.bytes_in += len(data)
        out: list[bytes] = []
        start = 0
        while True:
            end = data.find(b"\x00", start)
            if end < 0:
                self._append(data, start, len(data))
                return out
            self._append(data, start, end)
            payload = self._finish_frame()
            if payload is not None:
                out.append(payload)
            start = end + 1

    def _append(self, data: bytes, start: int, end: int) -> None:
        if self._overrun or start == end:
            return
        self._buf += data[start:end]
        if len(self._buf) > MAX_ENCODED_BYTES:
            self._overrun = True  # keep discarding until the next delimiter
            self._buf.clear()

    def _finish_frame(self) -> bytes | None:
        c = self.counters
        try:
            if not self._synced:
                if self._buf or self._overrun:
                    c.partial += 1
                return None
            if self._overrun:
                c.overruns += 1
                return None
            if not self._buf:
                c.empty += 1
                return None
            try:
                payload = decode_frame(self._buf)
            except FrameError as exc:
                setattr(c, _REASON_COUNTER[exc.reason], getattr(c, _REASON_COUNTER[exc.reason]) + 1)
                return None
            c.frames += 1
            return payload
        finally:
            self._buf.clear()
            self._synced = True
            self._overrun = False


@dataclass
class SeqTracker:
    """Counts lost and duplicated messages from the sender's ``seq`` byte.

    ``observe(seq)`` returns False for a duplicate (the same ``seq`` as the
    previous message, which the receiver ignores) and True otherwise; a gap
    adds ``(seq - expected) mod 256`` to ``lost``.
    """

    lost: int = 0
    duplicates: int = 0
    _last: int = -1

    def reset(self) -> None:
        """Accept any ``seq`` next (a new connection / device reboot); totals are kept."""
        self._last = -1

    def observe(self, seq: int) -> bool:
        if self._last >= 0:
            if seq == self._last:
                self.duplicates += 1
                return False
            self.lost += (seq - self._last - 1) % 256
        self._last = seq
        return True
