#!/usr/bin/env python3
"""Independent check of an egovox MCAP file with the official Python readers.

Reads FILE twice, through the summary (SeekingReader) and linearly (NonSeekingReader), both with
CRC validation, decodes EVERY message with mcap_protobuf's DecoderFactory from the schema embedded
in the file, checks that each decoded type is the channel's schema name and that messages with a
`header` carry header.stamp_ns == log_time. Prints one JSON object:

  {"messages": N, "topics": {topic: count}, "schemas": {topic: name},
   "linear_topics": {...}, "header_stamp_mismatches": M, "metadata": {name: {k: v}}}

Exit status: 0 when everything decoded, 1 on any failure, 3 when the modules are missing.
"""

import json
import sys


def main() -> int:
    if len(sys.argv) != 2:
        print("usage: check_mcap.py FILE", file=sys.stderr)
        return 2
    try:
        from mcap.reader import NonSeekingReader, SeekingReader
        from mcap_protobuf.decoder import DecoderFactory
    except ImportError as e:
        print(
            f"missing Python module ({e}); pip install mcap mcap-protobuf-support",
            file=sys.stderr,
        )
        return 3

    path = sys.argv[1]
    topics = {}
    schemas = {}
    mismatches = 0
    messages = 0
    try:
        with open(path, "rb") as f:
            reader = SeekingReader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
            last_time = -1
            for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
                full_name = decoded.DESCRIPTOR.full_name
                if schema is None or full_name != schema.name:
                    raise RuntimeError(
                        f"{channel.topic}: decoded {full_name}, schema says {schema and schema.name}"
                    )
                if message.log_time < last_time:
                    raise RuntimeError(f"{channel.topic}: log time {message.log_time} out of order")
                last_time = message.log_time
                if "header" in decoded.DESCRIPTOR.fields_by_name and decoded.HasField("header"):
                    if decoded.header.stamp_ns != message.log_time:
                        mismatches += 1
                topics[channel.topic] = topics.get(channel.topic, 0) + 1
                schemas[channel.topic] = schema.name
                messages += 1
            summary = reader.get_summary()
            if summary is None or summary.statistics is None:
                raise RuntimeError("no summary statistics")
            if summary.statistics.message_count != messages:
                raise RuntimeError(
                    f"statistics say {summary.statistics.message_count} messages, read {messages}"
                )
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}

        linear = {}
        with open(path, "rb") as f:
            reader = NonSeekingReader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
            for _schema, channel, _message, decoded in reader.iter_decoded_messages():
                decoded.ByteSize()
                linear[channel.topic] = linear.get(channel.topic, 0) + 1
        if linear != topics:
            raise RuntimeError(f"linear read counts {linear} differ from indexed {topics}")
    except Exception as e:  # noqa: BLE001 - every failure must be reported and fail the check
        print(f"check_mcap: {path}: {type(e).__name__}: {e}", file=sys.stderr)
        return 1

    print(
        json.dumps(
            {
                "messages": messages,
                "topics": topics,
                "schemas": schemas,
                "linear_topics": linear,
                "header_stamp_mismatches": mismatches,
                "metadata": metadata,
            },
            sort_keys=True,
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
