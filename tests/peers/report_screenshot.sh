#!/usr/bin/env bash
# Open a report.html in Debian's headless Chromium and take a screenshot.
# Usage: tests/peers/report_screenshot.sh REPORT.html OUT.png [WIDTHxHEIGHT]
# Needs /usr/bin/chromium (apt-get install chromium). The flags keep Chromium
# off the network (this machine has none) and out of the user's profile.
set -euo pipefail
report=$(realpath "$1")
out=$(realpath -m "$2")
size=${3:-1100,2600}
chromium=${CHROMIUM:-/usr/bin/chromium}
profile=$(mktemp -d)
trap 'rm -rf "$profile"' EXIT
"$chromium" --headless --no-sandbox --disable-gpu --disable-quic --no-first-run \
  --disable-background-networking --disable-component-update --disable-sync \
  --hide-scrollbars --user-data-dir="$profile" --window-size="$size" \
  --screenshot="$out" "file://$report" >/dev/null 2>&1
test -s "$out"
echo "$out"
