#!/usr/bin/env bash
# Segmentation benchmark: a synthetic 2048 x 2048 16-bit culture, segmented
# on one core by `selfwire segment` and by the scikit-image + skan peer
# (tests/peers/segment_peer.py) in the same run; prints both times, the
# ratio and both F1 scores. Not part of the test suite.
#
# usage: tests/peers/bench_segment.sh [PYTHON]   (PYTHON needs scikit-image, skan)
set -euo pipefail
cd "$(dirname "$0")/../.."
PY=${1:-python3}
BIN=target/release/selfwire
[ -x "$BIN" ] || cargo build --release --locked
T=$(mktemp -d)
trap 'rm -rf "$T"' EXIT
"$BIN" synth --random 800 --size 2048,2048 --seed 2048 -o "$T/b.tif" --truth "$T/b.json"
CORE="taskset -c 0"
command -v taskset >/dev/null || CORE=""
best=""
for i in 1 2 3; do
  s=$(date +%s.%N)
  $CORE "$BIN" segment "$T/b.tif" -o "$T/c.json" --score "$T/b.json" > "$T/ours.json"
  e=$(date +%s.%N)
  t=$(echo "$e - $s" | bc -l)
  if [ -z "$best" ] || [ "$(echo "$t < $best" | bc -l)" = 1 ]; then best=$t; fi
done
$CORE "$PY" tests/peers/segment_peer.py "$T/b.tif" "$T/b.json" > "$T/peer.json"
"$PY" - "$best" "$T/ours.json" "$T/peer.json" <<'PYEOF'
import json, sys
ours_s = float(sys.argv[1])
ours = json.load(open(sys.argv[2]))
peer = json.load(open(sys.argv[3]))
print("image: 2048 x 2048 px, 16-bit, 800 somata placed (synthetic, seed 2048); one core")
print(f"selfwire segment   : {ours_s:7.3f} s (whole process, best of 3)  soma F1 {ours['somata']['f1']:.3f}  connection F1 {ours['connections']['f1']:.3f}")
print(f"scikit-image + skan: {peer['seconds']:7.3f} s (processing only)        soma F1 {peer['soma_f1']:.3f}  connection F1 {peer['connection_f1']:.3f}")
print(f"speed ratio (peer / selfwire): {peer['seconds'] / ours_s:.1f}x")
PYEOF
