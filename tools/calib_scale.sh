#!/usr/bin/env bash
# CPU seconds and peak RSS of `nlos calibrate` on N × N galvo scans (BENCHMARKS.md,
# "Calibration at scale"): the files come from nlos-calib's `galvo_scan_files` example
# (tests/galvo_model.rs's set-up), each size is calibrated with the galvo file's model
# (`given`, the built-in geometry) and with `--galvo-model auto` (8 candidates, BIC).
#   tools/calib_scale.sh [OUT_DIR] [SIZES...]     (default: out/calib_scale 16 32 64)
# NLOS=path/to/nlos to time another binary. Needs GNU time (/usr/bin/time).
set -euo pipefail
out=${1:-out/calib_scale}
shift || true
sizes=${*:-16 32 64}
export CARGO_BUILD_JOBS=${CARGO_BUILD_JOBS:-1}
cargo build --release -q -p nlos-cli
cargo build --release -q -p nlos-calib --example galvo_scan_files
nlos=${NLOS:-target/release/nlos}
mkdir -p "$out"
echo "| spots | galvo model | CPU s (user + sys) | wall s | peak RSS (MB) | load (1 min) |"
echo "|---|---|---|---|---|---|"
for n in $sizes; do
    d=$out/s$n
    target/release/examples/galvo_scan_files "$n" "$d" > /dev/null
    for model in given auto; do
        load=$(cut -d' ' -f1 /proc/loadavg)
        /usr/bin/time -f "%U %S %e %M" -o "$d/time_$model.txt" "$nlos" --quiet calibrate \
            "$d/hist.npy" --layout spots-by-bins --bin-width-ps 4 --t-start-ps 7300 \
            --detector-origin 0.5,-0.2,0 --voltages "$d/volts.csv" --galvo "$d/galvo.json" \
            --galvo-model "$model" -o "$d/cal_$model.json"
        read -r u s e m < "$d/time_$model.txt"
        awk -v n="$n" -v model="$model" -v u="$u" -v s="$s" -v e="$e" -v m="$m" -v l="$load" \
            'BEGIN { printf "| %d × %d = %d | %s | %.1f | %.1f | %.0f | %s |\n", n, n, n*n, model, u+s, e, m/1024, l }'
    done
done
