#!/usr/bin/env bash
# Starts the digital twin with its UR controller emulation on the standard ports of a
# loopback address (`teleop run twin`) and runs the PyPI `ur-rtde` client against it.
# Needs: python3 (3.11: ur-rtde ships binary wheels for it) with the venv module, access to
# PyPI the first time, and a built `teleop` binary. The script makes its own virtual
# environment (UR_RTDE_VENV, default target/venv-ur-rtde) and installs ur_rtde_requirements.txt
# into it; PYTHON=<interpreter that already has ur-rtde> skips that.
set -euo pipefail
repo=$(cd "$(dirname "$0")/../.." && pwd)
if [ -z "${PYTHON:-}" ]; then
  venv=${UR_RTDE_VENV:-$repo/target/venv-ur-rtde}
  base=${BASE_PYTHON:-python3}
  [ -x "$venv/bin/python" ] || "$base" -m venv "$venv"
  "$venv/bin/pip" install --quiet --disable-pip-version-check -r "$repo/tests/python/ur_rtde_requirements.txt"
  python=$venv/bin/python
else
  python=$PYTHON
fi
teleop=${TELEOP:-$repo/target/debug/teleop}
address=${UR_ADDRESS:-127.0.0.61}
cfg=$(mktemp --suffix=.toml)
log=$(mktemp --suffix=.log)
trap 'rm -f "$cfg"; [ -n "${pid:-}" ] && kill "$pid" 2>/dev/null || true; rm -f "$log"' EXIT
port=$("$python" -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')
cat >"$cfg" <<TOML
[follower.bus]
mode = "peer"
listen = ["tcp/127.0.0.1:$port"]
[follower.twin.controller]
address = "$address"
TOML
"$teleop" run twin --site follower --config "$cfg" --duration 120 >"$log" 2>&1 &
pid=$!
# Wait for the dashboard port.
for _ in $(seq 1 100); do
  if "$python" -c "import socket,sys; s=socket.socket(); s.settimeout(0.5); sys.exit(s.connect_ex(('$address', 29999)))" 2>/dev/null; then break; fi
  sleep 0.3
done
status=0
"$python" "$repo/tests/python/ur_rtde_client.py" --host "$address" || status=$?
if [ "$status" -ne 0 ]; then tail -n 40 "$log"; fi
exit "$status"
