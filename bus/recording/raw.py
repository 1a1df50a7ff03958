"""The raw channel of a recording: every message kept as bytes, whatever its topic, on
one channel, each prefixed with the topic it arrived on.

A recorder gives a channel only to a topic of the fleet's contract that carried a valid
message, and to at most ``bus.recording.recorder.MAX_CONTRACT_CHANNELS`` of them. The
rest (a key of no known kind, bytes that are not a valid message, a valid message past
the cap) goes to the raw channel, so that no input can exhaust MCAP's 16-bit channel ids
and nothing received is lost.

Layout of a raw message's data (the envelope)::

    topic_length   uint32, little-endian: bytes of the topic that follow
    topic          UTF-8 (lone surrogates kept, ``surrogatepass``)
    payload        the bytes as received, to the end of the message

The channel: topic ``RAW_TOPIC``, message encoding ``RAW_ENCODING``, no schema, metadata
``{RAW_ENVELOPE_KEY: RAW_ENVELOPE, INVALID_METADATA_KEY: "true"}``; each message's
``publish_time`` is its ``log_time`` and its ``sequence`` 0 (it has no valid header).
"""

from __future__ import annotations

import struct
from collections.abc import Mapping

from robots.errors import LogError

__all__ = [
    "INVALID_METADATA_KEY", "RAW_ENCODING", "RAW_ENVELOPE", "RAW_ENVELOPE_KEY", "RAW_TOPIC",
    "is_raw_channel", "unwrap", "wrap"]

RAW_TOPIC = "formation.raw"
"""Topic of the raw channel: no fleet's key (``bus.keys.parse_key`` knows it not), and
never republished as it is (a replay unwraps each message onto its own topic)."""
RAW_ENCODING = "application/octet-stream"
"""Message encoding of channels of raw bytes (they have no schema)."""
INVALID_METADATA_KEY = "formation.invalid"
"""Channel metadata key marking bytes kept raw (not a valid message, or off the contract).
Files written before the raw channel have one such channel per topic, without envelope."""
RAW_ENVELOPE_KEY = "formation.envelope"
"""Channel metadata key naming the layout of its messages' data..."""
RAW_ENVELOPE = "u32le-topic-length,topic,payload"
"""...the one of this module's docstring."""

_LENGTH = struct.Struct("<I")


def wrap(topic: str, payload: bytes) -> bytes:
    """The envelope of ``payload`` received on ``topic``."""
    name = topic.encode("utf-8", "surrogatepass")
    return _LENGTH.pack(len(name)) + name + payload


def unwrap(data: bytes) -> tuple[str, bytes]:
    """(topic, payload) of an envelope; raises ``LogError`` naming what is wrong."""
    if len(data) < _LENGTH.size:
        raise LogError(f"raw message of {len(data)} bytes: expected at least the "
                       f"{_LENGTH.size}-byte topic length")
    (length,) = _LENGTH.unpack_from(data)
    end = _LENGTH.size + length
    if end > len(data):
        raise LogError(f"raw message of {len(data)} bytes: its topic length {length} runs "
                       "past its end")
    try:
        topic = data[_LENGTH.size:end].decode("utf-8", "surrogatepass")
    except UnicodeDecodeError as exc:
        raise LogError(f"raw message: its topic is not UTF-8 ({exc.reason})") from None
    return topic, data[end:]


def is_raw_channel(metadata: Mapping[str, str]) -> bool:
    """Whether a channel with this metadata is a raw channel of envelopes."""
    return metadata.get(RAW_ENVELOPE_KEY) == RAW_ENVELOPE
