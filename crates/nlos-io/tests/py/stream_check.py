"""Checks files of nlos_io::h5stream against nlos_io::hdf5::write_capture's (hdf5-pure)
for the same capture: h5py sees the same datasets with the same dtypes, shapes and values,
and y-tal's reader accepts the streamed file (tests/py/ytal_read.py's checks).

usage: python3 stream_check.py DIR CASE...   (reads DIR/CASE.stream.h5, DIR/CASE.mem.h5;
prints OK, or raises)
"""
import os
import runpy
import sys
import h5py
import numpy as np

here = os.path.dirname(os.path.abspath(__file__))
folder, cases = sys.argv[1], sys.argv[2:]


def describe(ds):
    dt = ds.dtype
    return (ds.shape, dt.str if dt.kind != 'O' else 'O', h5py.check_enum_dtype(dt),
            h5py.check_string_dtype(dt), ds.id.get_type().get_class())


for case in cases:
    s = h5py.File(os.path.join(folder, case + '.stream.h5'), 'r')
    m = h5py.File(os.path.join(folder, case + '.mem.h5'), 'r')
    assert sorted(s.keys()) == sorted(m.keys()), (case, sorted(s.keys()), sorted(m.keys()))
    for name in m.keys():
        a, b = s[name], m[name]
        assert describe(a) == describe(b), (case, name, describe(a), describe(b))
        va, vb = a[()], b[()]
        if isinstance(vb, np.ndarray) and vb.dtype.kind == 'f':
            assert np.array_equal(va, vb) and va.dtype == vb.dtype, (case, name)
        else:
            assert type(va) is type(vb) and np.all(va == vb), (case, name, va, vb)
    s.close()
    m.close()
    sys.argv = ['ytal_read.py', os.path.join(folder, case + '.stream.h5'), case]
    runpy.run_path(os.path.join(here, 'ytal_read.py'), run_name='__main__')
print('ALL OK')
