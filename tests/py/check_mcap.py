#!/usr/bin/env python3
"""Independent reader check of an sma recording: decodes every message of every topic with
PyPI's `mcap` and `mcap-ros1-support`, and prints per topic the message count, the number of
distinct tick sequence numbers (writes that answer no tick, seq = 2^64-1, are counted apart),
the first and last seq, and the metadata record names. Output: one JSON object."""
import json
import sys

from mcap.reader import make_reader
from mcap_ros1.decoder import DecoderFactory

NO_TICK = 2**64 - 1


def main(path):
    topics = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            t = topics.setdefault(channel.topic, {"count": 0, "seqs": set(), "no_tick": 0, "schema": schema.name, "fields": []})
            t["count"] += 1
            seq = getattr(decoded, "seq", None)
            if seq is None:
                seq = getattr(decoded, "ticks", None)
            if seq == NO_TICK:
                t["no_tick"] += 1
            elif seq is not None:
                t["seqs"].add(seq)
            if not t["fields"]:
                t["fields"] = list(decoded.__slots__) if hasattr(decoded, "__slots__") else sorted(vars(decoded))
        f.seek(0)
        reader = make_reader(f)
        meta = {m.name: sorted(m.metadata.keys()) for m in reader.iter_metadata()}
        summary = reader.get_summary()
    out = {}
    for topic, t in topics.items():
        s = t.pop("seqs")
        t["distinct_seqs"] = len(s)
        t["first_seq"] = min(s) if s else None
        t["last_seq"] = max(s) if s else None
        out[topic] = t
    print(json.dumps({"topics": out, "metadata": meta, "chunks": len(summary.chunk_indexes) if summary else None}))


if __name__ == "__main__":
    main(sys.argv[1])
