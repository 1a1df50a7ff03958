"""Crafted MCAP files that try to exhaust or crash a reader, generated on the spot.

* ``write_bomb``: a zstd chunk of a few tens of KB that inflates to a GiB (its record
  may say so, or claim a small size), in an otherwise whole file with a summary that
  indexes it.
* ``write_many_channels``: one robot state on each of thousands of channels.
* ``write_odd_channels``: a good robot's states, plus messages on channels that are not
  what a reader expects (a missing schema, an empty key segment, a wildcard, a key
  thousands of levels deep).
* ``write_states``: a long, valid recording, fast (pre-encoded states).
"""

from __future__ import annotations

import json
from pathlib import Path

import zstandard
from mcap.data_stream import RecordBuilder
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Schema,
    Statistics,
)
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

from bus.keys import state_key
from bus.messages import Pose2D, RobotState, Twist2D, WheelSpeeds, schema_name
from bus.recording import MCAP_MAGIC, PROFILE, SCENARIO_METADATA

__all__ = ["DEEP_LEVELS", "GIB", "WALL_NS", "state_bytes", "write_bomb", "write_many_channels",
           "write_odd_channels", "write_states"]

GIB = 2**30
WALL_NS = 1_700_000_000 * 10**9
"""A wall-clock start (2023-11-14), ns since the Unix epoch."""
_STATE = schema_name(RobotState)
_MESSAGE_FIXED_BYTES = 2 + 4 + 8 + 8  # channel id, sequence, log time, publish time


def state_bytes(robot_id: str, seq: int) -> bytes:
    """A valid ``RobotState`` of ``robot_id`` at ``seq`` (20 ms apart), as JSON."""
    return RobotState(
        robot_id=robot_id, seq=seq, stamp_ns=WALL_NS + seq * 20_000_000,
        sim_time_s=seq * 0.02, mode="leading",
        pose=Pose2D(x_m=0.001 * seq, y_m=0.0, theta_rad=0.0),
        twist=Twist2D(v_mps=0.05, omega_rad_s=0.0),
        wheels=WheelSpeeds(left_rad_s=5.0, right_rad_s=5.0),
    ).model_dump_json().encode()


def _state_schema() -> bytes:
    return json.dumps(RobotState.model_json_schema()).encode()


def write_bomb(path: Path, *, inflated_bytes: int = GIB, claimed_bytes: int | None = None
               ) -> int:
    """Write to ``path`` a whole MCAP file whose one chunk holds one message of
    ``inflated_bytes`` zeros, zstd-compressed (a few tens of KB for a GiB); the chunk
    record and its index claim ``claimed_bytes`` uncompressed (default: the truth).
    Returns the chunk's compressed size. Never holds more than a MiB in memory."""
    message_length = _MESSAGE_FIXED_BYTES + inflated_bytes
    head = bytearray(b"\x05") + message_length.to_bytes(8, "little")
    head += (1).to_bytes(2, "little") + (0).to_bytes(4, "little")
    head += WALL_NS.to_bytes(8, "little") * 2
    uncompressed = len(head) + inflated_bytes
    compressor = zstandard.ZstdCompressor(level=3).compressobj()
    parts = [compressor.compress(bytes(head))]
    block = bytes(2**20)
    left = inflated_bytes
    while left:
        n = min(left, len(block))
        parts.append(compressor.compress(block[:n]))
        left -= n
    parts.append(compressor.flush())
    data = b"".join(parts)
    claimed = uncompressed if claimed_bytes is None else claimed_bytes

    out = RecordBuilder()
    out.write(MCAP_MAGIC)
    Header(profile=PROFILE, library="hostile bomb").write(out)
    schema = Schema(id=1, name=_STATE, encoding=SchemaEncoding.JSONSchema, data=_state_schema())
    channel = Channel(id=1, topic=state_key("f", "leader"), message_encoding=MessageEncoding.JSON,
                      schema_id=1, metadata={})
    schema.write(out)
    channel.write(out)
    chunk_start = out.count
    Chunk(compression="zstd", data=data, message_start_time=WALL_NS, message_end_time=WALL_NS,
          uncompressed_crc=0, uncompressed_size=claimed).write(out)
    chunk_length = out.count - chunk_start
    DataEnd(data_section_crc=0).write(out)
    summary_start = out.count
    schema.write(out)
    channel.write(out)
    ChunkIndex(chunk_length=chunk_length, chunk_start_offset=chunk_start, compression="zstd",
               compressed_size=len(data), message_end_time=WALL_NS, message_index_length=0,
               message_index_offsets={}, message_start_time=WALL_NS,
               uncompressed_size=claimed).write(out)
    Statistics(attachment_count=0, channel_count=1, channel_message_counts={1: 1},
               chunk_count=1, message_count=1, message_end_time=WALL_NS,
               message_start_time=WALL_NS, metadata_count=0, schema_count=1).write(out)
    Footer(summary_start=summary_start, summary_offset_start=0, summary_crc=0).write(out)
    out.write(MCAP_MAGIC)
    path.write_bytes(out.end())
    return len(data)


