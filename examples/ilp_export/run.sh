#!/bin/sh
# Exports the recorded executions of a running scenekbd as Aleph and Popper
# problems. Usage: examples/ilp_export/run.sh [OUTDIR]   (env SCENEKB_PORT,
# SCENEKB_PASSWORD as for every scenekb subcommand; SCENEKB_CLI = the CLI)
set -e
OUT=${1:-ilp_out}
CLI=${SCENEKB_CLI:-scenekb}
"$CLI" export --aleph "$OUT/aleph"
"$CLI" export --popper "$OUT/popper"
echo "Aleph:  cd $OUT/aleph && swipl -g 'use_module(library(aleph)), read_all(scene), induce'"
echo "Popper: python3 popper.py $OUT/popper"
