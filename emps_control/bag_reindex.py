"""``emps_bag_reindex DIR``: make a bag that a killed recorder left readable again.

Like ``ros2 bag reindex``: a recorder killed by SIGKILL (or a full disk) leaves an MCAP file
without summary and footer and no ``metadata.yaml``, so rosbags cannot open the bag. This scans
the MCAP file record by record (mcap's ``StreamReader``: every complete chunk, up to where the
file is cut off), writes the messages again with :class:`~emps_control.bag.BagWriter` (schemas,
channels, QoS metadata, log and publish times and sequence numbers as they were) and puts the
result in place: ``metadata.yaml`` always; the rebuilt MCAP only if the original had no summary,
the original then kept as ``<file>.truncated`` (nothing is deleted). ``custom_data`` says that
the bag was reindexed and that it is not known to be complete.
Exit codes: 0 done, 1 nothing to recover, 2 bad arguments.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import shutil
import struct
import sys

import yaml
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader

from emps_control.bag import BagError, BagWriter

WORK_DIR = ".reindex"     # inside the bag directory, removed at the end


class ReindexError(RuntimeError):
    """The bag cannot be reindexed; the message is meant for the user."""


def _has_summary(path: pathlib.Path) -> bool:
    try:
        with open(path, "rb") as handle:
            return make_reader(handle).get_summary() is not None
    except (McapError, struct.error, ValueError, OSError, EOFError):
        return False


def scan(path: pathlib.Path):
    """Yield the Schema, Channel and Message records of an MCAP file until it is cut off."""
    with open(path, "rb") as handle:
        try:
            for record in StreamReader(handle, validate_crcs=True).records:
                if isinstance(record, (Schema, Channel, Message)):
                    yield record
        except (McapError, struct.error, EOFError, ValueError):
            return    # the truncated tail: what follows the last complete record is lost


def reindex(bag_dir: str | os.PathLike) -> dict:
    """Rebuild ``metadata.yaml`` (and the MCAP summary if missing); return the bag information."""
    bag_dir = pathlib.Path(bag_dir)
    files = sorted(bag_dir.glob("*.mcap"))
    if len(files) != 1:
        raise ReindexError(f"{bag_dir}: expected one .mcap file, found {len(files)}")
    (original,) = files
    work = bag_dir / WORK_DIR
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir()
    try:
        # BagWriter names its file <dir>_0.mcap: give it the original's stem as directory name.
        rebuilt_dir = work / original.stem.rsplit("_", 1)[0]
        writer = BagWriter(rebuilt_dir)
        schemas, channels = {}, {}
        for record in scan(original):
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            else:
                channel = channels.get(record.channel_id)
                if channel is None:
                    continue    # its channel record was in the lost part: cannot be typed
                if channel.topic not in writer.topics:
                    qos = yaml.safe_load(channel.metadata.get("offered_qos_profiles") or "[]")
                    writer.add_topic(channel.topic, schemas[channel.schema_id].name,
                                     offered_qos_profiles=qos or [],
                                     type_hash=channel.metadata.get("topic_type_hash"),
                                     serialization_format=channel.message_encoding)
                writer.write(channel.topic, record.data, record.log_time, record.publish_time,
                             record.sequence)
        if not writer.message_count:
            writer.close()
            raise ReindexError(f"{original}: no complete chunk with messages to recover")
        writer.custom_data.update({"emps_recorder.complete": "false",
                                   "emps_recorder.reindexed": "true"})
        info = writer.close()
        rebuilt = rebuilt_dir / f"{rebuilt_dir.name}_0.mcap"
        if not _has_summary(original):
            os.replace(original, original.with_name(original.name + ".truncated"))
            os.replace(rebuilt, bag_dir / rebuilt.name)
        os.replace(rebuilt_dir / "metadata.yaml", bag_dir / "metadata.yaml")
    except BagError as exc:
        raise ReindexError(str(exc)) from None
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return info


def main(argv=None) -> int:
    """Reindex each bag directory given; print what was recovered."""
    parser = argparse.ArgumentParser(prog="emps_bag_reindex",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("bag_dir", nargs="+", type=pathlib.Path)
    args = parser.parse_args(argv)
    code = 0
    for bag_dir in args.bag_dir:
        try:
            info = reindex(bag_dir)
        except ReindexError as exc:
            print(f"emps_bag_reindex: {exc}", file=sys.stderr)
            code = 1
            continue
        counts = ", ".join(f"{t['topic_metadata']['name']} {t['message_count']}"
                           for t in info["topics_with_message_count"])
        print(f"{bag_dir}: {info['message_count']} messages recovered ({counts})")
    return code


if __name__ == "__main__":
    sys.exit(main())
