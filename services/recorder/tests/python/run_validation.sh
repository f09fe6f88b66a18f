#!/usr/bin/env bash
# Records the synthetic full-system load with the real `teleop record` process (through
# `teleop bench recorder --keep`), then validates every file with the Python mcap reader.
#
#   PYTHON=python3 TELEOP=target/debug/teleop services/recorder/tests/python/run_validation.sh
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
python="${PYTHON:-python3}"
teleop="${TELEOP:-teleop}"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
"$teleop" bench recorder --blocks 1 --seconds 3 --keep "$work"
files=$(find "$work" -name '*.mcap' | sort)
[ -n "$files" ] || { echo "no recording was written" >&2; exit 1; }
# shellcheck disable=SC2086
"$python" "$here/validate_mcap.py" --expect-attachment teleop.toml $files
