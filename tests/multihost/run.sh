#!/usr/bin/env bash
# Multi-host test: the two sites on two network namespaces joined by a veth pair, each with
# its zenoh router (`teleop router`, from deploy/<site>/zenoh/router.json5 unchanged) and its
# services (`teleop up --site <site>`, client mode to the site router). The inter-router TLS
# link runs through a fault-injecting TCP proxy (the `noxious` crate, a Rust port of
# Toxiproxy) in the leader namespace, so the test can delay it and cut it.
#
# Checks (each prints PASS/FAIL with its figures; the last line is "N passed, M failed"):
#   flow      messages cross between the namespaces through the TLS routers, both ways
#   rtt       with 50 ms one-way delay the leader's monitor reports RTT p50 100 ms ± 20 %
#   cut       during a 2 s blackhole (the proxy holds every byte, as a lost route does)
#             nothing crosses; after it, messages cross again within 3 s of the link's
#             return, and no router or site process was restarted
#   monitor   the monitor marks the link degraded during the cut and not after recovery
#   mtls      a client with a certificate from another CA, or with none, cannot connect to a
#             site router; plain TCP to the inter-site port is refused
#   acl       a leader-side client publishing on a follower feedback key is not delivered;
#             subscribing the twin's ground truth (exact key or wildcard) gets nothing, while
#             the follower's own subscriber does get it
#
# Run as root (network namespaces):  tests/multihost/run.sh
# Environment:
#   TELEOP              the teleop binary (default: $CARGO_TARGET_DIR or target, debug/teleop;
#                       built with `cargo build -p teleop` when missing)
#   MULTIHOST_TOOLS     where the proxy and the Python probes' venv are installed
#                       (default: <target>/multihost-tools)
#   LEADER_CONFIG / FOLLOWER_CONFIG   the sites' teleop.toml (default: deploy/<site>/teleop.toml)
#   MULTIHOST_KEEP=1    keep the work directory (logs) after the run
set -uo pipefail

HERE="$(cd "$(dirname "$0")" && pwd)"
ROOT="$(cd "$HERE/../.." && pwd)"
TARGET="${CARGO_TARGET_DIR:-$ROOT/target}"
TOOLS="${MULTIHOST_TOOLS:-$TARGET/multihost-tools}"
TELEOP="${TELEOP:-$TARGET/debug/teleop}"
LEADER_CONFIG="${LEADER_CONFIG:-$ROOT/deploy/leader/teleop.toml}"
FOLLOWER_CONFIG="${FOLLOWER_CONFIG:-$ROOT/deploy/follower/teleop.toml}"

if [[ $(id -u) != 0 ]]; then
  echo "multihost: needs root (ip netns)" >&2
  exit 2
fi

ID=$$
NS_L="tmh-leader-$ID"
NS_F="tmh-follower-$ID"
VETH_L="tmhl$ID"
VETH_F="tmhf$ID"
IP_L=10.231.0.1
IP_F=10.231.0.2
PROXY_PORT=7449
CONTROL_PORT=7450
WORK="$(mktemp -d -t teleop-multihost.XXXXXX)"
PIDS=()
PASSED=0
FAILED=0

log() { echo "multihost: $*"; }
pass() { PASSED=$((PASSED + 1)); echo "PASS $*"; }
fail() { FAILED=$((FAILED + 1)); echo "FAIL $*"; }

cleanup() {
  for pid in "${PIDS[@]}"; do kill "$pid" 2>/dev/null; done
  sleep 0.5
  for pid in "${PIDS[@]}"; do kill -9 "$pid" 2>/dev/null; done
  ip netns del "$NS_L" 2>/dev/null
  ip netns del "$NS_F" 2>/dev/null
  if [[ "${MULTIHOST_KEEP:-0}" == 1 ]]; then log "logs kept in $WORK"; else rm -rf "$WORK"; fi
}
trap cleanup EXIT

in_l() { ip netns exec "$NS_L" "$@"; }
in_f() { ip netns exec "$NS_F" "$@"; }

# Starts a process in the background, its output in $WORK/<name>.log; remembers its pid.
start() {
  local name="$1"
  shift
  "$@" >"$WORK/$name.log" 2>&1 &
  PIDS+=("$!")
  eval "PID_${name//-/_}=$!"
}

alive() { kill -0 "$1" 2>/dev/null; }

