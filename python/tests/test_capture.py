"""Captures as numpy arrays: files, the y-tal object, the layout, errors."""

import numpy as np
import pytest

import nlos
from conftest import ROOT


def grid(n, size=0.4, z=0.0):
    xs = (np.arange(n[0]) + 0.5) / n[0] * size - size / 2
    ys = (np.arange(n[1]) + 0.5) / n[1] * size - size / 2
    return np.stack(np.meshgrid(xs, ys, indexing="ij") + [np.full(n, z)], axis=-1)


def example(layout, rng=np.random.default_rng(1)):
    """A capture of each of y-tal's four H layouts, with random samples."""
    T = 32
    s = grid((3, 2))
    if layout == "confocal":
        H = rng.random((T, 3, 2), dtype=np.float32)
        return nlos.Capture.from_arrays(H, sensor_grid_xyz=s, laser_grid_xyz=s, delta_t=0.0012,
                                        t_start=0.5, sensor_xyz=[1, 0, 0.5], laser_xyz=[1, 0, 0.5],
                                        scene_info='{"note": "test"}')
    if layout == "single_laser":
        H = rng.random((T, 6), dtype=np.float32)
        return nlos.Capture.from_arrays(H, sensor_grid_xyz=s.reshape(-1, 3), laser_grid_xyz=[[0.1, 0.0, 0.0]],
                                        delta_t=0.003, t_accounts_first_and_last_bounces=False)
    if layout == "exhaustive_grid":
        H = rng.random((T, 2, 2, 3, 2), dtype=np.float32)
        return nlos.Capture.from_arrays(H, H_format=2, sensor_grid_xyz=s, laser_grid_xyz=grid((2, 2), 0.2),
                                        delta_t=0.001)
    H = rng.random((T, 4, 6), dtype=np.float32)
    return nlos.Capture.from_arrays(H, H_format=4, sensor_grid_xyz=s.reshape(-1, 3),
                                    laser_grid_xyz=grid((2, 2), 0.2).reshape(-1, 3), delta_t=0.001)


LAYOUTS = ["confocal", "single_laser", "exhaustive_grid", "exhaustive_list"]


def test_h_is_a_time_major_view_of_the_transients():
    c = example("confocal")
    assert c.mode == "confocal" and c.H.shape == (32, 3, 2) and c.transients.shape == (6, 32)
    assert np.shares_memory(c.H, c.transients)
    # transient k = ix * ny + iy is H[:, ix, iy]
    assert np.array_equal(c.H[:, 2, 1], c.transients[2 * 2 + 1])
    e = example("exhaustive_grid")
    assert e.mode == "exhaustive" and e.H.shape == (32, 2, 2, 3, 2)
    # k = l * n_sensors + s
    assert np.array_equal(e.H[:, 1, 0, 2, 1], e.transients[(1 * 2 + 0) * 6 + 2 * 2 + 1])


@pytest.mark.parametrize("layout", LAYOUTS)
def test_files_round_trip_every_field_bit_for_bit(layout, tmp_path):
    c = example(layout)
    c.write(tmp_path / "c.h5")
    back = nlos.read_capture(tmp_path / "c.h5")
    assert back.equals(c)
    assert back.to_dict()["H_format"] == c.H_format


def test_a_read_capture_arrives_without_a_copy(tmp_path):
    example("confocal").write(tmp_path / "c.h5")
    c = nlos.read_capture(tmp_path / "c.h5")
    # The library's Vec moved into numpy: the (K, T) array owns no copy made in Python,
    # and H is a view of it.
    assert c.transients.flags.c_contiguous and np.shares_memory(c.H, c.transients)
    # from_arrays on that H takes the same memory back.
    again = nlos.Capture.from_arrays(c.H, sensor_grid_xyz=c.sensor_grid_xyz, delta_t=c.delta_t)
    assert np.shares_memory(again.transients, c.transients)


@pytest.mark.parametrize("layout", LAYOUTS)
def test_ytal_reads_what_nlos_writes_and_nlos_reads_what_ytal_writes(layout, tmp_path):
    tal = pytest.importorskip("tal", reason="SKIPPED: y-tal not installed (pip install -r tools/requirements-ci.txt)")
    c = example(layout)
    c.write(tmp_path / "ours.h5")
    theirs = tal.io.read_capture(str(tmp_path / "ours.h5"))
    # y-tal's object holds our fields.
    assert np.array_equal(theirs.H, c.H) and theirs.H.dtype == np.float32
    assert theirs.H_format.value == c.H_format
    for k in ("sensor_xyz", "laser_xyz", "sensor_grid_xyz", "laser_grid_xyz",
              "sensor_grid_normals", "laser_grid_normals"):
        assert np.array_equal(getattr(theirs, k), c.to_dict()[k]), k
    assert theirs.delta_t == c.delta_t and theirs.t_start == c.t_start
    assert bool(theirs.t_accounts_first_and_last_bounces) == c.t_accounts_first_and_last_bounces
    # ... and back: the object, and y-tal's own file of it.
    assert_same(nlos.Capture.from_tal(theirs), c)
    tal.io.write_capture(str(tmp_path / "theirs.h5"), theirs)
    assert_same(nlos.read_capture(tmp_path / "theirs.h5"), c)


