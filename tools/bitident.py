#!/usr/bin/env python3
"""Bit-identity check for refactors: run every subcommand on the shipped scenes at small
settings, hash every output, and compare the hashes with a manifest recorded before.

    python3 tools/bitident.py run --nlos target/release/nlos --out out/bitident \
        --manifest out/bitident/now.json
    python3 tools/bitident.py compare tools/bitident_baseline.json out/bitident/now.json

`run` copies scenes/ into OUT/scenes, shrinks every scan (grids to at most 8 x 8, ring,
random and spiral patterns to a few dozen points), renders each shipped scene, and runs
merge, info, convert, compare, reconstruct (every method), calibrate, validate, diagnose,
sweep and dataset on the results (and on the real S-U capture when $NLOS_DATA has it).
Every file each command writes is hashed (SHA-256). What may differ between runs of the
same code is removed first: in JSON files (and JSON strings inside HDF5 attributes and
datasets) timings, CPU seconds, thread counts, the nlos version and absolute paths; in
CSV files the columns of those names. HDF5 files are hashed by content (every dataset's
bytes and every attribute, by name), not by layout. Stdout is hashed for the commands whose stdout is their
result (`info`). The manifest maps "case/file" to the hash.

`compare` exits 1 and lists every file whose hash differs, is missing or is new.
"""
import argparse
import csv
import io
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# Keys whose values legitimately change from run to run of the same code.
VOLATILE = re.compile(
    r"^(timings?(_s)?|seconds|.*_seconds|cpu_s|.*_cpu_s|wall_s|elapsed.*|threads|"
    r"nlos_version|version|bvh_seconds|render_s|load_s|write_s|shadow_rays)$"
)


def scrub(v, work):
    """Drops volatile keys and replaces the work folder's path, recursively."""
    if isinstance(v, dict):
        return {k: scrub(x, work) for k, x in v.items() if not VOLATILE.match(k)}
    if isinstance(v, list):
        return [scrub(x, work) for x in v]
    if isinstance(v, str):
        return v.replace(str(work), "<W>")
    return v


def scrub_text(s, work):
    """A string that holds JSON is scrubbed as JSON; any other loses the work path."""
    try:
        return json.dumps(scrub(json.loads(s), work), sort_keys=True)
    except ValueError:
        return s.replace(str(work), "<W>")


def h5_digest(path, work, h):
    """Every dataset's bytes and every attribute of an HDF5 file, in name order, with
    JSON strings scrubbed (reconstruction files embed timings; dataset captures the
    scene's path). Layout and chunking are not hashed: the data are."""
    import h5py
    import numpy as np

    def feed(name, v):
        h.update(name.encode())
        if isinstance(v, bytes):
            v = v.decode("utf-8", "replace")
        if isinstance(v, str):
            h.update(scrub_text(v, work).encode())
            return
        a = np.asarray(v)
        if a.dtype.kind in "OSU":
            for x in a.ravel():
                feed("", x)
        else:
            h.update(a.dtype.str.encode() + str(a.shape).encode() + a.tobytes())

    with h5py.File(path, "r") as f:
        items = []
        f.visititems(lambda name, obj: items.append((name, obj)))
        for k in sorted(f.attrs):
            feed(f"/@{k}", f.attrs[k])
        for name, obj in sorted(items, key=lambda t: t[0]):
            for k in sorted(obj.attrs):
                feed(f"{name}@{k}", obj.attrs[k])
            if isinstance(obj, h5py.Dataset):
                feed(name, obj[()])


def file_hash(path, work):
    h = hashlib.sha256()
    data = path.read_bytes()
    if path.suffix == ".h5" and data[:8] == b"\x89HDF\r\n\x1a\n":
        h5_digest(path, work, h)
        return h.hexdigest()
    if path.suffix == ".json":
        try:
            obj = scrub(json.loads(data), work)
            data = json.dumps(obj, sort_keys=True).encode()
        except ValueError:
            pass
    elif path.suffix == ".csv":
        rows = list(csv.reader(io.StringIO(data.decode(errors="replace").replace(str(work), "<W>"))))
        keep = [i for i, c in enumerate(rows[0]) if not VOLATILE.match(c.strip())] if rows else []
        data = json.dumps([[r[i] for i in keep if i < len(r)] for r in rows]).encode()
    elif path.suffix in (".txt", ".md"):
        data = data.replace(str(work).encode(), b"<W>")
    h.update(data)
    return h.hexdigest()


def shrink_scan(scan):
    t = scan.get("type")
    if t == "grid":
        scan["n"] = [min(n, 8) for n in scan["n"]]
    elif t == "circles":
        scan["rings"] = min(scan.get("rings", 4), 3)
        scan["points_per_ring"] = min(scan.get("points_per_ring", 8), 12)
    elif t in ("random", "spiral"):
        scan["count"] = min(scan["count"], 40)


