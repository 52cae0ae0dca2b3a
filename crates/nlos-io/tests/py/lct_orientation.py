"""Orientation evidence for nlos-io's LCT importer (not run by the tests).

A numpy port of the authors' cnlos_reconstruction.m (LCT, 16 ps bins, first 600 bins
zeroed) on data_s_u.mat. Writes su_theirs.png (their front view: rows = j downwards,
columns = i decreasing to the right), which reads "SU". See docs/io.md for the
conclusion (x along +i, y along -j, +z towards the scene).

usage: python3 lct_orientation.py path/to/data_s_u.mat [out_dir]
"""
import os
import sys
import numpy as np
import scipy.io as sio
import scipy.sparse as sp
from PIL import Image

r = sio.loadmat(sys.argv[1])['rect_data'].astype(np.float64)
out = sys.argv[2] if len(sys.argv) > 2 else '.'
w = float(sio.loadmat(sys.argv[1])['width'].item())
c, bin_res, N = 3e8, 4e-12, r.shape[0]
r[:, :, :600] = 0
for _ in range(2):  # 16 ps bins, as their K = 2
    r = r[:, :, 0::2] + r[:, :, 1::2]
    bin_res *= 2
M = r.shape[2]
rng = M * c * bin_res
data = np.transpose(r, (2, 1, 0))  # (t, j, i): their permute(rect_data, [3 2 1])
data = data * np.linspace(0, 1, M)[:, None, None] ** 2
x = np.arange(1, M * M + 1)
mtx = sp.csr_matrix((1 / np.sqrt(x), (x - 1, np.ceil(np.sqrt(x)).astype(int) - 1)), shape=(M * M, M))
mtxi = mtx.T.tocsr()
for _ in range(int(round(np.log2(M)))):
    mtx = 0.5 * (mtx[0::2, :] + mtx[1::2, :])
    mtxi = 0.5 * (mtxi[:, 0::2] + mtxi[:, 1::2])
slope = w / rng
xs = np.linspace(-1, 1, 2 * N)
zs = np.linspace(0, 2, 2 * M)
gz, gy, gx = np.meshgrid(zs, xs, xs, indexing='ij')
psf = np.abs((4 * slope) ** 2 * (gx ** 2 + gy ** 2) - gz)
psf = (psf == psf.min(axis=0, keepdims=True)).astype(float)
psf = psf / psf[:, N, N].sum()
psf = psf / np.linalg.norm(psf)
psf = np.roll(psf, (0, N, N), axis=(0, 1, 2))
fpsf = np.fft.fftn(psf)
invpsf = np.conj(fpsf) / (np.abs(fpsf) ** 2 + 1 / 8e-1)
td = np.zeros((2 * M, 2 * N, 2 * N))
td[:M, :N, :N] = (mtx @ data.reshape(M, -1)).reshape(M, N, N)
tv = np.fft.ifftn(np.fft.fftn(td) * invpsf)[:M, :N, :N]
vol = np.maximum(np.real((mtxi @ tv.reshape(M, -1)).reshape(M, N, N)), 0)
front = vol.max(axis=0)  # (j, i)
img = front[:, ::-1]  # their front view: rows j, columns flipped i
img = (255 * img / img.max()).astype(np.uint8)
Image.fromarray(img).resize((256, 256), Image.NEAREST).save(os.path.join(out, 'su_theirs.png'))
print('wrote', os.path.join(out, 'su_theirs.png'))
