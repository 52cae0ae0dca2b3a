#!/usr/bin/env python3
"""Time at equal error: nlos against mitransient on the bunny (issue 2's speed goal).

Both renderers are run as whole processes on the same cores, one after the other and
alternating, their CPU time (user + sys, from the kernel's rusage of the child) and wall
time recorded, and every capture is scored by the same code against one converged
reference: the nlos deterministic render of tools/scenes/bunny_mt.json (1e-3 sr, 8 bins;
its own error against exact shadow rays is 0.27 % worst per point, BENCHMARKS.md).

Metrics (after summing `--rebin` bins, default 8 = 32 ps, as BENCHMARKS.md and
docs/mitransient.md use them):
  per-point RMS   RMS over scan points of (E_c / E_ref - 1), E = a point's total
                  (points with E_ref above 1e-3 of the largest); includes any bias
  worst           the largest |E_c / E_ref - 1|
  total           sum E_c / sum E_ref - 1
  rel. L2         ||H_c - H_ref|| / ||H_ref|| over the whole (rebinned) capture
mitransient's captures are put in our units with the analytic per-point factor of
docs/mitransient.md (Gamma(s) of Eq. S14 over mitransient's laser factor), never fitted.

  python3 tools/equal_error.py run --nlos target/release/nlos --ref ref.h5 --out DIR \\
      --nlos-settings 3e-2:256,2e-2:128 --mt-seeds 1,2,4 --repeat 2
  python3 tools/equal_error.py score REF CAND [CAND ...]

`run` renders the reference first if REF does not exist (≈ 260 CPU-s), then, per repeat,
each mitransient render (16384 spp x K seeds, BSDF sampling = unbiased; K seeds average K
independent renders, which is 16384·K spp without the memory of one pass) and each nlos
setting (method `hierarchical`, cluster solid angle : footprint bins, and for what is not
clustered max solid angle : max footprint bins, default 1e-3 : 8). It writes
DIR/equal_error.json and DIR/equal_error.md (the table, and mitransient's CPU time at
each nlos render's error, from fits err^2 = a + b / spp and cpu = c0 + c1 spp over its
own renders).
"""
import argparse
import json
import math
import os
import subprocess
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import mitransient_compare as mtc  # noqa: E402

BASE_SCENE = os.path.join(HERE, "scenes", "bunny_mt.json")


def is_mitransient(c):
    info = c["info"] if isinstance(c["info"], dict) else {}
    return str(info.get("generator", "")).startswith("tools/mitransient_compare.py")


def to_ref_frame(ref, cand):
    """Candidate H on the reference's grid order and in its units."""
    if cand["H"].shape != ref["H"].shape:
        raise SystemExit(f"{cand['path']}: H {cand['H'].shape} differs from the reference's {ref['H'].shape}")
    # delta_t is stored as float32 by one writer and float64 by the other
    if abs(cand["delta_t"] - ref["delta_t"]) > 1e-6 * ref["delta_t"] \
            or abs(cand["t_start"] - ref["t_start"]) > 1e-6 * ref["delta_t"] \
            or cand["legs"] != ref["legs"]:
        raise SystemExit(f"{cand['path']}: time axis differs from the reference's")
    T, X, Y = ref["H"].shape
    # candidate point perm[k] is reference point k
    perm, err = mtc.match_grids(cand, ref)
    if perm is None:
        raise SystemExit(f"{cand['path']}: scan grid does not match the reference (max {err:.3g} m)")
    H = cand["H"].reshape(T, -1)[:, perm].reshape(T, X, Y)
    if is_mitransient(cand):
        G, gdesc = mtc.ours_gamma(ref)
        if G is None:
            raise SystemExit(f"{ref['path']}: no Gamma in scene_info; cannot put mitransient in our units")
        c2 = dict(cand)
        for k in ("sensor_grid_xyz", "laser_grid_xyz"):
            c2[k] = cand[k].reshape(-1, 3)[perm].reshape(X, Y, 3)
        F, _ = mtc.mt_factor(c2)
        H = H * (G / F)[None]
        return H, "mitransient (analytic scale)"
    return H, "nlos"