def small_scenes(work):
    """Copies scenes/ to WORK/scenes with every scan shrunk."""
    dst = work / "scenes"
    shutil.copytree(ROOT / "scenes", dst)
    for f in sorted(dst.glob("*.json")):
        s = json.loads(f.read_text())
        cap = s.get("capture", {})
        for key in ("scan", "lasers", "sensors"):
            if isinstance(cap.get(key), dict):
                shrink_scan(cap[key])
        f.write_text(json.dumps(s, indent=1))
    return dst


class Runner:
    def __init__(self, nlos, work, threads):
        self.nlos = nlos
        self.work = work
        self.threads = threads
        self.hashes = {}
        self.failures = []
        self.outputs = []

    def run(self, case, args, outputs=(), stdout=False, expect_ok=True):
        """Runs `nlos ARGS` (from WORK) and hashes the files and folders in `outputs`."""
        cmd = [str(self.nlos), "--quiet"] + [str(a) for a in args]
        for flag, val in zip(args, list(args[1:]) + [None]):
            if flag == "-o" and val is not None:
                # Some subcommands write into an existing folder only.
                (self.work / str(val)).parent.mkdir(parents=True, exist_ok=True)
        env = dict(os.environ, RAYON_NUM_THREADS=str(self.threads))
        t = time.time()
        p = subprocess.run(cmd, cwd=self.work, capture_output=True, env=env)
        ok = p.returncode == 0
        print(f"{'ok ' if ok == expect_ok else 'BAD'} {time.time() - t:6.1f} s {case}: "
              f"{' '.join(map(str, args))}", flush=True)
        if ok != expect_ok:
            self.failures.append(case)
            sys.stderr.write(p.stderr.decode(errors="replace"))
        self.hashes[f"{case}/exit"] = str(p.returncode)
        if stdout:
            text = p.stdout.replace(str(self.work).encode(), b"<W>")
            self.hashes[f"{case}/stdout"] = hashlib.sha256(text).hexdigest()
        for o in outputs:
            self.outputs.append((case, o))
            self.hash_output(case, o)

    def hash_output(self, case, o):
        if True:
            path = self.work / o
            files = sorted(x for x in path.rglob("*") if x.is_file()) if path.is_dir() else [path]
            if not files or not files[0].exists():
                self.hashes[f"{case}/{o}"] = "missing"
                return
            for f in files:
                rel = f.relative_to(self.work)
                self.hashes[f"{case}/{rel}"] = file_hash(f, self.work)


def cases(r, data):
    w = r.work
    sc = "scenes"
    # Every shipped scene, rendered at small size.
    for f in sorted((w / sc).glob("*.json")):
        name = f.stem
        r.run(f"render-{name}", ["render", f"{sc}/{f.name}", "-o", f"render/{name}/{name}.h5",
                                 "--threads", r.threads], [f"render/{name}"])
    # Shards and merge.
    for k in (1, 2):
        r.run(f"shard-{k}", ["render", f"{sc}/patch.json", "-o", "shards/p.h5", "--shard",
                             f"{k}/2"], [])
    r.run("merge", ["merge", "shards/p.shard-1-of-2.rows", "shards/p.shard-2-of-2.rows", "-o",
                    "shards/merged/p.h5"], ["shards/merged"])
    patch = "render/patch/patch.h5"
    counts = "render/bunny/bunny.counts.h5"
    r.run("info-patch", ["info", patch], stdout=True)
    r.run("convert-patch", ["convert", patch, "-o", "convert/patch_ytal.h5"], ["convert"])
    r.run("compare", ["compare", counts, "render/bunny/bunny.h5", "-o", "cmp"], ["cmp"])
    for m in ("bp", "fbp", "lct", "fk"):
        r.run(f"reconstruct-{m}", ["reconstruct", patch, "--method", m, "-o", f"rec/{m}/{m}.h5"],
              [f"rec/{m}"])
    r.run("reconstruct-ptv", ["reconstruct", counts, "--method", "poisson-tv",
                              "--iterations", "20", "--resolution", "8,8,16", "-o",
                              "rec_ptv/ptv.h5"], ["rec_ptv"])
    r.run("reconstruct-circles-bp", ["reconstruct", "render/circles/circles.h5", "--method",
                                     "fbp", "--resolution", "8,8,16", "-o", "rec_c/c.h5"],
          ["rec_c"])
    r.run("calibrate", ["calibrate", "render/calib_tilted/calib_tilted.direct_counts.h5", "-o",
                        "calib/calibration.json"], ["calib"])
    tilted = json.loads((w / sc / "calib_tilted.json").read_text())
    tilted["render"]["direct"] = False  # a calibrated Γ map cannot make direct returns
    (w / sc / "calib_tilted_nodirect.json").write_text(json.dumps(tilted))
    r.run("render-calibrated", ["render", f"{sc}/calib_tilted_nodirect.json", "--calibration",
                                "calib/calibration.json", "-o", "rcal/t.h5"], ["rcal"])
    r.run("reconstruct-calibrated", ["reconstruct", "render/calib_tilted/calib_tilted.h5",
                                     "--method", "fbp", "--calibration",
                                     "calib/calibration.json", "-o", "rec_cal/t.h5"],
          ["rec_cal"])
    r.run("validate", ["validate", f"{sc}/occluder.json", "--grid", "4", "-o", "val"], ["val"])
    r.run("diagnose", ["diagnose", "--scene", f"{sc}/diagnose_demo.json", "--measured",
                       "render/diagnose_demo_measured/diagnose_demo_measured.counts.h5",
                       "-o", "diag"], ["diag"])
    r.run("diagnose-geometry", ["diagnose", "--scene", f"{sc}/diagnose_demo.json",
                                "--measured",
                                "render/diagnose_demo_phong/diagnose_demo_phong.counts.h5",
                                "--geometry", "--max-effects", "2", "-o", "diag_g"], ["diag_g"])
    (w / "sweep.json").write_text(json.dumps({
        "scene": f"{sc}/patch.json", "angles_deg": [0, 5], "noise": [False, True],
        "noise_seed": 3, "method": "fbp", "reconstruction": {"resolution": [8, 8, 16]}}))
    r.run("sweep", ["sweep", "sweep.json", "-o", "sweep"], ["sweep"])
    (w / "ds/meshes").mkdir(parents=True, exist_ok=True)
    shutil.copy(w / sc / "meshes/spot.obj", w / "ds/meshes")
    shutil.copy(w / sc / "meshes/quad.gltf", w / "ds/meshes")
    base = json.loads((w / sc / "patch.json").read_text())
    base["render"] = {"method": {"type": "hierarchical"}}
    base["time"]["bins"] = 1024
    (w / "ds/base.json").write_text(json.dumps(base))
    (w / "ds/spec.json").write_text(json.dumps({
        "base": "base.json", "count": 3, "seed": 3, "meshes": "meshes",
        "size_m": [0.2, 0.3], "center_x": [-0.1, 0.1], "center_y": [-0.1, 0.1],
        "center_z": [0.5, 0.6], "albedo": [0.5, 0.9],
        "materials": ["lambertian", "phong", "retroreflective"], "objects": [1, 2]}))
    r.run("dataset", ["dataset", "ds/spec.json", "-o", "ds/out"], ["ds/out"])
    su = data / "lct" / "data_s_u.mat" if data else None
    if su and su.exists():
        r.run("info-su", ["info", su], stdout=True)
        for m in ("lct", "fk", "fbp"):
            r.run(f"su-{m}", ["reconstruct", su, "--method", m, "--bins", "600,2048", "-o",
                              f"su/{m}/{m}.h5"], [f"su/{m}"])
    else:
        print("SKIPPED: the S-U cases ($NLOS_DATA/lct/data_s_u.mat not found)")


