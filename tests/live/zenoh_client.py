#!/usr/bin/env python3
"""An independent Zenoh client (the eclipse-zenoh Python binding): subscribes to one key
for a while and prints, as one JSON document, every sample's header (seq, log time) and
arrival time, plus the schema the rig serves for that topic (with --count-only, the number
of samples per key instead).

    zenoh_client.py tcp/127.0.0.1:7447 sma/rig0/overview/ch00 --seconds 60
"""
import argparse
import json
import struct
import sys
import threading
import time

import zenoh
import zpeer


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("endpoint")
    ap.add_argument("key")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--wait-first", type=float, default=20.0)
    ap.add_argument("--count-only", action="store_true", help="print sample counts per key, not the samples")
    a = ap.parse_args()
    conf = zpeer.peer(a.endpoint)
    got = []
    counts = {}
    lock = threading.Lock()
    first = threading.Event()

    def on_sample(s):
        att = s.attachment
        seq = log_time = None
        if att is not None:
            b = att.to_bytes()
            if len(b) == 12:
                seq, log_time = struct.unpack("<IQ", b)
        with lock:
            if a.count_only:
                k = str(s.key_expr)
                counts[k] = counts.get(k, 0) + 1
                first.set()
                return
            got.append({"seq": seq, "log_time_ns": log_time, "t": time.monotonic(), "payload_hex": s.payload.to_bytes().hex()})
        first.set()

    with zenoh.open(conf) as session:
        sub = session.declare_subscriber(a.key, on_sample)
        if not first.wait(a.wait_first):
            print(json.dumps({"error": "nothing on " + a.key + " within " + str(a.wait_first) + " s"}))
            sys.exit(2)
        time.sleep(a.seconds)
        sub.undeclare()
        rig, topic = a.key.split("/", 2)[1], a.key.split("/", 2)[2]
        schema = None
        for r in session.get("sma/%s/schema/%s" % (rig, topic), timeout=5.0):
            if r.ok is not None:
                schema = json.loads(r.ok.payload.to_bytes())
    with lock:
        out = list(got)
    if a.count_only:
        print(json.dumps({"counts": counts, "schema": schema}))
        return
    t0 = out[0]["t"]
    for g in out:
        g["t"] -= t0
    print(json.dumps({"samples": out, "schema": schema}))


main()
