"""Shared fixtures: the repository, the real data folder, the `nlos` binary, tiny scenes."""

import copy
import json
import os
import pathlib
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]

# A 4 x 4 confocal scan of one 10 cm patch 0.5 m behind the wall: renders in well under
# a second, and its 256 bins of 8 ps hold the patch's return.
TINY = {
    "wall": {"center": [0, 0, 0], "normal": [0, 0, 1], "size_m": [2, 2]},
    "capture": {"mode": "confocal", "laser_origin": [1.5, 0, 0.5], "sensor_origin": [1.5, 0, 0.5],
                "scan": {"type": "grid", "n": [4, 4], "size_m": [0.4, 0.4]}},
    "time": {"bins": 256, "bin_width": {"ps": 8}, "start": {"ps": 2800}},
    "gamma": {"photons_per_pulse": 1e8, "pulses": 1e6, "detector_area_m2": 5e-4, "spot_area_m2": 1e-5},
    "hidden": [{"shape": {"type": "rectangle", "size_m": [0.1, 0.1]}, "translation": [0, 0, 0.5],
                "material": {"type": "lambertian", "albedo": 1}}],
    "sensor": {"jitter": {"sigma_ps": 24}, "bias": 0.01, "poisson": True, "seed": 5},
    "render": {"threads": 2, "direct": True},
}


@pytest.fixture
def tiny_scene():
    return copy.deepcopy(TINY)


def data_dir():
    d = os.environ.get("NLOS_DATA")
    p = pathlib.Path(d) if d else ROOT.parent / "shared" / "data"
    return p if p.is_dir() else None


def nlos_binary():
    """The CLI to compare with: $NLOS_BIN, else the newest of target/{release,debug}/nlos."""
    if os.environ.get("NLOS_BIN"):
        return pathlib.Path(os.environ["NLOS_BIN"])
    found = [p for p in (ROOT / "target" / "release" / "nlos", ROOT / "target" / "debug" / "nlos") if p.exists()]
    return max(found, key=lambda p: p.stat().st_mtime) if found else None


@pytest.fixture
def cli():
    exe = nlos_binary()
    if exe is None:
        pytest.skip("SKIPPED: no nlos binary (build it with cargo build --release -p nlos-cli, or set NLOS_BIN)")

    def run(*args):
        r = subprocess.run([str(exe), "--quiet", *map(str, args)], capture_output=True, text=True)
        assert r.returncode == 0, f"nlos {' '.join(map(str, args))} failed: {r.stderr}"
        return r
    run.exe = exe
    return run


@pytest.fixture
def real_data():
    d = data_dir()
    if d is None:
        pytest.skip("SKIPPED: no real data folder (set NLOS_DATA)")
    return d


def write_json(path, obj):
    path.write_text(json.dumps(obj, indent=2))
    return path
