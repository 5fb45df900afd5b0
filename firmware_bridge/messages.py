"""The messages of the sync-device protocol (PROTOCOL.md section 4).

Every message is a frozen dataclass whose fields are exactly the body fields
of the table in PROTOCOL.md, in wire order; ``struct`` formats give the byte
layout (all little-endian). :func:`encode` makes a complete wire frame,
:func:`decode_payload` parses a payload delivered by
:class:`firmware_bridge.codec.FrameDecoder`.
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import astuple, dataclass, fields
from enum import IntEnum
from typing import ClassVar, NamedTuple, Union

from firmware_bridge.codec import CRC_INIT, cobs_encode_into, encode_frame
from vpigeon.errors import DeviceError

PROTO_VERSION = 1
#: the first firmware version (major, minor) that knows PULSE_BY and ERROR LATE
PULSE_BY_SINCE = (0, 2)
#: the first firmware version (major, minor) that acknowledges with ACK_MASK instead of ACK
ACK_MASK_SINCE = (0, 3)
#: frame ids an ACK_MASK's ``fired_before`` covers (bit i: frame ``frame_id - 1 - i``)
ACK_MASK_BITS = 32


class MessageError(DeviceError):
    """A payload has an unknown type, a wrong body length, or a field out of range."""

    default_hint = "the device may run another protocol version; re-flash the firmware or update vpigeon"

    def __init__(self, message: str, reason: str, hint: str | None = None):
        super().__init__(message, hint)
        self.reason = reason  # "unknown_type" | "bad_length" | "bad_field"


@dataclass(frozen=True)
class Hello:
    TYPE: ClassVar[int] = 0x01
    FORMAT: ClassVar[str] = "<"


@dataclass(frozen=True)
class Info:
    TYPE: ClassVar[int] = 0x81
    FORMAT: ClassVar[str] = "<BBBBIII"
    proto_version: int
    fw_major: int
    fw_minor: int
    fw_patch: int
    device_id: int
    cpu_hz: int
    timestamp_hz: int


@dataclass(frozen=True)
class Pulse:
    TYPE: ClassVar[int] = 0x02
    FORMAT: ClassVar[str] = "<IH"
    frame_id: int
    width_us: int


@dataclass(frozen=True)
class PulseBy:
    """PULSE with a deadline (firmware 0.2): the configured width, leading edge by device ``deadline_us``."""

    TYPE: ClassVar[int] = 0x06
    FORMAT: ClassVar[str] = "<II"
    frame_id: int
    deadline_us: int


@dataclass(frozen=True)
class Ack:
    TYPE: ClassVar[int] = 0x82
    FORMAT: ClassVar[str] = "<II"
    frame_id: int
    t_us: int


@dataclass(frozen=True)
class AckMask:
    """ACK of firmware 0.3: also which of the 32 frame ids before ``frame_id`` produced an edge.

    Bit i of ``fired_before`` is set when the device produced the leading edge
    of frame ``frame_id - 1 - i`` (mod 2^32); ``prev_t_us`` is the edge time of
    the most recent of them (the lowest set bit), 0 when none is set. One good
    ACK_MASK therefore settles every ACK lost on the cable before it.
    """

    TYPE: ClassVar[int] = 0x88
    FORMAT: ClassVar[str] = "<IIII"
    frame_id: int
    t_us: int
    prev_t_us: int
    fired_before: int


@dataclass(frozen=True)
class Ping:
    TYPE: ClassVar[int] = 0x03
    FORMAT: ClassVar[str] = "<I"
    token: int


@dataclass(frozen=True)
class Pong:
    TYPE: ClassVar[int] = 0x83
    FORMAT: ClassVar[str] = "<III"
    token: int
    t_rx_us: int
    t_tx_us: int


@dataclass(frozen=True)
class Photodiode:
    TYPE: ClassVar[int] = 0x84
    FORMAT: ClassVar[str] = "<BII"
    edge: int
    t_us: int
    count: int


@dataclass(frozen=True)
class Heartbeat:
    TYPE: ClassVar[int] = 0x85
    FORMAT: ClassVar[str] = "<IBIIHH"
    t_us: int
    status: int
    pulses: int
    rx_frames: int
    rx_errors: int
    tx_dropped: int


@dataclass(frozen=True)
class Config:
    TYPE: ClassVar[int] = 0x04
    FORMAT: ClassVar[str] = "<HBBBHH"
    pulse_width_us: int = 1000
    polarity: int = 0
    barcode_interval_s: int = 0
    barcode_bit_ms: int = 10
    heartbeat_ms: int = 1000
    host_timeout_ms: int = 2000


@dataclass(frozen=True)
class ConfigAck:
    TYPE: ClassVar[int] = 0x86
    FORMAT: ClassVar[str] = "<HBBBHH"
    pulse_width_us: int
    polarity: int
    barcode_interval_s: int
    barcode_bit_ms: int
    heartbeat_ms: int
    host_timeout_ms: int


@dataclass(frozen=True)
class Stop:
    TYPE: ClassVar[int] = 0x05
    FORMAT: ClassVar[str] = "<"


@dataclass(frozen=True)
class Stopped:
    TYPE: ClassVar[int] = 0x87
    FORMAT: ClassVar[str] = "<I"
    t_us: int


@dataclass(frozen=True)
class Error:
    TYPE: ClassVar[int] = 0xEE
    FORMAT: ClassVar[str] = "<BBB"
    code: int
    ref_type: int
    ref_seq: int


Message = Union[Hello, Info, Pulse, PulseBy, Ack, AckMask, Ping, Pong, Photodiode, Heartbeat, Config, ConfigAck, Stop, Stopped, Error]

#: protocol name (as in PROTOCOL.md and the vectors file) -> message class
BY_NAME: dict[str, type] = {
    "HELLO": Hello, "INFO": Info, "PULSE": Pulse, "PULSE_BY": PulseBy, "ACK": Ack, "ACK_MASK": AckMask,
    "PING": Ping, "PONG": Pong,
    "PHOTODIODE": Photodiode, "HEARTBEAT": Heartbeat, "CONFIG": Config, "CONFIG_ACK": ConfigAck,
    "STOP": Stop, "STOPPED": Stopped, "ERROR": Error,
}
NAME_OF: dict[type, str] = {cls: name for name, cls in BY_NAME.items()}
BY_TYPE: dict[int, type] = {cls.TYPE: cls for cls in BY_NAME.values()}
_STRUCTS: dict[int, struct.Struct] = {cls.TYPE: struct.Struct(cls.FORMAT) for cls in BY_NAME.values()}


def fired_mask_after(prev_frame: int, prev_mask: int, frame: int) -> int:
    """``AckMask.fired_before`` of ``frame`` when the previous fired frame was ``prev_frame``.

    Parameters
    ----------
    prev_frame : int
        u32 frame id of the previous pulse whose edge the device produced, or -1 for none since boot.
    prev_mask : int
        That pulse's own ``fired_before``.
    frame : int
        u32 frame id of the pulse whose edge just happened.

    Returns
    -------
    int
        u32 mask (PROTOCOL.md section 4): the history shifted by the frame-id
        step, 0 when the step is 0, more than 32 or backwards (history restarts).
    """
    if prev_frame < 0:
        return 0
    d = (frame - prev_frame) & 0xFFFFFFFF
    if not 1 <= d <= ACK_MASK_BITS:
        return 0
    return ((prev_mask << d) | (1 << (d - 1))) & 0xFFFFFFFF

class ErrorCode(IntEnum):
    """ERROR.code values (PROTOCOL.md section 4; the C twin is ``enum proto_error`` in proto.h)."""

    BAD_CRC = 1
    BAD_LENGTH = 2
    UNKNOWN_TYPE = 3
    BAD_ARG = 4
    BUSY = 5
    OVERRUN = 6
    NOT_CONFIGURED = 7
    LATE = 8


#: ERROR.code -> name, as in PROTOCOL.md
ERROR_CODES = {int(c): c.name for c in ErrorCode}
#: HEARTBEAT.status bits
STATUS_CONFIGURED, STATUS_PULSE_ACTIVE, STATUS_BARCODE_ACTIVE = 0x01, 0x02, 0x04
STATUS_STOPPED, STATUS_HOST_TIMEOUT, STATUS_RX_OVERRUN = 0x08, 0x10, 0x20


class Decoded(NamedTuple):
    """A received message and the sender's sequence number."""

    seq: int
    message: Message


