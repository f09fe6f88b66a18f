#!/usr/bin/env python3
"""Validates teleop MCAP recordings with the reference Python `mcap` reader.

For every file:
  * streams all records with CRC validation (chunk CRCs, data section CRC), and checks the
    summary section CRC;
  * decodes every message of every channel with its protobuf schema (the FileDescriptorSet
    in the schema record, through mcap-protobuf-support) and checks that the common header
    is stamped and that publish_time equals the header's stamp;
  * for a complete file, reads the summary with the seeking reader and checks that its
    statistics (message count, per-channel counts, time range) and attachment indexes match
    what was streamed, and checks every attachment's CRC;

With --recover the file may be cut short (a recorder killed mid-trial): it is read without
the summary, every complete chunk must validate and decode, and the read ends at the torn
record instead of failing.

    pip install mcap mcap-protobuf-support protobuf
    python3 validate_mcap.py [--recover] [--json] [--expect-attachment NAME] FILE...

Exit status 0 when every file is valid. With --json one JSON object per file is printed
(file, complete, messages, per_topic, attachments, metadata, error).
"""
import argparse
import json
import struct
import sys
import zlib
from collections import Counter

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, DataEnd, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap_protobuf.decoder import DecoderFactory

MAGIC = b"\x89MCAP0\r\n"


class Invalid(Exception):
    pass


def check_attachment_crcs(path, summary):
    """The reader skips attachment CRCs: check each indexed attachment record by hand (CRC-32
    of the record body before the trailing CRC field)."""
    data = open(path, "rb").read()
    for index in summary.attachment_indexes:
        record = data[index.offset : index.offset + index.length]
        if len(record) < 13 or record[0] != 0x09:
            raise Invalid(f"attachment index of {index.name} does not point at an attachment")
        (crc,) = struct.unpack("<I", record[-4:])
        if crc != 0 and zlib.crc32(record[9:-4]) != crc:
            raise Invalid(f"attachment {index.name}: CRC mismatch")


def check_summary_crc(path):
    data = open(path, "rb").read()
    if not data.endswith(MAGIC):
        raise Invalid("no end magic")
    footer = data[-8 - 29 : -8]
    opcode, length, summary_start, _summary_offset_start, crc = struct.unpack("<BQQQI", footer)
    if opcode != 0x02 or length != 20:
        raise Invalid("no footer record before the end magic")
    if crc != 0 and summary_start != 0:
        actual = zlib.crc32(data[summary_start : len(data) - 8 - 4])
        if actual != crc:
            raise Invalid(f"summary CRC {actual:#x} != footer {crc:#x}")


def stream(path, recover):
    """Reads every record front to back; returns what it saw."""
    factory = DecoderFactory()
    schemas, channels = {}, {}
    decoders = {}
    per_topic = Counter()
    times = []
    attachments, metadata = [], {}
    complete = False
    error = None
    try:
        with open(path, "rb") as f:
            for record in StreamReader(f, validate_crcs=True).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    channel = channels.get(record.channel_id)
                    if channel is None:
                        raise Invalid(f"message on unknown channel {record.channel_id}")
                    decode = decoders.get(channel.id)
                    if decode is None:
                        schema = schemas.get(channel.schema_id)
                        if schema is None or schema.encoding != "protobuf" or channel.message_encoding != "protobuf":
                            raise Invalid(f"{channel.topic}: no protobuf schema")
                        decode = factory.decoder_for(channel.message_encoding, schema)
                        if decode is None:
                            raise Invalid(f"{channel.topic}: no decoder for {schema.name}")
                        decoders[channel.id] = decode
                    try:
                        msg = decode(record.data)
                    except Exception as e:  # noqa: BLE001 - any decode failure is a finding
                        raise Invalid(f"{channel.topic}: message does not decode as {schemas[channel.schema_id].name}: {e}")
                    if msg.DESCRIPTOR.full_name != schemas[channel.schema_id].name:
                        raise Invalid(f"{channel.topic}: decoded {msg.DESCRIPTOR.full_name}")
                    header = msg.header
                    if header.seq == 0 or header.stamp_ns <= 0 or not header.source_id:
                        raise Invalid(f"{channel.topic}: unstamped header {header}")
                    if record.publish_time != header.stamp_ns:
                        raise Invalid(f"{channel.topic}: publish_time {record.publish_time} != stamp {header.stamp_ns}")
                    per_topic[channel.topic] += 1
                    times.append(record.log_time)
                elif isinstance(record, Attachment):
                    attachments.append(record.name)
                elif isinstance(record, Metadata):
                    metadata[record.name] = dict(record.metadata)
                elif isinstance(record, Footer):
                    complete = True
    except Invalid:
        raise
    except (McapError, EOFError, struct.error, ValueError) as e:
        if not recover:
            raise Invalid(f"read failed: {type(e).__name__}: {e}")
        error = f"{type(e).__name__}: {e}"
    return {
        "complete": complete,
        "per_topic": dict(per_topic),
        "messages": sum(per_topic.values()),
        "log_time_range": [min(times), max(times)] if times else None,
        "attachments": attachments,
        "metadata": metadata,
        "error": error,
    }


