#!/usr/bin/env bash
# Real capture against a rendered simulation (docs/diagnosis.md, "On real data: against a
# rendered scene"): reads the hidden surface off our LCT reconstruction, writes a scene
# with the capture's scan, device origins and time axis, renders it with nlos-render and
# runs `nlos diagnose --scene ... --measured ...` on the real counts.
#
#   tools/diagnose_real_rendered.sh [checkerboard|s_u] [OUT_DIR] [extra nlos diagnose args]
#
# Needs the shared data folder (../shared/data beside the workspace, or NLOS_DATA).
set -euo pipefail
which=${1:-checkerboard}
out=${2:-out/diagnose_rendered}
shift $(( $# > 2 ? 2 : $# ))
case "$which" in
  checkerboard) bins=100,495 ;;   # raw 400..1980 of 4 ps (each point's gate ends between raw 1985 and 2092)
  s_u) bins=256,512 ;;            # raw 1024..2048
  *) echo "unknown capture $which (checkerboard or s_u)" >&2; exit 2 ;;
esac
cd "$(dirname "$0")/.."
cargo run --release -q -p nlos-diagnose --example rendered_nominal -- "$which" "$out/scene"
cargo run --release -q -p nlos-cli -- diagnose \
  --scene "$out/scene/$which.scene.json" --measured "$out/scene/$which.measured.h5" \
  --bins "$bins" --bootstrap 200 -o "$out/report_$which" "$@"
