#!/usr/bin/env python3
"""Independent-implementation comparison of nlos against mitransient (Mitsuba 3 transient).

Subcommands
-----------
  render     render a confocal capture of the patch or bunny scene with mitransient and
             write it in y-tal's HDF5 layout (tal.io.write_capture)
  closedform write the patch scene's closed-form capture in *our* units (Eq. S13/S14,
             photon counts) -- a noise-free stand-in for ours.h5
  compare    compare ours.h5 against mt.h5 (time alignment, device legs, absolute scale)
  selftest   mitransient vs the patch closed form within the Monte Carlo error, plus a
             round trip of `compare` on synthetic data
  hgsbias    expected self-occlusion bias of mitransient's hidden-geometry sampling
  geometry   print the exact scene geometry as JSON (for writing nlos scene files)

Conventions and the closed form are derived in docs/mitransient.md.

mitransient runs on the CPU through Dr.Jit's LLVM backend (variant llvm_ad_mono). On
this machine Dr.Jit needs LLVM 19 (Debian's libllvm19); LLVM 15 aborts with
"Cannot select: fminimum". The script points DRJIT_LIBLLVM_PATH at libLLVM.so.19 when
it finds it and the variable is unset.
"""
from __future__ import annotations

import argparse
import glob
import json
import math
import os
import sys
import time

import numpy as np

# ----------------------------------------------------------------------------------------
# Scene geometry shared by mitransient, the closed form and the nlos scene files
# ----------------------------------------------------------------------------------------

HERE = os.path.dirname(os.path.abspath(__file__))
BUNNY_OBJ = os.environ.get("NLOS_BUNNY_OBJ", "/work/shared/meshes/stanford-bunny.obj")

M_PER_PS = 299792458.0 * 1e-12
# The two scenes follow the nlos scenes/patch.json and scenes/bunny.json geometry: wall
# plane z = 0 with normal +z, devices 1.5 m to the side, a confocal grid of cell centres
# over the central scan_size x scan_size of the wall. In mitransient the relay-wall shape
# (the nlos_capture_meter's rectangle) is the scanned square only: the rest of the 2 x 2 m
# wall is coplanar and cannot take part in, or block, a three-bounce path.
PRESETS = {
    "patch": dict(scan_size=0.6, grid=16, wall_albedo=1.0, bins=2048, bin_width_m=4 * M_PER_PS, t_start_m=0.0),
    "bunny": dict(scan_size=0.8, grid=64, wall_albedo=0.8, bins=2048, bin_width_m=4 * M_PER_PS, t_start_m=0.0),
}
WALL_SIZE_NLOS = 2.0        # the full relay wall of the nlos scenes (blocks light only)
SCAN_SIZE = 0.6             # set by use_preset()
WALL_ALBEDO = 1.0           # rho_wall, set by use_preset()
DEVICE = (1.5, 0.0, 0.5)    # laser origin o == detector origin d (coaxial, confocal)
OBJ_DEPTH = 0.5             # hidden object centre at (0, 0, OBJ_DEPTH)
PATCH_SIZE = 0.1            # patch: 0.1 x 0.1 m square parallel to the wall, facing it
PATCH_ALBEDO = 1.0
BUNNY_WIDTH = 0.6           # bunny: largest bbox extent (x) 0.6 m, bbox centre at (0,0,0.5)
BUNNY_ALBEDO = 1.0
# mitransient's projector: on-axis radiant intensity I = pi * irradiance (measured, see
# check_projector_intensity). irradiance = 1/pi gives I = 1 W/sr.
LASER_IRRADIANCE = 1.0 / math.pi


def use_preset(scene, scan_size=None, wall_albedo=None):
    global SCAN_SIZE, WALL_ALBEDO
    pr = PRESETS[scene]
    SCAN_SIZE = pr["scan_size"] if scan_size is None else scan_size
    WALL_ALBEDO = pr["wall_albedo"] if wall_albedo is None else wall_albedo
    return pr


def bunny_transform():
    """Returns (scale, centre_in) so that p' = scale * (p - centre_in) + (0, 0, OBJ_DEPTH)."""
    v = read_obj_vertices(BUNNY_OBJ)
    lo, hi = v.min(0), v.max(0)
    scale = BUNNY_WIDTH / (hi[0] - lo[0])
    centre = 0.5 * (lo + hi)
    return float(scale), centre


def read_obj_vertices(path):
    vs = []
    with open(path) as f:
        for line in f:
            if line.startswith("v "):
                vs.append([float(x) for x in line.split()[1:4]])
    return np.asarray(vs)


def scan_grid(n):
    """Cell centres of an n x n grid over the wall, indexed [ix, iy] -> (x, y, 0).

    Identical to mitransient's nlos_capture_meter pixel centres on a 'rectangle' and to
    nlos-core's ScanPoints::grid_on_plane(0, +z, +x, [SCAN_SIZE]*2, [n, n])."""
    c = (np.arange(n) + 0.5) / n * SCAN_SIZE - SCAN_SIZE / 2
    X, Y = np.meshgrid(c, c, indexing="ij")
    return np.stack([X, Y, np.zeros_like(X)], -1)


def geometry(scene, grid):
    g = {
        "units": "metres; wall plane z=0, normal +z, hidden scene and devices at z>0",
        "relay_wall": {"centre": [0, 0, 0], "normal": [0, 0, 1], "u_axis": [1, 0, 0],
                       "size_nlos": [WALL_SIZE_NLOS, WALL_SIZE_NLOS],
                       "size_mitransient": [SCAN_SIZE, SCAN_SIZE], "albedo": WALL_ALBEDO},
        "laser_origin": list(DEVICE), "sensor_origin": list(DEVICE),
        "capture": {"mode": "confocal", "grid": [grid, grid],
                    "scan_size": [SCAN_SIZE, SCAN_SIZE],
                    "scan_points": "cell centres x_i = (i + 0.5) * size / n - size / 2, index [ix, iy]"},
    }
    if scene == "patch":
        h = PATCH_SIZE / 2
        z = OBJ_DEPTH
        g["hidden"] = {"type": "patch", "albedo": PATCH_ALBEDO, "normal": [0, 0, -1],
                       "corners": [[-h, -h, z], [h, -h, z], [h, h, z], [-h, h, z]],
                       "area_m2": PATCH_SIZE ** 2}
    else:
        s, c = bunny_transform()
        g["hidden"] = {"type": "mesh", "file": BUNNY_OBJ, "albedo": BUNNY_ALBEDO,
                       "transform": "p' = scale*(p - centre_in) + [0, 0, %g] (no rotation)" % OBJ_DEPTH,
                       "scale": s, "centre_in": c.tolist(),
                       "translate_after_scale": (-s * c + np.array([0, 0, OBJ_DEPTH])).tolist()}
    return g


# ----------------------------------------------------------------------------------------
# mitransient
# ----------------------------------------------------------------------------------------

def setup_mitsuba(threads=None):
    if "DRJIT_LIBLLVM_PATH" not in os.environ:
        for cand in ["/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1",
                     "/usr/lib/x86_64-linux-gnu/libLLVM-19.so",
                     *sorted(glob.glob("/usr/lib/llvm-19/lib/libLLVM*.so*"))]:
            if os.path.exists(cand):
                os.environ["DRJIT_LIBLLVM_PATH"] = cand
                break
    import mitsuba as mi
    mi.set_variant("llvm_ad_mono")
    import mitransient  # noqa: F401  (registers the plugins)
    import drjit as dr
    if threads:
        dr.set_thread_count(threads)
    return mi, dr


