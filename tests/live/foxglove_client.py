#!/usr/bin/env python3
"""An independent Foxglove WebSocket protocol client (the `websockets` package, not the
Foxglove SDK): connects, reads the advertised channels, subscribes to some topics and
prints what arrives as one JSON document.

    foxglove_client.py ws://127.0.0.1:8765 --topic /overview/ch00 --seconds 5

Output: {"advertised": [{topic, encoding, schemaName, schemaEncoding}], "messages":
{topic: [{"log_time_ns": .., "payload_hex": ..}]}, "subprotocol": ..}; with --count-only,
"counts": {topic: n} instead of "messages".
"""
import argparse
import asyncio
import json
import struct
import sys
import time

import websockets


async def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("url")
    ap.add_argument("--topic", action="append", default=[])
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--connect-timeout", type=float, default=20.0)
    ap.add_argument("--count-only", action="store_true", help="print message counts per topic, not the messages")
    a = ap.parse_args()
    deadline = time.monotonic() + a.connect_timeout
    while True:
        try:
            ws = await websockets.connect(
                a.url, subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"], max_size=None, open_timeout=2
            )
            break
        except (OSError, websockets.exceptions.InvalidHandshake, asyncio.TimeoutError):
            if time.monotonic() > deadline:
                print(json.dumps({"error": "no server at " + a.url}))
                sys.exit(2)
            await asyncio.sleep(0.1)
    channels = {}
    messages = {t: [] for t in a.topic}
    counts = {}
    subs = {}
    next_sub = 1
    end = None
    async with ws:
        while True:
            timeout = 1.0 if end is None else max(0.0, end - time.monotonic())
            if end is not None and timeout == 0.0:
                break
            try:
                m = await asyncio.wait_for(ws.recv(), timeout=timeout)
            except asyncio.TimeoutError:
                if end is None and time.monotonic() > deadline:
                    break
                continue
            if isinstance(m, str):
                op = json.loads(m)
                if op.get("op") == "advertise":
                    want = []
                    for c in op["channels"]:
                        channels[c["id"]] = c
                        if c["topic"] in messages and c["topic"] not in [channels[s]["topic"] for s in subs.values()]:
                            subs[next_sub] = c["id"]
                            want.append({"id": next_sub, "channelId": c["id"]})
                            next_sub += 1
                    if want:
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": want}))
                    if end is None and len(subs) == len(messages):
                        end = time.monotonic() + a.seconds
            else:
                if m[0] != 0x01:
                    continue
                sub, log_time = struct.unpack_from("<IQ", m, 1)
                cid = subs.get(sub)
                if cid is None:
                    continue
                if a.count_only:
                    counts[channels[cid]["topic"]] = counts.get(channels[cid]["topic"], 0) + 1
                else:
                    messages[channels[cid]["topic"]].append({"log_time_ns": log_time, "payload_hex": m[13:].hex()})
    adv = [
        {k: c[k] for k in ("topic", "encoding", "schemaName", "schemaEncoding", "schema")}
        for c in channels.values()
    ]
    if a.count_only:
        print(json.dumps({"subprotocol": ws.subprotocol, "advertised": adv, "counts": counts}))
    else:
        print(json.dumps({"subprotocol": ws.subprotocol, "advertised": adv, "messages": messages}))


asyncio.run(main())
