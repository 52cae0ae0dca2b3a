# Type stubs of the compiled module nlos._native (python/src/lib.rs). Private: use the
# functions of the nlos package, which build and unpack these dicts.
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

__version__: str

class NlosError(Exception): ...
class FileError(NlosError): ...
class SceneError(NlosError): ...
class RenderError(NlosError): ...
class ReconstructError(NlosError): ...
class CalibrationError(NlosError): ...
class DiagnoseError(NlosError): ...
class CompareError(NlosError): ...

# A capture dict: mode, data (K, T) float32, laser_/sensor_ origin, points, normals,
# grid, bin_width_m, t_start_m, includes_device_legs, scene_info.
CaptureDict = Dict[str, Any]
ProgressFn = Optional[Callable[[int, int], Any]]
NamedJson = Optional[Tuple[str, str]]

def read_capture(path: str) -> CaptureDict: ...
def write_capture(path: str, capture: CaptureDict) -> None: ...
def describe(capture: CaptureDict) -> str: ...
def check_capture(capture: CaptureDict) -> None: ...
def render(
    *,
    scene_path: Optional[str] = ...,
    scene_json: Optional[str] = ...,
    base_dir: Optional[str] = ...,
    threads: Optional[int] = ...,
    seed: Optional[int] = ...,
    sampling: Optional[str] = ...,
    calibration: NamedJson = ...,
    progress: ProgressFn = ...,
) -> Dict[str, Any]: ...
def reconstruct(
    capture: CaptureDict,
    method: str,
    *,
    resolution: Optional[Sequence[int]] = ...,
    volume: Optional[Sequence[float]] = ...,
    bins: Optional[Sequence[int]] = ...,
    snr: Optional[float] = ...,
    tv_lambda: Optional[float] = ...,
    iterations: Optional[int] = ...,
    bias: Optional[float] = ...,
    calibration: NamedJson = ...,
    wavelength: Optional[float] = ...,
    cycles: Optional[float] = ...,
    progress: ProgressFn = ...,
) -> Dict[str, Any]: ...
def calibrate(
    direct: CaptureDict,
    *,
    gamma_scale: float = ...,
    voltages: Optional[np.ndarray] = ...,
    galvo: Optional[str] = ...,
) -> str: ...
def compare(a: CaptureDict, b: CaptureDict, counts: str = ...) -> str: ...
def fit(
    capture: CaptureDict,
    *,
    bins: Optional[Sequence[int]] = ...,
    resolution: Optional[Sequence[int]] = ...,
    levels: Optional[int] = ...,
    iterations: Optional[int] = ...,
    fit_lambda: Optional[float] = ...,
    fixed_jitter: bool = ...,
    progress: Optional[Callable[[int, int], object]] = ...,
) -> Dict[str, Any]: ...
def diagnose(
    measured: CaptureDict,
    *,
    scene_path: Optional[str] = ...,
    scene_json: Optional[str] = ...,
    base_dir: Optional[str] = ...,
    nominal: Optional[CaptureDict] = ...,
    calibration: NamedJson = ...,
    bins: Optional[Sequence[int]] = ...,
    fit_time_zero: bool = ...,
    geometry: bool = ...,
    cell_size: float = ...,
    interreflection_samples: Optional[int] = ...,
    alpha: float = ...,
    bootstrap: int = ...,
    max_effects: int = ...,
    bic_threshold: float = ...,
    seed: int = ...,
    response: Optional[Tuple[List[float], float]] = ...,
    progress: ProgressFn = ...,
) -> Dict[str, Any]: ...
