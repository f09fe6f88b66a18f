#!/usr/bin/env bash
# Starts the digital twin (`teleop run twin`) with its Allegro hand on a socketcand port and
# its fingertips as a XELA WebSocket server, both on loopback, and runs two independent
# clients from PyPI against them: python-can (socketcand interface) and websockets.
# Needs: python3 with the venv module, access to PyPI the first time, and a built `teleop`
# binary (TELEOP, default target/debug/teleop). The script makes its own virtual environment
# (HAND_VENV, default target/venv-hand) and installs hand_requirements.txt into it;
# PYTHON=<interpreter that already has python-can and websockets> skips that.
set -euo pipefail
repo=$(cd "$(dirname "$0")/../.." && pwd)
if [ -z "${PYTHON:-}" ]; then
  venv=${HAND_VENV:-$repo/target/venv-hand}
  base=${BASE_PYTHON:-python3}
  [ -x "$venv/bin/python" ] || "$base" -m venv "$venv"
  "$venv/bin/pip" install --quiet --disable-pip-version-check -r "$repo/tests/python/hand_requirements.txt"
  python=$venv/bin/python
else
  python=$PYTHON
fi
teleop=${TELEOP:-$repo/target/debug/teleop}
# A loopback address of its own, so the controller's standard ports do not collide with
# another twin on 127.0.0.1.
address=${HAND_ADDRESS:-127.0.0.62}
free_port() { "$python" -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }
bus_port=$(free_port)
can_port=$(free_port)
ws_port=$(free_port)
cfg=$(mktemp --suffix=.toml)
log=$(mktemp --suffix=.log)
trap 'rm -f "$cfg"; [ -n "${pid:-}" ] && kill "$pid" 2>/dev/null || true; rm -f "$log"' EXIT
cat >"$cfg" <<TOML
[follower.bus]
mode = "peer"
listen = ["tcp/127.0.0.1:$bus_port"]
[follower.twin.controller]
address = "$address"
[follower.twin.allegro]
listen = "$address:$can_port"
[follower.twin.xela]
listen = "$address:$ws_port"
rate_hz = 100.0
TOML
"$teleop" run twin --site follower --config "$cfg" --duration 180 >"$log" 2>&1 &
pid=$!
wait_port() {
  for _ in $(seq 1 200); do
    if "$python" -c "import socket,sys; s=socket.socket(); s.settimeout(0.5); sys.exit(s.connect_ex(('$address', $1)))" 2>/dev/null; then return 0; fi
    sleep 0.3
  done
  echo "port $1 never opened"; tail -n 40 "$log"; return 1
}
wait_port "$can_port"
wait_port "$ws_port"
status=0
"$python" "$repo/tests/python/allegro_python_can.py" --host "$address" --port "$can_port" || status=$?
"$python" "$repo/tests/python/xela_websocket_client.py" --url "ws://$address:$ws_port" --rate-hz 100 || status=$?
if [ "$status" -ne 0 ]; then tail -n 40 "$log"; fi
exit "$status"