def mt_scene_dict(mi, scene, grid, bins, bin_width_m, t_start_m, spp, seed,
                  include_legs=False, max_depth=3, sampling="hgs"):
    T = mi.ScalarTransform4f
    d = {
        "type": "scene",
        "integrator": {
            "type": "transient_nlos_path",
            "capture_type": "confocal",
            "nlos_laser_sampling": True,
            # hgs: hidden-geometry (area) sampling -- low noise, but biased on self-occluding
            # objects (docs/mitransient.md); bsdf: cosine sampling -- unbiased, noisier.
            "nlos_hidden_geometry_sampling": sampling == "hgs",
            "nlos_hidden_geometry_sampling_includes_relay_wall": False,
            "temporal_filter": "box",
            # max_depth 3: sensor->wall (0), wall->hidden (1), laser connection from the
            # hidden point -> exactly the three-bounce path o-l-p-s-d of Eq. S13.
            "max_depth": max_depth,
            "account_first_and_last_bounces": bool(include_legs),
        },
        "laser": {"type": "projector", "irradiance": LASER_IRRADIANCE, "fov": 0.2,
                  "to_world": T().look_at(origin=list(DEVICE), target=[0, 0, 0], up=[0, 1, 0])},
        "relay_wall": {
            "type": "rectangle",  # [-1,1]^2 in z=0, normal +z, scaled to the scan square
            "to_world": T().scale([SCAN_SIZE / 2, SCAN_SIZE / 2, 1]),
            "bsdf": {"type": "diffuse", "reflectance": WALL_ALBEDO},
            "nlos_sensor": {
                "type": "nlos_capture_meter",
                "sensor_origin": list(DEVICE),
                "sampler": {"type": "independent", "sample_count": spp, "seed": seed},
                "film": {"type": "transient_hdr_film", "width": grid, "height": grid,
                         "temporal_bins": bins, "bin_width_opl": bin_width_m,
                         "start_opl": t_start_m, "rfilter": {"type": "box"}},
            },
        },
    }
    if scene == "patch":
        # A two-triangle mesh, NOT a Mitsuba 'rectangle': rays toward a 'rectangle' hidden
        # patch miss it for a few % of directions (zero-thickness bounding box in the
        # ray-tracing BVH), which biases the render low -- see docs/mitransient.md.
        d["hidden"] = {"type": "obj", "filename": patch_obj(), "face_normals": True,
                       "bsdf": {"type": "diffuse", "reflectance": PATCH_ALBEDO}}
    else:
        s, c = bunny_transform()
        tr = (-s * c + np.array([0, 0, OBJ_DEPTH])).tolist()
        d["hidden"] = {"type": "obj", "filename": BUNNY_OBJ, "face_normals": True,
                       "to_world": T().translate(tr) @ T().scale(s),
                       "bsdf": {"type": "twosided", "bsdf": {"type": "diffuse", "reflectance": BUNNY_ALBEDO}}}
    return d


def patch_obj():
    """Writes the patch as an OBJ (two triangles, normal -z facing the wall); returns its path."""
    import tempfile
    h, z = PATCH_SIZE / 2, OBJ_DEPTH
    path = os.path.join(tempfile.gettempdir(), f"mitransient_compare_patch_{PATCH_SIZE:g}_{z:g}.obj")
    with open(path, "w") as f:
        for x, y in ((-h, -h), (h, -h), (h, h), (-h, h)):
            f.write(f"v {x:.9g} {y:.9g} {z:.9g}\n")
        f.write("f 1 3 2\nf 1 4 3\n")  # counter-clockwise seen from the wall: normal -z
    return path


def mt_render(scene, grid, spp, bins, bin_width_m, t_start_m, seed=0, include_legs=False,
              threads=None, max_depth=3, quiet=False, sampling="hgs"):
    """Returns (H[T,Sx,Sy] float64, sensor_xyz[Sx,Sy,3], wall seconds)."""
    mi, dr = setup_mitsuba(threads)
    sd = mt_scene_dict(mi, scene, grid, bins, bin_width_m, t_start_m, spp, seed,
                       include_legs, max_depth, sampling)
    t0 = time.time()
    sc = mi.load_dict(sd)
    integ = sc.integrator()
    t_load = time.time() - t0
    t0 = time.time()
    _, tr = integ.render(sc, seed=seed, spp=spp)
    tr = np.array(tr)  # forces evaluation; shape (rows=y, cols=x, T, C)
    dr.sync_thread()
    secs = time.time() - t0
    targets = np.array(integ.sensor_targets)  # index ix + iy*W
    if targets.shape[0] == 3:
        targets = targets.T
    xyz = targets.reshape(grid, grid, 3).transpose(1, 0, 2)  # -> [ix, iy]
    H = tr[..., 0]                       # mono: one channel
    H = np.transpose(H, (2, 1, 0))       # (y, x, T) -> (T, x, y), y-tal's (T, Sx, Sy)
    if not quiet:
        nsamp = grid * grid * spp
        print(f"mitransient: {scene} {grid}x{grid} spp={spp} bins={bins} sampling={sampling}: render {secs:.2f} s "
              f"(+{t_load:.2f} s load) = {nsamp / secs:.3g} samples/s "
              f"({dr.thread_count()} threads)", flush=True)
    return H.astype(np.float64), xyz, secs


def check_projector_intensity():
    """Measured on-axis intensity of mitransient's projector for irradiance = 1."""
    mi, dr = setup_mitsuba()
    T = mi.ScalarTransform4f
    e = mi.load_dict({"type": "projector", "irradiance": 1.0, "fov": 0.2,
                      "to_world": T().look_at(origin=[0, 0, 0], target=[0, 0, 1], up=[0, 1, 0])})
    out = []
    for dist in (0.5, 2.0):
        it = mi.Interaction3f()
        it.p = mi.Point3f(0, 0, dist)
        it.wavelengths = []
        _, w = e.sample_direction(it, mi.Point2f(0.5, 0.5))
        out.append(float(np.array(w).ravel()[0]) * dist * dist)
    return out  # I [W/sr] per unit irradiance, at two distances


# ----------------------------------------------------------------------------------------
# Closed forms (patch)
# ----------------------------------------------------------------------------------------

# Mitsuba's ray-origin offset: spawn_ray moves the origin by (1 + max_i |p_i|) * RayEpsilon
# along the normal, RayEpsilon = 1500 * 2^-24 for single precision.
MI_RAY_EPSILON = 1500 * 2.0 ** -24


def mt_spawn_offset(s_xyz):
    return (1 + np.abs(s_xyz).max(-1)) * MI_RAY_EPSILON


def _patch_rect(s, eps):
    """The part of the patch that mitransient's hidden-geometry sampling can reach from s.

    mitransient aims the ray at the sampled point p from the wall point s but starts it
    from s + eps*n (Mitsuba's spawn offset), so it lands at s + (1 - eps/z)(p - s): samples
    whose landing point falls off the patch are lost while still weighted as if they had
    hit. eps = 0 gives the whole patch. Returns (x0, x1, y0, y1) per point."""
    h, z = PATCH_SIZE / 2, OBJ_DEPTH
    k = 1 - eps / z
    lo = np.maximum(-h, (-h - (eps / z)[..., None] * s[..., :2]) / k[..., None])
    hi = np.minimum(h, (h - (eps / z)[..., None] * s[..., :2]) / k[..., None])
    return lo[..., 0], hi[..., 0], lo[..., 1], hi[..., 1]


def _mt_g_and_path(rho2, z, eps):
    """g and the wall-to-wall path for a patch point at lateral distance^2 rho2 from s.

    eps = 0: the physical g = z^4/r^8 and path 2r. eps > 0: mitransient's estimator --
    the first leg is weighted with the sampled point p (z^2/r_p^4) but the ray from the
    offset origin s + eps*n hits q = s + (1 - eps/z)(p - s) (lateral), and the second leg
    (q -> l = s) uses q: z^2/r_q^4; its path is |q - (s + eps n)| + |q - s|."""
    k2 = (1 - eps / z) ** 2
    rp2 = rho2 + z * z
    rq2 = k2 * rho2 + z * z
    g = z ** 4 / (rp2 ** 2 * rq2 ** 2)
    t = np.sqrt(k2 * rho2 + (z - eps) ** 2) + np.sqrt(rq2)
    return g, t


