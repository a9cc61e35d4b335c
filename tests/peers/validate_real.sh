#!/usr/bin/env bash
# Soma F1 on the real DHM cultures with manual soma labels in
# ../shared/data/real/ (Hungarian matching within 6 um). Not a CI gate:
# prints a note and exits 0 when the folder is absent.
#
# usage: tests/peers/validate_real.sh [UM_PER_PX]   (default 1: the data's
# README calls ~1 um/px a fair working assumption; the files state none)
set -euo pipefail
cd "$(dirname "$0")/../.."
REAL=../shared/data/real
UM=${1:-1}
BIN=target/release/selfwire
if [ ! -d "$REAL" ]; then
  echo "skipped: $REAL is absent"
  exit 0
fi
[ -x "$BIN" ] || cargo build --release --locked
T=$(mktemp -d)
trap 'rm -rf "$T"' EXIT
for name in zy_RatNeuron2 zy_D12_CS2; do
  img="$REAL/${name}_DHM5x.tif"
  lab="$REAL/${name}_GT_soma_labels.png"
  [ -f "$img" ] && [ -f "$lab" ] || { echo "$name: files absent"; continue; }
  printf '%s (um_per_px %s): ' "$name" "$UM"
  "$BIN" segment "$img" -o "$T/c.json" --um-per-px "$UM" --modality dhm --score "$lab"
done
