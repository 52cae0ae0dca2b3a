"""calibrate(), compare() and diagnose(): the CLI's documents, and errors."""

import json

import numpy as np
import pytest

import nlos
from conftest import ROOT


@pytest.fixture(scope="module")
def tilted():
    return nlos.render(ROOT / "scenes" / "calib_tilted.json")


def test_calibration_finds_the_tilted_wall_as_the_cli_does(tilted, tmp_path, cli):
    cal = nlos.calibrate(tilted.direct_counts)
    truth = np.array([0.0871557427, 0, 0.9961946981])
    angle = np.degrees(np.arccos(min(1.0, abs(float(cal.wall_normal @ truth)))))
    assert angle < 0.5, angle
    assert cal.gamma_map.shape == (64,) and np.isfinite(cal.gamma_map).all()
    tilted.direct_counts.write(tmp_path / "d.h5")
    cli("calibrate", tmp_path / "d.h5", "-o", tmp_path / "cal.json")
    assert json.loads((tmp_path / "cal.json").read_text()) == cal.to_dict()
    # a Calibration, its dict and its file all apply the same
    cal.save(tmp_path / "mine.json")
    a = nlos.reconstruct(tilted.counts, "bp", calibration=cal, resolution=(8, 8, 8))
    b = nlos.reconstruct(tilted.counts, "bp", calibration=tmp_path / "mine.json", resolution=(8, 8, 8))
    assert a.volume.tobytes() == b.volume.tobytes() and a.notes == b.notes
    assert nlos.Calibration.load(tmp_path / "mine.json").to_dict() == cal.to_dict()


def test_calibration_errors(tilted, tmp_path):
    with pytest.raises(ValueError, match="voltages and galvo go together"):
        nlos.calibrate(tilted.direct_counts, voltages=np.zeros((64, 2)))
    with pytest.raises(nlos.CalibrationError, match="64 voltage pairs|voltage pairs"):
        nlos.calibrate(tilted.direct_counts, voltages=np.zeros((3, 2)),
                       galvo={"beta": [[0.1, 0], [0, 0.1]], "epsilon": [0, 0]})
    (tmp_path / "bad.json").write_text('{"wall": 1}')
    with pytest.raises(nlos.CalibrationError, match="bad.json"):
        nlos.reconstruct(tilted.counts, "bp", calibration=tmp_path / "bad.json")


def test_compare_matches_the_clis_report(tilted, tmp_path, cli):
    c = nlos.compare(tilted.counts, tilted.expected)
    assert c.overall["poisson_deviance"] is not None and c.rel_l2.shape == (64,)
    tilted.counts.write(tmp_path / "a.h5")
    tilted.expected.write(tmp_path / "b.h5")
    cli("compare", tmp_path / "a.h5", tmp_path / "b.h5", "-o", tmp_path / "cmp")
    doc = json.loads((tmp_path / "cmp" / "compare.json").read_text())["comparison"]
    assert doc["overall"] == c.overall
    assert np.array_equal([m["rel_l2"] for m in doc["per_transient"]], c.rel_l2)


def test_compare_refuses_other_geometry(tilted):
    other = nlos.render(ROOT / "scenes" / "diagnose_demo.json").expected
    with pytest.raises(nlos.CompareError):
        nlos.compare(other, tilted.expected)


def test_diagnosis_names_the_left_out_background_as_the_cli_does(tmp_path, cli):
    measured = nlos.render(ROOT / "scenes" / "diagnose_demo_measured.json").counts
    d = nlos.diagnose(measured, scene=ROOT / "scenes" / "diagnose_demo.json", bootstrap=100)
    assert d.effects[:1] == ["bias"], d.text
    assert abs(d.found[0]["params"][0]["value"] - 0.5) < 5 * d.found[0]["params"][0]["std_err"]
    assert d.measured.shape == d.fit_after.shape == (64, 256)
    assert d.point_z_before.shape == (64,) and "bias" in d.text
    measured.write(tmp_path / "m.h5")
    cli("diagnose", "--scene", ROOT / "scenes" / "diagnose_demo.json", "--measured", tmp_path / "m.h5",
        "--bootstrap", "100", "-o", tmp_path / "diag")
    doc = json.loads((tmp_path / "diag" / "diagnosis.json").read_text())["diagnosis"]
    # nlos-diagnose's parallel sums are not bit-reproducible from run to run (two CLI runs
    # differ in the 15th digit too), and the refits of candidates that are rejected far
    # below the threshold (ΔBIC near -10, a flat likelihood) move by up to ~0.003 in ΔBIC:
    # the same document, numbers to 1e-6 relative, a candidate's ΔBIC and deviance to 0.01.
    assert_close(doc, d.report)
    # the nominal given as a capture gives the same diagnosis
    nominal = nlos.render(ROOT / "scenes" / "diagnose_demo.json").expected
    again = nlos.diagnose(measured, nominal=nominal, bootstrap=100)
    assert_close(again.report, d.report)