def score(ref, cand, rebin=8, floor=1e-3):
    H, kind = to_ref_frame(ref, cand)
    R = ref["H"]
    T = (R.shape[0] // rebin) * rebin
    Rb = R[:T].reshape(-1, rebin, *R.shape[1:]).sum(1)
    Hb = H[:T].reshape(-1, rebin, *R.shape[1:]).sum(1)
    Er, Ec = Rb.sum(0), Hb.sum(0)
    mask = Er > floor * Er.max()
    d = Ec[mask] / Er[mask] - 1.0
    return {
        "file": cand["path"], "kind": kind, "points": int(mask.sum()),
        "per_point_rms": float(np.sqrt((d ** 2).mean())), "per_point_std": float(d.std()),
        "worst": float(np.abs(d).max()), "total": float(Ec.sum() / Er.sum() - 1.0),
        "rel_l2": float(np.linalg.norm(Hb - Rb) / np.linalg.norm(Rb)), "rebin": rebin,
    }


def timed(cmd, log):
    """Runs cmd; returns (wall s, user s, sys s, peak RSS MB or None) of the child.

    CPU times come from the child's rusage. Its ru_maxrss is not used: it counts the
    forked copy of this (large) Python process before the exec. The peak RSS is GNU
    time's %M of the exec'd program when /usr/bin/time exists."""
    gnu_time = "/usr/bin/time"
    rss_file = log + ".rss"
    wrap = [gnu_time, "-o", rss_file, "-f", "%M"] if os.access(gnu_time, os.X_OK) else []
    t0 = time.time()
    with open(log, "w") as f:
        p = subprocess.Popen(wrap + cmd, stdout=f, stderr=subprocess.STDOUT)
        _, status, ru = os.wait4(p.pid, 0)
    wall = time.time() - t0
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"failed ({status}): {' '.join(cmd)}; see {log}")
    rss = None
    if wrap:
        with open(rss_file) as f:
            rss = float(f.read().split()[-1]) / 1024.0
        os.remove(rss_file)
    return wall, ru.ru_utime, ru.ru_stime, rss


def nlos_scene(out, method):
    with open(BASE_SCENE) as f:
        sc = json.load(f)
    sc["hidden"][0]["mesh"] = os.path.normpath(os.path.join(os.path.dirname(BASE_SCENE), sc["hidden"][0]["mesh"]))
    sc["render"]["method"] = method
    name = method["type"] + "_" + "_".join(f"{v:g}" for k, v in method.items() if k != "type")
    path = os.path.join(out, f"bunny_mt_{name}.json")
    with open(path, "w") as f:
        json.dump(sc, f, indent=1)
    return path, name


def fit_mt(rows):
    """err^2 = a + b/spp per metric and cpu = c0 + c1 spp, over mitransient's renders."""
    spp = np.array([r["spp"] for r in rows], float)
    cpu = np.array([r["cpu"] for r in rows], float)
    A = np.stack([np.ones_like(spp), spp], 1)
    c0, c1 = np.linalg.lstsq(A, cpu, rcond=None)[0]
    fits = {"cpu_c0": float(c0), "cpu_c1_per_spp": float(c1)}
    B = np.stack([np.ones_like(spp), 1.0 / spp], 1)
    for m in ("per_point_rms", "rel_l2"):
        e2 = np.array([r[m] ** 2 for r in rows])
        a, b = np.linalg.lstsq(B, e2, rcond=None)[0]
        fits[m] = {"a": float(a), "b": float(b)}
    return fits


def mt_cpu_at(fits, metric, target):
    a, b = fits[metric]["a"], fits[metric]["b"]
    if target ** 2 <= a:
        return float("inf"), float("inf")
    spp = b / (target ** 2 - a)
    return spp, fits["cpu_c0"] + fits["cpu_c1_per_spp"] * spp


def cmd_score(a):
    ref = mtc.load_capture(a.ref)
    for c in a.cand:
        print(json.dumps(score(ref, mtc.load_capture(c), a.rebin)))


