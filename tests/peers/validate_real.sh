#!/usr/bin/env bash
# Soma F1 on the real DHM cultures with manual soma labels in
# ../shared/data/real/ (Hungarian matching within 6 um), then what the
# segmentation finds on the unlabelled ones (pixel sizes from their tags or
# the data's SOURCES.tsv). Not a CI gate:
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
# The other real images carry no soma labels: that they decode (ImageJ
# palette TIFFs among them) and what the segmentation finds.
for spec in ew_0017_sparse_neurons.tif: ew_0020_sparse_neurons.tif: nj_neurites.tif:1 nt_N1E115_cellbody_t50.tif:1.28 rd_cells_on_striped_gel_brightfield.jpg:1.8; do
  f=${spec%%:*}; um=${spec#*:}
  [ -f "$REAL/$f" ] || continue
  args=(); [ -n "$um" ] && args=(--um-per-px "$um")
  "$BIN" segment "$REAL/$f" -o "$T/o.json" "${args[@]}" >/dev/null
  python3 -c "import json,sys; c=json.load(open(sys.argv[2])); o=c['observed']; p=c['provenance']
print(f\"{sys.argv[1]}: {len(c['somata'])} somata, {len(o['connections'])} connections, {o['neurite_length_um']:.0f} um of neurite, {p['um_per_px']:.4g} um/px, modality {p['params'].get('modality_used')}, stripes {'yes' if c['stripes'] else 'none'}\")" "$f" "$T/o.json"
done
