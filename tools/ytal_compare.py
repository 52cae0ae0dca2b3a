#!/usr/bin/env python3
"""Side-by-side reconstructions: nlos against y-tal 0.20 on the same capture and cores.

For every method both tools have (bp, fbp, fk, pf), this script

  1. runs `nlos reconstruct` on the capture into a voxel grid (default 64^3, the box nlos
     chooses: the scanned area and the depths the time window sees); for pf, with the
     virtual wavelength 4 x the scan pitch and 4 cycles on both sides (`--wavelength`,
     `--cycles`), through `nlos reconstruct --method pf` when the binary has it, else the
     nlos-fit example `pf` (`cargo build --release -p nlos-fit --example pf`, `--nlos-pf`),
  2. runs y-tal's reconstruction on the same capture (converted to y-tal HDF5 by
     `nlos convert`) and, for bp/fbp/pf, on the same voxel centres (y-tal's f-k returns
     its native (t, x, y) cube, which is max-pooled onto our depth voxels),
  3. runs each tool in its own child process and reads the child's CPU time (user+sys),
     wall time and peak resident memory (ru_maxrss) from the kernel,
  4. reports the normalised correlation (NCC) of the two volumes and the speed ratios
     (pf: of the intensities |.|^2, nlos' output, with y-tal's complex result squared; the
     amplitudes' NCC is reported too).

    python3 tools/ytal_compare.py CAPTURE [--nlos target/release/nlos] [--bins 600,2048]
        [--methods bp,fbp,fk,pf] [--resolution 64] [--slabs 8]
        [--wavelength M] [--cycles 4] [--nlos-pf target/release/examples/pf] --out DIR

CAPTURE is anything nlos reads (LCT .mat, Onsite .mat, y-tal HDF5). Results go to
DIR/results.json and DIR/results.md (a table for BENCHMARKS.md). Bins outside --bins are
zeroed for y-tal exactly as nlos ignores them (the LCT captures' first 600 bins hold the
direct return).
"""
import argparse
import json
import os
import resource
import subprocess
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))


