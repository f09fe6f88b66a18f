#!/usr/bin/env python3
"""A non-Rust client of the bus.

It compiles `proto/` with the standard protobuf compiler (protoc, as shipped by grpcio-tools),
joins a running system over zenoh (the eclipse-zenoh Python package), and decodes what the
sites publish, using only the `.proto` files and the key expressions documented in the README.
Exit status 0 when every expected stream was received and decoded with a valid header.

    python3 tests/python/bus_client.py --connect tcp/127.0.0.1:7447 --timeout 20
"""

import argparse
import glob
import importlib
import json
import os
import subprocess
import sys
import tempfile
import threading
import time

import zenoh

# Key expression -> (module, message) as documented in the README's table of streams.
STREAMS = [
    ("teleop/*/monitor/stats", "latency_pb2", "SiteStats"),
    ("teleop/*/monitor/ping", "latency_pb2", "Ping"),
    ("teleop/*/monitor/pong", "latency_pb2", "Pong"),
    ("teleop/*/*/health", "health_pb2", "ServiceHealth"),
]


def compile_protos(repo: str, out: str) -> None:
    protos = sorted(glob.glob(os.path.join(repo, "proto", "teleop", "v1", "*.proto")))
    if not protos:
        sys.exit(f"no .proto files under {repo}/proto")
    cmd = [
        sys.executable, "-m", "grpc_tools.protoc",
        f"-I{os.path.join(repo, 'proto')}",
        f"--python_out={out}",
        f"--descriptor_set_out={os.path.join(out, 'teleop.pb')}",
        *protos,
    ]
    result = subprocess.run(cmd, capture_output=True, text=True)
    if result.returncode != 0:
        sys.exit(f"protoc rejected the contract:\n{result.stderr}")
    # protoc writes teleop/v1/*_pb2.py; make the folders importable packages.
    for d in (os.path.join(out, "teleop"), os.path.join(out, "teleop", "v1")):
        open(os.path.join(d, "__init__.py"), "a").close()


def key_matches(pattern: str, key: str) -> bool:
    p, k = pattern.split("/"), key.split("/")
    return len(p) == len(k) and all(a == "*" or a == b for a, b in zip(p, k))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--connect", required=True, help="zenoh endpoint of a site, e.g. tcp/127.0.0.1:7447")
    ap.add_argument("--timeout", type=float, default=20.0)
    ap.add_argument("--repo", default=os.path.join(os.path.dirname(__file__), "..", ".."))
    args = ap.parse_args()

    out = tempfile.mkdtemp(prefix="teleop-proto-")
    compile_protos(os.path.abspath(args.repo), out)
    sys.path.insert(0, out)
    types = [(k, getattr(importlib.import_module(f"teleop.v1.{m}"), n)) for k, m, n in STREAMS]

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([args.connect]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)

    lock = threading.Lock()
    seen = {}  # pattern -> (key, decoded message as dict)
    errors = []

    def on_sample(sample):
        key = str(sample.key_expr)
        for pattern, cls in types:
            if not key_matches(pattern, key):
                continue
            msg = cls()
            try:
                msg.ParseFromString(sample.payload.to_bytes())
            except Exception as e:  # noqa: BLE001 - report any decode failure
                with lock:
                    errors.append(f"{key}: {e}")
                return
            h = msg.header
            if h.seq == 0 or h.stamp_ns <= 0 or not h.source_id:
                with lock:
                    errors.append(f"{key}: header not stamped: {h}")
                return
            with lock:
                seen.setdefault(pattern, (key, cls.DESCRIPTOR.full_name, h.source_id, h.seq))
            return

    sub = session.declare_subscriber("teleop/**", on_sample)
    deadline = time.time() + args.timeout
    while time.time() < deadline:
        with lock:
            if len(seen) == len(types):
                break
        time.sleep(0.1)
    sub.undeclare()
    session.close()

    for pattern, _ in types:
        if pattern in seen:
            key, name, source, seq = seen[pattern]
            print(f"decoded {name:<26} on {key:<40} from {source} (seq {seq})")
        else:
            print(f"MISSING {pattern}")
    for e in errors:
        print(f"ERROR {e}")
    return 0 if len(seen) == len(types) and not errors else 1


if __name__ == "__main__":
    sys.exit(main())
