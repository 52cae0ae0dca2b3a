"""fit(): the surface fit through Python — the same numbers as `nlos fit`, a scene that
renders, errors."""

import json
import pathlib

import numpy as np
import pytest

import nlos

from conftest import ROOT


@pytest.fixture(scope="module")
def demo_counts(tmp_path_factory):
    """scenes/fit_demo.json (a tilted two-albedo plane) on an 8 x 8 grid, Poisson counts."""
    scene = json.loads((ROOT / "scenes" / "fit_demo.json").read_text())
    scene["capture"]["scan"]["n"] = [8, 8]
    return nlos.render(scene).counts


SMALL = dict(resolution=(6, 6), levels=1, iterations=10, lam=1.0)


def test_fit_explains_the_counts_and_writes_a_scene_that_renders(demo_counts, tmp_path):
    f = nlos.fit(demo_counts, **SMALL)
    r = f.report
    assert r["start_deviance_ratio"] > f.deviance_ratio > 0
    assert np.isfinite(f.chi2_per_dof)
    assert f.depth.shape == (6, 6) and f.albedo.shape == (6, 6)
    assert r["surface"]["cells"] == [6, 6] and r["window"] == [0, 160]
    # Interior depth near the plane z = 0.45 - x tan 15 deg (cell centres).
    x0, x1, y0, y1 = f.extent
    xs = x0 + (np.arange(6) + 0.5) * (x1 - x0) / 6
    ys = y0 + (np.arange(6) + 0.5) * (y1 - y0) / 6
    inner = [(i, j) for i in range(6) for j in range(6) if abs(xs[i]) < 0.1 and abs(ys[j]) < 0.1]
    err = [f.depth[i, j] - (0.45 - xs[i] * np.tan(np.radians(15))) for i, j in inner]
    assert inner and np.sqrt(np.mean(np.square(err))) < 0.01
    # The scene renders on the capture's scan and bins; its deviance is the fit's.
    path = f.write(tmp_path / "fit")
    again = nlos.render(path).expected
    assert again.transients.shape == demo_counts.transients.shape
    y = demo_counts.transients.astype(np.float64)
    mu = np.maximum(again.transients.astype(np.float64), 1e-12)
    dev = 2 * np.sum(np.where(y > 0, y * np.log(np.where(y > 0, y, 1) / mu), 0) - (y - mu))
    assert abs(dev - r["deviance"]) <= 0.02 * r["deviance"], (dev, r["deviance"])
    assert set(f.to_dict()) >= {"scene", "files", "report", "depth", "albedo"}


def test_fit_matches_the_cli(demo_counts, tmp_path, cli):
    demo_counts.write(tmp_path / "c.h5")
    cli("fit", tmp_path / "c.h5", "-o", tmp_path / "out", "--resolution", "6,6", "--levels", "1",
        "--iterations", "10", "--lambda", "1")
    want = json.loads((tmp_path / "out" / "fit.json").read_text())
    got = nlos.fit(tmp_path / "c.h5", **SMALL).report
    for k in ["chi2_per_dof", "deviance", "deviance_ratio", "iterations", "window", "surface"]:
        assert got[k] == want[k], k
    assert got["instrument"] == want["instrument"]


def test_fit_refuses_bad_parameters(demo_counts):
    with pytest.raises(ValueError, match="bins"):
        nlos.fit(demo_counts, bins=(100, 400))
    with pytest.raises(ValueError, match="resolution"):
        nlos.fit(demo_counts, resolution=(0, 4))
    with pytest.raises(ValueError, match="lam"):
        nlos.fit(demo_counts, lam="sometimes")
    with pytest.raises(ValueError, match="material: expected 'lambertian', 'retroreflective' or 'auto'"):
        nlos.fit(demo_counts, material="velvet")
    with pytest.raises(ValueError, match="beam_radius_m"):
        nlos.fit(demo_counts, material="retroreflective", beam_radius_m=-1.0)
