#!/usr/bin/env bash
# Segmentation accuracy on fresh synthetic cultures: for each seed, a
# 500 x 500 um culture of 50 somata in each of the four looks (even seeds
# striped: angle 7*seed mod 180, period 40 + 5*seed mod 70, width
# 10 + seed mod 15 um), segmented with --score. Prints one line per image
# (seed, look, soma F1, connection F1, P, R, TP, FP, FN, stripe period and
# angle error, alignment error) and per-look means. Not part of the tests.
#
# usage: tests/peers/synth_sweep.sh SEED...     (README: 10-15 30-35)
set -euo pipefail
cd "$(dirname "$0")/../.."
BIN=${BIN:-target/release/selfwire}
[ -x "$BIN" ] || cargo build --release --locked
T=$(mktemp -d)
trap 'rm -rf "$T"' EXIT
for seed in "$@"; do
  for look in phase dhm fluorescence brightfield; do
    st=()
    if [ $((seed % 2)) = 0 ]; then st=(--stripes "$((seed * 7 % 180)),$((40 + seed * 5 % 70)),$((10 + seed % 15))"); fi
    "$BIN" synth --random 50 --size 500,500 --seed "$seed" --look "$look" "${st[@]}" -o "$T/r.tif" --truth "$T/r.json" >/dev/null
    "$BIN" segment "$T/r.tif" -o "$T/c.json" --score "$T/r.json" > "$T/s.json"
    python3 - "$seed" "$look" "$T/s.json" <<'PYEOF'
import json, sys
d = json.load(open(sys.argv[3]))
s, c, st = d["somata"], d["connections"], d.get("stripes") or {}
f = lambda v: "-" if v is None else "%.4f" % v
invented = st.get("truth") is None and st.get("detected") is not None
print(sys.argv[1], sys.argv[2], "%.3f %.3f %.3f %.3f %d %d %d" % (s["f1"], c["f1"], c["precision"], c["recall"], c["tp"], c["fp"], c["fn"]),
      f(st.get("period_rel_error")), f(st.get("angle_error_deg")), f(d.get("alignment_error")), "INVENTED" if invented else "")
PYEOF
  done
done | tee "$T/res.txt"
awk '{n[$2]++; s[$2]+=$3; c[$2]+=$4; a+=$4; k++} END {for (l in n) printf "%s: soma F1 %.3f, connection F1 %.3f (%d images)\n", l, s[l]/n[l], c[l]/n[l], n[l]; printf "all: connection F1 %.3f\n", a/k}' "$T/res.txt"
