"""Captures: transients on a time axis with the scan geometry, as numpy arrays.

A :class:`Capture` holds its samples transient-major, ``transients[k, t]`` (the Rust
library's own layout: a capture read or rendered by nlos arrives without a copy), and
shows them as y-tal does, ``H`` time-major with the scan grid's shape: ``(T, Sx, Sy)``,
``(T, Si)``, ``(T, Lx, Ly, Sx, Sy)`` or ``(T, Li, Si)``. ``H`` is a view of
``transients`` (not C-contiguous; ``np.ascontiguousarray(c.H)`` copies it when a
library needs that). Times are metres of optical path, as in y-tal.
"""

from __future__ import annotations

import json
import os
from typing import Any, Dict, Optional, Tuple, Union

import numpy as np

from . import _native

PathLike = Union[str, "os.PathLike[str]"]

#: y-tal's ``HFormat`` values.
H_FORMATS = {"T_Sx_Sy": 1, "T_Lx_Ly_Sx_Sy": 2, "T_Si": 3, "T_Li_Si": 4}
#: y-tal's ``GridFormat`` values.
GRID_FORMATS = {"N_3": 1, "X_Y_3": 2}
MODES = ("confocal", "exhaustive", "single_laser")


def _points(a: Any, name: str) -> np.ndarray:
    p = np.asarray(a, dtype=np.float64)
    if p.ndim == 1 and p.shape == (3,):
        p = p.reshape(1, 3)
    if p.ndim < 2 or p.shape[-1] != 3:
        raise ValueError(f"{name}: expected (N, 3) or (X, Y, 3) coordinates, got shape {p.shape}")
    return p


def _grid_of(p: np.ndarray) -> Optional[Tuple[int, int]]:
    return (int(p.shape[0]), int(p.shape[1])) if p.ndim == 3 else None


def _normals(n: Any, count: int, name: str) -> np.ndarray:
    """Unit normals for ``count`` points: ``None`` is +z; one normal is shared by all."""
    if n is None:
        return np.tile([0.0, 0.0, 1.0], (count, 1))
    v = _points(n, name).reshape(-1, 3)
    if v.shape[0] == 1:
        v = np.tile(v, (count, 1))
    if v.shape[0] != count:
        raise ValueError(f"{name}: {v.shape[0]} normals for {count} points")
    length = np.linalg.norm(v, axis=1)
    bad = ~(np.isfinite(length) & (np.abs(length - 1.0) < 1e-3))
    if bad.any():
        i = int(np.argmax(bad))
        raise ValueError(f"{name}: expected unit normals, found length {length[i]} at point {i}")
    # float32 files carry ~1e-7 of length error; the library wants unit length.
    return np.ascontiguousarray(v / length[:, None])


def _same_points(a: np.ndarray, b: np.ndarray) -> bool:
    # as nlos-io's reader: within 1e-6 relative
    return a.shape == b.shape and bool(
        np.all(np.abs(a - b).max(axis=1) <= 1e-6 * (1.0 + np.abs(a).max(axis=1)))
    )


