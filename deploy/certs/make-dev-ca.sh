#!/usr/bin/env bash
# Development certificates for the inter-site link: one CA and one certificate per site
# router, each usable as TLS server and client (the routers authenticate each other).
#
#   deploy/certs/make-dev-ca.sh [DEPLOY_DIR]       (default: this script's deploy/ folder)
#
# Environment:
#   LEADER_SANS / FOLLOWER_SANS  extra subjectAltName entries for a router, comma separated,
#                                e.g. "DNS:leader.lab.example,IP:192.0.2.10"
#   DAYS                         validity (default 30)
#   FORCE=1                      overwrite an existing CA
#
# Output: DEPLOY_DIR/certs/dev/ (ca.pem, ca.key, <site>-router.pem/.key), and for each site
# what its router reads, next to its router.json5: DEPLOY_DIR/<site>/zenoh/certs/ca.pem,
# router.pem, router.key (a site gets only its own key). The common names are
# `leader-router` and `follower-router`: the routers' access control names the other site by
# them.
#
# These are for development and tests. Private keys are written with mode 600 and must never
# be committed (deploy/certs/.gitignore keeps them out); a production site uses its own CA.
set -euo pipefail

DEPLOY="${1:-$(cd "$(dirname "$0")/.." && pwd)}"
OUT="$DEPLOY/certs/dev"
DAYS="${DAYS:-30}"
mkdir -p "$OUT"
umask 077

if [[ -e "$OUT/ca.key" && "${FORCE:-0}" != 1 ]]; then
  echo "make-dev-ca: $OUT/ca.key exists (FORCE=1 to replace)" >&2
  exit 1
fi

openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$OUT/ca.key" 2>/dev/null
openssl req -x509 -new -key "$OUT/ca.key" -sha256 -days "$DAYS" -subj "/O=teleop dev/CN=teleop dev CA" \
  -addext "basicConstraints=critical,CA:TRUE,pathlen:0" \
  -addext "keyUsage=critical,keyCertSign,cRLSign" \
  -addext "subjectKeyIdentifier=hash" \
  -out "$OUT/ca.pem"

issue() {
  local name="$1" sans="$2"
  openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$OUT/$name.key" 2>/dev/null
  openssl req -new -key "$OUT/$name.key" -subj "/O=teleop dev/CN=$name" -out "$OUT/$name.csr"
  local ext="$OUT/$name.ext"
  cat > "$ext" <<EXT
basicConstraints=critical,CA:FALSE
keyUsage=critical,digitalSignature,keyEncipherment
extendedKeyUsage=serverAuth,clientAuth
subjectKeyIdentifier=hash
authorityKeyIdentifier=keyid
subjectAltName=$sans
EXT
  openssl x509 -req -in "$OUT/$name.csr" -CA "$OUT/ca.pem" -CAkey "$OUT/ca.key" -CAcreateserial \
    -days "$DAYS" -sha256 -extfile "$ext" -out "$OUT/$name.pem" 2>/dev/null
  rm -f "$OUT/$name.csr" "$ext"
  openssl verify -CAfile "$OUT/ca.pem" "$OUT/$name.pem" >/dev/null
}

base="DNS:localhost,IP:127.0.0.1"
issue leader-router "DNS:leader-router,$base${LEADER_SANS:+,$LEADER_SANS}"
issue follower-router "DNS:follower-router,$base${FOLLOWER_SANS:+,$FOLLOWER_SANS}"
rm -f "$OUT/ca.srl"
chmod 644 "$OUT"/*.pem
for site in leader follower; do
  dir="$DEPLOY/$site/zenoh/certs"
  mkdir -p "$dir"
  cp "$OUT/ca.pem" "$dir/ca.pem"
  cp "$OUT/$site-router.pem" "$dir/router.pem"
  cp "$OUT/$site-router.key" "$dir/router.key"
  chmod 644 "$dir/ca.pem" "$dir/router.pem"
  chmod 600 "$dir/router.key"
done
echo "make-dev-ca: CA in $OUT; router certificates in $DEPLOY/{leader,follower}/zenoh/certs"
