"""Channel discovery: the schemas and channels of an MCAP file wherever their records stand.

An MCAP writer may put a Channel record before the first chunk (rosbags), inside
the chunk of its first message (the ``mcap`` library's Writer), between chunks
when a topic is matched after recording started (the realtime recorder), or,
in a summary-only layout, only in the summary section.  Two entry points serve
every reader of :mod:`dar_control.recording`:

- :func:`summary_channels` -- what the summary section lists (mcap's
  ``SeekingReader.get_summary``); the linear readers (:class:`.bag.Scan`) start
  from it and add every record they meet, so a message never precedes its
  channel for them;
- :func:`file_channels` -- every channel of one file before any message is read
  (the player, which must create its publishers first): the summary when it is
  complete, else a streaming scan of the whole file, inside chunks too.

A summary counts as complete when it lists channels and, if the file has a
Statistics record, at least ``channel_count`` of them.  A file without
footer (a writer killed) has no summary; its scan stops quietly at the torn tail.
"""
from __future__ import annotations

import os
import struct
from dataclasses import dataclass, field
from pathlib import Path

from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, Schema


@dataclass
class FileChannels:
    """Schemas and channels of one MCAP file by id; ``source`` says where they were found."""

    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    source: str = "none"            # "summary" or "scan"
    complete: bool = False          # a summary that lists every channel of the file (see the module docstring)

    def schema_of(self, channel: Channel) -> Schema | None:
        return self.schemas.get(channel.schema_id)


def summary_channels(path: str | os.PathLike[str]) -> FileChannels | None:
    """The schemas and channels of the file's summary section, or None if it has no summary
    (no footer, a footer without summary, an unreadable summary). Reads only the file's tail."""
    try:
        with open(path, "rb") as f:
            summary = SeekingReader(f).get_summary()
    except (McapError, OSError, ValueError, struct.error, UnicodeDecodeError, StopIteration):
        return None
    if summary is None:
        return None
    stats = summary.statistics
    complete = bool(summary.channels) and (stats is None or len(summary.channels) >= stats.channel_count)
    return FileChannels(dict(summary.schemas), dict(summary.channels), "summary", complete)


def file_channels(path: str | os.PathLike[str]) -> FileChannels:
    """Every schema and channel of the MCAP file at ``path``: the summary's when it is
    complete (see the module docstring), else those of a streaming scan of the whole file
    (top-level records and chunk contents) added to whatever the summary listed."""
    from dar_control.recording.bag import Scan
    found = summary_channels(path)
    if found is not None and found.complete:
        return found
    scan = Scan(Path(path), known=found or FileChannels())
    for data, _ in scan.chunks():
        scan.register_in(data)
    return FileChannels(scan.schemas, scan.channels, "scan", True)