class Capture:
    """A capture: ``transients[k, t]`` with the scan points and the time axis.

    Build one with :meth:`from_arrays` (y-tal's fields), :func:`nlos.read_capture`,
    :meth:`from_tal`, or the constructor (the library's fields, transient-major).

    Attributes:
        mode: ``"confocal"``, ``"exhaustive"`` (every laser x every sensor point,
            ``k = l * n_sensors + s``) or ``"single_laser"``.
        transients: float32 ``(K, T)``, C-contiguous.
        laser_origin, sensor_origin: float64 ``(3,)``, the devices (y-tal's
            ``laser_xyz``, ``sensor_xyz``).
        laser_points, laser_normals, sensor_points, sensor_normals: float64 ``(N, 3)``
            on the relay wall, grids in ``ix * ny + iy`` order.
        laser_grid, sensor_grid: ``(nx, ny)`` or ``None``.
        delta_t, t_start: bin width and start of bin 0, metres of optical path.
        t_accounts_first_and_last_bounces: whether times include the device legs
            ``|l - o|`` and ``|d - s|``.
        scene_info: provenance text (y-tal's YAML; the scene JSON of a render) or ``None``.
    """

    def __init__(
        self,
        transients: Any,
        *,
        mode: str,
        sensor_points: Any,
        delta_t: float,
        sensor_normals: Any = None,
        sensor_grid: Optional[Tuple[int, int]] = None,
        laser_points: Any = None,
        laser_normals: Any = None,
        laser_grid: Optional[Tuple[int, int]] = None,
        laser_origin: Any = (0.0, 0.0, 0.0),
        sensor_origin: Any = (0.0, 0.0, 0.0),
        t_start: float = 0.0,
        t_accounts_first_and_last_bounces: bool = True,
        scene_info: Optional[str] = None,
    ) -> None:
        if mode not in MODES:
            raise ValueError(f"mode: expected one of {MODES}, got {mode!r}")
        self.mode = mode
        self.transients = np.ascontiguousarray(transients, dtype=np.float32)
        if self.transients.ndim != 2:
            raise ValueError(f"transients: expected (K, T), got shape {self.transients.shape}")
        self.sensor_points = np.ascontiguousarray(_points(sensor_points, "sensor_points").reshape(-1, 3))
        self.sensor_normals = _normals(sensor_normals, len(self.sensor_points), "sensor_normals")
        self.sensor_grid = None if sensor_grid is None else (int(sensor_grid[0]), int(sensor_grid[1]))
        if laser_points is None:
            if mode != "confocal":
                raise ValueError("laser_points: needed unless the mode is confocal")
            laser_points, laser_normals, laser_grid = (
                self.sensor_points, self.sensor_normals, self.sensor_grid)
        self.laser_points = np.ascontiguousarray(_points(laser_points, "laser_points").reshape(-1, 3))
        self.laser_normals = _normals(laser_normals, len(self.laser_points), "laser_normals")
        self.laser_grid = None if laser_grid is None else (int(laser_grid[0]), int(laser_grid[1]))
        self.laser_origin = np.asarray(laser_origin, dtype=np.float64).reshape(3)
        self.sensor_origin = np.asarray(sensor_origin, dtype=np.float64).reshape(3)
        self.delta_t = float(delta_t)
        self.t_start = float(t_start)
        self.t_accounts_first_and_last_bounces = bool(t_accounts_first_and_last_bounces)
        self.scene_info = scene_info
        _native.check_capture(self._native())

    # -- the native dict (python/src/capture.rs) ---------------------------------------

    def _native(self) -> Dict[str, Any]:
        return {
            "mode": self.mode,
            "data": self.transients,
            "laser_origin": self.laser_origin,
            "sensor_origin": self.sensor_origin,
            "laser_points": self.laser_points,
            "laser_normals": self.laser_normals,
            "laser_grid": self.laser_grid,
            "sensor_points": self.sensor_points,
            "sensor_normals": self.sensor_normals,
            "sensor_grid": self.sensor_grid,
            "bin_width_m": self.delta_t,
            "t_start_m": self.t_start,
            "includes_device_legs": self.t_accounts_first_and_last_bounces,
            "scene_info": self.scene_info,
        }

    @classmethod
    def _from_native(cls, d: Dict[str, Any]) -> "Capture":
        c = cls.__new__(cls)
        c.mode = d["mode"]
        c.transients = d["data"]
        for side in ("laser", "sensor"):
            setattr(c, f"{side}_points", d[f"{side}_points"])
            setattr(c, f"{side}_normals", d[f"{side}_normals"])
            setattr(c, f"{side}_grid", d[f"{side}_grid"])
        c.laser_origin = d["laser_origin"]
        c.sensor_origin = d["sensor_origin"]
        c.delta_t = d["bin_width_m"]
        c.t_start = d["t_start_m"]
        c.t_accounts_first_and_last_bounces = d["includes_device_legs"]
        c.scene_info = d["scene_info"]
        return c

    # -- shape ----------------------------------------------------------------------------

    @property
    def n_transients(self) -> int:
        return int(self.transients.shape[0])

    @property
    def bins(self) -> int:
        return int(self.transients.shape[1])

    @property
    def times(self) -> np.ndarray:
        """Start of each bin, metres of optical path (``t_start + t * delta_t``)."""
        return self.t_start + self.delta_t * np.arange(self.bins)

    def _layout(self) -> Tuple[str, Tuple[int, ...], bool]:
        """y-tal's H format, H's spatial shape, and whether the points are written as grids."""
        if self.mode in ("confocal", "single_laser"):
            if self.sensor_grid is not None:
                return "T_Sx_Sy", self.sensor_grid, True
            return "T_Si", (len(self.sensor_points),), True
        if self.laser_grid is not None and self.sensor_grid is not None:
            return "T_Lx_Ly_Sx_Sy", self.laser_grid + self.sensor_grid, True
        return "T_Li_Si", (len(self.laser_points), len(self.sensor_points)), False

    @property
    def H(self) -> np.ndarray:
        """The transients time-major as y-tal holds them, a view of ``transients``."""
        _, spatial, _ = self._layout()
        return self.transients.T.reshape((self.bins,) + tuple(spatial))

    @property
    def H_format(self) -> int:
        """y-tal's ``HFormat`` value (1 = T_Sx_Sy, 2 = T_Lx_Ly_Sx_Sy, 3 = T_Si, 4 = T_Li_Si)."""
        return H_FORMATS[self._layout()[0]]

    def _grid_field(self, side: str, what: str) -> np.ndarray:
        pts = getattr(self, f"{side}_{what}")
        grid = getattr(self, f"{side}_grid")
        if self._layout()[2] and grid is not None:
            return pts.reshape(grid + (3,))
        return pts

    @property
    def sensor_xyz(self) -> np.ndarray:
        return self.sensor_origin

    @property
    def laser_xyz(self) -> np.ndarray:
        return self.laser_origin

    @property
    def sensor_grid_xyz(self) -> np.ndarray:
        """Sensor points ``(Sx, Sy, 3)`` or ``(N, 3)``, as y-tal stores them."""
        return self._grid_field("sensor", "points")

    @property
    def sensor_grid_normals(self) -> np.ndarray:
        return self._grid_field("sensor", "normals")

    @property
    def laser_grid_xyz(self) -> np.ndarray:
        return self._grid_field("laser", "points")

    @property
    def laser_grid_normals(self) -> np.ndarray:
        return self._grid_field("laser", "normals")

    @property
    def sensor_grid_format(self) -> int:
        return GRID_FORMATS["X_Y_3" if self.sensor_grid_xyz.ndim == 3 else "N_3"]

    @property
    def laser_grid_format(self) -> int:
        return GRID_FORMATS["X_Y_3" if self.laser_grid_xyz.ndim == 3 else "N_3"]

    # -- y-tal's fields -------------------------------------------------------------------

    @classmethod
    def from_arrays(
        cls,
        H: Any,
        *,
        sensor_grid_xyz: Any,
        delta_t: float,
        H_format: Any = None,
        sensor_grid_normals: Any = None,
        laser_grid_xyz: Any = None,
        laser_grid_normals: Any = None,
        sensor_xyz: Any = (0.0, 0.0, 0.0),
        laser_xyz: Any = (0.0, 0.0, 0.0),
        t_start: float = 0.0,
        t_accounts_first_and_last_bounces: bool = True,
        scene_info: Any = None,
    ) -> "Capture":
        """A capture from y-tal's fields, read as nlos-io reads a y-tal file.

        ``H_format`` may be an int, y-tal's enum or ``None`` (then from ``H.ndim``: 2 is
        T_Si, 3 T_Sx_Sy, 5 T_Lx_Ly_Sx_Sy). A T_Sx_Sy / T_Si capture is confocal when the
        laser points are the sensor points (or absent), single-laser with one laser point.
        ``scene_info`` may be text or a dict (y-tal's parsed YAML; kept as JSON text).
        ``H`` is copied only when it is not a transposed view of transient-major data.
        """
        H = np.asarray(H)
        if H.ndim < 2:
            raise ValueError(f"H: expected at least 2 dimensions (T, ...), got shape {H.shape}")
        fmt = getattr(H_format, "value", H_format)
        if fmt is None or (isinstance(fmt, (int, np.integer)) and int(fmt) == 0):
            fmt = {2: 3, 3: 1, 5: 2}.get(H.ndim)
            if fmt is None:
                raise ValueError(f"H_format: unknown, and H of shape {H.shape} does not tell")
        fmt = int(np.asarray(fmt).reshape(-1)[0])
        names = {v: k for k, v in H_FORMATS.items()}
        if fmt not in names:
            raise ValueError(f"H_format: expected a y-tal HFormat (1-4), got {fmt}")
        sensors = _points(sensor_grid_xyz, "sensor_grid_xyz")
        lasers = sensors if laser_grid_xyz is None else _points(laser_grid_xyz, "laser_grid_xyz")
        if laser_grid_xyz is None:
            laser_grid_normals = sensor_grid_normals
        sgrid, lgrid = _grid_of(sensors), _grid_of(lasers)
        s_flat, l_flat = sensors.reshape(-1, 3), lasers.reshape(-1, 3)
        spatial = tuple(H.shape[1:])
        if names[fmt] in ("T_Sx_Sy", "T_Si"):
            if names[fmt] == "T_Sx_Sy" and sgrid is None:
                raise ValueError("sensor_grid_xyz: a sensor grid (Sx, Sy, 3) is needed for T_Sx_Sy")
            want = sgrid if names[fmt] == "T_Sx_Sy" else (len(s_flat),)
            if spatial != tuple(want):
                raise ValueError(f"H: expected shape (T, {tuple(want)}) to match sensor_grid_xyz, got {H.shape}")
            if _same_points(l_flat, s_flat):
                mode = "confocal"
            elif len(l_flat) == 1:
                mode = "single_laser"
            else:
                raise ValueError(
                    f"laser_grid_xyz: expected one laser point or the sensor points (confocal), "
                    f"got {len(l_flat)} laser points paired with {len(s_flat)} different sensor points")
        else:
            if names[fmt] == "T_Lx_Ly_Sx_Sy":
                if sgrid is None or lgrid is None:
                    raise ValueError("laser and sensor grids (X, Y, 3) are needed for T_Lx_Ly_Sx_Sy")
                want = lgrid + sgrid
            else:
                want = (len(l_flat), len(s_flat))
            if spatial != tuple(want):
                raise ValueError(f"H: expected shape (T, {tuple(want)}) to match the laser and sensor grids, got {H.shape}")
            mode = "exhaustive"
        T = H.shape[0]
        transients = H.reshape(T, -1).T
        if isinstance(scene_info, dict):
            scene_info = json.dumps(scene_info)
        elif isinstance(scene_info, bytes):
            scene_info = scene_info.decode("utf-8")
        elif scene_info is not None and not isinstance(scene_info, str):
            scene_info = None  # h5py.Empty and the like
        return cls(
            transients,
            mode=mode,
            sensor_points=s_flat,
            sensor_normals=sensor_grid_normals,
            sensor_grid=sgrid,
            laser_points=s_flat if mode == "confocal" else l_flat,
            laser_normals=sensor_grid_normals if mode == "confocal" else laser_grid_normals,
            laser_grid=sgrid if mode == "confocal" else lgrid,
            laser_origin=laser_xyz,
            sensor_origin=sensor_xyz,
            delta_t=float(np.asarray(delta_t).reshape(-1)[0]),
            t_start=float(np.asarray(t_start).reshape(-1)[0]),
            t_accounts_first_and_last_bounces=bool(np.asarray(t_accounts_first_and_last_bounces).reshape(-1)[0]),
            scene_info=scene_info,
        )

    def to_dict(self) -> Dict[str, Any]:
        """y-tal's fields (numpy arrays, ints for the enums), plus ``mode``."""
        return {
            "H": self.H,
            "H_format": self.H_format,
            "sensor_xyz": self.sensor_xyz,
            "sensor_grid_xyz": self.sensor_grid_xyz,
            "sensor_grid_normals": self.sensor_grid_normals,
            "sensor_grid_format": self.sensor_grid_format,
            "laser_xyz": self.laser_xyz,
            "laser_grid_xyz": self.laser_grid_xyz,
            "laser_grid_normals": self.laser_grid_normals,
            "laser_grid_format": self.laser_grid_format,
            "delta_t": self.delta_t,
            "t_start": self.t_start,
            "t_accounts_first_and_last_bounces": self.t_accounts_first_and_last_bounces,
            "scene_info": self.scene_info,
            "mode": self.mode,
        }

    @classmethod
    def from_tal(cls, data: Any) -> "Capture":
        """From y-tal's ``NLOSCaptureData`` (``tal.io.read_capture``)."""
        def get(name: str, default: Any = None) -> Any:
            v = getattr(data, name, None)
            return default if v is None or type(v).__name__ == "Empty" else v
        return cls.from_arrays(
            get("H"),
            H_format=get("H_format"),
            sensor_grid_xyz=get("sensor_grid_xyz"),
            sensor_grid_normals=get("sensor_grid_normals"),
            laser_grid_xyz=get("laser_grid_xyz"),
            laser_grid_normals=get("laser_grid_normals"),
            sensor_xyz=get("sensor_xyz", (0.0, 0.0, 0.0)),
            laser_xyz=get("laser_xyz", (0.0, 0.0, 0.0)),
            delta_t=get("delta_t"),
            t_start=get("t_start", 0.0),
            t_accounts_first_and_last_bounces=get("t_accounts_first_and_last_bounces", True),
            scene_info=get("scene_info"),
        )

    def to_tal(self) -> Any:
        """As y-tal's ``NLOSCaptureData`` (needs y-tal); ``tal.io.write_capture`` writes it.

        ``scene_info`` becomes the dict y-tal keeps (the text parsed as YAML, of which
        JSON is a subset); text that is not a mapping is kept under ``{"text": ...}``.
        """
        import yaml
        from tal.enums import GridFormat, HFormat
        from tal.io.capture_data import NLOSCaptureData

        d = NLOSCaptureData()
        d.H = np.ascontiguousarray(self.H)
        d.H_format = HFormat(self.H_format)
        d.sensor_xyz = self.sensor_xyz.copy()
        d.sensor_grid_xyz = self.sensor_grid_xyz.copy()
        d.sensor_grid_normals = self.sensor_grid_normals.copy()
        d.sensor_grid_format = GridFormat(self.sensor_grid_format)
        d.laser_xyz = self.laser_xyz.copy()
        d.laser_grid_xyz = self.laser_grid_xyz.copy()
        d.laser_grid_normals = self.laser_grid_normals.copy()
        d.laser_grid_format = GridFormat(self.laser_grid_format)
        d.delta_t = self.delta_t
        d.t_start = self.t_start
        d.t_accounts_first_and_last_bounces = self.t_accounts_first_and_last_bounces
        if self.scene_info is not None:
            info = yaml.safe_load(self.scene_info)
            d.scene_info = info if isinstance(info, dict) else {"text": self.scene_info}
        return d

    # -- files and checks -----------------------------------------------------------------

    def write(self, path: PathLike) -> None:
        """Writes y-tal 0.20's HDF5 layout (atomically); ``tal.io.read_capture`` reads it."""
        _native.write_capture(os.fspath(path), self._native())

    def describe(self) -> str:
        """The summary ``nlos info`` prints."""
        return str(_native.describe(self._native()))

    def equals(self, other: "Capture") -> bool:
        """Same mode, geometry, time axis, samples (bit for bit) and scene_info."""
        a, b = self.to_dict(), other.to_dict()
        for k, v in a.items():
            w = b[k]
            if isinstance(v, np.ndarray):
                if not (v.shape == w.shape and v.dtype == np.asarray(w).dtype and np.array_equal(v, w)):
                    return False
            elif v != w:
                return False
        return True

    def __repr__(self) -> str:
        return (f"Capture({self.mode}, {self.n_transients} transients x {self.bins} bins, "
                f"H {self.H.shape}, delta_t {self.delta_t:.6g} m)")