def patch_geometric_integral(s_xyz, n=24, eps=None):
    """G(s) = integral over the patch of g(p; s, s) (Eq. S15, confocal l = s), in m^-2.

    With wall normal +z and patch normal -z: g = (cos_s cos_p / r^2)^2 = z^4 / r^8.
    eps: integrate only over the region mitransient reaches (see _patch_rect)."""
    s = s_xyz.reshape(-1, 3)
    e = np.zeros(s.shape[0]) if eps is None else np.broadcast_to(eps, s_xyz.shape[:-1]).ravel()
    x0, x1, y0, y1 = _patch_rect(s, e)
    x, w = np.polynomial.legendre.leggauss(n)
    X = 0.5 * (x0 + x1)[:, None] + 0.5 * (x1 - x0)[:, None] * x[None]   # (N, n)
    Y = 0.5 * (y0 + y1)[:, None] + 0.5 * (y1 - y0)[:, None] * x[None]
    WX = 0.5 * (x1 - x0)[:, None] * w[None]
    WY = 0.5 * (y1 - y0)[:, None] * w[None]
    z = OBJ_DEPTH
    dx = X[:, :, None] - s[:, 0, None, None]
    dy = Y[:, None, :] - s[:, 1, None, None]
    g, _ = _mt_g_and_path(dx ** 2 + dy ** 2, z, e[:, None, None])
    return (g * WX[:, :, None] * WY[:, None, :]).sum((1, 2)).reshape(s_xyz.shape[:-1])


def patch_time_resolved(s_xyz, bins, bin_width_m, t_start_m, legs_m=None, m=256, eps=None):
    """Time-resolved integral of g over the patch, binned by path 2|p-s| (+legs), per bin."""
    s = s_xyz.reshape(-1, 3)
    e = np.zeros(s.shape[0]) if eps is None else np.broadcast_to(eps, s_xyz.shape[:-1]).ravel()
    x0, x1, y0, y1 = _patch_rect(s, e)
    out = np.zeros((bins, s.shape[0]))
    legs = np.zeros(s.shape[0]) if legs_m is None else np.asarray(legs_m).ravel()
    u = (np.arange(m) + 0.5) / m
    z = OBJ_DEPTH
    for k in range(s.shape[0]):
        X, Y = np.meshgrid(x0[k] + u * (x1[k] - x0[k]), y0[k] + u * (y1[k] - y0[k]), indexing="ij")
        dA = (x1[k] - x0[k]) * (y1[k] - y0[k]) / m / m
        g, t = _mt_g_and_path((X - s[k, 0]) ** 2 + (Y - s[k, 1]) ** 2, z, e[k])
        g = (g * dA).ravel()
        t = (t + legs[k]).ravel()
        idx = np.floor((t - t_start_m) / bin_width_m).astype(int)
        ok = (idx >= 0) & (idx < bins)
        out[:, k] = np.bincount(idx[ok], weights=g[ok], minlength=bins)
    return out.reshape((bins,) + s_xyz.shape[:-1])


def device_factor_mt(s_xyz, o=None):
    """mitransient's per-point laser factor: I (w_l->o . n_l) / |l-o|^2 with I = pi*irradiance."""
    d = np.asarray(DEVICE if o is None else o) - s_xyz
    r = np.linalg.norm(d, axis=-1)
    return math.pi * LASER_IRRADIANCE * (d[..., 2] / r) / r ** 2


def gamma_ours(s_xyz, n_o, a_d, a_s, rho_w=None, d=None):
    """Gamma(s) of Eq. S14."""
    rho_w = WALL_ALBEDO if rho_w is None else rho_w
    v = np.asarray(DEVICE if d is None else d) - s_xyz
    r = np.linalg.norm(v, axis=-1)
    return n_o * (rho_w / math.pi) ** 2 * (v[..., 2] / r) * a_d * a_s / r ** 2


def mt_patch_expected_total(s_xyz, spawn_offset=False):
    """Closed form of mitransient's time-integrated signal for the patch (docs/mitransient.md).

    spawn_offset=True models mitransient's hidden-geometry-sampling spawn-offset loss."""
    eps = mt_spawn_offset(s_xyz) if spawn_offset else None
    return device_factor_mt(s_xyz) * (WALL_ALBEDO / math.pi) ** 2 * (PATCH_ALBEDO / math.pi) \
        * patch_geometric_integral(s_xyz, eps=eps)


# ----------------------------------------------------------------------------------------
# y-tal HDF5 I/O
# ----------------------------------------------------------------------------------------

def write_tal(path, H, xyz, bin_width_m, t_start_m, include_legs, info):
    import tal
    from tal.enums import HFormat, GridFormat
    cd = tal.io.NLOSCaptureData()
    n = np.zeros_like(xyz)
    n[..., 2] = 1.0
    cd.H = H.astype(np.float32)
    cd.H_format = HFormat.T_Sx_Sy
    cd.sensor_xyz = np.asarray(DEVICE, np.float32)
    cd.laser_xyz = np.asarray(DEVICE, np.float32)
    cd.sensor_grid_xyz = xyz.astype(np.float32)
    cd.sensor_grid_normals = n.astype(np.float32)
    cd.sensor_grid_format = GridFormat.X_Y_3
    cd.laser_grid_xyz = xyz.astype(np.float32)
    cd.laser_grid_normals = n.astype(np.float32)
    cd.laser_grid_format = GridFormat.X_Y_3
    cd.delta_t = np.float32(bin_width_m)
    cd.t_start = np.float32(t_start_m)
    cd.t_accounts_first_and_last_bounces = bool(include_legs)
    cd.scene_info = info
    tal.io.write_capture(path, cd)


def _scalar(f, key, default=None):
    if key not in f:
        return default
    v = f[key]
    if isinstance(v, __import__("h5py").Empty) or v.shape is None:
        return default
    a = v[()]
    if isinstance(a, np.ndarray):
        a = a.ravel()
        return a[0].item() if a.size == 1 else a
    return a.item() if hasattr(a, "item") else a


def _info_text(f):
    if "scene_info" not in f:
        a = f.attrs.get("scene_info")
        if a is None:
            return None
        return a.decode("utf-8", "replace") if isinstance(a, bytes) else str(a)
    v = f["scene_info"]
    if v.shape is None:
        return None
    a = v[()]
    if isinstance(a, bytes):
        return a.decode("utf-8", "replace")
    if isinstance(a, np.ndarray) and a.dtype.kind in "SO":
        a = a.ravel()[0]
        return a.decode() if isinstance(a, bytes) else str(a)
    return str(a)


def _parse_info(text):
    if not text:
        return {}
    for loader in (json.loads, lambda t: __import__("yaml").safe_load(t)):
        try:
            v = loader(text)
            if isinstance(v, dict):
                return v
            if isinstance(v, str):  # tal writes a YAML string; ours may embed JSON in it
                try:
                    v2 = json.loads(v)
                    if isinstance(v2, dict):
                        return v2
                except Exception:
                    pass
        except Exception:
            pass
    return {}


def _find_key(obj, names):
    if isinstance(obj, dict):
        for k, v in obj.items():
            if k in names and isinstance(v, (int, float)):
                return float(v)
        for v in obj.values():
            r = _find_key(v, names)
            if r is not None:
                return r
    elif isinstance(obj, list):
        for v in obj:
            r = _find_key(v, names)
            if r is not None:
                return r
    return None


