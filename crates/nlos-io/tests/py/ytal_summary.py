"""Reads FILE with tal.io.read_capture and prints a few numbers for the Rust test.

usage: python3 ytal_summary.py FILE IX IY
prints: shape=<T,Sx,Sy> format=<H_format name> sum=<H sum> col=<H[:, IX, IY].sum()>
        delta_t=<> t_start=<> legs=<bool> x=<sensor_grid_xyz[IX, IY, 0]> y=<...[1]>
"""
import sys
import numpy as np
import tal

d = tal.io.read_capture(sys.argv[1])
ix, iy = int(sys.argv[2]), int(sys.argv[3])
H = np.asarray(d.H, dtype=np.float64)
print('shape=%s format=%s sum=%r col=%r delta_t=%r t_start=%r legs=%s x=%r y=%r' % (
    ','.join(map(str, H.shape)), d.H_format.name, float(H.sum()), float(H[:, ix, iy].sum()),
    float(d.delta_t), float(d.t_start), bool(d.t_accounts_first_and_last_bounces),
    float(d.sensor_grid_xyz[ix, iy, 0]), float(d.sensor_grid_xyz[ix, iy, 1])))
