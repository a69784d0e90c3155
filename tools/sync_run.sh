#!/usr/bin/env bash
# Copy a run folder's finished episodes (and config.json) into runs/ of this checkout, without its lock
# or temporary files: tools/sync_run.sh SRC_FOLDER runs/NAME  (runs/README.md)
set -euo pipefail
src=${1:?source run folder}; dst=${2:?destination under runs/}
mkdir -p "$dst"
tar -C "$src" --exclude=.lock --exclude='.*.tmp*' -cf - . | tar -C "$dst" -xf -
