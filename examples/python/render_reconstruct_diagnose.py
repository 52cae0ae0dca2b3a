"""Render, reconstruct, diagnose and plot with the nlos Python package.

    pip install ./python matplotlib
    python examples/python/render_reconstruct_diagnose.py [OUT_DIR]

1. Renders scenes/diagnose_demo_measured.json (two rectangles behind an 8 x 8 confocal
   scan, with a background and Poisson noise: the "measurement").
2. Reconstructs its hidden scene with phasor fields and f-k migration.
3. Diagnoses it against scenes/diagnose_demo.json (the same scene without the
   background): the background is found and fitted.
4. Plots all of it into OUT_DIR/example.png (default out/python_example), headless.
"""

import pathlib
import sys
import time

import matplotlib

matplotlib.use("Agg")  # headless: no display needed
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import nlos  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[2]
out = pathlib.Path(sys.argv[1] if len(sys.argv) > 1 else ROOT / "out" / "python_example")
out.mkdir(parents=True, exist_ok=True)
C_MM_PER_PS = 0.299792458  # metres of optical path per ns = mm per ps

t0 = time.perf_counter()
r = nlos.render(ROOT / "scenes" / "diagnose_demo_measured.json")
cap = r.counts
print(f"rendered {cap!r} in {time.perf_counter() - t0:.2f} s")
cap.write(out / "measured.h5")  # y-tal's layout: tal.io.read_capture reads it

recs = {}
for method in ("pf", "fk"):
    recs[method] = nlos.reconstruct(cap, method, resolution=(32, 32, 48), volume=(-0.4, -0.4, 0.3, 0.4, 0.4, 0.9))
    print(f"{method}: {recs[method].dims} voxels in {recs[method].seconds:.2f} s")

d = nlos.diagnose(cap, scene=ROOT / "scenes" / "diagnose_demo.json")
print(d.text)

fig, ax = plt.subplots(2, 3, figsize=(15, 9), constrained_layout=True)

# (a) steady-state image over the wall
xyz = cap.sensor_grid_xyz
steady = cap.H.sum(axis=0)
ext = (xyz[..., 0].min(), xyz[..., 0].max(), xyz[..., 1].min(), xyz[..., 1].max())
im = ax[0, 0].imshow(steady.T, origin="lower", extent=ext, cmap="inferno")
ax[0, 0].set(title="measured counts, time-integrated", xlabel="wall x (m)", ylabel="wall y (m)")
fig.colorbar(im, ax=ax[0, 0], label="photons")

# (b) x-t slice through the middle row
mid = cap.H.shape[2] // 2
t_ps = cap.times / C_MM_PER_PS * 1e3  # metres of path -> ps
im = ax[0, 1].imshow(cap.H[:, :, mid], aspect="auto", origin="lower", cmap="inferno",
                     extent=(xyz[0, mid, 0], xyz[-1, mid, 0], t_ps[0], t_ps[-1]))
ax[0, 1].set(title=f"x-t slice (y = {xyz[0, mid, 1]:+.2f} m)", xlabel="wall x (m)", ylabel="time (ps)")
fig.colorbar(im, ax=ax[0, 1], label="photons per bin")

# (c) phasor-field front view, (d) f-k depth map
pf = recs["pf"]
im = ax[0, 2].imshow(pf.front / pf.front.max(), extent=pf.extent("front"), cmap="gray")
ax[0, 2].set(title="phasor fields: front MIP (seen from the wall)", xlabel="x (m)", ylabel="y (m)")
fig.colorbar(im, ax=ax[0, 2], label="relative intensity")
fk = recs["fk"]
im = ax[1, 0].imshow(fk.depth, extent=fk.extent("depth"), cmap="viridis")
ax[1, 0].set(title="f-k: depth of the brightest voxel", xlabel="x (m)", ylabel="y (m)")
fig.colorbar(im, ax=ax[1, 0], label="depth z (m)")

# (e) the worst point: measurement, nominal fit, fit with the effects found (log scale:
# the background the nominal scene leaves out is the floor under the pulse)
k = int(np.argmax(d.point_z_before))
ax[1, 1].semilogy(d.times_ps, np.maximum(d.measured[k], 0.03), ".", ms=3, color="goldenrod", label="measured")
ax[1, 1].semilogy(d.times_ps, d.fit_before[k], color="tab:blue", label="nominal (scale fitted)")
ax[1, 1].semilogy(d.times_ps, d.fit_after[k], color="tab:green", label="with " + ", ".join(d.effects))
ax[1, 1].set(title=f"diagnosis at scan point {k}", xlabel="time (ps)", ylabel="photons per bin", ylim=(0.03, None))
ax[1, 1].legend(loc="upper right")

# (f) standardised deviance per scan point, before and after, against the threshold
ax[1, 2].plot(d.point_z_before, "o-", ms=3, label="before (nominal)")
ax[1, 2].plot(d.point_z_after, "o-", ms=3, label="after (with " + ", ".join(d.effects) + ")")
ax[1, 2].axhline(d.threshold_z, color="k", ls="--", lw=1, label=f"threshold z = {d.threshold_z:.2f}")
ax[1, 2].set(title="deviance per scan point", xlabel="scan point k", ylabel="standardised deviance z",
             yscale="symlog")
ax[1, 2].legend()

fig.savefig(out / "example.png", dpi=110)
print(f"wrote {out / 'example.png'} and {out / 'measured.h5'}")
