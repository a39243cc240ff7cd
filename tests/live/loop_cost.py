#!/usr/bin/env python3
"""What the live view costs the loop: alternating realtime runs of one config without the
bridge and with it (`smactl up --live`) and two clients connected, a Foxglove-protocol one
subscribed to every /overview/chNN and /ctrl/state (1 kHz) and a Zenoh one on sma/<rig>/**.
Alternating pairs spread the machine's drift over both arms; the run-to-run spread of the
plain arm is the noise the live arm is judged against.

    tests/live/loop_cost.py [--pairs 4] [--seconds 30] [--config config/fish-wave-realtime.toml]

Run from the repository root after `cargo build --release --workspace`, on an otherwise idle
machine (it prints one row per run and the medians of each arm).
"""
import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))


def run(a, out, live):
    smactl = os.path.join(a.target, "smactl")
    js = os.path.join(out, "up.json")
    cmd = [smactl, "up", "--config", a.config, "--duration", str(a.seconds), "--json", js, "--workdir", os.path.join(out, "work")]
    clients = []
    if live:
        cmd.append("--live")
    up = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    if live:
        time.sleep(3)
        listen = max(a.seconds - 6, 1)
        topics = [x for c in range(a.channels) for x in ("--topic", f"/overview/ch{c:02}")] + ["--topic", "/ctrl/state"]
        fox = [sys.executable, os.path.join(HERE, "foxglove_client.py"), a.foxglove, *topics, "--seconds", str(listen), "--count-only"]
        zen = [sys.executable, os.path.join(HERE, "zenoh_client.py"), a.zenoh, f"sma/{a.rig}/**", "--seconds", str(listen), "--count-only"]
        for c in (fox, zen):
            clients.append(subprocess.Popen(c, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL))
    _, err = up.communicate(timeout=a.seconds + 120)
    received = []
    for c in clients:
        o, _ = c.communicate(timeout=60)
        try:
            v = json.loads(o)
        except json.JSONDecodeError:
            v = {}
        received.append(sum(v.get("counts", {}).values()))
    if up.returncode != 0:
        sys.exit(f"smactl up failed ({up.returncode}): {err.decode(errors='replace')[-2000:]}")
    p = json.load(open(js))["processes"]
    e = p["supply"]["end_to_end"]
    loop = [s for s in p if s != "bridge" and p[s] and p[s].get("stats")]
    return {
        "p50_us": e["p50_us"],
        "p99_us": e["p99_us"],
        "p999_us": e["p999_us"],
        "misses": sum(p[s]["stats"]["deadline_misses"] for s in loop),
        "gaps": sum(p[s]["stats"]["gaps"] for s in loop),
        "watchdog_trips": p["supply"]["watchdog_trips"],
        "bridge_lost": p["bridge"]["stats"]["gaps"] if live else None,
        "received": received,
    }


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--pairs", type=int, default=4)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--config", default="config/fish-wave-realtime.toml")
    ap.add_argument("--channels", type=int, default=64)
    ap.add_argument("--target", default="target/release")
    ap.add_argument("--foxglove", default="ws://127.0.0.1:8765")
    ap.add_argument("--zenoh", default="tcp/127.0.0.1:7447")
    ap.add_argument("--rig", default="rig0")
    a = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as d:
        for i in range(a.pairs):
            for live in (False, True):
                r = run(a, os.path.join(d, f"{i}-{live}"), live)
                r["arm"], r["pair"] = ("live" if live else "plain"), i + 1
                rows.append(r)
                print(json.dumps(r), flush=True)
    for arm in ("plain", "live"):
        rr = [r for r in rows if r["arm"] == arm]
        med = {k: statistics.median(r[k] for r in rr) for k in ("p50_us", "p99_us", "p999_us")}
        print(
            f"{arm:>5}: e2e p50 {med['p50_us']:.1f} us, p99 {med['p99_us']:.1f} us (runs {min(r['p99_us'] for r in rr):.1f}-"
            f"{max(r['p99_us'] for r in rr):.1f}), p99.9 {med['p999_us']:.1f} us; misses per run {[r['misses'] for r in rr]}; "
            f"gaps {sum(r['gaps'] for r in rr)}; watchdog trips {sum(r['watchdog_trips'] for r in rr)}"
        )


if __name__ == "__main__":
    main()
