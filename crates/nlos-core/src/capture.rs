use crate::{CoreError, TimeAxis};
use glam::DVec3;
use serde::{Deserialize, Serialize};

/// How laser points and sensor points pair up into transients.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CaptureMode {
    /// l = s at every scan point: one transient per sensor point (lasers == sensors).
    Confocal,
    /// Every laser point × every sensor point: transient index `l * n_sensors + s`.
    Exhaustive,
    /// One laser point, many sensor points: one transient per sensor point.
    SingleLaser,
}

/// Points on the relay wall with their normals, optionally arranged as an `nx × ny` grid
/// (index `ix * ny + iy`, the order of y-tal's `(Sx, Sy)` axes).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScanPoints {
    pub points: Vec<DVec3>,
    pub normals: Vec<DVec3>,
    pub grid: Option<[usize; 2]>,
}

impl ScanPoints {
    pub fn new(
        points: Vec<DVec3>,
        normals: Vec<DVec3>,
        grid: Option<[usize; 2]>,
    ) -> Result<Self, CoreError> {
        if points.is_empty() {
            return Err(CoreError::Geometry("the scan pattern has no points".into()));
        }
        if points.len() != normals.len() {
            return Err(CoreError::Geometry(format!(
                "{} points but {} normals",
                points.len(),
                normals.len()
            )));
        }
        if let Some([nx, ny]) = grid {
            if nx * ny != points.len() {
                return Err(CoreError::Geometry(format!(
                    "grid {nx}x{ny} does not match {} points",
                    points.len()
                )));
            }
        }
        for (i, (p, n)) in points.iter().zip(&normals).enumerate() {
            if !p.is_finite() || !n.is_finite() {
                return Err(CoreError::Geometry(format!("scan point {i} is not finite")));
            }
            if (n.length() - 1.0).abs() > 1e-6 {
                return Err(CoreError::Geometry(format!(
                    "normal of scan point {i} is not unit length"
                )));
            }
        }
        Ok(Self {
            points,
            normals,
            grid,
        })
    }

    /// A regular `nx × ny` grid of cell centres over a `size[0] × size[1]` patch centred at
    /// `centre`, spanned by `u_axis` and `normal × u_axis`.
    pub fn grid_on_plane(
        centre: DVec3,
        normal: DVec3,
        u_axis: DVec3,
        size: [f64; 2],
        n: [usize; 2],
    ) -> Self {
        let normal = normal.normalize();
        let u = (u_axis - normal * u_axis.dot(normal)).normalize();
        let v = normal.cross(u);
        let mut points = Vec::with_capacity(n[0] * n[1]);
        for ix in 0..n[0] {
            for iy in 0..n[1] {
                let a = ((ix as f64 + 0.5) / n[0] as f64 - 0.5) * size[0];
                let b = ((iy as f64 + 0.5) / n[1] as f64 - 0.5) * size[1];
                points.push(centre + u * a + v * b);
            }
        }
        let normals = vec![normal; points.len()];
        Self {
            points,
            normals,
            grid: Some(n),
        }
    }

    pub fn len(&self) -> usize {
        self.points.len()
    }
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }
}

/// Default ceiling on an in-memory capture: 8 GiB of f32 samples.
pub const DEFAULT_CAPTURE_LIMIT_BYTES: u128 = 8 << 30;

/// A set of transients on a shared time axis with the geometry that produced them.
///
/// Samples are stored transient-major: `data[k * bins + t]` is bin `t` of transient `k`,
/// where `k` follows [`CaptureMode`]. Units are expected photon counts per bin (or
/// measured counts for real data).
#[derive(Debug, Clone, PartialEq)]
pub struct Capture {
    pub mode: CaptureMode,
    /// Laser origin o.
    pub laser_origin: DVec3,
    /// Detector origin d.
    pub sensor_origin: DVec3,
    pub lasers: ScanPoints,
    pub sensors: ScanPoints,
    pub time: TimeAxis,
    pub data: Vec<f32>,
    /// Free-form provenance (y-tal's `scene_info`, YAML or JSON text).
    pub scene_info: Option<String>,
}

