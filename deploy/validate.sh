#!/usr/bin/env bash
# Validates both sites' compose files with a compose implementation (no container engine
# needed): `docker compose` when the plugin is there, else `docker-compose` (Debian's
# docker-compose package or PyPI's docker-compose; install with
# `apt-get install -y --no-install-recommends docker-compose`).
#
#   deploy/validate.sh
#
# Checks, per site and profile: the file resolves (`config`), the router is the services' image
# running `teleop router` with this site's router.json5, every service runs in client mode on the router's
# network namespace with a health check and a restart policy, and the follower's `twin`
# profile runs the twin and arm control on it. Prints one line per check and a summary.
set -uo pipefail

DEPLOY="$(cd "$(dirname "$0")" && pwd)"
if docker compose version >/dev/null 2>&1; then
  COMPOSE=(docker compose)
elif command -v docker-compose >/dev/null 2>&1; then
  COMPOSE=(docker-compose)
else
  echo "validate: no compose implementation (apt-get install docker-compose)" >&2
  exit 2
fi
# A documentation address (TEST-NET-1): only for resolving the file.
export LEADER_ADDR="${LEADER_ADDR:-192.0.2.10}"
PASSED=0
FAILED=0
check() {
  local what="$1"
  shift
  if "$@"; then PASSED=$((PASSED + 1)); echo "ok   $what"; else FAILED=$((FAILED + 1)); echo "FAIL $what"; fi
}

resolve() { # site, profile args… → resolved YAML in $OUT
  local site="$1"
  shift
  OUT="$("${COMPOSE[@]}" -f "$DEPLOY/$site/docker-compose.yml" "$@" config 2>&1)"
}

services_of() { # the resolved file's service names
  printf '%s\n' "$OUT" | awk '/^services:/ { s = 1; next } /^[a-z]/ { s = 0 } s && /^  [a-z][a-z-]*:$/ { sub(":", ""); print $1 }'
}

# Every service block (two-space key) has the given line somewhere in it.
each_service_has() {
  local pattern="$1" svc block
  for svc in $(services_of); do
    [[ "$svc" == router ]] && continue
    block="$(printf '%s\n' "$OUT" | awk -v s="  $svc:" '$0 == s { p = 1; next } /^  [a-z]/ { p = 0 } p')"
    grep -q -- "$pattern" <<<"$block" || { echo "     $svc lacks $pattern"; return 1; }
  done
}

# The router block runs the services' image with `teleop router`, not the upstream zenohd
# (whose 1.10.2 TLS link loses messages across sites).
router_is_teleop() {
  local block
  block="$(printf '%s\n' "$OUT" | awk '$0 == "  router:" { p = 1; next } /^  [a-z]/ { p = 0 } p')"
  grep -q "image: ${TELEOP_IMAGE:-teleop:dev}" <<<"$block" && grep -qx -- " *- router" <<<"$block" \
    && ! grep -q "zenohd" <<<"$block"
}

validate_site() {
  local site="$1"
  shift
  local label="$site${*:+ ($*)}"
  check "$label: compose file resolves" resolve "$site" "$@"
  check "$label: router is 'teleop router' from the services' image (the patched TLS link)" router_is_teleop
  check "$label: router reads its site's router.json5" grep -q "deploy/$site/zenoh/router.json5:/etc/zenoh/router.json5" <<<"$OUT"
  check "$label: services share the router's network (client on 127.0.0.1:7447)" each_service_has "network_mode: service:router"
  check "$label: every service has a liveliness health check" each_service_has "- alive"
  check "$label: every service has a restart policy" each_service_has "restart: unless-stopped"
  check "$label: every service runs 'teleop run <service> --site $site'" each_service_has "- $site"
}

validate_site leader
validate_site follower
validate_site follower --profile twin
validate_site follower --profile robot
resolve follower --profile twin
check "follower (twin): runs the twin and arm control on it" bash -c 'grep -q "^  twin:" <<<"$0" && grep -q "^  arm-twin:" <<<"$0" && grep -q "teleop-twin.toml" <<<"$0"' "$OUT"
check "follower: arm, twin and arm-twin only run with a profile (hardware or twin is a choice)" bash -c '
  for svc in arm twin arm-twin; do
    awk -v s="  $svc:" '"'"'$0 == s { p = 1; next } /^  [a-z]/ { p = 0 } p'"'"' <<<"$0" | grep -q "profiles:" || exit 1
  done' "$OUT"
check "follower: the leader address is required" bash -c 'env -u LEADER_ADDR "$@" >/dev/null 2>&1; test $? -ne 0' _ "${COMPOSE[@]}" -f "$DEPLOY/follower/docker-compose.yml" config
check "leader: only the TLS link and the VR page are published" bash -c 'p=$(grep -E "published|:[0-9]+/tcp|- [0-9]+:[0-9]+" <<<"$0" | grep -vE "7448|8443" | wc -l); test "$p" -eq 0' "$(resolve leader; echo "$OUT")"

echo "validate: $PASSED passed, $FAILED failed"
[[ $FAILED == 0 ]]
