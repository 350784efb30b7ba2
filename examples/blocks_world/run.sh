#!/usr/bin/env bash
# Runs the blocks-world example end to end: builds scenekb if needed, starts
# scenekbd replaying examples/facts/blocks.facts, runs blocks_world.py with
# the reference Python MQI client, stops the daemon.
set -euo pipefail
cd "$(dirname "$0")/../.."
[ -x build/server/scenekbd ] || bash .ci/setup
tmp=$(mktemp -d)
trap 'kill $pid 2>/dev/null || true; rm -rf "$tmp"' EXIT
build/server/scenekbd --listen 127.0.0.1:0 --port-file "$tmp/port" \
  --password-file "$tmp/read.pw" --write-password-file "$tmp/write.pw" \
  --facts examples/facts/blocks.facts --quiet &
pid=$!
for _ in $(seq 200); do [ -s "$tmp/port" ] && break; sleep 0.05; done
PLBASE=$(swipl --dump-runtime-variables | sed -n 's/^PLBASE="\(.*\)";/\1/p')
PYTHONPATH="$PLBASE/lib" /usr/bin/python3 examples/blocks_world/blocks_world.py \
  "$(cat "$tmp/port")" "$(cat "$tmp/read.pw")" "$(cat "$tmp/write.pw")"
