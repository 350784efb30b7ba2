#!/usr/bin/env bash
# Runs the blocks-world example end to end: builds scenekb if needed, starts
# scenekbd on a free port — replaying examples/facts/blocks.facts, or with
# --source SPEC running the perception pipeline on it — runs blocks_world.py
# with the reference Python MQI client, stops the daemon.
#
#   bash examples/blocks_world/run.sh [--source render:examples/scenes/tabletop_blocks.json]
set -euo pipefail
cd "$(dirname "$0")/../.."
build=${SCENEKB_BUILD_DIR:-build}
beliefs=(--facts examples/facts/blocks.facts)
case "${1:-}" in
  "") ;;
  --source) [ $# -eq 2 ] || { echo "usage: $0 [--source SPEC]" >&2; exit 2; }
            beliefs=(--source "$2" --no-learn) ;;
  *) echo "usage: $0 [--source SPEC]" >&2; exit 2 ;;
esac
[ -x "$build/server/scenekbd" ] || bash .ci/setup
tmp=$(mktemp -d)
pid=
trap '[ -n "$pid" ] && kill $pid 2>/dev/null; wait 2>/dev/null; rm -rf "$tmp"' EXIT
"$build/server/scenekbd" --listen 127.0.0.1:0 --port-file "$tmp/port" \
  --password-file "$tmp/read.pw" --write-password-file "$tmp/write.pw" \
  "${beliefs[@]}" --quiet &
pid=$!
for _ in $(seq 600); do [ -s "$tmp/port" ] && break; sleep 0.05; done
[ -s "$tmp/port" ] || { echo "scenekbd did not start" >&2; exit 2; }
PLBASE=$(swipl --dump-runtime-variables | sed -n 's/^PLBASE="\(.*\)";/\1/p')
PYTHONPATH="$PLBASE/lib" /usr/bin/python3 examples/blocks_world/blocks_world.py \
  "$(cat "$tmp/port")" "$(cat "$tmp/read.pw")" "$(cat "$tmp/write.pw")"