# ---- tools -------------------------------------------------------------------------------
setup_tools() {
  mkdir -p "$TOOLS"
  if [[ ! -x "$TELEOP" ]]; then
    log "building teleop"
    (cd "$ROOT" && nice -n 19 cargo build -p teleop --bin teleop) || return 1
  fi
  PROXY="$TOOLS/faultproxy/debug/teleop-faultproxy"
  log "building the fault proxy"
  CARGO_TARGET_DIR="$TOOLS/faultproxy" nice -n 19 cargo build --quiet --locked \
    --manifest-path "$HERE/faultproxy/Cargo.toml" || return 1
  PY="$TOOLS/venv/bin/python"
  if ! "$PY" -c "import zenoh" 2>/dev/null; then
    log "installing the Python probes' zenoh client"
    python3 -m venv "$TOOLS/venv" || return 1
    nice -n 19 "$TOOLS/venv/bin/pip" install --quiet -r "$HERE/requirements.txt" || return 1
  fi
}

# ---- network -------------------------------------------------------------------------------
setup_net() {
  ip netns add "$NS_L" && ip netns add "$NS_F" || return 1
  ip link add "$VETH_L" type veth peer name "$VETH_F" || return 1
  ip link set "$VETH_L" netns "$NS_L" && ip link set "$VETH_F" netns "$NS_F" || return 1
  in_l ip addr add "$IP_L/24" dev "$VETH_L" && in_f ip addr add "$IP_F/24" dev "$VETH_F" || return 1
  for ns in "$NS_L" "$NS_F"; do ip -n "$ns" link set lo up || return 1; done
  in_l ip link set "$VETH_L" up && in_f ip link set "$VETH_F" up || return 1
}

# ---- certificates and sites ----------------------------------------------------------------
setup_sites() {
  for site in leader follower; do
    mkdir -p "$WORK/$site/zenoh"
    cp "$ROOT/deploy/$site/zenoh/router.json5" "$WORK/$site/zenoh/router.json5"
  done
  # The follower reaches the leader router at the proxy's address: it must be in the
  # leader router's certificate (name verification stays on).
  LEADER_SANS="IP:$IP_L" "$ROOT/deploy/certs/make-dev-ca.sh" "$WORK" >/dev/null || return 1

  start proxy ip netns exec "$NS_L" "$PROXY" --listen "$IP_L:$PROXY_PORT" --upstream "127.0.0.1:7448" --control "127.0.0.1:$CONTROL_PORT"
  start router-leader ip netns exec "$NS_L" "$TELEOP" router --config "$WORK/leader/zenoh/router.json5"
  start router-follower ip netns exec "$NS_F" "$TELEOP" router --config "$WORK/follower/zenoh/router.json5" \
    --connect "tls/$IP_L:$PROXY_PORT"
  sleep 2
  # Each site's services run from their site's folder (relative paths such as the recorder's
  # output directory land there).
  start site-leader ip netns exec "$NS_L" sh -c "cd '$WORK/leader' && exec '$TELEOP' up --site leader --config '$LEADER_CONFIG'"
  start site-follower ip netns exec "$NS_F" sh -c "cd '$WORK/follower' && exec '$TELEOP' up --site follower --config '$FOLLOWER_CONFIG'"
}

proxy_cmd() {
  # One command on the proxy's control port (in the leader namespace); prints its answer.
  in_l bash -c "exec 3<>/dev/tcp/127.0.0.1/$CONTROL_PORT && echo '$1' >&3 && read -r -t 5 answer <&3 && echo \"\$answer\""
}

probe_l() { in_l "$PY" "$HERE/probe.py" "$@"; }
probe_f() { in_f "$PY" "$HERE/probe.py" "$@"; }
SITE_EP=tcp/127.0.0.1:7447

json_get() { "$PY" -c "import json,sys; print(json.loads(sys.argv[1]).get(sys.argv[2], -1))" "$1" "$2"; }

# Leader→follower RTT p50 (ms) from the leader monitor's stats (`teleop latency --once`).
rtt_p50() {
  local i v
  for i in 1 2 3; do
    v=$(in_l timeout 30 "$TELEOP" latency --once --mode client -e "$SITE_EP" 2>/dev/null |
      sed -n 's/.*leader→follower RTT p50 \([0-9.]*\) ms.*/\1/p' | head -n 1)
    [[ -n "$v" ]] && break
  done
  echo "$v"
}
degraded() {
  in_l timeout 30 "$TELEOP" latency --once --mode client -e "$SITE_EP" 2>/dev/null | grep 'leader→follower' | grep -c DEGRADED
}