def load_capture(path):
    import h5py
    with h5py.File(path, "r") as f:
        H = np.asarray(f["H"][()], np.float64)
        fmt = _scalar(f, "H_format")
        c = {
            "path": path, "H": H, "H_format": fmt,
            "sensor_grid_xyz": np.asarray(f["sensor_grid_xyz"][()], np.float64),
            "laser_grid_xyz": np.asarray(f["laser_grid_xyz"][()], np.float64) if "laser_grid_xyz" in f else None,
            "sensor_grid_normals": np.asarray(f["sensor_grid_normals"][()], np.float64) if "sensor_grid_normals" in f else None,
            "laser_grid_normals": np.asarray(f["laser_grid_normals"][()], np.float64) if "laser_grid_normals" in f else None,
            "sensor_xyz": np.asarray(_scalar(f, "sensor_xyz", np.zeros(3)), np.float64).ravel(),
            "laser_xyz": np.asarray(_scalar(f, "laser_xyz", np.zeros(3)), np.float64).ravel(),
            "delta_t": float(_scalar(f, "delta_t")),
            "t_start": float(_scalar(f, "t_start", 0.0) or 0.0),
            "legs": bool(_scalar(f, "t_accounts_first_and_last_bounces", False)),
            "info": _parse_info(_info_text(f)),
        }
    if H.ndim != 3:
        raise SystemExit(f"{path}: only confocal (T, Sx, Sy) captures are supported, H has shape {H.shape}")
    if c["laser_grid_xyz"] is None:
        c["laser_grid_xyz"] = c["sensor_grid_xyz"]
    for k in ("sensor_grid_xyz", "laser_grid_xyz", "sensor_grid_normals", "laser_grid_normals"):
        if c[k] is not None and c[k].ndim == 2:
            c[k] = c[k].reshape(H.shape[1], H.shape[2], 3)
    return c


# ----------------------------------------------------------------------------------------
# Comparison
# ----------------------------------------------------------------------------------------

def device_legs(c):
    l, s = c["laser_grid_xyz"], c["sensor_grid_xyz"]
    return np.linalg.norm(l - c["laser_xyz"], axis=-1) + np.linalg.norm(s - c["sensor_xyz"], axis=-1)


def rebin_per_point(H, t0_from, dt_from, t0_to, dt_to, bins_to, shift=None):
    """Exact-overlap rebinning of every transient (energy-conserving inside the window).

    shift[x, y] (metres) is added to the source path lengths before rebinning."""
    T, X, Y = H.shape
    Hf = H.reshape(T, -1)
    sh = np.zeros(X * Y) if shift is None else np.asarray(shift).ravel()
    cum = np.concatenate([np.zeros((1, X * Y)), np.cumsum(Hf, 0)], 0)
    edges_to = t0_to + dt_to * np.arange(bins_to + 1)
    out = np.empty((bins_to, X * Y))
    for k in range(X * Y):
        # continuous cumulative energy as a function of path length (linear in each bin)
        u = (edges_to - sh[k] - t0_from) / dt_from
        u = np.clip(u, 0, T)
        i = np.minimum(np.floor(u).astype(int), T - 1)
        frac = u - i
        cu = cum[i, k] + frac * (cum[i + 1, k] - cum[i, k])
        out[:, k] = np.diff(cu)
    return out.reshape(bins_to, X, Y)


def match_grids(ours, mt, tol=1e-3):
    """Permutation p with ours point p[k] == mt point k (flattened); None if no match."""
    a = ours["sensor_grid_xyz"].reshape(-1, 3)
    b = mt["sensor_grid_xyz"].reshape(-1, 3)
    if a.shape != b.shape:
        return None, float("inf")
    d = np.linalg.norm(a[None, :, :] - b[:, None, :], axis=-1) if a.shape[0] <= 4096 else None
    if d is None:
        return None, float("inf")
    p = d.argmin(1)
    err = d[np.arange(b.shape[0]), p].max()
    if err > tol or len(set(p.tolist())) != len(p):
        return None, float(err)
    return p, float(err)


def peak_subbin(h):
    """Peak bin of each column of h (T, N), refined by a parabola through 3 bins."""
    i = h.argmax(0)
    T = h.shape[0]
    im = np.clip(i - 1, 0, T - 1)
    ip = np.clip(i + 1, 0, T - 1)
    n = np.arange(h.shape[1])
    a, b, c = h[im, n], h[i, n], h[ip, n]
    den = a - 2 * b + c
    off = np.where((den < 0) & (i > 0) & (i < T - 1), 0.5 * (a - c) / np.where(den == 0, 1, den), 0.0)
    return i + off


def centroid(h):
    """Mean bin (first moment) of each column of h (T, N), bin centres at i + 0.5."""
    w = h.sum(0)
    return (h * (np.arange(h.shape[0]) + 0.5)[:, None]).sum(0) / np.where(w == 0, 1, w)


def ncc(a, b):
    a = a - a.mean()
    b = b - b.mean()
    den = np.linalg.norm(a) * np.linalg.norm(b)
    return float((a * b).sum() / den) if den > 0 else float("nan")


def ours_gamma(ours, n_o=None, a_d=None, a_s=None, gamma_const=None, rho_w=None):
    """Gamma(s) of the nlos capture (Eq. S14) on its own grid [ix, iy], and how it was found.

    Sources, in order: --gamma-const; --n-o/--a-d/--a-s; the scene JSON that nlos stores
    in scene_info ("gamma": photons_per_pulse x pulses, detector_area_m2, spot_area_m2,
    or "map"); a scene JSON without "gamma" means Gamma = 1 (the nlos default)."""
    info = ours["info"] if isinstance(ours["info"], dict) else {}
    X, Y = ours["H"].shape[1:]
    if gamma_const is not None:
        return np.full((X, Y), gamma_const), {"form": "constant (--gamma-const)", "value": gamma_const}
    g = info.get("gamma") if isinstance(info.get("gamma"), dict) else {}
    wall = info.get("wall") if isinstance(info.get("wall"), dict) else {}
    if rho_w is None:
        rho_w = float(wall.get("albedo", 1.0))
    n_o = n_o if n_o is not None else g.get("photons_per_pulse")
    a_d = a_d if a_d is not None else g.get("detector_area_m2")
    a_s = a_s if a_s is not None else g.get("spot_area_m2")
    if None not in (n_o, a_d, a_s):
        pulses = float(g.get("pulses", 1.0))
        s = ours["sensor_grid_xyz"]
        ns = ours["sensor_grid_normals"] if ours["sensor_grid_normals"] is not None else np.broadcast_to([0, 0, 1.0], s.shape)
        vd = ours["sensor_xyz"] - s
        rd = np.linalg.norm(vd, axis=-1)
        cos_sd = (vd * ns).sum(-1) / rd
        G = float(n_o) * pulses * (rho_w / math.pi) ** 2 * cos_sd * float(a_d) * float(a_s) / rd ** 2
        return G, {"form": "from geometry (Eq. S14)", "photons_per_pulse": float(n_o), "pulses": pulses,
                   "detector_area_m2": float(a_d), "spot_area_m2": float(a_s), "wall_albedo": rho_w}
    if "map" in g:
        return np.asarray(g["map"], float).reshape(X, Y), {"form": "map (scene_info)"}
    if "wall" in info and "capture" in info and "gamma" not in info:
        return np.ones((X, Y)), {"form": "nlos default (no gamma in the scene): 1"}
    return None, {"form": "unknown"}


def mt_factor(mt, intensity=None, rho_w=None):
    """F(s) = I (w_l->o . n_l)/|l-o|^2 (rho_w/pi)^2: what multiplies the integral of f g in mitransient."""
    info = mt["info"] if isinstance(mt["info"], dict) else {}
    if intensity is None:
        intensity = float(info.get("laser_intensity_w_per_sr", 1.0))
    if rho_w is None:
        rho_w = float(info.get("geometry", {}).get("relay_wall", {}).get("albedo", 1.0))
    vo = mt["laser_xyz"] - mt["laser_grid_xyz"]
    ro = np.linalg.norm(vo, axis=-1)
    return intensity * (vo[..., 2] / ro) / ro ** 2 * (rho_w / math.pi) ** 2, \
        {"laser_intensity_w_per_sr": intensity, "wall_albedo": rho_w}


