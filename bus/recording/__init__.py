"""MCAP recordings by the project's contract, and everything that writes, reads, checks,
copies or plays one back (floor 2, above the rest of ``bus``).

One channel per key of the fleet's contract (one raw channel for everything else, the
topic kept in each message: ``raw``), JSON messages with jsonschema schemas generated
from the pydantic models, zstd chunks. ``sequence`` is the message's ``seq``,
``publish_time`` its ``stamp_ns`` and ``log_time`` the instant the recorder received it.
The scenario of the run goes into the file both as a message on the fleet's scenario key
and as a metadata record.

* ``writer``: ``LogWriter``, the file's names (profile, metadata keys).
* ``raw``: the raw channel's envelope (topic, payload).
* ``heap``: the recorder process's C heap kept from creeping up (glibc thresholds, trim).
* ``chunks``: a chunk's records, inflated within a bound set by its compressed size.
* ``reader``: ``LogReader``, front to back, tolerating a file cut short or damaged.
* ``salvage``: the records of a damaged file that check out, past the damage.
* ``integrity``: whether a file is whole (magic, header, footer, summary and chunk
  checks) and how a read of it ended.
* ``copier``: ``LogCopier``, what ``repair`` and ``export`` copy with.
* ``recorder``: the recorder process (zenoh to MCAP); ``replay``: a recording's
  messages on schedule. Import these two by module: they need zenoh, the rest does not.
"""

from bus.recording.chunks import MAX_INFLATION, InflateError, chunk_records, inflate_limit
from bus.recording.copier import MAX_CHANNELS, LogCopier
from bus.recording.integrity import (
    CHUNK_CHECK_BUDGET_BYTES,
    MCAP_MAGIC,
    MCAP_READ_ERRORS,
    RECORD_PREFIX_BYTES,
    LogStatus,
    TrustedSummary,
    check_log_start,
    chunk_crcs_match,
    trusted_summary,
)
from bus.recording.raw import INVALID_METADATA_KEY, RAW_TOPIC, is_raw_channel
from bus.recording.reader import LoggedMessage, LogReader, message_type_for_topic
from bus.recording.writer import (
    PROFILE,
    RECORDER_METADATA,
    SCENARIO_METADATA,
    LogWriter,
    RecorderCounts,
    default_log_path,
)

__all__ = [
    "CHUNK_CHECK_BUDGET_BYTES",
    "INVALID_METADATA_KEY",
    "MAX_CHANNELS",
    "MAX_INFLATION",
    "MCAP_MAGIC",
    "MCAP_READ_ERRORS",
    "PROFILE",
    "RAW_TOPIC",
    "RECORDER_METADATA",
    "RECORD_PREFIX_BYTES",
    "SCENARIO_METADATA",
    "InflateError",
    "LogCopier",
    "LogReader",
    "LogStatus",
    "LogWriter",
    "LoggedMessage",
    "RecorderCounts",
    "TrustedSummary",
    "check_log_start",
    "chunk_crcs_match",
    "chunk_records",
    "default_log_path",
    "inflate_limit",
    "is_raw_channel",
    "message_type_for_topic",
    "trusted_summary",
]
