"""Test captures shared by the Rust tests (tests/common/mod.rs builds the same ones).

Every value is a formula of the transient index k and the bin t, so both sides can
check every element without exchanging data files.
"""
import numpy as np

CASES = {
    # name: (H_format, T, laser shape, sensor shape, confocal, delta_t, t_start, legs)
    'confocal_grid': ('T_Sx_Sy', 50, (4, 3), (4, 3), True, 0.003, 0.75, True),
    'confocal_list': ('T_Si', 30, (6,), (6,), True, 0.0012, 0.0, False),
    'single_list': ('T_Si', 40, (1,), (5,), False, 0.0025, 0.1, False),
    'single_grid': ('T_Sx_Sy', 24, (1, 1), (3, 5), False, 0.001, 0.0, True),
    'exhaustive_grid': ('T_Lx_Ly_Sx_Sy', 20, (2, 2), (3, 2), False, 0.002, 1.5, True),
    'exhaustive_list': ('T_Li_Si', 16, (3,), (4,), False, 0.004, 0.2, False),
}

SCENE_INFO = '{"original_format": "NLOS_IO_TEST", "note": "k*31+t*7 mod 97 / 4"}'


def value(k, t):
    return ((k * 31 + t * 7) % 97) * 0.25


def sensor_point(i):
    return (0.01 * i - 0.2, 0.02 * (i % 3), 0.001 * i)


def laser_point(j):
    return (0.015 * j + 0.1, -0.01 * j, 0.0)


def normal(i):
    n = np.array([0.1 * (i % 2), 0.0, 1.0])
    return n / np.linalg.norm(n)


def build(case):
    fmt, T, lshape, sshape, confocal, delta_t, t_start, legs = CASES[case]
    ns = int(np.prod(sshape))
    nl = int(np.prod(lshape))
    S = np.array([sensor_point(i) for i in range(ns)]).reshape(sshape + (3,))
    SN = np.array([normal(i) for i in range(ns)]).reshape(sshape + (3,))
    if confocal:
        L, LN = S.copy(), SN.copy()
    else:
        L = np.array([laser_point(j) for j in range(nl)]).reshape(lshape + (3,))
        LN = np.array([normal(j + 1) for j in range(nl)]).reshape(lshape + (3,))
    nk = ns * (1 if fmt in ('T_Sx_Sy', 'T_Si') else nl)
    spatial = sshape if fmt in ('T_Sx_Sy', 'T_Si') else lshape + sshape
    k = np.arange(nk)[None, :]
    t = np.arange(T)[:, None]
    H = (((k * 31 + t * 7) % 97) * 0.25).astype(np.float32).reshape((T,) + spatial)
    return dict(fmt=fmt, H=H, S=S, SN=SN, L=L, LN=LN, delta_t=delta_t, t_start=t_start, legs=legs,
                laser_xyz=np.array([0.1, 0.2, 1.5]), sensor_xyz=np.array([-0.1, 0.2, 1.5]))
