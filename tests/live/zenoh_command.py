#!/usr/bin/env python3
"""Send one remote command to a rig's bridge as an independent Zenoh client would: a query
to KEY with BODY (JSON), optionally authenticated with a user and password; prints the
replies as one JSON document {"ok": [...], "err": [...], "opened": bool}.

    zenoh_command.py tcp/127.0.0.1:7448 sma/rig0/cmd/reference '{"channel": 0, "hold_m": 0.005}' --user op --password pw
"""
import argparse
import json

import zenoh
import zpeer


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("endpoint")
    ap.add_argument("key")
    ap.add_argument("body")
    ap.add_argument("--user")
    ap.add_argument("--password")
    ap.add_argument("--timeout", type=float, default=5.0)
    a = ap.parse_args()
    conf = zpeer.peer(a.endpoint, a.user, a.password)
    out = {"ok": [], "err": [], "opened": False}
    try:
        session = zenoh.open(conf)
    except Exception as e:  # a refused handshake may end the open itself
        out["open_error"] = str(e)
        print(json.dumps(out))
        return
    out["opened"] = True
    with session:
        for r in session.get(a.key, payload=a.body, timeout=a.timeout):
            if r.ok is not None:
                out["ok"].append(r.ok.payload.to_string())
            else:
                out["err"].append(r.err.payload.to_string())
    print(json.dumps(out))


main()
