#!/bin/sh
# Grid against concentric circles at the same number of points (issue 20 item 4):
# whole `nlos reconstruct` processes, alternating, on 1 and 2 threads; CPU = user + sys.
#   tools/nongrid_bench.sh OUT_DIR REPEATS NLOS [NLOS_BEFORE]
# Renders scenes/occluder.json (hierarchical) with a 64 × 64 grid over 0.9 m and with
# 64 rings × 64 points out to 0.45 m (with the first binary), then reconstructs both with
# bp, fbp and poisson-tv (32³, λ = 0, at most 40 iterations) with each binary in turn.
# Both captures use one time window (--bins 360,1725: what the data choose for the grid,
# whose corners see the longest paths; 480,1725 for poisson-tv), so both reconstruct the
# same box. Prints one
# markdown row per method, thread count and binary: CPU s (wall s) of each repeat.
# METHODS (default "bp fbp poisson-tv") chooses the methods.
set -eu
OUT=$1; REPEATS=$2; shift 2
mkdir -p "$OUT"
ROOT=$(cd "$(dirname "$0")/.." && pwd)
for kind in grid circ; do
  if [ "$kind" = grid ]; then scan='{"type":"grid","n":[64,64],"size_m":[0.9,0.9]}'
  else scan='{"type":"circles","rings":64,"points_per_ring":64,"radius_m":0.45}'; fi
  python3 - "$ROOT/scenes/occluder.json" "$OUT/scene_$kind.json" "$scan" <<'PY'
import json, sys
s = json.load(open(sys.argv[1]))
s["render"] = {"method": {"type": "hierarchical"}}
s["capture"]["scan"] = json.loads(sys.argv[3])
json.dump(s, open(sys.argv[2], "w"), indent=1)
PY
  [ -f "$OUT/cap_$kind.h5" ] || "$1" --quiet render "$OUT/scene_$kind.json" -o "$OUT/cap_$kind.h5"
done
echo "| method | threads | binary | grid CPU s (wall) | concentric CPU s (wall) | load |"
echo "|---|---|---|---|---|---|"
for threads in 1 2; do
  for method in ${METHODS:-bp fbp poisson-tv}; do
    extra=""
    bins=360,1725
    # Poisson-TV: a window from bin 480, so that the box starts a quarter of the window
    # deep and `auto` takes the light-cone Ψ (grid) and the gridded Ψ (circles).
    [ "$method" = poisson-tv ] && extra="--resolution 32,32,32 --lambda 0 --iterations 40" && bins=480,1725
    rm -f "$OUT"/row_*
    for r in $(seq "$REPEATS"); do
      b=0
      for nlos in "$@"; do
        b=$((b + 1))
        for kind in grid circ; do
          t=$( { RAYON_NUM_THREADS=$threads /usr/bin/time -f "%U %S %e" "$nlos" --quiet reconstruct \
                "$OUT/cap_$kind.h5" --bins $bins --method $method $extra \
                -o "$OUT/v_${kind}_${method}_$b.h5" >/dev/null; } 2>&1 | tail -1 )
          echo "$t" | awk '{printf " %.2f (%.2f);", $1 + $2, $3}' >> "$OUT/row_${b}_$kind"
        done
      done
    done
    b=0
    for nlos in "$@"; do
      b=$((b + 1))
      echo "| $method | $threads | $nlos |$(cat "$OUT/row_${b}_grid") |$(cat "$OUT/row_${b}_circ") | $(cut -d' ' -f1 /proc/loadavg) |"
    done
  done
done
