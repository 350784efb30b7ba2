#!/usr/bin/env bash
# Trains the demo's known-object models (paper §3.1: known objects come with
# LINE-MOD templates, an HS histogram and their attributes) from rendered
# views of the objects described in the example scene.
#   train_models.sh BUILD_DIR MODELS_DIR [SCENE.json]
set -euo pipefail
build=$1
models=$2
scene=${3:-examples/scenes/blocks_stack.json}
"$build/perception/scenekb-train" scene "$scene" --models "$models"
