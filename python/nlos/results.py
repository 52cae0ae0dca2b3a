"""Plain result objects: numpy fields, a ``to_dict()`` each."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional, Tuple, Union

import numpy as np

from .capture import Capture

PathLike = Union[str, "os.PathLike[str]"]


def _plain(v: Any) -> Any:
    if isinstance(v, Capture):
        return v.to_dict()
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    return v


def _floats(values: List[Optional[float]]) -> np.ndarray:
    """A float64 array, NaN where the library said ``None`` (null in its JSON)."""
    return np.array([np.nan if v is None else v for v in values], dtype=np.float64)


@dataclass
class RenderResult:
    """What :func:`nlos.render` returns (``nlos render``'s files, in memory).

    Attributes:
        expected: the sensor's expectation tau * j + b (Eq. S18 without the Poisson draw),
            ``nlos render``'s main capture, bit for bit; its ``scene_info`` is the scene text.
        transient: tau of Eq. S13 with Gamma applied, before the sensor.
        counts: one Poisson draw of ``expected`` when the sensor has ``poisson: true``.
        direct, direct_counts: the direct wall returns o -> l -> d (when the scene asks).
        three_bounce, std_error, total_std_error: Monte Carlo extras, else ``None``.
        stats: ray counts, energies, seconds, threads, seed, method.
        notes: what a calibration could not apply.
    """

    expected: Capture
    transient: Capture
    counts: Optional[Capture] = None
    direct: Optional[Capture] = None
    direct_counts: Optional[Capture] = None
    three_bounce: Optional[Capture] = None
    std_error: Optional[Capture] = None
    total_std_error: Optional[np.ndarray] = None
    stats: Dict[str, Any] = field(default_factory=dict)
    notes: List[str] = field(default_factory=list)

    def to_dict(self) -> Dict[str, Any]:
        return {k: _plain(getattr(self, k)) for k in self.__dataclass_fields__}


@dataclass
class Reconstruction:
    """What :func:`nlos.reconstruct` returns.

    The volume is in the wall frame (metres): x, y over the relay wall, z the depth into
    the hidden scene; ``volume[ix, iy, iz]`` is the voxel centred at
    ``bbox_min + (i + 1/2) * (bbox_max - bbox_min) / dims``.

    ``front``, ``side``, ``top`` are the maximum-intensity projections ``nlos reconstruct``
    writes as PNG, drawn as seen from the wall looking into the scene (+y up, so +x to the
    left); ``depth`` is the z (m) of each column's brightest voxel, NaN where the column
    stays under 10 % of the maximum. ``extent(name)`` gives matplotlib's ``imshow`` extent
    of each image in metres.
    """

    volume: np.ndarray
    bbox_min: np.ndarray
    bbox_max: np.ndarray
    method: str
    front: np.ndarray
    side: np.ndarray
    top: np.ndarray
    depth: np.ndarray
    seconds: float
    params: Dict[str, Any] = field(default_factory=dict)
    report: Optional[Dict[str, Any]] = None
    gamma_flattened_mean: Optional[float] = None
    notes: List[str] = field(default_factory=list)

    @property
    def dims(self) -> Tuple[int, int, int]:
        return tuple(int(n) for n in self.volume.shape)  # type: ignore[return-value]

    def centres(self, axis: int) -> np.ndarray:
        """Voxel centres along axis 0 (x), 1 (y) or 2 (z), metres."""
        n = self.volume.shape[axis]
        lo, hi = self.bbox_min[axis], self.bbox_max[axis]
        return lo + (np.arange(n) + 0.5) * (hi - lo) / n

    def extent(self, image: str) -> Tuple[float, float, float, float]:
        """``(left, right, bottom, top)`` in metres of ``front``, ``side``, ``top`` or ``depth``
        for ``imshow(..., origin="upper", extent=...)``."""
        (x0, y0, z0), (x1, y1, z1) = self.bbox_min, self.bbox_max
        if image in ("front", "depth"):
            return (x1, x0, y0, y1)  # columns run from +x to -x, rows from +y down
        if image == "side":
            return (z0, z1, y0, y1)
        if image == "top":
            return (x1, x0, z1, z0)  # rows run from the wall (z0) down
        raise ValueError(f"image: expected front, side, top or depth, got {image!r}")

    def to_dict(self) -> Dict[str, Any]:
        return {k: _plain(getattr(self, k)) for k in self.__dataclass_fields__}


class Calibration:
    """A calibration (``nlos calibrate``'s ``calibration.json``) with numpy fields.

    ``to_dict()`` is the JSON document itself; render, reconstruct and diagnose take a
    Calibration, its dict or the path of its file.
    """

    def __init__(self, doc: Dict[str, Any]) -> None:
        self._doc = doc
        w = doc["wall"]
        self.wall_normal = np.asarray(w["normal"], dtype=np.float64)
        self.wall_offset = float(w["offset"])
        self.wall_centre = np.asarray(w["centre"], dtype=np.float64)
        self.wall_u_axis = np.asarray(w["u_axis"], dtype=np.float64)
        self.wall_v_axis = np.asarray(w["v_axis"], dtype=np.float64)
        self.wall_covariance = np.asarray(w["covariance"], dtype=np.float64)
        self.normal_sigma_deg = float(w["normal_sigma_deg"])
        self.offset_sigma_m = float(w["offset_sigma_m"])
        self.jitter: Dict[str, Any] = doc["jitter"]
        self.bias_per_bin = float(doc["bias_per_bin"])
        self.time_zero_m = float(doc["time_zero_m"])
        self.time_zero_sigma_m = float(doc["time_zero_sigma_m"])
        self.time_zero_ps = float(doc["time_zero_ps"])
        self.gamma_scale = float(doc["gamma_scale"])
        #: Gamma(s) per scan point (Eq. S14), NaN where the spot was missed.
        self.gamma_map = _floats(doc["gamma_map"])
        self.z_max_m = doc.get("z_max_m")
        self.point_status = [p["status"] for p in doc["points"]]
        self.points: List[Dict[str, Any]] = doc["points"]

    @classmethod
    def from_json(cls, text: str) -> "Calibration":
        return cls(json.loads(text))

    @classmethod
    def load(cls, path: PathLike) -> "Calibration":
        with open(path, encoding="utf-8") as f:
            return cls.from_json(f.read())

    def to_json(self) -> str:
        return json.dumps(self._doc, indent=2)

    def save(self, path: PathLike) -> None:
        with open(path, "w", encoding="utf-8") as f:
            f.write(self.to_json())

    def to_dict(self) -> Dict[str, Any]:
        return json.loads(json.dumps(self._doc))

    def __repr__(self) -> str:
        n = self.wall_normal
        return (f"Calibration(normal ({n[0]:+.5f}, {n[1]:+.5f}, {n[2]:+.5f}), "
                f"offset {self.wall_offset:.5f} m, time zero {self.time_zero_ps:.2f} ps)")


@dataclass
class Comparison:
    """What :func:`nlos.compare` returns (``nlos compare``'s ``compare.json``).

    ``overall`` holds ``rel_l2``, ``peak_shift_bins``, ``energy_ratio``, ``ncc`` and
    ``poisson_deviance`` over the whole capture; the arrays hold them per transient (NaN
    where a metric is undefined).
    """

    overall: Dict[str, Any]
    rel_l2: np.ndarray
    peak_shift_bins: np.ndarray
    energy_ratio: np.ndarray
    ncc: np.ndarray
    poisson_deviance: np.ndarray
    time: Dict[str, Any]

    @classmethod
    def _from_json(cls, text: str) -> "Comparison":
        d = json.loads(text)
        per = d["per_transient"]
        col = lambda k: _floats([m.get(k) for m in per])  # noqa: E731
        return cls(overall=d["overall"], rel_l2=col("rel_l2"),
                   peak_shift_bins=col("peak_shift_bins"), energy_ratio=col("energy_ratio"),
                   ncc=col("ncc"), poisson_deviance=col("poisson_deviance"), time=d["time"])

    def to_dict(self) -> Dict[str, Any]:
        return {k: _plain(getattr(self, k)) for k in self.__dataclass_fields__}


@dataclass
class Diagnosis:
    """What :func:`nlos.diagnose` returns (``nlos diagnose``'s report, in memory).

    Attributes:
        found: the accepted effects, each with ``effect``, ``params`` (value and Fisher
            ``std_err``), ``delta_bic`` and where it shows.
        report: the whole ``Diagnosis`` document (as in ``diagnosis.json``).
        text: the text report (``diagnosis.txt``).
        measured, nominal, fit_before, fit_after: ``(transients, bins)`` counts: the
            measurement, the simulation, the nuisance fit and the final fit, on the time
            axis of ``times_ps`` (cropped to ``bins`` when asked).
        point_z_before, point_z_after: the standardised deviance of each scan point.
        threshold_z: the bootstrap threshold a region must pass.
        nominal_capture: the simulation as a Capture on that axis (for plotting).
    """

    found: List[Dict[str, Any]]
    report: Dict[str, Any]
    text: str
    measured: np.ndarray
    nominal: np.ndarray
    fit_before: np.ndarray
    fit_after: np.ndarray
    point_z_before: np.ndarray
    point_z_after: np.ndarray
    threshold_z: float
    bin_ps: float
    t_start_ps: float
    nominal_capture: Capture
    calibration_uncertainty: Optional[Dict[str, Any]] = None
    notes: List[str] = field(default_factory=list)

    @property
    def effects(self) -> List[str]:
        """Names of the effects found, in the order accepted."""
        return [f["effect"] for f in self.found]

    @property
    def times_ps(self) -> np.ndarray:
        return self.t_start_ps + self.bin_ps * np.arange(self.measured.shape[1])

    def to_dict(self) -> Dict[str, Any]:
        return {k: _plain(getattr(self, k)) for k in self.__dataclass_fields__}


@dataclass
class Fit:
    """What :func:`nlos.fit` returns: the fitted scene (``scene``, the JSON of
    ``scene.json``, naming the files in ``files``), the report (``report``: the numbers
    of ``nlos fit``'s fit.json), and per-cell ``depth`` (m along the wall normal) and
    ``albedo`` maps, ``[ix, iy]``, over ``extent = (x0, x1, y0, y1)`` in the wall frame.
    """

    scene: Dict[str, Any]
    files: Dict[str, str]
    report: Dict[str, Any]
    depth: np.ndarray
    albedo: np.ndarray
    extent: Tuple[float, float, float, float]
    seconds: float

    @classmethod
    def _from_native(cls, d: Dict[str, Any]) -> "Fit":
        return cls(
            scene=json.loads(d["scene_json"]),
            files={name: text for name, text in d["files"]},
            report=json.loads(d["report_json"]),
            depth=np.asarray(d["depth"]),
            albedo=np.asarray(d["albedo"]),
            extent=tuple(d["extent"]),  # type: ignore[arg-type]
            seconds=float(d["seconds"]),
        )

    @property
    def chi2_per_dof(self) -> float:
        return float(self.report["chi2_per_dof"])

    @property
    def deviance_ratio(self) -> float:
        return float(self.report["deviance_ratio"])

    def write(self, folder: Union[str, "os.PathLike[str]"]) -> str:
        """Writes ``scene.json`` and the files it names into ``folder`` (created);
        returns the scene's path, which :func:`nlos.render` takes."""
        os.makedirs(folder, exist_ok=True)
        for name, text in self.files.items():
            with open(os.path.join(folder, name), "w") as f:
                f.write(text)
        path = os.path.join(folder, "scene.json")
        with open(path, "w") as f:
            json.dump(self.scene, f, indent=2)
        return path

    def to_dict(self) -> Dict[str, Any]:
        return {k: _plain(getattr(self, k)) for k in self.__dataclass_fields__}
