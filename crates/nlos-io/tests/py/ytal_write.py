"""Writes a capture with y-tal's own writer (tal.io.write_capture), float32 geometry as
y-tal uses, for nlos-io to read back.

usage: python3 ytal_write.py FILE CASE [gzip|int32]

With int32 the file is written with h5py directly the way other tools (e.g. older
mitransient exports) do: formats as plain int32 scalars, delta_t/t_start as float32
of shape (1,), and no scene_info.
"""
import sys
import numpy as np
import tal
from tal.io.capture_data import NLOSCaptureData
from tal.enums import HFormat, GridFormat
from cases import build

path, case = sys.argv[1], sys.argv[2]
opt = sys.argv[3] if len(sys.argv) > 3 else ''
gzip = opt == 'gzip'
e = build(case)
d = NLOSCaptureData()
d.H = e['H']
d.H_format = HFormat[e['fmt']]
d.sensor_xyz = e['sensor_xyz'].astype(np.float32)
d.laser_xyz = e['laser_xyz'].astype(np.float32)
d.sensor_grid_xyz = e['S'].astype(np.float32)
d.sensor_grid_normals = e['SN'].astype(np.float32)
d.laser_grid_xyz = e['L'].astype(np.float32)
d.laser_grid_normals = e['LN'].astype(np.float32)
fmt = lambda a: GridFormat.X_Y_3 if a.ndim == 3 else GridFormat.N_3
d.sensor_grid_format = fmt(e['S'])
d.laser_grid_format = fmt(e['L'])
d.delta_t = e['delta_t']
d.t_start = e['t_start']
d.t_accounts_first_and_last_bounces = e['legs']
d.scene_info = {'original_format': 'NLOS_IO_TEST', 'note': 'written by y-tal'}
if opt == 'int32':
    import h5py
    with h5py.File(path, 'w') as f:
        f['H'] = d.H
        f['H_format'] = np.int32(d.H_format.value)
        for p in ('sensor', 'laser'):
            f[p + '_xyz'] = getattr(d, p + '_xyz')
            f[p + '_grid_xyz'] = getattr(d, p + '_grid_xyz')
            f[p + '_grid_normals'] = getattr(d, p + '_grid_normals')
            f[p + '_grid_format'] = np.int32(getattr(d, p + '_grid_format').value)
        f['delta_t'] = np.array([d.delta_t], dtype=np.float32)
        f['t_start'] = np.array([d.t_start], dtype=np.float32)
        f['t_accounts_first_and_last_bounces'] = np.bool_(d.t_accounts_first_and_last_bounces)
else:
    tal.io.write_capture(path, d, compression_level=4 if gzip else 0)
print('OK')