def is_host_to_device(msg_type: int) -> bool:
    """True for types 0x01-0x7F (host -> device), False for 0x80-0xFF."""
    return 0x01 <= msg_type <= 0x7F


def body_size(msg_type: int) -> int:
    """Body length in bytes of a known ``msg_type``."""
    return _STRUCTS[msg_type].size


def encode_payload(message: Message, seq: int) -> bytes:
    """``type || seq || body`` of ``message`` (no CRC, no COBS).

    Raises
    ------
    MessageError
        When a field does not fit its wire type (``reason = "bad_field"``).
    """
    if not 0 <= seq <= 255:
        raise MessageError(f"seq {seq} is outside 0..255", "bad_field")
    try:
        body = _STRUCTS[message.TYPE].pack(*astuple(message))
    except struct.error as exc:
        raise MessageError(f"{NAME_OF[type(message)]} field out of range: {exc} ({message})", "bad_field") from None
    return bytes((message.TYPE, seq)) + body


def encode(message: Message, seq: int) -> bytes:
    """Complete wire frame of ``message`` with sequence number ``seq``, delimiter included."""
    return encode_frame(encode_payload(message, seq))


def decode_payload(payload: bytes) -> Decoded:
    """Parse a CRC-checked payload into a :class:`Decoded` (seq, message).

    Raises
    ------
    MessageError
        ``reason = "unknown_type"`` or ``"bad_length"``.
    """
    msg_type = payload[0]
    cls = BY_TYPE.get(msg_type)
    if cls is None:
        raise MessageError(f"unknown message type 0x{msg_type:02X}", "unknown_type")
    st = _STRUCTS[msg_type]
    if len(payload) - 2 != st.size:
        raise MessageError(
            f"{NAME_OF[cls]} body has {len(payload) - 2} bytes, expected {st.size}", "bad_length"
        )
    return Decoded(payload[1], cls(*st.unpack_from(payload, 2)))


