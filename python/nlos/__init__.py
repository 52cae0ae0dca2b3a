"""nlos: non-line-of-sight imaging on the nlos Rust core.

Read and write captures (y-tal HDF5, the LCT and Onsite ``.mat`` recordings), render
scenes with the Eq. S13 renderer, reconstruct (bp, fbp, lct, fk, poisson-tv, pf),
calibrate from direct returns, compare captures and diagnose a simulation against a
measurement: the library calls the ``nlos`` CLI makes, with numpy arrays in and out.

>>> import nlos
>>> cap = nlos.read_capture("../shared/data/lct/data_s_u.mat")   # doctest: +SKIP
>>> rec = nlos.reconstruct(cap, "lct", bins=(600, 2048))         # doctest: +SKIP

Every function releases the GIL while it works and takes ``progress=callable(done,
total)`` (see :func:`tqdm_progress`); errors are :class:`NlosError` subclasses whose
message names the file, the field or the JSON path (``ValueError`` for bad arguments).
See docs/python.md.
"""

from __future__ import annotations

import json
import os
from typing import Any, Callable, Dict, Optional, Sequence, Tuple, Union

import numpy as np

from . import _native
from ._native import (
    CalibrationError,
    CompareError,
    DiagnoseError,
    FileError,
    NlosError,
    ReconstructError,
    RenderError,
    SceneError,
)
from .capture import Capture
from .results import Calibration, Comparison, Diagnosis, Fit, Reconstruction, RenderResult

__version__: str = _native.__version__

__all__ = [
    "Capture", "RenderResult", "Reconstruction", "Calibration", "Comparison", "Diagnosis",
    "Fit", "read_capture", "write_capture", "render", "reconstruct", "calibrate", "compare",
    "fit",
    "diagnose", "tqdm_progress", "METHODS",
    "NlosError", "FileError", "SceneError", "RenderError", "ReconstructError",
    "CalibrationError", "DiagnoseError", "CompareError",
]

PathLike = Union[str, "os.PathLike[str]"]
Progress = Optional[Callable[[int, int], Any]]
CaptureLike = Union[Capture, PathLike]
CalibrationLike = Union[Calibration, Dict[str, Any], PathLike, None]
SceneLike = Union[Dict[str, Any], PathLike]

#: The reconstruction methods (``nlos reconstruct --method``).
METHODS = ("bp", "fbp", "lct", "fk", "poisson-tv", "pf")


def _capture(c: CaptureLike, name: str = "capture") -> Capture:
    if isinstance(c, Capture):
        return c
    if isinstance(c, (str, os.PathLike)):
        return read_capture(c)
    raise TypeError(f"{name}: expected an nlos.Capture or a file path, got {type(c).__name__}")


def _calibration(c: CalibrationLike) -> Optional[Tuple[str, str]]:
    """(JSON text, the name errors use)."""
    if c is None:
        return None
    if isinstance(c, Calibration):
        return c.to_json(), "<Calibration>"
    if isinstance(c, dict):
        return json.dumps(c), "<dict>"
    if isinstance(c, (str, os.PathLike)):
        path = os.fspath(c)
        try:
            with open(path, encoding="utf-8") as f:
                return f.read(), path
        except OSError as e:
            raise FileError(f"cannot read calibration {path}: {e}") from e
    raise TypeError(f"calibration: expected an nlos.Calibration, a dict or a path, got {type(c).__name__}")


def _scene(scene: SceneLike, base_dir: Optional[PathLike]) -> Dict[str, Any]:
    if isinstance(scene, dict):
        return {"scene_json": json.dumps(scene),
                "base_dir": os.fspath(base_dir) if base_dir is not None else os.getcwd()}
    if isinstance(scene, (str, os.PathLike)):
        if base_dir is not None:
            raise ValueError("base_dir applies to a scene dict; a scene file's paths are relative to its folder")
        return {"scene_path": os.fspath(scene)}
    raise TypeError(f"scene: expected a dict or a scene file path, got {type(scene).__name__}")


def _opt_capture(d: Optional[Dict[str, Any]]) -> Optional[Capture]:
    return None if d is None else Capture._from_native(d)


def read_capture(path: PathLike) -> Capture:
    """Reads a capture: y-tal HDF5 (``.h5``/``.hdf5``), an LCT ``.mat`` (Stanford's
    confocal captures) or an Onsite ``.mat``, as ``nlos info`` / ``nlos convert`` read it.

    Raises:
        FileError: the file cannot be read or is not a capture (the message names the
            file and the dataset or variable).
    """
    return Capture._from_native(_native.read_capture(os.fspath(path)))


def write_capture(path: PathLike, capture: Capture) -> None:
    """Writes ``capture`` in y-tal 0.20's HDF5 layout (atomically), as ``nlos convert``."""
    capture.write(path)


