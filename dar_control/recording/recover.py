"""Recover a bag whose writer died without closing it (SIGKILL, power cut, crash).

Such an MCAP file has no summary and no footer, so every indexed reader
(rosbags, mcap, rosbag2) sees no messages.  :func:`recover_bag` scans it
linearly with mcap's StreamReader (see :class:`..bag.Scan`; channels from the
summary when there is one, else as their records come), stops quietly at
the torn tail, and rewrites every complete message, with the original topics,
schemas, QoS, type hashes, configuration and other metadata records, into a
new valid bag directory.  Only the chunk that was open at the crash is lost.

CLI: ``dar-bag-recover SRC DST [--overwrite]``.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path

import yaml

from dar_control.errors import BagError, DomainError
from dar_control.recording.bag import CONFIG_RECORD, BagWriter, Scan, mcap_files


@dataclasses.dataclass(frozen=True)
class RecoveryReport:
    """What :func:`recover_bag` found and wrote."""

    src: Path
    dst: Path
    messages: int                    # messages written to dst
    topics: dict[str, int]           # per topic
    last_log_time_ns: int | None     # log time of the last recovered message
    was_complete: bool               # the source had its footer (nothing was missing)
    discarded_bytes: int             # unreadable tail of the source
    corrupt_chunks: int              # chunks that failed CRC or decompression
    orphan_messages: int             # messages of channels whose channel record was lost

    def __str__(self) -> str:
        lines = [f"recovered {self.messages} messages from {self.src} into {self.dst}",
                 f"  source: {'complete (had a footer)' if self.was_complete else 'truncated (no footer)'}; "
                 f"{self.discarded_bytes} trailing bytes discarded, {self.corrupt_chunks} corrupt chunks, "
                 f"{self.orphan_messages} messages without channel",
                 f"  last log time: {self.last_log_time_ns if self.last_log_time_ns is not None else '-'} ns",
                 f"  channels ({len(self.topics)}):"]
        lines += [f"    {topic}: {n}" for topic, n in self.topics.items()]
        return "\n".join(lines)


def _qos(channel_metadata: dict[str, str]) -> list | None:
    text = channel_metadata.get("offered_qos_profiles", "")
    try:
        profiles = yaml.safe_load(text) if text else None
    except yaml.YAMLError:
        profiles = None
    return profiles if isinstance(profiles, list) and profiles else None


def recover_bag(src: str | os.PathLike[str], dst: str | os.PathLike[str], *, overwrite: bool = False,
                chunk_size: int = 1 << 20, compression: str = "zstd") -> RecoveryReport:
    """Rewrite every complete message of bag (directory or .mcap) ``src`` into new bag directory ``dst``."""
    src, dst = Path(src), Path(dst)
    files = mcap_files(src)
    if dst.resolve() == src.resolve() or any(dst.resolve() == f.resolve().parent for f in files):
        raise BagError(f"dst {dst} must differ from src {src}")
    writer: BagWriter | None = None
    pending_meta: list = []
    config = None
    counts: dict[str, int] = {}
    last = None
    discarded = corrupt = orphans = 0
    complete = True
    try:
        for file in files:
            scan = Scan(file)
            added: dict[int, str | None] = {}

            def topic_of(cid: int) -> str | None:
                if cid not in added:
                    ch = scan.channels.get(cid)
                    schema = scan.schemas.get(ch.schema_id) if ch else None
                    if ch is None or schema is None:
                        return None              # not cached: its record may come later in the file
                    else:
                        if ch.topic not in counts:
                            writer.add_topic(ch.topic, schema.name, _qos(ch.metadata),
                                             msgdef=schema.data.decode(), msgdef_encoding=schema.encoding,
                                             type_hash=ch.metadata.get("topic_type_hash") or "")
                            counts[ch.topic] = 0
                        added[cid] = ch.topic
                return added[cid]

            for batch in scan.batches():
                if writer is None:  # the config record precedes the first chunk in our bags
                    for m in scan.metadata:
                        if m.name == CONFIG_RECORD and config is None:
                            config = {k: json.loads(v) for k, v in m.metadata.items()}
                    writer = BagWriter(dst, config=config, overwrite=overwrite, chunk_size=chunk_size,
                                       compression=compression)
                for cid, log, pub, data in batch:
                    topic = topic_of(cid)
                    if topic is None:
                        orphans += 1
                        continue
                    writer.write(topic, data, log, pub)
                    counts[topic] += 1
                    last = log if last is None else max(last, log)
            pending_meta += [m for m in scan.metadata if m.name not in (CONFIG_RECORD, "rosbag2")]
            if writer is None:  # no messages at all: still produce the (empty) bag with its topics
                for m in scan.metadata:
                    if m.name == CONFIG_RECORD and config is None:
                        config = {k: json.loads(v) for k, v in m.metadata.items()}
                writer = BagWriter(dst, config=config, overwrite=overwrite, chunk_size=chunk_size,
                                   compression=compression)
            for cid in scan.channels:
                topic_of(cid)
            complete = complete and scan.complete
            discarded += scan.size - scan.good_bytes
            corrupt += scan.corrupt_chunks
        for m in pending_meta:
            writer.add_metadata(m.name, m.metadata)
    finally:
        if writer is not None:
            writer.close()
    return RecoveryReport(src, dst, sum(counts.values()), counts, last, complete, discarded, corrupt, orphans)


def main(argv: Sequence[str] | None = None) -> int:
    """``dar-bag-recover SRC DST``: rewrite a killed recording into a valid bag and print the report."""
    parser = argparse.ArgumentParser(prog="dar-bag-recover", description=__doc__.split("\n\n")[0])
    parser.add_argument("src", help="bag directory or .mcap file of the broken recording")
    parser.add_argument("dst", help="new bag directory to write")
    parser.add_argument("--overwrite", action="store_true", help="replace dst if it is an existing bag")
    parser.add_argument("--chunk-size", type=int, default=1 << 20, help="chunk size of dst in bytes")
    args = parser.parse_args(argv)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            report = recover_bag(args.src, args.dst, overwrite=args.overwrite, chunk_size=args.chunk_size)
    except (BagError, DomainError) as exc:
        print(f"dar-bag-recover: error: {exc}", file=sys.stderr)
        return 1
    print(report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