# ---- checks --------------------------------------------------------------------------------
check_flow() {
  probe_f sub --connect "$SITE_EP" --key teleop/leader/probe/flow --seconds 6 >"$WORK/flow-f.json" 2>>"$WORK/probes.log" &
  local s1=$!
  probe_l sub --connect "$SITE_EP" --key teleop/follower/probe/flow --seconds 6 >"$WORK/flow-l.json" 2>>"$WORK/probes.log" &
  local s2=$!
  sleep 1.5
  probe_l pub --connect "$SITE_EP" --key teleop/leader/probe/flow --seconds 3 >/dev/null 2>>"$WORK/probes.log" &
  local p1=$!
  probe_f pub --connect "$SITE_EP" --key teleop/follower/probe/flow --seconds 3 >/dev/null 2>>"$WORK/probes.log" &
  local p2=$!
  wait $s1 $s2 $p1 $p2
  local to_f to_l
  to_f=$(json_get "$(cat "$WORK/flow-f.json")" teleop/leader/probe/flow)
  to_l=$(json_get "$(cat "$WORK/flow-l.json")" teleop/follower/probe/flow)
  if [[ "$to_f" -gt 30 && "$to_l" -gt 30 ]]; then
    pass "flow: leader→follower $to_f msgs, follower→leader $to_l msgs through the TLS routers (of ~60 each)"
  else
    fail "flow: leader→follower $to_f, follower→leader $to_l messages (expected > 30 each)"
  fi
}

check_rtt() {
  local base with
  base=$(rtt_p50)
  log "baseline RTT p50: ${base:-none} ms"
  log "proxy: $(proxy_cmd 'latency 50')"
  # The monitor's window is 10 s: wait until it holds only delayed samples.
  sleep 12
  with=$(rtt_p50)
  if [[ -n "$with" ]] && awk -v r="$with" 'BEGIN { exit !(r >= 80 && r <= 120) }'; then
    pass "rtt: 50 ms one-way delay → RTT p50 $with ms (bound 80–120 ms; baseline ${base:-?} ms)"
  else
    fail "rtt: 50 ms one-way delay → RTT p50 ${with:-none} ms (bound 80–120 ms; baseline ${base:-?} ms)"
  fi
  # Jitter on top (reported, not bounded: the delay line keeps byte order, so jitter shows
  # mostly in p99).
  log "proxy: $(proxy_cmd 'latency 50 10')"
  sleep 12
  log "with 50 ± 10 ms one-way: $(in_l timeout 30 "$TELEOP" latency --once --mode client -e "$SITE_EP" 2>/dev/null | grep -m1 -o 'leader→follower RTT p50 [0-9.]* ms p99 [0-9.]* ms max [0-9.]* ms')"
  log "proxy: $(proxy_cmd 'clear')"
  sleep 2
}