def compare(ours, mt, scale_mode="auto", n_o=None, a_d=None, a_s=None, intensity=None,
            energy_floor=1e-3, png=None, gamma_const=None, ours_wall_albedo=None, mt_wall_albedo=None,
            noise_ref=None, time_rebin=1):
    rep = {"ours": ours["path"], "mt": mt["path"]}
    # -- geometry
    perm, err = match_grids(ours, mt)
    if perm is None:
        raise SystemExit(f"scan grids do not match (max point distance {err:.3g} m)")
    rep["grid_max_point_distance_m"] = err
    T, X, Y = mt["H"].shape
    ours_before_perm = ours
    Ho = ours["H"].reshape(ours["H"].shape[0], -1)[:, perm].reshape(-1, X, Y)
    for k in ("sensor_grid_xyz", "laser_grid_xyz", "sensor_grid_normals", "laser_grid_normals"):
        if ours[k] is not None:
            ours = dict(ours)
            ours[k] = ours[k].reshape(-1, 3)[perm].reshape(X, Y, 3)
    rep["grid_permuted"] = bool((perm != np.arange(perm.size)).any())
    dev = max(np.abs(ours["laser_xyz"] - mt["laser_xyz"]).max(), np.abs(ours["sensor_xyz"] - mt["sensor_xyz"]).max())
    rep["device_origin_difference_m"] = float(dev)
    # -- time axes: express ours on mt's axis, in mt's device-leg convention
    shift = None
    if ours["legs"] != mt["legs"]:
        legs = device_legs(ours)
        shift = -legs if ours["legs"] else legs
    rep["device_leg_conversion"] = ("none" if shift is None else
                                    ("subtracted |l-o|+|d-s| from ours" if ours["legs"] else "added |l-o|+|d-s| to ours"))
    Ho = rebin_per_point(Ho, ours["t_start"], ours["delta_t"], mt["t_start"], mt["delta_t"], T, shift)
    Hm = mt["H"]
    rep["time_axis"] = {"bins": T, "delta_t_m": mt["delta_t"], "t_start_m": mt["t_start"],
                        "includes_device_legs": mt["legs"]}
    rep["energy_ours_in_window_fraction"] = float(Ho.sum() / max(ours["H"].sum(), 1e-300))
    # -- scale
    # auto scale = total-energy ratio (unbiased under MC noise in mt, unlike a least-squares
    # fit <o,m>/<m,m>, which noise in m pulls low; that one is reported too)
    auto = float(Ho.sum() / max(Hm.sum(), 1e-300))
    rep["scale_auto_energy"] = auto
    rep["scale_lsq"] = float((Ho * Hm).sum() / max((Hm * Hm).sum(), 1e-300))
    ours_orig = ours_before_perm
    G, gdesc = ours_gamma(ours_orig, n_o, a_d, a_s, gamma_const, ours_wall_albedo)
    k = None
    if G is not None:
        F, fdesc = mt_factor(mt, intensity, mt_wall_albedo)
        k = G.reshape(-1)[perm].reshape(X, Y) / F  # ours = k(s) * mitransient
        rep["analytic"] = {"gamma": gdesc, "mitransient": fdesc, "scale_mean": float(k.mean()),
                           "scale_min": float(k.min()), "scale_max": float(k.max())}
    else:
        rep["analytic"] = {"gamma": gdesc}
    Hm2 = None
    if noise_ref is not None:
        if noise_ref["H"].shape != Hm.shape or noise_ref["delta_t"] != mt["delta_t"] or noise_ref["t_start"] != mt["t_start"]:
            raise SystemExit("--noise-ref must be a render of the same scene, grid and time axis as mt.h5")
        Hm2 = noise_ref["H"]
    if scale_mode == "analytic":
        if k is None:
            raise SystemExit("--scale analytic needs Gamma: ours.h5 scene_info (the nlos scene JSON), "
                             "--n-o/--a-d/--a-s or --gamma-const")
        Hm_s = Hm * k[None]
        Hm2_s = None if Hm2 is None else Hm2 * k[None]
        rep["scale_used"] = "analytic"
        rep["auto_over_analytic"] = float(auto / k.mean())
    else:
        Hm_s = Hm * auto
        Hm2_s = None if Hm2 is None else Hm2 * auto
        rep["scale_used"] = "auto"
        if k is not None:
            rep["auto_over_analytic_mean"] = float(auto / k.mean())
    if time_rebin > 1:
        T = (T // time_rebin) * time_rebin
        Ho = Ho[:T].reshape(-1, time_rebin, X, Y).sum(1)
        Hm_s = Hm_s[:T].reshape(-1, time_rebin, X, Y).sum(1)
        Hm2_s = None if Hm2_s is None else Hm2_s[:T].reshape(-1, time_rebin, X, Y).sum(1)
        T = T // time_rebin
        rep["metrics_time_rebin"] = time_rebin
    if Hm2_s is not None:
        # mitransient's own noise: two independent renders m1, m2 of the same scene.
        # ||m1 - m2|| / sqrt(2) estimates ||m1 - truth||: the rel L2 a perfect (noise-free)
        # ours would get against m1; the same for the other metrics below.
        rep["noise_floor"] = _metrics(Hm2_s, Hm_s, energy_floor)
        rep["noise_floor"]["rel_l2_expected_vs_truth"] = rep["noise_floor"]["rel_l2"] / math.sqrt(2)
        rep["noise_floor"]["note"] = "metrics of a second mitransient render (--noise-ref) against the first"
    rep.update(_metrics(Ho, Hm_s, energy_floor))
    if png:
        plot(Ho, Hm_s, mt, png, rep, mt["delta_t"] * max(1, time_rebin))
    return rep


def _metrics(Ho, Hm_s, energy_floor):
    """Metrics of a = Ho (ours) against the reference b = Hm_s (mitransient, scaled)."""
    rep = {}
    T = Ho.shape[0]
    diff = Ho - Hm_s
    rep["rel_l2"] = float(np.linalg.norm(diff) / np.linalg.norm(Hm_s))
    Eo, Em = Ho.sum(0), Hm_s.sum(0)
    mask = Em > energy_floor * Em.max()
    r = Eo[mask] / Em[mask]
    rep["energy_ratio"] = {"mean": float(r.mean()), "std": float(r.std()), "median": float(np.median(r)),
                           "min": float(r.min()),
                           "max": float(r.max()), "points": int(mask.sum()),
                           "total": float(Eo.sum() / Em.sum())}
    po = peak_subbin(Ho.reshape(T, -1))[mask.ravel()]
    pm = peak_subbin(Hm_s.reshape(T, -1))[mask.ravel()]
    sh = po - pm
    rep["peak_shift_bins"] = {"mean": float(sh.mean()), "std": float(sh.std()),
                              "median": float(np.median(sh)), "max_abs": float(np.abs(sh).max())}
    cs = centroid(Ho.reshape(T, -1))[mask.ravel()] - centroid(Hm_s.reshape(T, -1))[mask.ravel()]
    rep["mean_time_shift_bins"] = {"mean": float(cs.mean()), "std": float(cs.std()),
                                   "median": float(np.median(cs)), "max_abs": float(np.abs(cs).max())}
    rep["ncc"] = ncc(Ho, Hm_s)
    per = [ncc(Ho.reshape(T, -1)[:, i], Hm_s.reshape(T, -1)[:, i]) for i in np.flatnonzero(mask.ravel())]
    rep["ncc_per_point_mean"] = float(np.nanmean(per))
    return rep


def plot(Ho, Hm, mt, png, rep, dt):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    T, X, Y = Hm.shape
    iy = Y // 2
    t = mt["t_start"] + (np.arange(T) + 0.5) * dt
    nz = np.flatnonzero((Hm.sum((1, 2)) + np.abs(Ho).sum((1, 2))) > 0)
    t0, t1 = (nz.min(), nz.max() + 1) if nz.size else (0, T)
    pad = max(2, (t1 - t0) // 20)
    t0, t1 = max(0, t0 - pad), min(T, t1 + pad)
    xs = mt["sensor_grid_xyz"][:, iy, 0]
    ext = [xs[0], xs[-1], t[t1 - 1], t[t0]]
    fig, ax = plt.subplots(1, 4, figsize=(18, 4.5))
    vmax = max(Ho[t0:t1, :, iy].max(), Hm[t0:t1, :, iy].max())
    for a, img, title in ((ax[0], Ho, "ours"), (ax[1], Hm, "mitransient (scaled)")):
        im = a.imshow(img[t0:t1, :, iy], aspect="auto", extent=ext, vmin=0, vmax=vmax, cmap="inferno")
        a.set_title(f"{title}: x-t slice y={mt['sensor_grid_xyz'][0, iy, 1]:+.3f} m")
        a.set_xlabel("x on wall [m]")
        a.set_ylabel("path length [m]")
        fig.colorbar(im, ax=a)
    d = Ho[t0:t1, :, iy] - Hm[t0:t1, :, iy]
    m = np.abs(d).max() or 1
    im = ax[2].imshow(d, aspect="auto", extent=ext, vmin=-m, vmax=m, cmap="RdBu_r")
    ax[2].set_title("ours - mitransient")
    ax[2].set_xlabel("x on wall [m]")
    fig.colorbar(im, ax=ax[2])
    Eo, Em = Ho.sum(0).ravel(), Hm.sum(0).ravel()
    ax[3].loglog(Em, Eo, ".", ms=3)
    lim = [max(min(Em[Em > 0].min() if (Em > 0).any() else 1e-30, Eo[Eo > 0].min() if (Eo > 0).any() else 1e-30), 1e-300),
           max(Em.max(), Eo.max())]
    ax[3].plot(lim, lim, "k--", lw=0.8)
    ax[3].set_xlabel("mitransient (scaled) energy per point")
    ax[3].set_ylabel("ours energy per point")
    er = rep["energy_ratio"]
    ax[3].set_title(f"ratio {er['mean']:.4f} ± {er['std']:.4f}; relL2 {rep['rel_l2']:.3g}")
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


# ----------------------------------------------------------------------------------------
# Commands
# ----------------------------------------------------------------------------------------

def mt_info(scene, grid, spp, seeds, include_legs, secs):
    return {
        "generator": "tools/mitransient_compare.py render (mitransient %s, mitsuba %s)" % _versions(),
        "scene": scene, "grid": grid, "spp": spp, "seeds": seeds, "render_seconds": secs,
        "geometry": geometry(scene, grid),
        "units": "H = wall radiance toward the sensor origin, integrated over each bin "
                 "(sum over bins = steady radiance L_s->d), laser on-axis intensity I [W/sr]",
        "laser_intensity_w_per_sr": math.pi * LASER_IRRADIANCE,
        "conventions": {
            "time": "optical path length in metres; device legs %s" % ("included" if include_legs else "excluded"),
            "wall_cosines": "all four cosines of Eq. S15, plus the laser incidence cosine (w_l->o . n_l); "
                            "no detector-side cosine / solid angle / area",
            "laser": "spot treated as a delta receiving irradiance I cos/|l-o|^2 (x 1 m^2)",
        },
    }


def _versions():
    try:
        import importlib.metadata as md
        return md.version("mitransient"), md.version("mitsuba")
    except Exception:
        return "?", "?"


def cmd_render(a):
    pr = use_preset(a.scene, a.scan_size, a.wall_albedo)
    grid = a.grid or pr["grid"]
    bins = a.bins or pr["bins"]
    bw = a.bin_width_m or pr["bin_width_m"]
    t0 = pr["t_start_m"] if a.t_start_m is None else a.t_start_m
    if a.include_device_legs and a.t_start_m is None:
        # shift the window by the smallest device legs (2 |s - o|_min)
        t0 += 2 * float(np.linalg.norm(scan_grid(grid) - np.asarray(DEVICE), axis=-1).min())
    if a.scene == "bunny" and a.sampling == "hgs":
        print("NOTE: hidden-geometry sampling over-counts self-occluded parts of the bunny by a few % "
              "(up to ~30 % at some points); use --sampling bsdf for an unbiased reference (docs/mitransient.md)")
    Hs, secs_all = [], 0.0
    for i in range(a.seeds):
        H, xyz, secs = mt_render(a.scene, grid, a.spp, bins, bw, t0, seed=a.seed + i,
                                 include_legs=a.include_device_legs, threads=a.threads,
                                 sampling=a.sampling)
        Hs.append(H)
        secs_all += secs
    H = np.mean(Hs, 0)
    n = grid * grid * a.spp * a.seeds
    print(f"total render wall time {secs_all:.2f} s, {n / secs_all:.3g} samples/s "
          f"({grid}x{grid} points x {a.spp} spp x {a.seeds} seeds)")
    err = np.abs(xyz - scan_grid(grid)).max()
    if err > 1e-4:
        print(f"WARNING: mitransient scan points differ from the documented grid by {err:.3g} m")
    info = mt_info(a.scene, grid, a.spp, a.seeds, a.include_device_legs, secs_all)
    info["sampling"] = a.sampling
    last = H[-max(1, bins // 100):].sum() / max(H.sum(), 1e-300)
    if last > 1e-4:
        print(f"WARNING: {last:.2e} of the energy is in the last 1% of bins: the window may cut the signal")
    if a.seeds > 1:
        E = np.array([h.sum(0) for h in Hs])
        info["energy_rel_std_of_mean_median"] = float(np.median(E.std(0, ddof=1) / np.sqrt(a.seeds) / np.maximum(E.mean(0), 1e-300)))
    write_tal(a.out, H, xyz, bw, t0, a.include_device_legs, info)
    print(f"wrote {a.out}: H {H.shape} (T, Sx, Sy), delta_t {bw:.7g} m, t_start {t0:.7g} m, "
          f"device legs {'included' if a.include_device_legs else 'excluded'}")
    if a.scene == "patch":
        E = H.sum(0)
        for name, ref in (("physical (Eq. S13)", mt_patch_expected_total(xyz)),
                          ("incl. mitransient spawn-offset loss", mt_patch_expected_total(xyz, True))):
            r = E / ref
            print(f"closed-form check, {name}: mt/closed-form per-point energy ratio mean {r.mean():.5f} "
                  f"std {r.std():.5f} min {r.min():.5f} max {r.max():.5f}")


def cmd_closedform(a):
    """Our-convention patch capture (photon counts, Gamma from Eq. S14), noise-free."""
    pr = use_preset("patch", a.scan_size, a.wall_albedo)
    grid = a.grid or pr["grid"]
    bins = a.bins or pr["bins"]
    bw = a.bin_width_m or pr["bin_width_m"]
    s = scan_grid(grid)
    legs = 2 * np.linalg.norm(s - np.asarray(DEVICE), axis=-1)
    t0 = a.t_start_m if a.t_start_m is not None else pr["t_start_m"] + (legs.min() if a.include_device_legs else 0)
    G = gamma_ours(s, a.n_o, a.a_d, a.a_s)
    Ht = patch_time_resolved(s, bins, bw, t0, legs if a.include_device_legs else None, m=a.m)
    H = G[None] * (PATCH_ALBEDO / math.pi) * Ht
    # scene_info in the shape of an nlos scene JSON, so `compare` finds Gamma the same way
    info = {"description": "tools/mitransient_compare.py closedform: patch, Eq. S13/S14",
            "wall": {"center": [0, 0, 0], "normal": [0, 0, 1], "u_axis": [1, 0, 0],
                     "size_m": [WALL_SIZE_NLOS, WALL_SIZE_NLOS], "albedo": WALL_ALBEDO},
            "capture": {"mode": "confocal", "laser_origin": list(DEVICE), "sensor_origin": list(DEVICE),
                        "scan": {"type": "grid", "n": [grid, grid], "size_m": [SCAN_SIZE, SCAN_SIZE]}},
            "gamma": {"photons_per_pulse": a.n_o, "detector_area_m2": a.a_d, "spot_area_m2": a.a_s}}
    write_tal(a.out, H, s, bw, t0, a.include_device_legs, json.dumps(info))
    print(f"wrote {a.out}: closed-form patch, total {H.sum():.6g} photons")


def cmd_compare(a):
    ours = load_capture(a.ours)
    mt = load_capture(a.mt)
    nref = load_capture(a.noise_ref) if a.noise_ref else None
    rep = compare(ours, mt, a.scale, a.n_o, a.a_d, a.a_s, a.intensity, png=a.png, noise_ref=nref,
                  time_rebin=a.time_rebin,
                  gamma_const=a.gamma_const, ours_wall_albedo=a.ours_wall_albedo,
                  mt_wall_albedo=a.mt_wall_albedo)
    txt = json.dumps(rep, indent=2)
    print(txt)
    if a.json:
        with open(a.json, "w") as f:
            f.write(txt + "\n")


def cmd_geometry(a):
    pr = use_preset(a.scene)
    print(json.dumps(geometry(a.scene, a.grid or pr["grid"]), indent=2))


def cmd_selftest(a):
    ok = True

    def check(name, cond, msg):
        nonlocal ok
        print(f"[{'PASS' if cond else 'FAIL'}] {name}: {msg}")
        ok &= bool(cond)

    # 1. projector intensity convention
    I = check_projector_intensity()
    check("projector intensity", all(abs(v - math.pi) < 1e-5 for v in I),
          f"on-axis I*d^2 per unit irradiance = {I} (expected pi)")
    # 2. patch: per-point time-integrated energy vs closed form, within MC error
    use_preset("patch")
    grid, spp, seeds = a.grid, a.spp, a.seeds
    bins, bw, t0 = 150, 0.004, 0.9
    Es, Hs, secs = [], [], 0.0
    for i in range(seeds):
        H, xyz, s_ = mt_render("patch", grid, spp, bins, bw, t0, seed=100 + i, threads=a.threads)
        Hs.append(H)
        Es.append(H.sum(0))
        secs += s_
    Es = np.array(Es)
    check("scan grid", np.abs(xyz - scan_grid(grid)).max() < 1e-4,
          f"max |mt point - documented grid| = {np.abs(xyz - scan_grid(grid)).max():.2e} m")
    E = Es.mean(0)
    se = Es.std(0, ddof=1) / np.sqrt(seeds)
    phys = mt_patch_expected_total(xyz)
    rp = E / phys
    print(f"    vs the physical closed form (Eq. S13 in mitransient units): ratio mean {rp.mean():.6f} "
          f"(s.e. {rp.std() / np.sqrt(rp.size):.1e}) std {rp.std():.2e} [{rp.min():.5f}, {rp.max():.5f}]")
    ref = mt_patch_expected_total(xyz, spawn_offset=True)
    print(f"    modelled spawn-offset loss: {1 - (ref / phys).mean():.5f} mean, {1 - (ref / phys).min():.5f} max")
    z = (E - ref) / np.maximum(se, 1e-30)
    rr = E / ref
    print(f"    mitransient {grid}x{grid}, {spp} spp x {seeds} seeds, {secs:.2f} s; "
          f"per-point ratio mean {rr.mean():.6f} std {rr.std():.2e} [{rr.min():.6f}, {rr.max():.6f}], "
          f"MC rel. s.e. median {np.median(se / E):.2e}, |z| max {np.abs(z).max():.2f}")
    # the closed form is quadrature-exact; allow 5 sigma of MC plus 1e-4 float32 accumulation
    tol = 5 * se + 1e-4 * ref
    zm = (rr.mean() - 1) / (rr.std() / np.sqrt(rr.size))
    check("patch closed form incl. spawn offset (time-integrated)",
          np.all(np.abs(E - ref) <= tol) and abs(rr.mean() - 1) < 2e-3,
          f"{int(np.sum(np.abs(E - ref) > tol))} of {E.size} points outside 5 sigma + 1e-4; "
          f"mean ratio {rr.mean():.5f} ({zm:+.1f} s.e.)")
    # 3. time-resolved: bin-wise against the binned closed form. The MC noise level is
    #    estimated from two independent halves of the seeds: E||mean - truth||^2 =
    #    ||half_a - half_b||^2 / 4, so the ratio below is ~1 for an unbiased render.
    Hm = np.mean(Hs, 0)
    Ht = device_factor_mt(xyz)[None] * (WALL_ALBEDO / math.pi) ** 2 * (PATCH_ALBEDO / math.pi) * \
        patch_time_resolved(xyz, bins, bw, t0, m=192, eps=mt_spawn_offset(xyz))
    h = seeds // 2
    noise = np.linalg.norm(np.mean(Hs[:h], 0) - np.mean(Hs[h:2 * h], 0)) / 2
    err = np.linalg.norm(Hm - Ht)
    cm = centroid(Hm.reshape(bins, -1)) - centroid(Ht.reshape(bins, -1))
    cs = np.array([centroid(x.reshape(bins, -1)) for x in Hs])
    cse = cs.std(0, ddof=1) / np.sqrt(seeds)       # MC error of each point's mean time
    zc = cm / np.maximum(cse, 1e-12)
    check("patch closed form incl. spawn offset (time-resolved)",
          err < 1.5 * noise and abs(cm.mean()) < 0.05 and np.abs(zc).max() < 5,
          f"rel L2 {err / np.linalg.norm(Ht):.4f} = {err / noise:.3f} x the MC noise level; "
          f"mean-time shift {cm.mean():+.4f} bins (per point max |z| {np.abs(zc).max():.2f})")
    # 4. compare round trip: synthetic "ours" = closed form in our units, device legs on
    import tempfile
    with tempfile.TemporaryDirectory() as td:
        mt_path = os.path.join(td, "mt.h5")
        write_tal(mt_path, Hm, xyz, bw, t0, False, mt_info("patch", grid, spp, seeds, False, secs))
        ours_path = os.path.join(td, "ours.h5")
        ns = argparse.Namespace(grid=grid, bins=1000, bin_width_m=0.003, t_start_m=None, n_o=1e9,
                                a_d=1e-4, a_s=1e-6, include_device_legs=True, m=192, out=ours_path,
                                scan_size=None, wall_albedo=None)
        cmd_closedform(ns)
        rep = compare(load_capture(ours_path), load_capture(mt_path), "analytic")
        er = rep["energy_ratio"]
        check("compare round trip (analytic scale, device legs, rebinning)",
              abs(er["mean"] - 1) < 5e-3 and er["std"] < 5e-3 and abs(rep["mean_time_shift_bins"]["mean"]) < 0.1
              and rep["ncc"] > 0.95,
              f"energy ratio {er['mean']:.5f} ± {er['std']:.2e}, mean-time shift {rep['mean_time_shift_bins']['mean']:+.3f} bins, "
              f"NCC {rep['ncc']:.4f}, rel L2 {rep['rel_l2']:.4f}, auto/analytic {rep['auto_over_analytic']:.5f}")
    print("selftest", "PASSED" if ok else "FAILED")
    return 0 if ok else 1


def cmd_hgsbias(a):
    """Expected bias of mitransient's hidden-geometry sampling on a self-occluding object.

    mitransient samples p by area on the hidden geometry, weights the first leg with p's
    geometry, but continues from q, the first surface the ray s -> p hits. With occlusion
    q != p and q's radiance is counted once per front-facing surface behind it. Here, on
    the same samples: true = sum w1(p) w2(p) v(s,p);  mt = sum w1(p) w2(q(p)) (no v).
    w2 includes the visibility q -> l. Both restricted to front-facing p (as mitransient)."""
    pr = use_preset(a.scene)
    grid = a.grid or 16
    mi, dr = setup_mitsuba(a.threads)
    sc = mi.load_dict(mt_scene_dict(mi, a.scene, grid, 10, 1.0, 0.0, 1, 0))
    obj = [x for x in sc.shapes() if x.id() == "hidden"][0]
    area = float(np.array(obj.surface_area()).ravel()[0])
    xyz = scan_grid(grid).reshape(-1, 3)
    rng = np.random.default_rng(a.seed)
    N = a.samples
    out = np.zeros((xyz.shape[0], 2))
    t0 = time.time()

    def leg2(S, x, n):
        v = S - x
        rr = dr.norm(v)
        v /= rr
        c1 = dr.abs(dr.dot(n, v))
        c2 = -v.z
        ray = mi.Ray3f(x + n * dr.sign(dr.dot(n, v)) * 1e-4, v)
        ray.maxt = rr * (1 - 1e-3)
        vis = ~sc.ray_test(ray)
        return dr.select(vis & (c2 > 0), c1 * c2 / (rr * rr), 0.0)

    for k, sp in enumerate(xyz):
        u = rng.random((N, 2)).astype(np.float32)
        ps = obj.sample_position(0.0, mi.Point2f(u[:, 0], u[:, 1]))
        S = mi.Point3f(*[mi.Float(np.full(N, v, np.float32)) for v in sp])
        O = mi.Point3f(S.x, S.y, S.z + float(mt_spawn_offset(sp)))
        d = ps.p - S
        r = dr.norm(d)
        d /= r
        ok = (d.z > 0) & (-dr.dot(ps.n, d) > 0)
        w1 = dr.select(ok, d.z * -dr.dot(ps.n, d) / (r * r) * area, 0.0)
        si = sc.ray_intersect(mi.Ray3f(O, d))
        rv = mi.Ray3f(O, dr.normalize(ps.p - O))
        rv.maxt = dr.norm(ps.p - O) * (1 - 1e-4)
        vis = ~sc.ray_test(rv)
        true = w1 * leg2(S, ps.p, ps.n) * dr.select(vis, 1.0, 0.0)
        mtv = dr.select(si.is_valid(), w1 * leg2(S, si.p, si.n), 0.0)
        out[k] = np.mean(np.array(true)), np.mean(np.array(mtv))
    ratio = (out[:, 1] / np.where(out[:, 0] > 0, out[:, 0], np.nan)).reshape(grid, grid)
    rep = {"scene": a.scene, "grid": grid, "samples_per_point": N, "seconds": time.time() - t0,
           "mt_over_true_energy_weighted": float(out[:, 1].sum() / out[:, 0].sum()),
           "mt_over_true_per_point": {"mean": float(np.nanmean(ratio)), "min": float(np.nanmin(ratio)),
                                      "max": float(np.nanmax(ratio))},
           "note": "front-facing occlusion overcount only; back-facing visible surfaces, which "
                   "mitransient's HGS never samples, lower its result further"}
    print(json.dumps(rep, indent=2))
    if a.json:
        rep["ratio_map_ix_iy"] = ratio.tolist()
        with open(a.json, "w") as f:
            json.dump(rep, f, indent=1)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("render", help="render with mitransient, write y-tal HDF5")
    r.add_argument("--scene", choices=["patch", "bunny"], required=True)
    r.add_argument("--out", required=True)
    r.add_argument("--spp", type=int, default=1024)
    r.add_argument("--grid", type=int, help="points per side (default: patch 16, bunny 64)")
    r.add_argument("--scan-size", type=float, help="side of the scanned square, m (default: patch 0.6, bunny 0.8)")
    r.add_argument("--wall-albedo", type=float, help="relay-wall albedo (default: patch 1, bunny 0.8)")
    r.add_argument("--bins", type=int)
    r.add_argument("--bin-width-m", type=float)
    r.add_argument("--t-start-m", type=float)
    r.add_argument("--seeds", type=int, default=1, help="independent renders averaged (gives an MC error estimate)")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--include-device-legs", action="store_true",
                   help="mitransient account_first_and_last_bounces=True (time includes |l-o| + |d-s|)")
    r.add_argument("--sampling", choices=["hgs", "bsdf"], default="hgs",
                   help="hgs: mitransient's hidden-geometry sampling (default; biased by self-occlusion "
                        "on the bunny, see docs/mitransient.md); bsdf: cosine sampling, unbiased, noisier")
    r.add_argument("--threads", type=int)
    r.set_defaults(f=cmd_render)
    c = sub.add_parser("closedform", help="patch closed form in our units (photon counts)")
    c.add_argument("--out", required=True)
    c.add_argument("--grid", type=int)
    c.add_argument("--scan-size", type=float)
    c.add_argument("--wall-albedo", type=float)
    c.add_argument("--bins", type=int)
    c.add_argument("--bin-width-m", type=float)
    c.add_argument("--t-start-m", type=float)
    c.add_argument("--n-o", type=float, default=1e9)
    c.add_argument("--a-d", type=float, default=1e-4)
    c.add_argument("--a-s", type=float, default=1e-6)
    c.add_argument("--m", type=int, default=256, help="patch subdivisions per side")
    c.add_argument("--include-device-legs", action="store_true")
    c.set_defaults(f=cmd_closedform)
    m = sub.add_parser("compare", help="compare ours.h5 against mt.h5")
    m.add_argument("ours")
    m.add_argument("mt")
    m.add_argument("--scale", choices=["auto", "analytic"], default="auto")
    m.add_argument("--n-o", type=float, help="photons per pulse N_o (default: from ours.h5 scene_info)")
    m.add_argument("--a-d", type=float, help="detector area A_d [m^2]")
    m.add_argument("--a-s", type=float, help="spot area A_s [m^2]")
    m.add_argument("--intensity", type=float, help="mitransient laser intensity I [W/sr] (default: mt.h5 scene_info, else 1)")
    m.add_argument("--gamma-const", type=float, help="Gamma(s) = this constant for ours")
    m.add_argument("--ours-wall-albedo", type=float, help="default: scene_info wall.albedo, else 1")
    m.add_argument("--mt-wall-albedo", type=float, help="default: mt.h5 scene_info, else 1")
    m.add_argument("--noise-ref", help="a second mitransient render (other --seed): reports the MC noise floor")
    m.add_argument("--time-rebin", type=int, default=1, help="sum this many bins before the metrics")
    m.add_argument("--png")
    m.add_argument("--json")
    m.set_defaults(f=cmd_compare)
    s = sub.add_parser("selftest", help="patch closed form vs mitransient; compare round trip")
    s.add_argument("--grid", type=int, default=16)
    s.add_argument("--spp", type=int, default=256)
    s.add_argument("--seeds", type=int, default=16)
    s.add_argument("--threads", type=int)
    s.set_defaults(f=cmd_selftest)
    hb = sub.add_parser("hgsbias", help="expected self-occlusion bias of mitransient's HGS (bunny)")
    hb.add_argument("--scene", choices=["patch", "bunny"], default="bunny")
    hb.add_argument("--grid", type=int)
    hb.add_argument("--samples", type=int, default=16384)
    hb.add_argument("--seed", type=int, default=0)
    hb.add_argument("--threads", type=int)
    hb.add_argument("--json")
    hb.set_defaults(f=cmd_hgsbias)
    g = sub.add_parser("geometry", help="print the scene geometry as JSON")
    g.add_argument("--scene", choices=["patch", "bunny"], required=True)
    g.add_argument("--grid", type=int)
    g.set_defaults(f=cmd_geometry)
    a = p.parse_args(argv)
    return a.f(a) or 0


if __name__ == "__main__":
    sys.exit(main())
