#!/usr/bin/env python3
"""Dataset throughput: scenes per CPU-hour of `nlos dataset` at several grid sizes (#20
item 6), for BENCHMARKS.md.

For each grid n in --grids, the example dataset (scenes/dataset/example.json: objects
drawn from scenes/meshes/, one or two per scene, Lambertian or Phong) is rendered over its
base scene with the scan set to n x n over the same 0.6 m aperture and the time axis set to
--bins x --bin-ps, with the base's method removed (so the dataset default applies) unless
--method is given. Each run is a whole `nlos --quiet dataset` process at --threads; its CPU
time (user + sys of the child, from the kernel's rusage) and wall time are recorded, and
scenes per CPU-hour = count / CPU hours. Runs alternate over the grids --repeat times.

  python3 tools/dataset_throughput.py --nlos target/release/nlos --out DIR \\
      --grids 32,64,128 --count 4 --threads 1,2

Writes DIR/throughput.json and prints a Markdown table.
"""

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def child_cpu():
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--nlos", default=str(REPO / "target/release/nlos"))
    ap.add_argument("--out", required=True)
    ap.add_argument("--grids", default="32,64,128")
    ap.add_argument("--count", type=int, default=4)
    ap.add_argument("--threads", default="2")
    ap.add_argument("--bins", type=int, default=2048)
    ap.add_argument("--bin-ps", type=float, default=4.0)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--method", default=None, help='e.g. \'{"type": "deterministic"}\'')
    a = ap.parse_args()
    out = Path(a.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    ds = REPO / "scenes/dataset"
    spec = json.loads((ds / "example.json").read_text())
    base = json.loads((ds / spec["base"]).read_text())
    base.setdefault("render", {}).pop("method", None)
    if a.method:
        base["render"]["method"] = json.loads(a.method)
    base["time"] = {"bins": a.bins, "bin_width": {"ps": a.bin_ps}}
    rows = []
    grids = [int(g) for g in a.grids.split(",")]
    threads = [int(t) for t in a.threads.split(",")]
    for rep in range(a.repeat):
        for n in grids:
            for th in threads:
                d = out / f"g{n}_t{th}_r{rep}"
                d.mkdir(parents=True, exist_ok=True)
                b = json.loads(json.dumps(base))
                b["capture"]["scan"]["n"] = [n, n]
                (d / "base.json").write_text(json.dumps(b, indent=1))
                s = dict(spec)
                s["base"] = "base.json"
                s["count"] = a.count
                s["meshes"] = str((ds / spec["meshes"]).resolve())
                (d / "spec.json").write_text(json.dumps(s, indent=1))
                c0, t0 = child_cpu(), time.monotonic()
                p = subprocess.run(
                    [a.nlos, "--quiet", "dataset", str(d / "spec.json"), "-o", str(d / "ds"),
                     "--threads", str(th)],
                    capture_output=True, text=True)
                cpu, wall = child_cpu() - c0, time.monotonic() - t0
                if p.returncode != 0:
                    sys.exit(f"nlos dataset failed at {n}x{n}: {p.stderr}")
                load = os.getloadavg()[0]
                row = {"grid": n, "threads": th, "repeat": rep, "count": a.count,
                       "bins": a.bins, "bin_ps": a.bin_ps, "cpu_s": cpu, "wall_s": wall,
                       "scenes_per_cpu_hour": a.count / (cpu / 3600.0),
                       "load_after": load}
                rows.append(row)
                print(json.dumps(row), flush=True)
    (out / "throughput.json").write_text(json.dumps(rows, indent=1))
    print("\n| grid | bins | threads | scenes | CPU-s (per scene) | wall s | scenes / CPU-hour | load |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['grid']}² | {r['bins']} × {r['bin_ps']:g} ps | {r['threads']} | {r['count']} "
              f"| {r['cpu_s']:.1f} ({r['cpu_s'] / r['count']:.1f}) | {r['wall_s']:.1f} "
              f"| {r['scenes_per_cpu_hour']:.0f} | {r['load_after']:.1f} |")


if __name__ == "__main__":
    main()
