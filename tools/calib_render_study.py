#!/usr/bin/env python3
"""Wall-pose accuracy of `nlos calibrate` on direct returns rendered by `nlos render`.

For each wall tilt (about the vertical axis) and photon level, renders the direct returns
of an 8 x 8 confocal scan (64 points) with a 70 ps jitter with an exponential tail
(Eq. S19-S21), background and Poisson noise, calibrates, and reports the normal-angle and
offset errors over several seeds. Usage:

    cargo build --release -p nlos-cli
    python3 tools/calib_render_study.py [--nlos target/release/nlos] [--seeds 4]
"""
import argparse, json, math, os, subprocess, sys, tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)


def scene(tilt_deg, photons, seed, offset_m):
    t = math.radians(tilt_deg)
    n = [math.sin(t), 0.0, math.cos(t)]
    u = [math.cos(t), 0.0, -math.sin(t)]
    # A 1e4-photon direct return needs about 5e8 photons per pulse here (Eq. S1-S2, S8-S10).
    return {
        "description": f"calibration study: tilt {tilt_deg} deg, ~{photons} direct photons per point",
        "wall": {"center": [0, 0, offset_m], "normal": n, "u_axis": u, "size_m": [2, 2], "albedo": 0.8},
        "capture": {"mode": "confocal", "laser_origin": [1.2, 0.1, 1.0], "sensor_origin": [1.2, 0.1, 1.0],
                    "scan": {"type": "grid", "n": [8, 8], "size_m": [0.8, 0.8]}},
        "time": {"bins": 256, "bin_width": {"ps": 4}},
        "gamma": {"photons_per_pulse": 5e8 * photons / 1e4, "pulses": 1,
                  "detector_area_m2": 5e-4, "spot_area_m2": 1e-5},
        "hidden": [{"name": "patch", "shape": {"type": "rectangle", "size_m": [0.1, 0.1]},
                    "translation": [0, 0, offset_m + 0.5]}],
        "sensor": {"jitter": {"sigma_ps": 70, "mu_ps": 420, "kappa0_ps": 140, "kappa1": 0.05, "gamma": 0.5},
                   "bias": 0.02, "poisson": True, "seed": seed},
        "render": {"direct": True},
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--nlos", default=os.path.join(ROOT, "target/release/nlos"))
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--tilts", default="0,2.5,5,10")
    ap.add_argument("--photons", default="100,1000,10000")
    a = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for photons in [int(p) for p in a.photons.split(",")]:
            ang, off = [], []
            for tilt in [float(t) for t in a.tilts.split(",")]:
                for seed in range(a.seeds):
                    offset_m = 0.01 * seed
                    sc = os.path.join(tmp, "s.json")
                    json.dump(scene(tilt, photons, seed, offset_m), open(sc, "w"))
                    cap = os.path.join(tmp, "c.h5")
                    subprocess.run([a.nlos, "--quiet", "render", sc, "-o", cap], check=True)
                    cal = os.path.join(tmp, "cal.json")
                    subprocess.run([a.nlos, "--quiet", "calibrate", os.path.join(tmp, "c.direct_counts.h5"),
                                    "-o", cal], check=True)
                    c = json.load(open(cal))
                    nn = c["wall"]["normal"]
                    t = math.radians(tilt)
                    truth = [math.sin(t), 0.0, math.cos(t)]
                    cosang = abs(sum(x * y for x, y in zip(nn, truth)))
                    ang.append(math.degrees(math.acos(min(1.0, cosang))))
                    # Plane n.x + w = 0 through (0, 0, offset): w = -n_z * offset.
                    w_true = -truth[2] * offset_m
                    off.append(abs(c["wall"]["offset"] - w_true))
            rms = lambda v: math.sqrt(sum(x * x for x in v) / len(v))
            rows.append((photons, rms(ang), max(ang), rms(off) * 1e3, max(off) * 1e3, len(ang)))
    print("| direct photons / point | RMS normal error (deg) | max (deg) | RMS offset error (mm) | max (mm) | runs |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r[0]} | {r[1]:.4f} | {r[2]:.4f} | {r[3]:.3f} | {r[4]:.3f} | {r[5]} |")


if __name__ == "__main__":
    sys.exit(main())
