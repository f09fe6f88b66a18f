#!/usr/bin/env python3
"""Bus probes of the multi-host test: plain zenoh clients (the eclipse-zenoh package) that a
site's services would be, used to show what the routers let through.

  probe.py sub  --connect E --key K [--key K2 ...] --seconds S   -> JSON {key: count} of
                 messages whose payload starts with "probe:" (the services' own traffic on
                 the same keys is not counted)
                 (--trace F: also one line per message, "key n t_sent t_received", wall clock s)
  probe.py pub  --connect E --key K [--key K2 ...] --seconds S [--period-ms P]
                 -> puts "probe:<n>:<t_sent>" every P ms (default 50)
  probe.py open --connect E [--ca F --cert F --key-file F] --timeout-ms T
                 -> exit 0 if a session to E opened, 3 if it was refused

It prints and never asserts: run.sh decides.
"""

import argparse
import json
import sys
import time

import zenoh
import os
if os.environ.get("PROBE_LOG"): zenoh.init_log_from_env_or("debug")


def config(args, mode="client"):
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("connect/endpoints", json.dumps(args.connect))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/timeout_ms", str(args.timeout_ms))
    conf.insert_json5("connect/exit_on_failure", "true")
    if getattr(args, "ca", None):
        conf.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(args.ca))
    if getattr(args, "cert", None):
        conf.insert_json5("transport/link/tls/connect_certificate", json.dumps(args.cert))
        conf.insert_json5("transport/link/tls/connect_private_key", json.dumps(args.key_file))
        conf.insert_json5("transport/link/tls/enable_mtls", "true")
    return conf


def cmd_sub(args):
    session = zenoh.open(config(args))
    counts = {k: 0 for k in args.key}
    trace = []
    subs = []
    for k in args.key:
        def handler(sample, k=k):
            now = time.time()
            payload = bytes(sample.payload.to_bytes())
            if payload.startswith(b"probe:"):
                counts[k] += 1
                parts = payload.decode(errors="replace").split(":")
                if len(parts) == 3:
                    trace.append(f"{k} {parts[1]} {parts[2]} {now:.6f}")
        subs.append(session.declare_subscriber(k, handler))
    time.sleep(args.seconds)
    print(json.dumps(counts))
    if args.trace:
        with open(args.trace, "w") as f:
            f.write("\n".join(trace) + ("\n" if trace else ""))
    session.close()


def cmd_pub(args):
    session = zenoh.open(config(args))
    pubs = [session.declare_publisher(k) for k in args.key]
    n = 0
    end = time.monotonic() + args.seconds
    while time.monotonic() < end:
        for p in pubs:
            p.put(f"probe:{n}:{time.time():.6f}".encode())
        n += 1
        time.sleep(args.period_ms / 1000.0)
    print(json.dumps({"sent": n}))
    session.close()


def cmd_open(args):
    try:
        session = zenoh.open(config(args))
    except Exception as e:  # zenoh raises ZError on a refused or failed link
        print(f"refused: {e}")
        return 3
    print("opened")
    session.close()
    return 0


def main():
    p = argparse.ArgumentParser()
    p.add_argument("command", choices=["sub", "pub", "open"])
    p.add_argument("--connect", action="append", required=True)
    p.add_argument("--key", action="append", default=[])
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--timeout-ms", type=int, default=5000)
    p.add_argument("--period-ms", type=float, default=50.0)
    p.add_argument("--trace")
    p.add_argument("--ca")
    p.add_argument("--cert")
    p.add_argument("--key-file")
    args = p.parse_args()
    if args.command == "sub":
        cmd_sub(args)
    elif args.command == "pub":
        cmd_pub(args)
    else:
        return cmd_open(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