def render(
    scene: SceneLike,
    *,
    base_dir: Optional[PathLike] = None,
    threads: Optional[int] = None,
    seed: Optional[int] = None,
    sampling: Optional[str] = None,
    calibration: CalibrationLike = None,
    progress: Progress = None,
) -> RenderResult:
    """Renders a scene (docs/scene-format.md) as ``nlos render`` does, in memory.

    Args:
        scene: a scene file path, or the scene as a dict (its relative mesh paths
            resolve against ``base_dir``, default the current folder).
        threads: worker threads (overrides the scene; 0 = all cores). The bits do not
            depend on it.
        seed: seed of path sampling and sensor noise (overrides the scene).
        sampling: ``"independent"`` or ``"stratified"`` (Monte Carlo only).
        calibration: applied as ``nlos render --calibration`` applies it (wall pose,
            jitter, background, time zero, and the Gamma map when it covers the scan).
        progress: ``callable(done, total)`` in transients.

    Returns:
        RenderResult; ``.expected`` holds the bits of ``nlos render``'s main capture.

    Raises:
        SceneError: the scene does not parse or compile (names the JSON path).
        RenderError: the renderer refused the job.
    """
    d = _native.render(**_scene(scene, base_dir), threads=threads, seed=seed,
                       sampling=sampling, calibration=_calibration(calibration),
                       progress=progress)
    return RenderResult(
        expected=Capture._from_native(d["expected"]),
        transient=Capture._from_native(d["transient"]),
        counts=_opt_capture(d["counts"]),
        direct=_opt_capture(d["direct"]),
        direct_counts=_opt_capture(d["direct_counts"]),
        three_bounce=_opt_capture(d["three_bounce"]),
        std_error=_opt_capture(d["std_error"]),
        total_std_error=d["total_std_error"],
        stats=d["stats"],
        notes=list(d["notes"]),
    )


def reconstruct(
    capture: CaptureLike,
    method: str,
    *,
    resolution: Optional[Sequence[int]] = None,
    volume: Optional[Sequence[float]] = None,
    bins: Optional[Sequence[int]] = None,
    snr: Optional[float] = None,
    tv_lambda: Union[float, str] = "auto",
    iterations: Optional[int] = None,
    bias: Optional[float] = None,
    calibration: CalibrationLike = None,
    wavelength: Optional[float] = None,
    cycles: Optional[float] = None,
    progress: Progress = None,
) -> Reconstruction:
    """Reconstructs the hidden scene, as ``nlos reconstruct`` with the same options.

    Args:
        capture: a Capture or a capture file.
        method: ``"bp"`` (backprojection), ``"fbp"`` (filtered), ``"lct"`` (light-cone
            transform) and ``"fk"`` (f-k migration) for confocal square grids,
            ``"poisson-tv"`` (also ``"ptv"``; Eq. S23, any scan) or ``"pf"`` (phasor fields).
        resolution: voxels along x, y, z (default 64, 64, 64).
        volume: ``(xmin, ymin, zmin, xmax, ymax, zmax)`` in the wall frame, metres
            (default: the scanned area and the depths the time window sees).
        bins: use only bins ``FIRST..END``, END excluded (default: chosen from the data,
            after the direct return to where the signal ends, as ``nlos reconstruct``).
        snr: LCT's Wiener signal-to-noise ratio (default 0.8).
        tv_lambda: lambda of Eq. S23, a number or ``"auto"`` (Poisson thinning
            cross-validation, the default; needs photon counts).
        iterations: Poisson-TV iterations (default 50).
        bias: background counts per bin b (Poisson-TV).
        calibration: scan points move onto the calibrated wall; Poisson-TV folds in the
            fitted jitter and background, the linear methods get a Gamma-flattened capture.
        wavelength: phasor fields' virtual wavelength, metres of path (default 4 x the
            scan spacing; at least 2 x).
        cycles: phasor fields' cycles of the virtual wave (default 4).
        progress: ``callable(done, total)``.

    Raises:
        ReconstructError: the method does not suit the capture, or a parameter is out of
            range (names the parameter).
    """
    cap = _capture(capture)
    lam: Optional[float]
    if isinstance(tv_lambda, str):
        if tv_lambda != "auto":
            raise ValueError(f"tv_lambda: expected 'auto' or a number >= 0, got {tv_lambda!r}")
        lam = None
    else:
        lam = float(tv_lambda)
    def triple(v: Optional[Sequence[Any]], n: int, name: str, kind: Any) -> Any:
        if v is None:
            return None
        v = list(v)
        if len(v) != n:
            raise ValueError(f"{name} takes {n} values, got {len(v)}")
        return [kind(x) for x in v]
    d = _native.reconstruct(
        cap._native(), method,
        resolution=triple(resolution, 3, "resolution", int),
        volume=triple(volume, 6, "volume", float),
        bins=triple(bins, 2, "bins", int),
        snr=snr, tv_lambda=lam, iterations=iterations, bias=bias,
        calibration=_calibration(calibration), wavelength=wavelength, cycles=cycles,
        progress=progress,
    )
    return Reconstruction(
        volume=d["volume"], bbox_min=np.asarray(d["bbox_min"]), bbox_max=np.asarray(d["bbox_max"]),
        method=d["method"], front=d["front"], side=d["side"], top=d["top"], depth=d["depth"],
        seconds=d["seconds"], params=json.loads(d["params"]), report=d["report"],
        gamma_flattened_mean=d["gamma_flattened_mean"], notes=list(d["notes"]),
    )