impl Capture {
    /// Number of transients a mode implies.
    pub fn transient_count(mode: CaptureMode, lasers: &ScanPoints, sensors: &ScanPoints) -> usize {
        match mode {
            CaptureMode::Confocal | CaptureMode::SingleLaser => sensors.len(),
            CaptureMode::Exhaustive => lasers.len() * sensors.len(),
        }
    }

    /// Checks that a capture of this shape fits under `limit_bytes` before allocating.
    pub fn check_size(
        n_transients: usize,
        bins: usize,
        limit_bytes: u128,
    ) -> Result<(), CoreError> {
        let bytes = n_transients as u128 * bins as u128 * 4;
        if bytes > limit_bytes {
            return Err(CoreError::TooLarge {
                transients: n_transients,
                bins,
                bytes,
                limit: limit_bytes,
            });
        }
        Ok(())
    }

    pub fn zeros(
        mode: CaptureMode,
        laser_origin: DVec3,
        sensor_origin: DVec3,
        lasers: ScanPoints,
        sensors: ScanPoints,
        time: TimeAxis,
    ) -> Result<Self, CoreError> {
        let n = Self::transient_count(mode, &lasers, &sensors);
        Self::check_size(n, time.bins, DEFAULT_CAPTURE_LIMIT_BYTES)?;
        Self::from_data(
            mode,
            laser_origin,
            sensor_origin,
            lasers,
            sensors,
            time,
            vec![0.0; n * time.bins],
        )
    }

    pub fn from_data(
        mode: CaptureMode,
        laser_origin: DVec3,
        sensor_origin: DVec3,
        lasers: ScanPoints,
        sensors: ScanPoints,
        time: TimeAxis,
        data: Vec<f32>,
    ) -> Result<Self, CoreError> {
        match mode {
            CaptureMode::Confocal if lasers != sensors => {
                return Err(CoreError::Geometry(
                    "a confocal capture needs identical laser and sensor points".into(),
                ))
            }
            CaptureMode::SingleLaser if lasers.len() != 1 => {
                return Err(CoreError::Geometry(format!(
                    "a single-laser capture needs exactly one laser point, got {}",
                    lasers.len()
                )))
            }
            _ => {}
        }
        let n = Self::transient_count(mode, &lasers, &sensors);
        if data.len() != n * time.bins {
            return Err(CoreError::DataLength {
                got: data.len(),
                expected: n * time.bins,
            });
        }
        Ok(Self {
            mode,
            laser_origin,
            sensor_origin,
            lasers,
            sensors,
            time,
            data,
            scene_info: None,
        })
    }

    pub fn n_transients(&self) -> usize {
        Self::transient_count(self.mode, &self.lasers, &self.sensors)
    }

    /// The (laser index, sensor index) of transient `k`.
    pub fn pair(&self, k: usize) -> (usize, usize) {
        match self.mode {
            CaptureMode::Confocal => (k, k),
            CaptureMode::SingleLaser => (0, k),
            CaptureMode::Exhaustive => (k / self.sensors.len(), k % self.sensors.len()),
        }
    }

    /// Laser point l and sensor point s of transient `k` (with normals).
    pub fn pair_points(&self, k: usize) -> ((DVec3, DVec3), (DVec3, DVec3)) {
        let (li, si) = self.pair(k);
        (
            (self.lasers.points[li], self.lasers.normals[li]),
            (self.sensors.points[si], self.sensors.normals[si]),
        )
    }

    pub fn transient(&self, k: usize) -> &[f32] {
        let b = self.time.bins;
        &self.data[k * b..(k + 1) * b]
    }

    pub fn transient_mut(&mut self, k: usize) -> &mut [f32] {
        let b = self.time.bins;
        &mut self.data[k * b..(k + 1) * b]
    }

    /// Sum over time of every transient (the steady-state image).
    pub fn steady_state(&self) -> Vec<f64> {
        self.data
            .chunks_exact(self.time.bins)
            .map(|r| r.iter().map(|&v| v as f64).sum())
            .collect()
    }

    pub fn total(&self) -> f64 {
        self.data.iter().map(|&v| v as f64).sum()
    }
}
