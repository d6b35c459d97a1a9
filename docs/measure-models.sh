#!/usr/bin/env bash
# Regenerates the transfer-model table of docs/design.md: pairwise cross validation
# (all 3,540 ordered pairs per task) of every model variant on the RAIL data.
# Usage: docs/measure-models.sh [RAIL_DIR]   (default: ../shared/data/rail)
set -euo pipefail
cd "$(dirname "$0")/.."
rail=${1:-../shared/data/rail}
cargo build --release -q -p teachonce
bin=target/release/teachonce
row() {
    local label=$1; shift
    local out
    out=$("$bin" eval "$rail/REACHING" "$rail/PUSHING" --json "$@")
    python3 -c '
import json, sys
rows = {r["task"]: r for r in json.load(sys.stdin)}
r, p = rows["REACHING"], rows["PUSHING"]
print("| %s | %.4f | %.3f | %.4f | %.3f |" % (sys.argv[1], r["mean_msd"], r["mean_r2"], p["mean_msd"], p["mean_r2"]))
' "$label" <<<"$out"
}
echo "| model | REACHING mean MSD (m) | R^2 | PUSHING mean MSD (m) | R^2 |"
echo "|---|---|---|---|---|"
row "stretch, paper sigmoid (the paper, \`--paper\`)" --transfer stretch --blend paper --window tight
row "stretch, normalised sigmoid" --transfer stretch --blend normalised
row "stretch, no blend" --transfer stretch --blend off
row "two-frame, tight window" --transfer two-frame --window tight
row "two-frame, speed-bounded window (ratio 2)" --transfer two-frame --window 2
row "two-frame, widest window, core 0.5 r" --transfer two-frame --window widest --core-scale 0.5
row "**two-frame, widest window, core 1 r (default)**" --transfer two-frame
row "two-frame, widest window, core 2 r" --transfer two-frame --window widest --core-scale 2
