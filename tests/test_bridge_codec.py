"""Codec, messages and the shared vectors (firmware_bridge.codec / .messages / vectors/)."""

from __future__ import annotations

import random
from dataclasses import fields

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_bridge import messages as m
from firmware_bridge.codec import (
    MAX_ENCODED_BYTES, FrameDecoder, FrameError, SeqTracker, crc16, decode_frame, encode_frame,
)
from firmware_bridge.vectors import make_vectors


def _parse_vectors():
    good, bad = [], []
    for line in make_vectors.VECTORS_PATH.read_text().splitlines():
        if not line.strip() or line.startswith("#"):
            continue
        head, hexpart = line.split("|")
        wire = bytes.fromhex(hexpart)
        words = head.split()
        if words[0] == "!reject":
            bad.append((words[1], words[2], wire))
        else:
            kv = dict(w.split("=") for w in words[2:])
            good.append((words[0], words[1], {k: int(v) for k, v in kv.items()}, wire))
    return good, bad


GOOD, BAD = _parse_vectors()


def test_crc_check_value():
    assert crc16(b"123456789") == 0x29B1


def test_vectors_file_matches_generator():
    assert make_vectors.VECTORS_PATH.read_text() == make_vectors.render()
    assert make_vectors.main(["--check"]) == 0


def test_vectors_cover_every_type_and_reject_reason():
    assert {v[1] for v in GOOD} == set(m.BY_NAME)
    assert {b[1] for b in BAD} == {"crc", "short", "cobs", "bad_length", "unknown_type", "overrun"}


@pytest.mark.parametrize("name,type_name,values,wire", GOOD, ids=[v[0] for v in GOOD])
def test_vector_decodes_and_reencodes(name, type_name, values, wire):
    assert wire.count(0) == 1 and wire[-1] == 0
    seq, msg = m.decode_payload(decode_frame(wire[:-1]))
    assert type(msg) is m.BY_NAME[type_name]
    assert seq == values.pop("seq")
    assert {f.name: getattr(msg, f.name) for f in fields(msg)} == values
    assert m.encode(msg, seq) == wire


def _reject_reason(wire: bytes) -> str:
    try:
        m.decode_payload(decode_frame(wire[:-1]))
    except (FrameError, m.MessageError) as exc:
        return exc.reason
    return "accepted"


@pytest.mark.parametrize("name,reason,wire", BAD, ids=[b[0] for b in BAD])
def test_reject_vector_is_rejected_for_its_reason(name, reason, wire):
    assert _reject_reason(wire) == reason
    dec = FrameDecoder(synced=True)
    payloads = dec.feed(wire)
    if reason in ("crc", "short", "cobs", "overrun"):
        assert payloads == [] and dec.counters.discarded == 1


def test_decoder_discards_bytes_before_first_delimiter():
    frame = m.encode(m.Ping(7), 1)
    dec = FrameDecoder()
    assert dec.feed(frame[3:] + frame) == [decode_frame(frame[:-1])]
    assert dec.counters.partial == 1 and dec.counters.frames == 1


def test_decoder_overrun_then_resync():
    dec = FrameDecoder(synced=True)
    frame = m.encode(m.Ack(1, 2), 3)
    out = dec.feed(bytes([0x22] * (MAX_ENCODED_BYTES + 50)) + b"\x00" + frame)
    assert len(out) == 1 and dec.counters.overruns == 1


def test_empty_frames_are_ignored_not_errors():
    dec = FrameDecoder(synced=True)
    assert dec.feed(b"\x00\x00" + m.encode(m.Hello(), 0)) == [b"\x01\x00"]
    assert dec.counters.empty == 2 and dec.counters.discarded == 0


def test_seq_tracker_counts_gaps_and_duplicates():
    t = SeqTracker()
    results = [t.observe(s) for s in (250, 251, 251, 254, 3)]
    assert results == [True, True, False, True, True]
    assert t.duplicates == 1 and t.lost == 2 + 4


def test_encode_rejects_out_of_range_fields():
    with pytest.raises(m.MessageError) as err:
        m.encode(m.Pulse(2**32, 10), 0)
    assert err.value.reason == "bad_field"
    with pytest.raises(m.MessageError):
        m.encode(m.Hello(), 256)


# --- Hypothesis: any message round-trips; any byte stream resyncs

def _message_strategy():
    strategies = []
    for cls in m.BY_NAME.values():
        limits = {"B": 0xFF, "H": 0xFFFF, "I": 0xFFFFFFFF}
        args = [st.integers(0, limits[c]) for c in cls.FORMAT[1:]]
        strategies.append(st.builds(cls, *args))
    return st.one_of(strategies)


MESSAGES = _message_strategy()


@given(MESSAGES, st.integers(0, 255))
def test_any_message_round_trips(msg, seq):
    wire = m.encode(msg, seq)
    assert 0 not in wire[:-1] and wire[-1] == 0 and len(wire) - 1 <= MAX_ENCODED_BYTES
    dec = FrameDecoder(synced=True)
    assert [m.decode_payload(p) for p in dec.feed(wire)] == [(seq, msg)]


@given(st.binary(min_size=1, max_size=64))
def test_any_payload_frames_round_trip(payload):
    if len(payload) < 2:
        payload += b"\x00"
    assert decode_frame(encode_frame(payload)[:-1]) == payload


@settings(max_examples=200, derandomize=True)  # deterministic: CRC-16 lets ~1 in 65536 bad frames through
@given(st.binary(max_size=300), st.lists(MESSAGES, min_size=1, max_size=5), st.integers(0, 2**32 - 1))
def test_garbage_never_breaks_the_frame_after_a_delimiter(garbage, msgs, seed):
    """Any garbage, then a delimiter, then frames: every frame after it is decoded."""
    wire = b"".join(m.encode(msg, i) for i, msg in enumerate(msgs))
    dec = FrameDecoder(synced=bool(seed & 1))
    got = dec.feed(garbage) + dec.feed(b"\x00" + wire)
    decoded = [m.decode_payload(p).message for p in got[-len(msgs):]]
    assert decoded == msgs


@settings(max_examples=200, derandomize=True)  # deterministic: CRC-16 lets ~1 in 65536 bad frames through
@given(st.lists(MESSAGES, min_size=3, max_size=12), st.integers(0, 2**32 - 1))
def test_corrupted_stream_loses_at_most_the_damaged_frames(msgs, seed):
    """Flip, drop or duplicate one byte: only the frames it touched are lost, never raise."""
    frames = [m.encode(msg, i) for i, msg in enumerate(msgs)]
    stream = bytearray(b"".join(frames))
    rng = random.Random(seed)
    pos = rng.randrange(len(stream))
    kind = rng.choice(("flip", "drop", "dup"))
    if kind == "flip":
        stream[pos] ^= rng.randrange(1, 256)
    elif kind == "drop":
        del stream[pos]
    else:
        stream.insert(pos, stream[pos])
    dec = FrameDecoder(synced=True)
    good = []
    for p in dec.feed(bytes(stream)):
        try:
            good.append(m.decode_payload(p).message)
        except m.MessageError:
            pass
    # a damaged byte can spoil its own frame and (if it was or became a delimiter) one neighbour
    assert len(good) >= len(msgs) - 2
    assert all(g in msgs for g in good)