def cmd_run(a):
    os.makedirs(a.out, exist_ok=True)
    if not os.path.exists(a.ref):
        path, _ = nlos_scene(a.out, {"type": "deterministic", "max_solid_angle_sr": 1e-3, "max_footprint_bins": 8})
        w, u, s, _ = timed([a.nlos, "render", path, "-o", a.ref, "--quiet"], os.path.join(a.out, "ref.log"))
        print(f"reference {a.ref}: {w:.1f} s wall, {u + s:.1f} CPU-s", flush=True)
    ref = mtc.load_capture(a.ref)
    jobs = []
    for k in [int(x) for x in a.mt_seeds.split(",") if x]:
        jobs.append(("mitransient", k))
    for st in [x for x in a.nlos_settings.split(",") if x]:
        v = [float(x) for x in st.split(":")]
        if len(v) not in (2, 4):
            raise SystemExit(f"--nlos-settings {st}: expected SOLID_ANGLE:FOOTPRINT_BINS[:MAX_SOLID_ANGLE:MAX_FOOTPRINT_BINS]")
        jobs.append(("nlos", tuple(v) if len(v) == 4 else (v[0], v[1], 1e-3, 8.0)))
    rows = []
    for rep in range(a.repeat):
        for kind, p in jobs:
            if kind == "mitransient":
                label = f"mitransient {a.spp} spp x {p} seeds"
                f = os.path.join(a.out, f"mt_{a.spp}x{p}_r{rep}.h5")
                cmd = [sys.executable, os.path.join(HERE, "mitransient_compare.py"), "render", "--scene", "bunny",
                       "--spp", str(a.spp), "--seeds", str(p), "--seed", str(1000 * rep), "--sampling", "bsdf",
                       "--out", f]
                spp = a.spp * p
            else:
                path, name = nlos_scene(a.out, {"type": "hierarchical", "cluster_solid_angle_sr": p[0],
                                                "cluster_footprint_bins": p[1], "max_solid_angle_sr": p[2],
                                                "max_footprint_bins": p[3]})
                label = f"nlos hierarchical {p[0]:g} sr : {p[1]:g} bins ({p[2]:g} : {p[3]:g})"
                f = os.path.join(a.out, f"nlos_{name}_r{rep}.h5")
                cmd = [a.nlos, "render", path, "-o", f, "--quiet"]
                spp = None
            load = os.getloadavg()[0]
            w, u, s, rss = timed(cmd, f + ".log")
            r = score(ref, mtc.load_capture(f), a.rebin)
            r.update({"label": label, "renderer": kind, "spp": spp, "repeat": rep, "wall": w, "cpu": u + s, "peak_rss_mb": rss,
                      "load_before": load, "command": " ".join(cmd)})
            rows.append(r)
            print(f"{label:42s} r{rep}: wall {w:6.1f} s, CPU {u + s:6.1f} s | per-point {100 * r['per_point_rms']:.2f} % "
                  f"(worst {100 * r['worst']:.1f} %, total {100 * r['total']:+.2f} %), rel. L2 {r['rel_l2']:.4f} "
                  f"| peak RSS {rss if rss is None else round(rss)} MB | load {load:.1f}", flush=True)
    mt = [r for r in rows if r["renderer"] == "mitransient"]
    fits = fit_mt(mt) if len({r["spp"] for r in mt}) >= 2 else None
    lines = ["| renderer | repeat | per-point RMS (worst, total) | rel. L2 | wall s | CPU s | peak RSS MB | load |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['label']} | {r['repeat']} | {100 * r['per_point_rms']:.2f} % ({100 * r['worst']:.1f} %, "
                     f"{100 * r['total']:+.2f} %) | {r['rel_l2']:.4f} | {r['wall']:.1f} | {r['cpu']:.1f} | "
                     f"{'—' if r['peak_rss_mb'] is None else round(r['peak_rss_mb'])} | {r['load_before']:.1f} |")
    if fits:
        lines += ["", f"mitransient fits: CPU = {fits['cpu_c0']:.2f} s + {1e3 * fits['cpu_c1_per_spp']:.3f} ms/spp; "
                  f"per-point RMS^2 = {fits['per_point_rms']['a']:.3g} + {fits['per_point_rms']['b']:.3g}/spp; "
                  f"rel. L2^2 = {fits['rel_l2']['a']:.3g} + {fits['rel_l2']['b']:.3g}/spp", "",
                  "| nlos setting | CPU s (mean) | mitransient spp / CPU s at its per-point RMS | at its rel. L2 | at both | ratio at both |",
                  "|---|---|---|---|---|---|"]
        for st in sorted({r["label"] for r in rows if r["renderer"] == "nlos"}):
            rs = [r for r in rows if r["label"] == st]
            cpu = float(np.mean([r["cpu"] for r in rs]))
            e1 = float(np.mean([r["per_point_rms"] for r in rs]))
            e2 = float(np.mean([r["rel_l2"] for r in rs]))
            s1, c1 = mt_cpu_at(fits, "per_point_rms", e1)
            s2, c2 = mt_cpu_at(fits, "rel_l2", e2)
            cb = max(c1, c2)
            lines.append(f"| {st} | {cpu:.2f} | {s1:.0f} / {c1:.1f} | {s2:.0f} / {c2:.1f} | {cb:.1f} | {cb / cpu:.1f}× |")
    with open(os.path.join(a.out, "equal_error.json"), "w") as f:
        json.dump({"rows": rows, "mitransient_fits": fits, "reference": a.ref, "rebin": a.rebin,
                   "versions": mtc._versions(), "nproc": os.cpu_count()}, f, indent=1)
    with open(os.path.join(a.out, "equal_error.md"), "w") as f:
        f.write("\n".join(lines) + "\n")
    print("\n".join(lines))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("score", help="score captures against a reference")
    s.add_argument("ref")
    s.add_argument("cand", nargs="+")
    s.add_argument("--rebin", type=int, default=8)
    s.set_defaults(f=cmd_score)
    r = sub.add_parser("run", help="render and time both renderers, score them")
    r.add_argument("--nlos", required=True, help="the nlos binary (cargo build --release -p nlos-cli)")
    r.add_argument("--ref", required=True, help="reference capture (rendered if missing)")
    r.add_argument("--out", required=True)
    r.add_argument("--nlos-settings", default="3e-2:256",
                   help="hierarchical SOLID_ANGLE:FOOTPRINT_BINS[:MAX_SOLID_ANGLE:MAX_FOOTPRINT_BINS] (the last two, "
                        "for what is not clustered, default 1e-3:8 as the nlos-render equal-error examples), comma-separated")
    r.add_argument("--mt-seeds", default="1,2,4", help="mitransient renders averaged per run, comma-separated")
    r.add_argument("--spp", type=int, default=16384, help="mitransient spp per render")
    r.add_argument("--repeat", type=int, default=1)
    r.add_argument("--rebin", type=int, default=8)
    r.set_defaults(f=cmd_run)
    a = p.parse_args(argv)
    a.f(a)


if __name__ == "__main__":
    main()