def main():
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    a = sub.add_parser("run")
    a.add_argument("--nlos", default=str(ROOT / "target/release/nlos"))
    a.add_argument("--out", default=str(ROOT / "out/bitident"))
    a.add_argument("--manifest", required=True)
    a.add_argument("--threads", default="2")
    rh = sub.add_parser("rehash", help="hash the outputs of an earlier run again (after a "
                        "change of the scrub rules)")
    rh.add_argument("manifest")
    c = sub.add_parser("compare")
    c.add_argument("before")
    c.add_argument("after")
    args = ap.parse_args()
    if args.cmd == "compare":
        before = json.loads(Path(args.before).read_text())["hashes"]
        after = json.loads(Path(args.after).read_text())["hashes"]
        bad = 0
        for k in sorted(set(before) | set(after)):
            b, x = before.get(k), after.get(k)
            if b != x:
                bad += 1
                print(f"DIFFERS {k}: {b} -> {x}")
        print(f"{len(before)} before, {len(after)} after, {bad} differ")
        sys.exit(1 if bad else 0)
    if args.cmd == "rehash":
        m = json.loads(Path(args.manifest).read_text())
        r = Runner(Path(m["nlos"]), Path(m["work"]), "1")
        old = m["hashes"]
        r.hashes = {k: v for k, v in old.items() if k.endswith("/exit") or k.endswith("/stdout")}
        for case, o in m["outputs"]:
            r.hash_output(case, o)
        m["hashes"] = r.hashes
        Path(args.manifest).write_text(json.dumps(m, indent=1, sort_keys=True))
        print(f"{len(r.hashes)} hashes -> {args.manifest}")
        return
    work = Path(args.out).resolve()
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    small_scenes(work)
    data = Path(os.environ.get("NLOS_DATA", ROOT.parent / "shared" / "data"))
    r = Runner(Path(args.nlos).resolve(), work, args.threads)
    cases(r, data if data.exists() else None)
    manifest = {"nlos": str(args.nlos), "work": str(work), "hashes": r.hashes,
                "failures": r.failures, "outputs": r.outputs}
    Path(args.manifest).write_text(json.dumps(manifest, indent=1, sort_keys=True))
    print(f"{len(r.hashes)} hashes -> {args.manifest}; {len(r.failures)} unexpected exits")
    sys.exit(1 if r.failures else 0)


if __name__ == "__main__":
    main()
