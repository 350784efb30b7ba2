#!/bin/sh
# Exports the recorded executions of a running scenekbd as Aleph and Popper
# problems.   Usage: examples/ilp_export/run.sh [OUTDIR]   (default ilp_out)
# Connection settings as for every scenekb command, from the environment:
# SCENEKB_PORT (7474), SCENEKB_PASSWORD_FILE or SCENEKB_PASSWORD (the read
# role's password: the file given to scenekbd --password-file).
# The CLI: $SCENEKB_CLI, else the tree's build/client/scenekb, else scenekb on PATH.
set -e
OUT=${1:-ilp_out}
ROOT=$(cd "$(dirname "$0")/../.." && pwd)
if [ -n "$SCENEKB_CLI" ]; then
  CLI=$SCENEKB_CLI
elif [ -x "$ROOT/${SCENEKB_BUILD_DIR:-build}/client/scenekb" ]; then
  CLI=$ROOT/${SCENEKB_BUILD_DIR:-build}/client/scenekb
elif command -v scenekb >/dev/null 2>&1; then
  CLI=scenekb
else
  echo "run.sh: scenekb CLI not found: build the tree (bash .ci/setup) or set SCENEKB_CLI" >&2
  exit 2
fi
"$CLI" export --aleph "$OUT/aleph"
"$CLI" export --popper "$OUT/popper"
# Neither learner is packaged by Debian: say how to get it, do not assume it.
if swipl -q -g "use_module(library(aleph))" -t halt 2>/dev/null; then
  echo "Aleph:  cd $OUT/aleph && swipl -g 'use_module(library(aleph)), read_all(scene), induce'"
else
  echo "Aleph (not installed; a SWI-Prolog pack, not in Debian):"
  echo "        swipl -g 'pack_install(aleph)' -t halt   (needs the network), then"
  echo "        cd $OUT/aleph && swipl -g 'use_module(library(aleph)), read_all(scene), induce'"
fi
echo "Popper (not in Debian; github.com/logic-and-learning-lab/Popper, needs clingo):"
echo "        python3 popper.py $OUT/popper"
