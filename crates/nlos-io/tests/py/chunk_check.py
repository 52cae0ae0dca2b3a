"""Checks chunked files of nlos_io::h5stream against nlos_io::hdf5::write_capture's
(hdf5-pure, contiguous) for the same capture, with h5py (libhdf5) and y-tal:

- the same datasets with the same dtypes, shapes and values (H bit for bit);
- H's chunk shape (`dset.chunks`), filters (`dset.compression`, `compression_opts`,
  `dset.shuffle`) and chunk count (`get_num_chunks`, which walks the B-tree) are the
  expected ones, and every chunk's index entry (`get_chunk_info`) is in k order;
- partial reads (hyperslabs across chunk boundaries, single bins, strided and
  point selections) equal the in-memory file's;
- y-tal's `tal.io.read_capture` passes tests/py/ytal_read.py's field checks.

usage: python3 chunk_check.py SPEC.json   where SPEC is a list of
  {"file": ..., "mem": ..., "case": ... or null, "chunks": [...], "compression": null
   or level, "shuffle": bool, "num_chunks": n}
prints ALL OK, or raises.
"""
import json
import os
import runpy
import sys
import h5py
import numpy as np

here = os.path.dirname(os.path.abspath(__file__))
specs = json.load(open(sys.argv[1]))


def describe(ds):
    dt = ds.dtype
    return (ds.shape, dt.str if dt.kind != 'O' else 'O', h5py.check_enum_dtype(dt),
            h5py.check_string_dtype(dt), ds.id.get_type().get_class())


rng = np.random.default_rng(7)
for sp in specs:
    s = h5py.File(sp['file'], 'r')
    m = h5py.File(sp['mem'], 'r')
    tag = os.path.basename(sp['file'])
    assert sorted(s.keys()) == sorted(m.keys()), (tag, sorted(s.keys()), sorted(m.keys()))
    for name in m.keys():
        a, b = s[name], m[name]
        assert describe(a) == describe(b), (tag, name, describe(a), describe(b))
        va, vb = a[()], b[()]
        if isinstance(vb, np.ndarray) and vb.dtype.kind == 'f':
            assert va.dtype == vb.dtype, (tag, name)
            assert np.array_equal(va.view(np.uint32 if va.itemsize == 4 else np.uint64),
                                  vb.view(np.uint32 if vb.itemsize == 4 else np.uint64)), (tag, name)
        else:
            assert type(va) is type(vb) and np.all(va == vb), (tag, name, va, vb)
    H, Hm = s['H'], m['H']
    assert H.chunks == tuple(sp['chunks']), (tag, H.chunks, sp['chunks'])
    assert m['H'].chunks is None
    if sp['compression'] is None:
        assert H.compression is None, (tag, H.compression)
    else:
        assert H.compression == 'gzip' and H.compression_opts == sp['compression'], \
            (tag, H.compression, H.compression_opts)
    assert H.shuffle == sp['shuffle'], (tag, H.shuffle)
    nch = H.id.get_num_chunks()
    assert nch == sp['num_chunks'], (tag, nch, sp['num_chunks'])
    # Every chunk is indexed, in the order of its offset (= the order of k), and the
    # chunks tile the file without overlap.
    infos = [H.id.get_chunk_info(i) for i in range(nch)]
    offs = [tuple(int(x) for x in c.chunk_offset) for c in infos]
    assert offs == sorted(offs), (tag, 'chunk offsets out of order')
    spans = sorted((c.byte_offset, c.size) for c in infos)
    for (a0, n0), (a1, _) in zip(spans, spans[1:]):
        assert a0 + n0 <= a1, (tag, 'chunks overlap')
    assert all(c.filter_mask == 0 for c in infos)
    # Partial reads.
    full = Hm[()]
    T = full.shape[0]
    for _ in range(40):
        sl = []
        for d in full.shape:
            a = int(rng.integers(0, d))
            b = int(rng.integers(a + 1, d + 1))
            step = int(rng.integers(1, 3))
            sl.append(slice(a, b, step))
        sl = tuple(sl)
        assert np.array_equal(H[sl], full[sl]), (tag, sl)
    t = int(rng.integers(0, T))
    assert np.array_equal(H[t], full[t]), (tag, 'bin', t)
    idx = tuple(int(rng.integers(0, d)) for d in full.shape[1:])
    assert np.array_equal(H[(slice(None),) + idx], full[(slice(None),) + idx]), (tag, idx)
    s.close()
    m.close()
    if sp.get('case'):
        sys.argv = ['ytal_read.py', sp['file'], sp['case']]
        runpy.run_path(os.path.join(here, 'ytal_read.py'), run_name='__main__')
print('ALL OK')
