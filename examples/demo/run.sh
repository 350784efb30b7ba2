#!/usr/bin/env bash
# The main job: installs what is missing and builds (.ci/setup), trains the
# bundled example models from their descriptions (once), then runs scenekbd —
# the perception pipeline on a rendered tabletop sequence, committing each
# step to the KB and serving it over MQI on 127.0.0.1:7474 — and answers a
# few sample queries with the `scenekb` CLI. It keeps serving until Ctrl-C;
# with --exit it stops after the sample queries (used by the tests).
#
#   bash examples/demo/run.sh [--exit] [--scene FILE.json] [--port P] [--with-models]
#
# Exit codes: 0 ok, 1 scenekbd did not start or stopped on an error, 2 usage.
#
# By default the model library starts empty, so every object is an unknown
# found by segmentation and a model is learned for it (paper §3.2); with
# --with-models the scene's objects are first trained as known models (the
# yellow block under the green cube is then mostly hidden, matches below the
# 90 % tabletop threshold and is learned as an unknown prism).
set -euo pipefail
cd "$(dirname "$0")/../.."
root=$(pwd)

exit_after=0
with_models=0
scene=examples/scenes/blocks_stack.json
port=7474
while [ $# -gt 0 ]; do
  case "$1" in
    --exit) exit_after=1 ;;
    --scene) scene=$2; shift ;;
    --port) port=$2; shift ;;
    --with-models) with_models=1 ;;
    *) echo "usage: $0 [--exit] [--scene FILE.json] [--port P] [--with-models]" >&2; exit 2 ;;
  esac
  shift
done

build=${SCENEKB_BUILD_DIR:-build}
# A configured tree is only brought up to date (ninja, a no-op when nothing
# changed: no CMake configure, no package check); the first run, or
# SCENEKB_REBUILD=1, goes through .ci/setup (packages, configure, build).
if [ "${SCENEKB_REBUILD:-0}" = 1 ] || [ ! -f "$build/build.ninja" ]; then
  bash .ci/setup
else
  cmake --build "$build" --target scenekbd scenekb scenekb-train >/dev/null
fi

work=$build/demo
mkdir -p "$work"
# Models of the known objects (paper §3.1: known objects come with models).
models=$work/models
rm -rf "$models" "$work/kb"   # a fresh library and KB history per demo run
if [ "$with_models" = 1 ]; then
  echo "== training the example models into $models"
  bash examples/demo/train_models.sh "$build" "$models"
fi

pwfile=$work/password
rm -f "$work/port"
echo "== scenekbd --source render:$scene (serving on 127.0.0.1:$port)"
"$build/server/scenekbd" --source "render:$scene" --models "$models" \
  --listen "127.0.0.1:$port" --port-file "$work/port" --password-file "$pwfile" \
  --data-dir "$work/kb" &
pid=$!
trap 'kill $pid 2>/dev/null || true; wait $pid 2>/dev/null || true' EXIT INT TERM
for _ in $(seq 600); do [ -s "$work/port" ] && break; sleep 0.05; done
[ -s "$work/port" ] || { echo "scenekbd did not start" >&2; exit 1; }

q() { echo "?- $1."; "$build/client/scenekb" --port "$port" --password-file "$pwfile" query "$1" || true; }
# Wait until the replay has believed something.
for _ in $(seq 200); do
  "$build/client/scenekb" --port "$port" --password-file "$pwfile" query 'object(_)' >/dev/null 2>&1 && break
  sleep 0.1
done
sleep 2
q 'now(T)'
q 'object(O), shape(O, S), size(O, X, Y, Z)'
q 'on(X, Y)'
q 'clear(X)'
q 'near(X, Y)'
q 'can(stack(X, Y))'
echo
echo "scenekbd is serving the KB on 127.0.0.1:$port (password in $pwfile)."
if [ "$exit_after" = 1 ]; then exit 0; fi
echo "Try:  $build/client/scenekb --port $port --password-file $pwfile console"
echo "Ctrl-C stops it."
wait $pid