def check_summary(path, seen):
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        if summary is None:
            raise Invalid("no summary")
        stats = summary.statistics
        if stats is None:
            raise Invalid("no statistics in the summary")
        if stats.message_count != seen["messages"]:
            raise Invalid(f"summary says {stats.message_count} messages, the data section has {seen['messages']}")
        by_topic = {summary.channels[cid].topic: n for cid, n in stats.channel_message_counts.items()}
        if by_topic != seen["per_topic"]:
            raise Invalid(f"summary per-channel counts {by_topic} != {seen['per_topic']}")
        if seen["log_time_range"] and [stats.message_start_time, stats.message_end_time] != seen["log_time_range"]:
            raise Invalid("summary time range differs from the messages'")
        check_attachment_crcs(path, summary)
        if sorted(i.name for i in summary.attachment_indexes) != sorted(seen["attachments"]):
            raise Invalid("attachment indexes differ from the attachments in the file")
        for schema in summary.schemas.values():
            if schema.encoding != "protobuf":
                raise Invalid(f"schema {schema.name}: encoding {schema.encoding}")
        # The seeking reader's own decode path, through the summary's chunk indexes.
        decoded = Counter()
        f.seek(0)
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        for _schema, channel, _message, _proto in reader.iter_decoded_messages(log_time_order=False):
            decoded[channel.topic] += 1
        if dict(decoded) != seen["per_topic"]:
            raise Invalid("indexed read decodes a different set of messages than the stream")


def validate(path, recover, expect_attachments):
    seen = stream(path, recover)
    if not recover or seen["complete"]:
        if not seen["complete"]:
            raise Invalid("no footer: the file was not finished")
        check_summary_crc(path)
        check_summary(path, seen)
    if "recording" not in seen["metadata"]:
        raise Invalid("no 'recording' metadata")
    for name in expect_attachments:
        if name not in seen["attachments"]:
            raise Invalid(f"attachment {name} missing (has {seen['attachments']})")
    if seen["messages"] == 0:
        raise Invalid("no messages")
    return seen


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("files", nargs="+")
    parser.add_argument("--recover", action="store_true", help="accept a file cut short by a crash")
    parser.add_argument("--json", action="store_true", help="one JSON object per file on stdout")
    parser.add_argument("--expect-attachment", action="append", default=[], help="an attachment that must be there")
    args = parser.parse_args()
    failed = 0
    for path in args.files:
        try:
            seen = validate(path, args.recover, args.expect_attachment)
            seen["file"], seen["valid"] = path, True
            if not args.json:
                state = "complete" if seen["complete"] else f"recovered ({seen['error']})"
                print(f"OK {path}: {seen['messages']} messages on {len(seen['per_topic'])} channels, {state}")
        except Invalid as e:
            failed += 1
            seen = {"file": path, "valid": False, "error": str(e)}
            print(f"INVALID {path}: {e}", file=sys.stderr)
        if args.json:
            print(json.dumps(seen, sort_keys=True))
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
