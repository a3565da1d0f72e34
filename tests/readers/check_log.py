"""Reads a rig log with the ecosystem's own Python readers, independently of rig's code.

Usage: python check_log.py RUN.mcap  -> prints one JSON object (what tests/readers.rs checks).

Every message of every channel is decoded with `mcap-protobuf-support` from the channel's own
FileDescriptorSet (an exception fails the check); per channel it counts messages, distinct log
times, sequences that go backwards, messages whose publish time differs from their log time,
and nested messages the decoded message lacks; and the first `/plant/state`'s position as decoded.
"""

import json
import sys

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory


def main(path):
    out = {"channels": {}, "attachments": {}, "metadata": []}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
            c = out["channels"].setdefault(
                channel.topic,
                {
                    "schema": schema.name,
                    "encoding": channel.message_encoding,
                    "schema_encoding": schema.encoding,
                    "messages": 0,
                    "log_times": set(),
                    "sequence_backwards": 0,
                    "last_sequence": -1,
                    "last_log_time": -1,
                    "log_time_backwards": 0,
                    "publish_not_log": 0,
                    "fields": sorted(f.name for f in decoded.DESCRIPTOR.fields),
                    "missing_fields": 0,
                },
            )
            if c["messages"] == 0 and channel.topic == "/plant/state":
                out["first_position_m"] = list(decoded.position_m)
            c["messages"] += 1
            c["log_times"].add(message.log_time)
            if message.sequence <= c["last_sequence"]:
                c["sequence_backwards"] += 1
            c["last_sequence"] = message.sequence
            if message.log_time < c["last_log_time"]:
                c["log_time_backwards"] += 1
            c["last_log_time"] = message.log_time
            if message.publish_time != message.log_time:
                c["publish_not_log"] += 1
            # proto3 scalars have no presence; messages do: a rig message lacking its header is wrong.
            for f in decoded.DESCRIPTOR.fields:
                if f.message_type is not None and not f.is_repeated and not decoded.HasField(f.name):
                    c["missing_fields"] += 1
        for a in reader.iter_attachments():
            out["attachments"][a.name] = {
                "media_type": a.media_type,
                "bytes": len(a.data),
                "text": a.data.decode("utf-8", errors="replace"),
            }
        for m in reader.iter_metadata():
            out["metadata"].append(m.name)
    for c in out["channels"].values():
        c["distinct_log_times"] = len(c.pop("log_times"))
        del c["last_sequence"], c["last_log_time"]
    print(json.dumps(out, indent=1, sort_keys=True))


if __name__ == "__main__":
    main(sys.argv[1])