check_cut() {
  local trace="$WORK/cut-trace.txt" t_cut t_back
  probe_f sub --connect "$SITE_EP" --key teleop/leader/probe/cut --seconds 14 --trace "$trace" \
    >"$WORK/cut-f.json" 2>>"$WORK/probes.log" &
  local s=$!
  sleep 1.5
  probe_l pub --connect "$SITE_EP" --key teleop/leader/probe/cut --seconds 11 --period-ms 10 \
    >/dev/null 2>>"$WORK/probes.log" &
  local p=$!
  sleep 3
  t_cut=$(date +%s.%N)
  log "proxy: $(proxy_cmd blackhole)"
  sleep 1
  local during
  during=$(degraded)
  sleep 1
  t_back=$(date +%s.%N)
  log "proxy: $(proxy_cmd restore)"
  wait $p $s
  local out
  out=$("$PY" - "$trace" "$t_cut" "$t_back" <<'PY'
import sys
trace, t_cut, t_back = sys.argv[1], float(sys.argv[2]), float(sys.argv[3])
rows = [l.split() for l in open(trace) if l.strip()]
recv = sorted(float(r[3]) for r in rows)
# Arrivals inside the cut (after a margin for what was already past the proxy): none expected.
during = [t for t in recv if t_cut + 0.2 < t < t_back]
before = [t for t in recv if t <= t_cut + 0.2]
after = [t for t in recv if t > t_back]
last = max(before) if before else float("nan")
first = min(after) if after else float("nan")
print(f"{len(rows)} {len(before)} {len(after)} {t_cut - last:.3f} {first - t_back:.3f} {len(during)}")
PY
)
  read -r n n_before n_after gap_cut recovery crossed_during <<<"$out"
  log "cut trace: $n received, $n_before before the cut, $n_after after the link's return, last $gap_cut s before the cut, first $recovery s after the return, $crossed_during received mid-cut"
  local restarted=""
  for p in "$PID_router_leader" "$PID_router_follower" "$PID_site_leader" "$PID_site_follower"; do
    alive "$p" || restarted="$restarted $p"
  done
  if [[ "$n_before" -gt 0 && "$n_after" -gt 0 && "$crossed_during" == 0 ]] && awk -v r="$recovery" 'BEGIN { exit !(r >= 0 && r <= 3.0) }' && [[ -z "$restarted" ]]; then
    pass "cut: 2 s blackhole; traffic back $recovery s after the link's return (bound 3 s), routers and sites never restarted"
  else
    fail "cut: recovery ${recovery:-none} s after the link's return (bound 3 s), before=$n_before after=$n_after mid-cut=$crossed_during, processes gone:${restarted:- none}"
  fi
  # The monitor: degraded during the cut; healthy again once the lost pings have left its
  # loss window (10 s by default), by itself.
  local healthy_after="" i
  for i in $(seq 1 20); do
    if [[ "$(degraded)" == 0 ]]; then
      healthy_after=$(awk -v a="$(date +%s.%N)" -v b="$t_back" 'BEGIN { printf "%.1f", a - b }')
      break
    fi
    sleep 1
  done
  if [[ "$during" == 1 && -n "$healthy_after" ]]; then
    pass "monitor: link reported degraded during the cut, healthy again ${healthy_after} s after the link's return (loss window 10 s)"
  else
    fail "monitor: degraded during the cut=$during (expected 1), healthy again after: ${healthy_after:-never within 20 s}"
  fi
}

check_mtls() {
  local rogue="$WORK/rogue"
  mkdir -p "$rogue"
  openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -keyout "$rogue/ca.key" -out "$rogue/ca.pem" \
    -days 2 -subj "/CN=another CA" -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign" 2>/dev/null
  # The same common name as the real follower router: only the issuer differs.
  openssl req -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -keyout "$rogue/client.key" -out "$rogue/client.csr" \
    -subj "/CN=follower-router" 2>/dev/null
  printf 'basicConstraints=CA:FALSE\nextendedKeyUsage=serverAuth,clientAuth\nsubjectAltName=DNS:follower-router\n' >"$rogue/ext"
  openssl x509 -req -in "$rogue/client.csr" -CA "$rogue/ca.pem" -CAkey "$rogue/ca.key" -CAcreateserial -days 2 \
    -extfile "$rogue/ext" -out "$rogue/client.pem" 2>/dev/null
  local ca="$WORK/follower/zenoh/certs/ca.pem" tls="tls/$IP_L:7448" r1 r2 r3 r4 r5
  probe_f open --connect "$tls" --ca "$ca" --cert "$rogue/client.pem" --key-file "$rogue/client.key" --timeout-ms 3000 >>"$WORK/probes.log" 2>&1
  r1=$?
  probe_f open --connect "$tls" --ca "$ca" --timeout-ms 3000 >>"$WORK/probes.log" 2>&1
  r2=$?
  probe_f open --connect "tcp/$IP_L:7448" --timeout-ms 3000 >>"$WORK/probes.log" 2>&1
  r3=$?
  probe_f open --connect "tcp/$IP_L:7447" --timeout-ms 3000 >>"$WORK/probes.log" 2>&1
  r4=$?
  # Positive control: the follower's real certificate is accepted by the same listener.
  probe_f open --connect "$tls" --ca "$ca" --cert "$WORK/follower/zenoh/certs/router.pem" \
    --key-file "$WORK/follower/zenoh/certs/router.key" --timeout-ms 3000 >>"$WORK/probes.log" 2>&1
  r5=$?
  if [[ $r1 == 3 && $r2 == 3 && $r5 == 0 ]]; then
    pass "mtls: certificate from another CA refused, no certificate refused, the CA's certificate accepted"
  else
    fail "mtls: other CA rc=$r1, no certificate rc=$r2 (expected 3 = refused), real certificate rc=$r5 (expected 0)"
  fi
  if [[ $r3 == 3 && $r4 == 3 ]]; then
    pass "mtls: plain TCP to the inter-site port refused; the site port is not reachable from the other host"
  else
    fail "mtls: plain TCP rc=$r3 (inter-site port), rc=$r4 (site port), expected 3 = refused"
  fi
  if grep -q "UnknownIssuer" "$WORK/router-leader.log"; then
    log "leader router log: $(grep -m1 -o 'invalid peer certificate: UnknownIssuer' "$WORK/router-leader.log")"
  fi
}