def field_names(cls: type) -> list[str]:
    """Body field names of a message class, in wire order."""
    return [f.name for f in fields(cls)]


class PulseEncoder:
    """PULSE or PULSE_BY frames, optionally with a PING behind, in one preallocated buffer.

    ``pulse(seq, frame_id)`` or ``pulse_by(seq, frame_id, deadline_us)``
    encodes the first frame and returns its wire length (12 or 14 bytes: COBS
    of a payload+CRC shorter than 254 bytes adds one byte, plus the
    delimiter); ``ping_after(n, seq, token)`` appends a PING (10 bytes) and
    returns the total; ``view(n)`` is a preallocated memoryview of the first
    ``n`` bytes. No call allocates; the bytes equal ``encode(...)`` of the
    same messages.
    """

    PULSE_BYTES, PULSE_BY_BYTES, PING_BYTES = 12, 14, 10
    _PULSE = struct.Struct("<BBIH")
    _PULSE_BY = struct.Struct("<BBII")
    _PING = struct.Struct("<BBI")
    _CRC = struct.Struct("<H")

    def __init__(self) -> None:
        self._payload = bytearray(12)  # type, seq, body (<= 8), crc16
        whole = memoryview(self._payload)
        self._src = {n: whole[:n] for n in (8, 10, 12)}  # payload + crc, by length
        self._crc_of = {n: whole[:n - 2] for n in (8, 10, 12)}
        self.wire = bytearray(self.PULSE_BY_BYTES + self.PING_BYTES)
        lengths = (self.PULSE_BYTES, self.PULSE_BY_BYTES, self.PULSE_BYTES + self.PING_BYTES,
                   self.PULSE_BY_BYTES + self.PING_BYTES)
        self._views = {n: memoryview(self.wire)[:n] for n in lengths}

    def _finish(self, n_src: int, offset: int) -> int:
        self._CRC.pack_into(self._payload, n_src - 2, binascii.crc_hqx(self._crc_of[n_src], CRC_INIT))
        return cobs_encode_into(self._src[n_src], self.wire, offset)

    def pulse(self, seq: int, frame_id: int, width_us: int = 0) -> int:
        self._PULSE.pack_into(self._payload, 0, Pulse.TYPE, seq, frame_id & 0xFFFFFFFF, width_us)
        return self._finish(10, 0)

    def pulse_by(self, seq: int, frame_id: int, deadline_us: int) -> int:
        self._PULSE_BY.pack_into(self._payload, 0, PulseBy.TYPE, seq, frame_id & 0xFFFFFFFF,
                                 deadline_us & 0xFFFFFFFF)
        return self._finish(12, 0)

    def ping_after(self, n: int, seq: int, token: int) -> int:
        self._PING.pack_into(self._payload, 0, Ping.TYPE, seq, token & 0xFFFFFFFF)
        return n + self._finish(8, n)

    def view(self, n: int) -> memoryview:
        return self._views[n]
