"""Reads a capture written by nlos-io with y-tal's own reader and checks every field.

usage: python3 ytal_read.py FILE CASE   (prints OK, or raises)
"""
import sys
import numpy as np
import h5py
import tal
from tal.enums import HFormat, GridFormat
from cases import build, SCENE_INFO

path, case = sys.argv[1], sys.argv[2]
e = build(case)
d = tal.io.read_capture(path)

assert d.H_format == HFormat[e['fmt']], (d.H_format, e['fmt'])
assert d.H.dtype == np.float32, d.H.dtype
assert d.H.shape == e['H'].shape, (d.H.shape, e['H'].shape)
assert np.array_equal(d.H, e['H']), 'H differs'
for name, got, want in [('sensor_grid_xyz', d.sensor_grid_xyz, e['S']),
                        ('sensor_grid_normals', d.sensor_grid_normals, e['SN']),
                        ('laser_grid_xyz', d.laser_grid_xyz, e['L']),
                        ('laser_grid_normals', d.laser_grid_normals, e['LN']),
                        ('sensor_xyz', d.sensor_xyz, e['sensor_xyz']),
                        ('laser_xyz', d.laser_xyz, e['laser_xyz'])]:
    got = np.asarray(got)
    assert got.shape == want.shape, (name, got.shape, want.shape)
    assert np.allclose(got, want, rtol=0, atol=1e-12), (name, got, want)
grid_fmt = lambda a: GridFormat.X_Y_3 if a.ndim == 3 else GridFormat.N_3
assert d.sensor_grid_format == grid_fmt(e['S']), d.sensor_grid_format
assert d.laser_grid_format == grid_fmt(e['L']), d.laser_grid_format
assert float(d.delta_t) == e['delta_t'], d.delta_t
assert float(d.t_start) == e['t_start'], d.t_start
assert d.t_accounts_first_and_last_bounces == e['legs'], d.t_accounts_first_and_last_bounces
assert isinstance(d.t_accounts_first_and_last_bounces, (bool, np.bool_)), type(d.t_accounts_first_and_last_bounces)
assert d.scene_info == {'original_format': 'NLOS_IO_TEST', 'note': 'k*31+t*7 mod 97 / 4'}, d.scene_info
if e['fmt'] in ('T_Sx_Sy', 'T_Si'):
    assert d.is_confocal() == (case.startswith('confocal')), 'is_confocal'

# The on-disk datatypes are the ones y-tal's own writer produces.
f = h5py.File(path, 'r')
assert f['H'].dtype == np.float32
for k in ('H_format', 'sensor_grid_format', 'laser_grid_format'):
    assert h5py.check_enum_dtype(f[k].dtype) is not None and f[k].dtype.base == np.int32, (k, f[k].dtype)
    assert f[k].shape == (1,), (k, f[k].shape)
assert f['t_accounts_first_and_last_bounces'].dtype == np.bool_, f['t_accounts_first_and_last_bounces'].dtype
assert f['t_accounts_first_and_last_bounces'].shape == ()
assert f['delta_t'].shape == () and f['delta_t'].dtype == np.float64
assert h5py.check_string_dtype(f['scene_info'].dtype) is not None
print('OK')