def assert_same(back, c):
    """Every field equal (arrays bit for bit, same shape and dtype); scene_info the same
    document (y-tal keeps it parsed and re-dumps it as YAML, so not the same text)."""
    d, b = c.to_dict(), back.to_dict()
    for k, v in d.items():
        if k == "scene_info":
            continue
        if isinstance(v, np.ndarray):
            assert v.shape == b[k].shape and v.dtype == b[k].dtype and np.array_equal(v, b[k]), k
        else:
            assert v == b[k], k
    if c.scene_info is None:
        assert back.scene_info is None
    else:
        import yaml
        assert yaml.safe_load(back.scene_info) == yaml.safe_load(c.scene_info)


@pytest.mark.parametrize("layout", LAYOUTS)
def test_to_tal_and_from_tal_round_trip(layout, tmp_path):
    tal = pytest.importorskip("tal", reason="SKIPPED: y-tal not installed")
    c = example(layout)
    obj = c.to_tal()
    tal.io.write_capture(str(tmp_path / "t.h5"), obj)
    again = tal.io.read_capture(str(tmp_path / "t.h5"))
    assert_same(nlos.Capture.from_tal(again), c)


def test_real_lct_capture_reads_as_ytal_layout(real_data):
    c = nlos.read_capture(real_data / "lct" / "data_s_u.mat")
    assert c.mode == "confocal" and c.H.ndim == 3 and c.H.shape[1:] == c.sensor_grid
    assert c.H.shape[0] == c.bins and c.H.dtype == np.float32
    assert "confocal" in c.describe()
    assert c.transients.sum() > 0


@pytest.mark.parametrize("name, needles", [
    ("not_a_capture.h5", ["not_a_capture.h5", "not a recognised capture file"]),
    ("truncated.h5", ["truncated.h5"]),
    ("huge_dims.mat", ["huge_dims.mat", "would need", "over the limit"]),
    ("overlong_element.mat", ["overlong_element.mat", "claims 2147483647 bytes but only 88 remain"]),
])
def test_damaged_files_raise_file_error_naming_the_file_and_field(name, needles):
    with pytest.raises(nlos.FileError) as e:
        nlos.read_capture(ROOT / "tests" / "bad" / name)
    for n in needles:
        assert n in str(e.value), str(e.value)
    assert isinstance(e.value, nlos.NlosError)


def test_missing_file_and_bad_arrays_fail_clearly(tmp_path):
    with pytest.raises(nlos.FileError, match="nope.h5"):
        nlos.read_capture(tmp_path / "nope.h5")
    s = grid((3, 2))
    with pytest.raises(ValueError, match="to match sensor_grid_xyz"):
        nlos.Capture.from_arrays(np.zeros((8, 2, 3), np.float32), sensor_grid_xyz=s, delta_t=0.001)
    with pytest.raises(ValueError, match="unit normals"):
        nlos.Capture.from_arrays(np.zeros((8, 3, 2), np.float32), sensor_grid_xyz=s,
                                 sensor_grid_normals=np.zeros((3, 2, 3)), delta_t=0.001)
    with pytest.raises(ValueError, match="time axis"):
        nlos.Capture.from_arrays(np.zeros((8, 3, 2), np.float32), sensor_grid_xyz=s, delta_t=-1.0)
    with pytest.raises(nlos.FileError, match="no_such_dir"):
        example("confocal").write(tmp_path / "no_such_dir" / "c.h5")


def test_the_constructor_checks_what_the_library_checks():
    s = grid((3, 2)).reshape(-1, 3)
    with pytest.raises(ValueError, match="exactly one laser point"):
        nlos.Capture(np.zeros((6, 8)), mode="single_laser", sensor_points=s, laser_points=s[:2], delta_t=0.001)
    with pytest.raises(ValueError, match="5 transients for a confocal capture"):
        nlos.Capture(np.zeros((5, 8)), mode="confocal", sensor_points=s, delta_t=0.001)
    with pytest.raises(ValueError, match="bins must be at least 1"):
        nlos.Capture(np.zeros((6, 0)), mode="confocal", sensor_points=s, delta_t=0.001)
    with pytest.raises(ValueError, match="grid 2x2 does not match 6 points"):
        nlos.Capture(np.zeros((6, 8)), mode="confocal", sensor_points=s, sensor_grid=(2, 2), delta_t=0.001)
    c = nlos.Capture(np.ones((6, 8)), mode="confocal", sensor_points=s, sensor_grid=(3, 2), delta_t=0.001)
    assert c.H.shape == (8, 3, 2) and c.laser_grid == (3, 2)