def calibrate(
    direct: CaptureLike,
    *,
    gamma_scale: float = 1.0,
    voltages: Any = None,
    galvo: Optional[Dict[str, Any]] = None,
) -> Calibration:
    """Relay-wall pose, time zero, jitter and Gamma(s) from direct returns (``nlos calibrate``).

    Args:
        direct: a capture of the direct returns o -> l -> d (e.g. a render's
            ``.direct``); its time axis must count the device legs.
        gamma_scale: rho * A_s / pi, turning direct counts into Gamma(s) (Eq. S14).
        voltages: galvo voltages ``(N, 2)`` (Vx, Vy per transient, volts); with ``galvo``
            the rays come from the galvo model instead of the capture's scan points.
        galvo: ``{"beta": [[b00, b01], [b10, b11]], "epsilon": [e0, e1]}`` (rad/V, rad).

    Raises:
        CalibrationError: the fit failed or the input cannot be fitted.
    """
    if (voltages is None) != (galvo is None):
        raise ValueError("voltages and galvo go together")
    v = None if voltages is None else np.ascontiguousarray(voltages, dtype=np.float64)
    text = _native.calibrate(_capture(direct, "direct")._native(), gamma_scale=float(gamma_scale),
                             voltages=v, galvo=None if galvo is None else json.dumps(galvo))
    return Calibration.from_json(text)


def compare(a: CaptureLike, b: CaptureLike, counts: str = "auto") -> Comparison:
    """Where and how much ``a`` differs from the reference ``b`` (``nlos compare``).

    ``a`` is rebinned onto ``b``'s time axis when they differ; the geometry must match.
    ``counts`` says which side holds photon counts (``"auto"``, ``"a"``, ``"b"``,
    ``"none"``), which enables the Poisson deviance.

    Raises:
        CompareError: different scan geometry or time conventions.
    """
    return Comparison._from_json(
        _native.compare(_capture(a, "a")._native(), _capture(b, "b")._native(), counts))


def fit(
    capture: CaptureLike,
    *,
    bins: Optional[Sequence[int]] = None,
    resolution: Optional[Sequence[int]] = None,
    levels: Optional[int] = None,
    iterations: Optional[int] = None,
    lam: Union[float, str] = "auto",
    fixed_jitter: bool = False,
    material: str = "lambertian",
    beam_radius_m: Optional[float] = None,
    uniform_gain: bool = False,
    progress: Progress = None,
) -> Fit:
    """Fits the hidden surface and the instrument with the full forward model, as
    ``nlos fit`` (docs/fit.md).

    Args:
        capture: a Capture or a capture file (any scan pattern, confocal or not).
        bins: the likelihood window ``(FIRST, END)``, END excluded (default: every bin).
        resolution: cells of the height field along x, y (default 32, 32).
        levels: coarse-to-fine levels (default 3).
        iterations: quasi-Newton iterations per round (default 40).
        lam: the regulariser's weight, a number or ``"auto"`` (the discrepancy principle).
        fixed_jitter: keep the timing response at its start.
        material: ``"lambertian"``, ``"retroreflective"`` (a corner-cube sheet: the
            scene's ``corner_cube`` material) or ``"auto"`` (both fitted, the higher
            likelihood kept; the report's ``material_trials`` lists both).
        beam_radius_m: the retroreflector's beam radius on the wall (default: 1 cm, or 5 %
            more than the largest laser-to-sensor-point distance).
        uniform_gain: Γ(s) = 1 at every scan point instead of Eq. S14's
            cos θ/|d − s|² toward the capture's sensor origin (``nlos fit --uniform-gain``).
        progress: ``callable(done, total)``.

    Returns:
        A :class:`Fit`; ``Fit.write(folder)`` writes the scene ``nlos render`` renders.

    Raises:
        ReconstructError: no signal in the window, or a parameter out of range.
    """
    cap = _capture(capture)
    if isinstance(lam, str):
        if lam != "auto":
            raise ValueError(f"lam: expected 'auto' or a number >= 0, got {lam!r}")
        fl: Optional[float] = None
    else:
        fl = float(lam)
    def pair(v: Optional[Sequence[Any]], name: str) -> Any:
        if v is None:
            return None
        v = [int(x) for x in v]
        if len(v) != 2:
            raise ValueError(f"{name} takes 2 values, got {len(v)}")
        return v
    d = _native.fit(
        cap._native(), bins=pair(bins, "bins"), resolution=pair(resolution, "resolution"),
        levels=levels, iterations=iterations, fit_lambda=fl, fixed_jitter=fixed_jitter,
        material=material, beam_radius_m=beam_radius_m, uniform_gain=uniform_gain,
        progress=progress)
    return Fit._from_native(d)


