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