def child_usage(cmd, env=None):
    """Runs cmd to completion; returns (wall s, CPU s, peak RSS MB) of that child alone."""
    # RUSAGE_CHILDREN's maxrss is the max over all waited-for children, so each run goes
    # through a wrapper process of its own that reports its single child's usage.
    t0 = time.perf_counter()
    wrapper = [sys.executable, os.path.abspath(__file__), "_measure", "--"] + cmd
    out = subprocess.run(wrapper, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if out.returncode != 0:
        sys.stderr.write(out.stdout + out.stderr)
        raise SystemExit(f"failed: {' '.join(cmd)}")
    stats = json.loads(out.stdout.strip().splitlines()[-1])
    return wall, stats["cpu_s"], stats["maxrss_mb"]


def measure(cmd):
    """`_measure -- CMD...`: runs CMD, prints its CPU seconds and peak RSS as JSON."""
    p = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    if p.returncode != 0:
        sys.stderr.write(p.stderr)
        sys.exit(p.returncode)
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    print(json.dumps({"cpu_s": ru.ru_utime + ru.ru_stime, "maxrss_mb": ru.ru_maxrss / 1024.0}))


def wall_frame(sensor_xyz, normals):
    """nlos-fit's WallFrame (crates/nlos-fit/src/frame.rs): origin at the sensor
    centroid, n the mean normal, u world X projected on the wall and snapped to the grid's
    first index direction, v = n x u."""
    pts = sensor_xyz.reshape(-1, 3)
    origin = pts.mean(axis=0)
    n = normals.reshape(-1, 3).sum(axis=0)
    n /= np.linalg.norm(n)
    u = np.array([1.0, 0.0, 0.0]) - n * n[0]
    if np.linalg.norm(u) < 0.3:
        u = np.array([0.0, 1.0, 0.0]) - n * n[1]
    u /= np.linalg.norm(u)
    if sensor_xyz.ndim == 3:
        best = 0.0
        for d in (sensor_xyz[1, 0] - sensor_xyz[0, 0], sensor_xyz[0, 1] - sensor_xyz[0, 0]):
            d = d - n * d.dot(n)
            if np.linalg.norm(d) < 1e-12:
                continue
            d = d / np.linalg.norm(d)
            c = d.dot(u)
            if abs(c) > best:
                best, unew = abs(c), d * np.sign(c)
        u = unew
    v = np.cross(n, u)
    return origin, u, v, n


def read_volume(path):
    import h5py

    with h5py.File(path, "r") as f:
        return (np.asarray(f["volume"], dtype=np.float64), np.asarray(f["bbox_min"]),
                np.asarray(f["bbox_max"]))


def voxel_centres_world(dims, bmin, bmax, frame):
    origin, u, v, n = frame
    axes = [bmin[a] + (np.arange(dims[a]) + 0.5) * (bmax[a] - bmin[a]) / dims[a] for a in range(3)]
    x, y, z = np.meshgrid(*axes, indexing="ij")
    return (origin + x[..., None] * u + y[..., None] * v + z[..., None] * n), axes


def grid_pitch(sensor_grid_xyz):
    """The scan pitch of a y-tal sensor grid (first axis step)."""
    return float(np.linalg.norm(sensor_grid_xyz[1, 0] - sensor_grid_xyz[0, 0]))


def ytal_run(method, capture, ref_volume, out_npy, bins, slabs, wl_pf, cycles):
    """`_ytal METHOD CAPTURE REF OUT ...`: y-tal's reconstruction on REF's voxels, saved to
    OUT (pf: the complex field)."""
    import tal

    data = tal.io.read_capture(capture)
    lo, hi = bins
    data.H[:lo] = 0
    data.H[hi:] = 0
    ref, bmin, bmax = read_volume(ref_volume)
    frame = wall_frame(np.asarray(data.sensor_grid_xyz), np.asarray(data.sensor_grid_normals))
    xyz, axes = voxel_centres_world(ref.shape, bmin, bmax, frame)
    wl = 4.0 * grid_pitch(data.sensor_grid_xyz)
    if method == "fk":
        t_vol = tal.reconstruct.fk.solve(data)  # (M, Sx, Sy), depth = t·Δt/2
        m = t_vol.shape[0]
        depth = (np.arange(m) + 0.5) * data.delta_t / 2.0
        out = np.zeros(ref.shape)
        zedges = np.linspace(bmin[2], bmax[2], ref.shape[2] + 1)
        cube = np.moveaxis(t_vol, 0, -1)  # (Sx, Sy, M)
        for iz in range(ref.shape[2]):
            sel = (depth >= zedges[iz]) & (depth < zedges[iz + 1])
            if sel.any():
                out[..., iz] = cube[..., sel].max(axis=-1)[: ref.shape[0], : ref.shape[1]]
    else:
        out = np.zeros(ref.shape, dtype=complex if method == "pf" else float)
        nz = ref.shape[2]
        step = max(1, int(np.ceil(nz / slabs)))
        for z0 in range(0, nz, step):
            vol = xyz[:, :, z0:z0 + step]
            if method == "bp":
                r = tal.reconstruct.bp.solve(
                    data, volume_xyz=vol, volume_format=tal.enums.VolumeFormat.X_Y_Z_3,
                    camera_system=tal.enums.CameraSystem.DIRECT_LIGHT, progress=False)
            elif method == "fbp":
                r = tal.reconstruct.fbp.solve(
                    data, wl_mean=wl, wl_sigma=wl / np.sqrt(2), volume_xyz=vol,
                    volume_format=tal.enums.VolumeFormat.X_Y_Z_3,
                    camera_system=tal.enums.CameraSystem.DIRECT_LIGHT, progress=False)
            elif method == "pf":
                r = tal.reconstruct.pf.solve(
                    data, c_wavelength=wl_pf, wave_cycles=cycles,
                    camera_system=tal.enums.CameraSystem.DIRECT_LIGHT, volume=vol)
            else:
                raise SystemExit(f"unknown method {method}")
            r = np.asarray(r).reshape(vol.shape[:3])
            out[:, :, z0:z0 + step] = r if method == "pf" else np.abs(r)
    np.save(out_npy, out)


def ncc(a, b):
    a = a.ravel() - a.mean()
    b = b.ravel() - b.mean()
    return float(a.dot(b) / np.sqrt(a.dot(a) * b.dot(b)))


def cli_has_pf(nlos):
    """Whether `nlos reconstruct` takes `--method pf --wavelength --cycles`."""
    p = subprocess.run([nlos, "reconstruct", "--help"], capture_output=True, text=True)
    return "pf" in p.stdout and "--wavelength" in p.stdout and "--cycles" in p.stdout


def pf_command(a, vol_path, res, wl, cycles):
    """Our pf on the capture: the CLI when it has pf, else the nlos-fit example."""
    flags = ["--resolution", res, "--wavelength", repr(wl), "--cycles", repr(cycles)]
    if a.bins is not None:
        flags += ["--bins", a.bins]
    if cli_has_pf(a.nlos):
        return [a.nlos, "-q", "reconstruct", a.capture, "--method", "pf", "-o", vol_path] + flags
    if not os.path.exists(a.nlos_pf):
        raise SystemExit(f"{a.nlos} has no `reconstruct --method pf` and {a.nlos_pf} does not "
                         "exist: cargo build --release -p nlos-fit --example pf")
    return [a.nlos_pf, a.capture, vol_path] + flags


OURS = {"bp": "bp", "fbp": "fbp", "fk": "fk", "pf": "pf"}


def main():
    if len(sys.argv) > 1 and sys.argv[1] == "_measure":
        return measure(sys.argv[3:])
    if len(sys.argv) > 1 and sys.argv[1] == "_ytal":
        m, cap, ref, out, lo, hi, slabs, wl, cycles = sys.argv[2:11]
        return ytal_run(m, cap, ref, out, (int(lo), int(hi)), int(slabs), float(wl),
                        float(cycles))
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("capture")
    ap.add_argument("--nlos", default=os.path.join(HERE, "..", "target", "release", "nlos"))
    ap.add_argument("--methods", default="bp,fbp,fk,pf")
    ap.add_argument("--bins", default=None, help="FIRST,LAST bins used (default: all)")
    ap.add_argument("--resolution", type=int, default=64)
    ap.add_argument("--slabs", type=int, default=8,
                    help="depth slabs for y-tal bp/fbp/pf (memory: one slab at a time)")
    ap.add_argument("--wavelength", type=float, default=None,
                    help="pf virtual wavelength, metres (default 4 x the scan pitch)")
    ap.add_argument("--cycles", type=float, default=4.0, help="pf cycles (default 4)")
    ap.add_argument("--nlos-pf", default=os.path.join(HERE, "..", "target", "release",
                                                      "examples", "pf"),
                    help="our pf when the nlos binary has no `reconstruct --method pf`")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    os.makedirs(a.out, exist_ok=True)
    ytal_cap = os.path.join(a.out, "capture_ytal.h5")
    subprocess.run([a.nlos, "-q", "convert", a.capture, "-o", ytal_cap], check=True)
    import h5py

    with h5py.File(ytal_cap, "r") as f:
        nbins = f["H"].shape[0]
        wl = a.wavelength or 4.0 * grid_pitch(np.asarray(f["sensor_grid_xyz"]))
    lo, hi = (0, nbins) if a.bins is None else map(int, a.bins.split(","))
    res = ",".join([str(a.resolution)] * 3)
    rows = []
    for method in a.methods.split(","):
        ours = OURS[method]
        vol_path = os.path.join(a.out, f"nlos_{ours}.h5")
        if method == "pf":
            cmd = pf_command(a, vol_path, res, wl, a.cycles)
        else:
            cmd = [a.nlos, "-q", "reconstruct", a.capture, "--method", ours, "--resolution",
                   res, "-o", vol_path]
            if a.bins is not None:
                cmd += ["--bins", a.bins]
        w_o, c_o, m_o = child_usage(cmd)
        ynpy = os.path.join(a.out, f"ytal_{method}.npy")
        w_y, c_y, m_y = child_usage([sys.executable, os.path.abspath(__file__), "_ytal", method,
                                     ytal_cap, vol_path, ynpy, str(lo), str(hi), str(a.slabs),
                                     repr(wl), repr(a.cycles)])
        v_o, _, _ = read_volume(vol_path)
        v_y = np.load(ynpy)
        extra = {}
        if method == "pf":
            # Ours is the intensity |sum|^2; y-tal returns the complex field.
            extra = {"wavelength_m": wl, "cycles": a.cycles,
                     "ncc_amplitude": ncc(np.sqrt(np.maximum(v_o, 0.0)), np.abs(v_y))}
            v_y = np.abs(v_y) ** 2
        row = {"ytal": method, "nlos": ours, "ncc": ncc(v_o, v_y), **extra,
               "nlos_wall_s": w_o, "nlos_cpu_s": c_o, "nlos_rss_mb": m_o,
               "ytal_wall_s": w_y, "ytal_cpu_s": c_y, "ytal_rss_mb": m_y,
               "cpu_ratio": c_y / c_o, "wall_ratio": w_y / w_o}
        rows.append(row)
        print(json.dumps(row), flush=True)
    loads = os.getloadavg()
    with open(os.path.join(a.out, "results.json"), "w") as f:
        json.dump({"capture": a.capture, "resolution": a.resolution, "bins": [lo, hi],
                   "loadavg": loads, "rows": rows}, f, indent=1)
    with open(os.path.join(a.out, "results.md"), "w") as f:
        f.write(f"capture `{os.path.basename(a.capture)}`, {a.resolution}^3 voxels, bins "
                f"{lo}..{hi}, load average at the end {loads[0]:.1f}\n\n")
        f.write("| y-tal | nlos | NCC | y-tal wall / CPU / RSS | nlos wall / CPU / RSS |"
                " speed-up (CPU) |\n|---|---|---|---|---|---|\n")
        for r in rows:
            f.write(f"| {r['ytal']} | {r['nlos']} | {r['ncc']:.3f} | {r['ytal_wall_s']:.1f} s"
                    f" / {r['ytal_cpu_s']:.1f} s / {r['ytal_rss_mb']:.0f} MB |"
                    f" {r['nlos_wall_s']:.2f} s / {r['nlos_cpu_s']:.2f} s /"
                    f" {r['nlos_rss_mb']:.0f} MB | {r['cpu_ratio']:.0f}x |\n")


if __name__ == "__main__":
    main()