def diagnose(
    measured: CaptureLike,
    *,
    scene: Optional[SceneLike] = None,
    nominal: Optional[CaptureLike] = None,
    base_dir: Optional[PathLike] = None,
    calibration: CalibrationLike = None,
    bins: Optional[Sequence[int]] = None,
    fit_time_zero: bool = False,
    geometry: bool = False,
    cell_size: float = 0.1,
    interreflection_samples: Optional[int] = None,
    alpha: float = 0.01,
    bootstrap: int = 400,
    max_effects: int = 4,
    bic_threshold: float = 10.0,
    seed: int = 0,
    response: Optional[Tuple[Any, float]] = None,
    progress: Progress = None,
) -> Diagnosis:
    """Where a simulation and a measurement differ and which left-out physics explains
    it (``nlos diagnose``, docs/diagnosis.md).

    Args:
        measured: the measured capture (photon counts).
        scene: the scene to simulate (rendered once) -- or ``nominal``, an already
            simulated expectation (one of the two).
        calibration: applied to the measurement (and the scene) first.
        bins: use only bins ``FIRST..LAST``.
        fit_time_zero: fit time zero with the scale before locating.
        geometry: also render the scene's geometry components (needs ``scene``).
        cell_size, interreflection_samples: of the geometry components.
        alpha: family-wise false-alarm rate of the located regions.
        bootstrap: parametric bootstrap draws for the region threshold (>= 20).
        max_effects, bic_threshold: of the greedy search.
        seed: of the bootstrap.
        response: ``(counts, bin_ps)``, a measured timing response offered as an effect.
        progress: ``callable(done, total)`` (the render, then the search).

    Raises:
        DiagnoseError, SceneError, RenderError, CalibrationError.
    """
    kw: Dict[str, Any] = {}
    if scene is not None:
        kw.update(_scene(scene, base_dir))
    nom = None if nominal is None else _capture(nominal, "nominal")._native()
    resp = None
    if response is not None:
        curve, bin_ps = response
        resp = ([float(x) for x in np.asarray(curve, dtype=np.float64).ravel()], float(bin_ps))
    d = _native.diagnose(
        _capture(measured, "measured")._native(), nominal=nom,
        calibration=_calibration(calibration),
        bins=None if bins is None else [int(b) for b in bins],
        fit_time_zero=fit_time_zero, geometry=geometry, cell_size=cell_size,
        interreflection_samples=interreflection_samples, alpha=alpha, bootstrap=bootstrap,
        max_effects=max_effects, bic_threshold=bic_threshold, seed=seed, response=resp,
        progress=progress, **kw)
    doc = json.loads(d["diagnosis"])
    cu = d["calibration_uncertainty"]
    return Diagnosis(
        found=doc["found"], report=doc, text=d["text"],
        measured=d["measured"], nominal=d["nominal"],
        fit_before=d["fit_before"], fit_after=d["fit_after"],
        point_z_before=np.asarray(doc["before"]["point_z"], dtype=np.float64),
        point_z_after=np.asarray(doc["after"]["point_z"], dtype=np.float64),
        threshold_z=float(doc["before"]["threshold_z"]),
        bin_ps=d["bin_ps"], t_start_ps=d["t_start_ps"],
        nominal_capture=Capture._from_native(d["nominal_capture"]),
        calibration_uncertainty=None if cu is None else json.loads(cu),
        notes=list(d["notes"]),
    )


def tqdm_progress(bar: Any) -> Callable[[int, int], None]:
    """A ``progress`` callback that drives a tqdm bar::

        with tqdm(desc="render") as bar:
            nlos.render("scenes/bunny.json", progress=nlos.tqdm_progress(bar))
    """
    def update(done: int, total: int) -> None:
        if bar.total != total:
            bar.total = total
        bar.update(done - bar.n)
    return update
