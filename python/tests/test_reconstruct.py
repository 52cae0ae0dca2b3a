"""reconstruct(): every method, the CLI's volume to the bit, errors."""

import h5py
import numpy as np
import pytest

import nlos

TARGET = np.array([0.0, 0.0, 0.3])


@pytest.fixture(scope="module")
def point_capture():
    """An 8 x 8 confocal scan of a 0.5 m wall and one bright point 0.3 m behind its centre
    (nlos-fit's doc example), in photon counts."""
    n, T, dt = 8, 1024, 0.0012
    xs = (np.arange(n) + 0.5) / n * 0.5 - 0.25
    s = np.stack(np.meshgrid(xs, xs, indexing="ij") + [np.zeros((n, n))], axis=-1)
    H = np.zeros((T, n, n), np.float32)
    for ix in range(n):
        for iy in range(n):
            b = int(2 * np.linalg.norm(TARGET - s[ix, iy]) / dt)
            H[b, ix, iy] = 50.0
    return nlos.Capture.from_arrays(H, sensor_grid_xyz=s, delta_t=dt, t_accounts_first_and_last_bounces=False)


BOX = (-0.25, -0.25, 0.1, 0.25, 0.25, 0.5)


@pytest.mark.parametrize("method", nlos.METHODS)
def test_every_method_finds_the_point(point_capture, method):
    kw = {"tv_lambda": 0.0, "iterations": 10} if method == "poisson-tv" else {}
    r = nlos.reconstruct(point_capture, method, resolution=(8, 8, 20), volume=BOX, **kw)
    assert r.volume.shape == (8, 8, 20) and r.volume.dtype == np.float32 and r.method == method
    ix, iy, iz = np.unravel_index(np.argmax(r.volume), r.volume.shape)
    assert abs(r.centres(2)[iz] - 0.3) < 0.03, (method, r.centres(2)[iz])
    assert abs(r.centres(0)[ix]) < 0.1 and abs(r.centres(1)[iy]) < 0.1
    assert r.front.shape == (8, 8) and r.side.shape == (8, 20) and r.top.shape == (20, 8)
    assert r.extent("front") == (0.25, -0.25, -0.25, 0.25)
    d = r.to_dict()
    assert d["method"] == method and isinstance(d["volume"], np.ndarray)


def test_poisson_tv_cross_validates_lambda_by_default(point_capture):
    r = nlos.reconstruct(point_capture, "ptv", resolution=(8, 8, 20), volume=BOX, iterations=5)
    assert r.method == "poisson-tv" and r.report is not None
    assert len(r.report["lambda_search"]) > 1 and r.report["objective"].ndim == 1


@pytest.mark.parametrize("method, extra", [("lct", []), ("pf", ["--cycles", "5"]), ("fbp", [])])
def test_the_volume_is_the_clis_to_the_bit(point_capture, tmp_path, cli, method, extra):
    point_capture.write(tmp_path / "cap.h5")
    cli("reconstruct", tmp_path / "cap.h5", "--method", method, "--resolution", "8,8,20",
        "--volume=" + ",".join(map(str, BOX)), *extra, "-o", tmp_path / "vol.h5")
    kw = {"cycles": 5.0} if method == "pf" else {}
    r = nlos.reconstruct(tmp_path / "cap.h5", method, resolution=(8, 8, 20), volume=BOX, **kw)
    with h5py.File(tmp_path / "vol.h5", "r") as f:
        names = list(f.keys())
        vol = f["volume"][()]
    assert vol.shape == r.volume.shape, names
    assert vol.tobytes() == r.volume.tobytes()


def test_unsuitable_methods_and_parameters_fail_clearly(point_capture):
    with pytest.raises(ValueError, match="method: expected"):
        nlos.reconstruct(point_capture, "magic")
    with pytest.raises(ValueError, match="wavelength and cycles apply to method pf"):
        nlos.reconstruct(point_capture, "lct", cycles=3)
    with pytest.raises(nlos.ReconstructError, match="bin_range"):
        nlos.reconstruct(point_capture, "bp", bins=(10, 5000))
    with pytest.raises(nlos.ReconstructError, match="resolution"):
        nlos.reconstruct(point_capture, "bp", resolution=(0, 8, 8))
    # LCT needs a confocal square grid: a 3 x 2 one is refused with the reason.
    s = point_capture.sensor_grid_xyz[:3, :2]
    small = nlos.Capture.from_arrays(np.ascontiguousarray(point_capture.H[:, :3, :2]), sensor_grid_xyz=s,
                                     delta_t=point_capture.delta_t)
    with pytest.raises(nlos.ReconstructError, match="lct"):
        nlos.reconstruct(small, "lct")
    with pytest.raises(ValueError, match="resolution takes 3 values"):
        nlos.reconstruct(point_capture, "bp", resolution=(8, 8))


def test_real_lct_capture_reconstructs(real_data):
    r = nlos.reconstruct(real_data / "lct" / "data_s_u.mat", "lct", bins=(600, 2048), resolution=(32, 32, 32))
    assert r.volume.shape == (32, 32, 32) and np.isfinite(r.volume).all() and r.volume.max() > 0