def write_many_channels(path: Path, channels: int, *, fleet: str = "f") -> None:
    """One valid robot state on each of ``channels`` channels (robots ``r0``, ``r1``...)."""
    with path.open("wb") as f:
        writer = Writer(f, compression=CompressionType.ZSTD)
        writer.start(profile=PROFILE, library="hostile many channels")
        schema = writer.register_schema(_STATE, SchemaEncoding.JSONSchema, _state_schema())
        for i in range(channels):
            robot = f"r{i}"
            cid = writer.register_channel(state_key(fleet, robot), MessageEncoding.JSON, schema)
            writer.add_message(cid, log_time=WALL_NS + i * 1000, publish_time=WALL_NS + i * 1000,
                               sequence=0, data=state_bytes(robot, 0))
        writer.finish()


DEEP_LEVELS = 100_000


def write_odd_channels(path: Path, odd: str, *, states: int = 50) -> None:
    """``states`` states of robot ``leader`` of fleet ``f`` and of one odd channel:
    ``missing-schema`` (a state channel naming schema 7, which the file lacks),
    ``empty-segment`` (topic ``a//b``), ``wildcard`` (``formation/*/robot/*/command``),
    ``deep-topic`` (a topic ``DEEP_LEVELS`` levels deep) or ``deep-scenario`` (the
    scenario metadata nested ``DEEP_LEVELS`` levels deep)."""
    with path.open("wb") as f:
        writer = Writer(f, compression=CompressionType.ZSTD)
        writer.start(profile=PROFILE, library="hostile odd channels")
        schema = writer.register_schema(_STATE, SchemaEncoding.JSONSchema, _state_schema())
        good = writer.register_channel(state_key("f", "leader"), MessageEncoding.JSON, schema)
        topic, schema_id = {
            "missing-schema": (state_key("f", "ghost"), 7),
            "empty-segment": ("a//b", schema),
            "wildcard": ("formation/*/robot/*/command", schema),
            "deep-topic": ("a/" * DEEP_LEVELS + "b", schema),
            "deep-scenario": (state_key("f", "other"), schema),
        }[odd]
        other = writer.register_channel(topic, MessageEncoding.JSON, schema_id)
        for seq in range(states):
            t = WALL_NS + seq * 20_000_000
            writer.add_message(good, log_time=t, publish_time=t, sequence=seq,
                               data=state_bytes("leader", seq))
            writer.add_message(other, log_time=t + 1, publish_time=t + 1, sequence=seq,
                               data=state_bytes("ghost", seq))
        if odd == "deep-scenario":
            deep = '{"a":' * DEEP_LEVELS + "1" + "}" * DEEP_LEVELS
            writer.add_metadata(SCENARIO_METADATA, {"fleet": "f", "scenario": deep})
        writer.finish()


def write_states(path: Path, messages: int, *, robots: int = 4) -> None:
    """A valid recording of ``messages`` robot states of fleet ``f`` (``robots``
    robots, 20 ms apart), written from pre-encoded bytes (~150k messages a second)."""
    with path.open("wb") as f:
        writer = Writer(f, compression=CompressionType.ZSTD)
        writer.start(profile=PROFILE, library="hostile states")
        schema = writer.register_schema(_STATE, SchemaEncoding.JSONSchema, _state_schema())
        ids = [f"r{i}" for i in range(robots)]
        channels = [writer.register_channel(state_key("f", r), MessageEncoding.JSON, schema)
                    for r in ids]
        templates = [state_bytes(r, 1) for r in ids]
        for k in range(messages):
            i = k % robots
            t = WALL_NS + k * (20_000_000 // robots)
            writer.add_message(channels[i], log_time=t, publish_time=t, sequence=k // robots,
                               data=templates[i])
        writer.finish()