check_acl() {
  local gt=teleop/follower/twin/ground_truth fb=teleop/follower/arm/state ok_l=teleop/leader/probe/acl ok_f=teleop/follower/probe/acl
  probe_f sub --connect "$SITE_EP" --key "$fb" --key "$ok_l" --key "$gt" --seconds 6 >"$WORK/acl-f.json" 2>>"$WORK/probes.log" &
  local s1=$!
  probe_l sub --connect "$SITE_EP" --key "$gt" --key 'teleop/follower/**' --key "$ok_f" --seconds 6 >"$WORK/acl-l.json" 2>>"$WORK/probes.log" &
  local s2=$!
  sleep 1.5
  probe_l pub --connect "$SITE_EP" --key "$fb" --key "$ok_l" --seconds 3 >/dev/null 2>>"$WORK/probes.log" &
  local p1=$!
  probe_f pub --connect "$SITE_EP" --key "$gt" --key "$ok_f" --seconds 3 >/dev/null 2>>"$WORK/probes.log" &
  local p2=$!
  wait $s1 $s2 $p1 $p2
  local f l
  f=$(cat "$WORK/acl-f.json")
  l=$(cat "$WORK/acl-l.json")
  log "follower-side subscriber: $f"
  log "leader-side subscriber:   $l"
  local forged allowed_l gt_local gt_exact wildcard allowed_f
  forged=$(json_get "$f" "$fb")
  allowed_l=$(json_get "$f" "$ok_l")
  gt_local=$(json_get "$f" "$gt")
  gt_exact=$(json_get "$l" "$gt")
  wildcard=$(json_get "$l" 'teleop/follower/**')
  allowed_f=$(json_get "$l" "$ok_f")
  if [[ "$forged" == 0 && "$allowed_l" -gt 30 ]]; then
    pass "acl: leader client's puts on $fb denied (0 delivered) while its $ok_l puts crossed ($allowed_l)"
  else
    fail "acl: leader puts on $fb delivered $forged (expected 0); control $ok_l delivered $allowed_l (expected > 30)"
  fi
  if [[ "$gt_exact" == 0 && "$gt_local" -gt 30 && "$allowed_f" -gt 30 && "$wildcard" == "$allowed_f" ]]; then
    pass "acl: ground truth never reached the leader (exact 0, teleop/follower/** got only the $allowed_f allowed msgs) while the follower's own subscriber got $gt_local"
  else
    fail "acl: ground truth at the leader: exact $gt_exact (expected 0), wildcard $wildcard vs allowed $allowed_f (expected equal); follower-local $gt_local (expected > 30)"
  fi
}

# ---- main ----------------------------------------------------------------------------------
main() {
  setup_tools || { fail "setup: tools"; return; }
  setup_net || { fail "setup: network namespaces"; return; }
  setup_sites || { fail "setup: sites"; return; }
  # The sites find each other; wait until the monitor has RTT samples.
  local i
  for i in $(seq 1 30); do
    [[ -n "$(rtt_p50)" ]] && break
    sleep 1
  done
  for p in "$PID_proxy" "$PID_router_leader" "$PID_router_follower" "$PID_site_leader" "$PID_site_follower"; do
    alive "$p" || { fail "setup: a process exited early (see $WORK/*.log)"; tail -n 20 "$WORK"/*.log; return; }
  done
  check_flow
  check_rtt
  check_cut
  check_mtls
  check_acl
}

main
if [[ $FAILED -gt 0 ]]; then
  for f in "$WORK"/*.log; do
    echo "---- $(basename "$f") (last lines)"
    tail -n 15 "$f"
  done
fi
echo "multihost: $PASSED passed, $FAILED failed"
[[ $FAILED == 0 ]]