def assert_close(a, b, path="", rel=1e-6):
    """Equal documents: same keys, lists, strings, ints and None; floats to ``rel``."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), path
        for k in a:
            assert_close(a[k], b[k], f"{path}.{k}", rel)
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            assert_close(x, y, f"{path}[{i}]", rel)
    elif isinstance(a, float) or isinstance(b, float):
        tol = 0.01 if ".candidates[" in path else rel
        assert a == pytest.approx(b, rel=rel, abs=tol), path
    else:
        assert a == b, path


def test_diagnose_argument_errors(tmp_path):
    m = nlos.render(ROOT / "scenes" / "diagnose_demo_measured.json").counts
    with pytest.raises(ValueError, match="give a scene or a nominal"):
        nlos.diagnose(m)
    with pytest.raises(ValueError, match="bootstrap needs at least 20"):
        nlos.diagnose(m, nominal=m, bootstrap=3)
    with pytest.raises(ValueError, match="geometry needs a scene"):
        nlos.diagnose(m, nominal=m, geometry=True)


# The scene of tests/e2e.rs's galvo test: a wall 1 m ahead of the scanner, tilted 5 degrees,
# the laser at the galvo frame's origin (z along the undeflected beam).
GALVO_SCENE = {
    "wall": {"center": [0, 0, 1], "normal": [0.0871557427, 0, -0.9961946981], "size_m": [2, 2], "albedo": 0.8},
    "capture": {"mode": "confocal", "laser_origin": [0, 0, 0], "sensor_origin": [0, 0, 0],
                "scan": {"type": "grid", "n": [8, 8], "size_m": [0.6, 0.6]}},
    "time": {"bins": 1024, "bin_width": {"ps": 4}, "start": {"m": 1.6}, "path_timing": "include_device_legs"},
    "gamma": {"photons_per_pulse": 5e8, "pulses": 1, "detector_area_m2": 5e-4, "spot_area_m2": 1e-5},
    "hidden": [{"name": "patch", "shape": {"type": "rectangle", "size_m": [0.2, 0.2]}, "translation": [0, 0, 0.5]}],
    "sensor": {"jitter": {"sigma_ps": 60}, "bias": 0.02, "poisson": True, "seed": 11},
    "render": {"direct": True},
}
# The Onsite galvo_parameters.mat.
BETA = [[-0.0697190621, -5.80614414e-6], [3.78660531e-6, 0.0697576194]]
EPSILON = [-2.41074824e-5, -6.02407761e-6]


def aiming_voltages(points, origin):
    """The voltages that aim the built-in galvo ray at each point (GalvoModel::voltages)."""
    w = points - origin
    w = w / np.linalg.norm(w, axis=1, keepdims=True)
    theta = np.stack([np.arctan2(w[:, 0], w[:, 2]), np.arcsin(np.clip(w[:, 1], -1, 1))], axis=1)
    return np.linalg.solve(np.array(BETA), (theta - np.array(EPSILON)).T).T


def test_calibrate_takes_the_galvo_file_fields_and_model_choice_as_the_cli_does(tmp_path, cli):
    direct = nlos.render(GALVO_SCENE).direct_counts
    volts = aiming_voltages(direct.laser_points, direct.laser_origin)
    direct.write(tmp_path / "d.h5")
    np.savetxt(tmp_path / "v.csv", volts, delimiter=",", fmt="%.17e", header="vx,vy", comments="")
    cases = [
        # every field given, as a galvo file states them
        ({"beta": BETA, "epsilon": EPSILON, "order": "x_first", "separation_m": 0.01,
          "offset_rad": [0.002, -0.001]}, "given"),
        # the absent fields fitted and the model chosen by BIC
        ({"beta": BETA, "epsilon": EPSILON}, "auto"),
        # a field asked to be fitted in the file itself
        ({"beta": BETA, "epsilon": EPSILON, "order": "y_first", "separation_m": "fit"}, "given"),
    ]
    for k, (galvo, model) in enumerate(cases):
        cal = nlos.calibrate(direct, voltages=volts, galvo=galvo, galvo_model=model)
        (tmp_path / f"g{k}.json").write_text(json.dumps(galvo))
        cli("calibrate", tmp_path / "d.h5", "--voltages", tmp_path / "v.csv", "--galvo",
            tmp_path / f"g{k}.json", "--galvo-model", model, "-o", tmp_path / f"cal{k}.json")
        assert json.loads((tmp_path / f"cal{k}.json").read_text()) == cal.to_dict(), (galvo, model)
        rep = cal.to_dict()["quality"]["galvo"]
        assert rep["selection"] == ("bic" if k > 0 else "given")
        assert len(rep["models"]) == {0: 1, 1: 8, 2: 2}[k]
        if k == 0:
            assert rep["model"]["order"] == "x_first" and rep["model"]["separation_m"] == 0.01
            assert rep["model"]["offset_rad"] == [0.002, -0.001]
    # the chosen model given back reproduces the wall of the auto fit
    auto = nlos.calibrate(direct, voltages=volts, galvo={"beta": BETA, "epsilon": EPSILON},
                          galvo_model="auto")
    back = nlos.calibrate(direct, voltages=volts, galvo=auto.to_dict()["quality"]["galvo"]["model"])
    assert np.allclose(back.wall_normal, auto.wall_normal, atol=1e-9)


def test_calibrate_galvo_errors_name_the_field(tilted):
    volts = np.zeros((64, 2))
    with pytest.raises(nlos.CalibrationError, match="order"):
        nlos.calibrate(tilted.direct_counts, voltages=volts,
                       galvo={"beta": BETA, "epsilon": EPSILON, "order": "z_first"})
    with pytest.raises(nlos.CalibrationError, match="sepration_m"):
        nlos.calibrate(tilted.direct_counts, voltages=volts,
                       galvo={"beta": BETA, "epsilon": EPSILON, "sepration_m": 0.01})
    with pytest.raises(ValueError, match="galvo_model"):
        nlos.calibrate(tilted.direct_counts, voltages=volts,
                       galvo={"beta": BETA, "epsilon": EPSILON}, galvo_model="best")
