#!/usr/bin/env bash
# Runs both sites of the system on loopback (`teleop up --site all`) and checks that a Python
# client, given only proto/ and the documented keys, decodes what they publish.
# Needs: python3 with eclipse-zenoh, grpcio-tools and protobuf (see .ci/run).
set -euo pipefail
repo=$(cd "$(dirname "$0")/../.." && pwd)
python=${PYTHON:-python3}
teleop=${TELEOP:-$repo/target/debug/teleop}
port=$("$python" -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')
cfg=$(mktemp --suffix=.toml)
trap 'rm -f "$cfg"; [ -n "${pid:-}" ] && kill "$pid" 2>/dev/null || true' EXIT
cat >"$cfg" <<TOML
[follower.bus]
mode = "peer"
listen = ["tcp/127.0.0.1:$port"]
[leader.bus]
mode = "peer"
connect = ["tcp/127.0.0.1:$port"]
TOML
"$teleop" up --site all --config "$cfg" --duration 40 >/dev/null 2>&1 &
pid=$!
"$python" "$repo/tests/python/bus_client.py" --connect "tcp/127.0.0.1:$port" --timeout 30
