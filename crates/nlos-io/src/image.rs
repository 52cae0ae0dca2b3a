//! Images: PNG with a perceptual colour map (viridis), single-channel EXR, and the
//! previews `nlos` writes next to a capture.
//!
//! Pixel arrays are row-major with row 0 at the top.

use crate::figure::{Axis, ColourBar, FigureError, HeatMap, Unit};
use crate::IoError;
use nlos_core::{Capture, CaptureMode, DVec3, ScanPoints, TimeAxis, M_PER_PS};
use std::path::{Path, PathBuf};

/// How values are mapped to [0, 1] before colouring.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Scale {
    /// (v − lo) / (hi − lo).
    Linear,
    /// log10 of v between `hi · floor` and hi (v ≤ 0 maps to 0). Suits counts spanning
    /// decades.
    Log { floor: f64 },
    /// Linear, then raised to this power (< 1 brightens faint detail).
    Gamma(f64),
}

/// Options for [`write_png`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PngOptions {
    pub scale: Scale,
    /// Value range mapped to the ends of the colour map; `None` uses the finite min / max.
    pub range: Option<(f64, f64)>,
}

impl Default for PngOptions {
    fn default() -> Self {
        Self {
            scale: Scale::Linear,
            range: None,
        }
    }
}

/// matplotlib's viridis sampled at 17 evenly spaced points (from `matplotlib.colormaps`),
/// linearly interpolated between them.
const VIRIDIS: [[f64; 3]; 17] = [
    [0.2670, 0.0049, 0.3294],
    [0.2823, 0.0950, 0.4173],
    [0.2788, 0.1755, 0.4834],
    [0.2590, 0.2515, 0.5247],
    [0.2297, 0.3224, 0.5457],
    [0.1994, 0.3876, 0.5546],
    [0.1727, 0.4488, 0.5579],
    [0.1490, 0.5081, 0.5573],
    [0.1276, 0.5669, 0.5506],
    [0.1206, 0.6258, 0.5335],
    [0.1579, 0.6838, 0.5017],
    [0.2461, 0.7389, 0.4520],
    [0.3692, 0.7889, 0.3829],
    [0.5160, 0.8312, 0.2943],
    [0.6785, 0.8637, 0.1895],
    [0.8456, 0.8873, 0.0997],
    [0.9932, 0.9062, 0.1439],
];

/// Viridis colour of `u` ∈ [0, 1] (clamped; NaN is black).
pub fn viridis(u: f64) -> [u8; 3] {
    if u.is_nan() {
        return [0, 0, 0];
    }
    let x = u.clamp(0.0, 1.0) * (VIRIDIS.len() - 1) as f64;
    let i = (x.floor() as usize).min(VIRIDIS.len() - 2);
    let f = x - i as f64;
    let mut out = [0u8; 3];
    for (c, o) in out.iter_mut().enumerate() {
        let v = VIRIDIS[i][c] * (1.0 - f) + VIRIDIS[i + 1][c] * f;
        *o = (v * 255.0).round().clamp(0.0, 255.0) as u8;
    }
    out
}

/// Maps values to [0, 1] (NaN for non-finite input).
pub fn normalise(values: &[f64], opts: &PngOptions) -> Vec<f64> {
    let (lo, hi) = opts.range.unwrap_or_else(|| {
        values
            .iter()
            .filter(|v| v.is_finite())
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
                (a.min(v), b.max(v))
            })
    });
    let span = if hi > lo { hi - lo } else { 1.0 };
    values
        .iter()
        .map(|&v| {
            if !v.is_finite() || !lo.is_finite() {
                return f64::NAN;
            }
            match opts.scale {
                Scale::Linear => ((v - lo) / span).clamp(0.0, 1.0),
                Scale::Gamma(g) => ((v - lo) / span).clamp(0.0, 1.0).powf(g),
                Scale::Log { floor } => {
                    if hi <= 0.0 || v <= 0.0 {
                        return 0.0;
                    }
                    let f = floor.clamp(1e-300, 1.0);
                    let l0 = (hi * f).log10();
                    let l1 = hi.log10();
                    if l1 <= l0 {
                        return 1.0;
                    }
                    ((v.log10() - l0) / (l1 - l0)).clamp(0.0, 1.0)
                }
            }
        })
        .collect()
}

fn check_dims(path: &Path, width: usize, height: usize, len: usize) -> Result<(), IoError> {
    if width == 0 || height == 0 || width.checked_mul(height) != Some(len) {
        return Err(IoError::Image {
            path: path.to_path_buf(),
            detail: format!(
                "{width}x{height} image needs {} values, got {len}",
                width.saturating_mul(height)
            ),
        });
    }
    if width > u32::MAX as usize || height > u32::MAX as usize {
        return Err(IoError::Image {
            path: path.to_path_buf(),
            detail: format!("{width}x{height} is too large"),
        });
    }
    Ok(())
}

/// Writes `values` (row-major, `width × height`, row 0 at the top) as an 8-bit RGB PNG
/// coloured with viridis.
pub fn write_png(
    path: impl AsRef<Path>,
    width: usize,
    height: usize,
    values: &[f64],
    opts: &PngOptions,
) -> Result<(), IoError> {
    let path = path.as_ref();
    check_dims(path, width, height, values.len())?;
    let mut rgb = Vec::with_capacity(values.len() * 3);
    for u in normalise(values, opts) {
        rgb.extend(viridis(u));
    }
    write_png_rgb(path, width, height, &rgb)
}

/// Writes 8-bit RGB pixels (`3 · width · height` bytes, row-major, row 0 at the top) as
/// a PNG (atomically), for pictures composed by the caller (figure grids).
pub fn write_png_rgb(
    path: impl AsRef<Path>,
    width: usize,
    height: usize,
    rgb: &[u8],
) -> Result<(), IoError> {
    let path = path.as_ref();
    check_dims(path, width, height, rgb.len() / 3)?;
    if !rgb.len().is_multiple_of(3) {
        return Err(IoError::Image {
            path: path.to_path_buf(),
            detail: format!("{} bytes is not a whole number of RGB pixels", rgb.len()),
        });
    }
    crate::write_atomic(path, |w| {
        let mut enc = png::Encoder::new(w, width as u32, height as u32);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut wr = enc.write_header().map_err(std::io::Error::other)?;
        wr.write_image_data(rgb).map_err(std::io::Error::other)?;
        wr.finish().map_err(std::io::Error::other)
    })
}

/// Writes a single-channel (`Y`) float32 EXR, row-major with row 0 at the top.
pub fn write_exr(
    path: impl AsRef<Path>,
    width: usize,
    height: usize,
    values: &[f32],
) -> Result<(), IoError> {
    use exr::prelude::*;
    let path = path.as_ref();
    check_dims(path, width, height, values.len())?;
    let channel = AnyChannel::new("Y", FlatSamples::F32(values.to_vec()));
    let layer = Layer::new(
        (width, height),
        LayerAttributes::named("steady"),
        Encoding::FAST_LOSSLESS,
        AnyChannels::sort(SmallVec::from_vec(vec![channel])),
    );
    let image = Image::from_layer(layer);
    crate::write_atomic(path, |w| {
        image.write().to_buffered(w).map_err(std::io::Error::other)
    })
}

/// How the wall is laid out in the preview images.
struct Layout {
    width: usize,
    height: usize,
    /// Pixel index of each sensor point.
    pixel_of: Vec<Option<usize>>,
    /// For grids: (number of columns, sensor index of each column along the middle row).
    middle_row: Vec<usize>,
    /// Wall coordinates (m) of the image's edges: left, right, bottom, top.
    extent: [f64; 4],
    /// Whether the middle row is a row of the wall (a grid) rather than every point in
    /// scan order (a point list).
    row_is_wall: bool,
}

/// Edges of `n` pixels whose centres span `[lo, hi]` evenly (a pitch of `fallback` for a
/// single pixel).
fn edges(lo: f64, hi: f64, n: usize, fallback: f64) -> (f64, f64) {
    let pitch = if n > 1 && hi > lo {
        (hi - lo) / (n - 1) as f64
    } else {
        fallback
    };
    (lo - pitch / 2.0, hi + pitch / 2.0)
}

/// The wall-frame extent of `n_u × n_v` pixels over the points' (u, v) bounding box.
fn extent_of(uv: &[(f64, f64)], n_u: usize, n_v: usize) -> [f64; 4] {
    let (mut u0, mut u1, mut v0, mut v1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for &(a, b) in uv {
        u0 = u0.min(a);
        u1 = u1.max(a);
        v0 = v0.min(b);
        v1 = v1.max(b);
    }
    if !(u0.is_finite() && v0.is_finite()) {
        return [-0.5, 0.5, -0.5, 0.5];
    }
    let pu = if n_u > 1 {
        (u1 - u0) / (n_u - 1) as f64
    } else {
        0.0
    };
    let pv = if n_v > 1 {
        (v1 - v0) / (n_v - 1) as f64
    } else {
        0.0
    };
    let fallback = [pu, pv, 0.01]
        .into_iter()
        .find(|&p| p > 0.0)
        .unwrap_or(0.01);
    let (a, b) = edges(u0, u1, n_u, fallback);
    let (c, d) = edges(v0, v1, n_v, fallback);
    [a, b, c, d]
}

/// A frame in the wall plane: u to the right, v up, as seen from the side the normals
/// point to.
fn wall_frame(sensors: &ScanPoints) -> (DVec3, DVec3) {
    let n = sensors
        .normals
        .iter()
        .fold(DVec3::ZERO, |a, &b| a + b)
        .normalize_or(DVec3::Z);
    let mut u = DVec3::X - n * DVec3::X.dot(n);
    if u.length() < 1e-6 {
        u = DVec3::Y - n * DVec3::Y.dot(n);
    }
    let u = u.normalize();
    (u, n.cross(u))
}

fn layout(s: &ScanPoints) -> Layout {
    let (u, v) = wall_frame(s);
    if let Some([nx, ny]) = s.grid {
        if nx >= 1 && ny >= 1 && nx.checked_mul(ny) == Some(s.len()) {
            let d0 = if nx > 1 {
                s.points[ny] - s.points[0]
            } else {
                u
            };
            let d1 = if ny > 1 { s.points[1] - s.points[0] } else { v };
            let axis0_horizontal = d0.dot(u).abs() >= d0.dot(v).abs();
            let (width, height) = if axis0_horizontal { (nx, ny) } else { (ny, nx) };
            let mut pixel_of = vec![None; s.len()];
            for ix in 0..nx {
                for iy in 0..ny {
                    let (col, row) = if axis0_horizontal {
                        let c = if d0.dot(u) >= 0.0 { ix } else { nx - 1 - ix };
                        let r = if d1.dot(v) >= 0.0 { ny - 1 - iy } else { iy };
                        (c, r)
                    } else {
                        let c = if d1.dot(u) >= 0.0 { iy } else { ny - 1 - iy };
                        let r = if d0.dot(v) >= 0.0 { nx - 1 - ix } else { ix };
                        (c, r)
                    };
                    pixel_of[ix * ny + iy] = Some(row * width + col);
                }
            }
            let mid = height / 2;
            let mut middle_row = vec![0; width];
            for (k, p) in pixel_of.iter().enumerate() {
                if let Some(p) = p {
                    if p / width == mid {
                        middle_row[p % width] = k;
                    }
                }
            }
            let uv: Vec<(f64, f64)> = s.points.iter().map(|p| (p.dot(u), p.dot(v))).collect();
            return Layout {
                width,
                height,
                pixel_of,
                middle_row,
                extent: extent_of(&uv, width, height),
                row_is_wall: true,
            };
        }
    }
    // Point list: splat into the bounding box of the wall.
    let uv: Vec<(f64, f64)> = s.points.iter().map(|p| (p.dot(u), p.dot(v))).collect();
    let (mut u0, mut u1, mut v0, mut v1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for &(a, b) in &uv {
        u0 = u0.min(a);
        u1 = u1.max(a);
        v0 = v0.min(b);
        v1 = v1.max(b);
    }
    let long = ((s.len() as f64).sqrt() * 2.0).clamp(16.0, 512.0);
    let (du, dv) = ((u1 - u0).max(1e-12), (v1 - v0).max(1e-12));
    let (width, height) = if du >= dv {
        (long as usize, ((long * dv / du).round() as usize).max(1))
    } else {
        (((long * du / dv).round() as usize).max(1), long as usize)
    };
    let pixel_of = uv
        .iter()
        .map(|&(a, b)| {
            let c = (((a - u0) / du) * (width - 1) as f64).round() as usize;
            let r = (((v1 - b) / dv) * (height - 1) as f64).round() as usize;
            Some(r.min(height - 1) * width + c.min(width - 1))
        })
        .collect();
    Layout {
        width,
        height,
        pixel_of,
        middle_row: (0..s.len()).collect(),
        extent: extent_of(&uv, width, height),
        row_is_wall: false,
    }
}

/// What the previews need of a capture, accumulated from its transients in order
/// ([`Previews::add_rows`]), so that a capture streamed block by block gets the previews
/// of the whole capture without being held: per sensor point the time-summed signal, and
/// the transients (summed over lasers for an exhaustive capture) of the sensor points on
/// the middle row of the preview. Memory: `n_sensors + middle_row · bins` f64.
pub struct Previews {
    lay: Layout,
    mode: CaptureMode,
    n_sensors: usize,
    bins: usize,
    time: TimeAxis,
    /// Σ_lasers Σ_t of each sensor point's transients.
    total: Vec<f64>,
    /// Column along the middle row of each sensor point, if it is on it.
    col_of: Vec<Option<usize>>,
    /// The middle row's transients, `col * bins + t`.
    slice: Vec<f64>,
    next: usize,
    n: usize,
}

impl Previews {
    pub fn new(
        mode: CaptureMode,
        lasers: &ScanPoints,
        sensors: &ScanPoints,
        time: &TimeAxis,
    ) -> Self {
        let bins = time.bins;
        let lay = layout(sensors);
        let mut col_of = vec![None; sensors.len()];
        for (c, &s) in lay.middle_row.iter().enumerate() {
            col_of[s] = Some(c);
        }
        let slice = vec![0.0; lay.middle_row.len() * bins];
        Self {
            mode,
            n_sensors: sensors.len(),
            bins,
            time: *time,
            total: vec![0.0; sensors.len()],
            col_of,
            slice,
            next: 0,
            n: Capture::transient_count(mode, lasers, sensors),
            lay,
        }
    }

    /// The previews of a whole capture.
    pub fn of(cap: &Capture) -> Self {
        let mut p = Self::new(cap.mode, &cap.lasers, &cap.sensors, &cap.time);
        p.add_rows(&cap.data);
        p
    }

    /// Adds the next transients (transient-major, whole transients, in order).
    pub fn add_rows(&mut self, rows: &[f32]) {
        for tr in rows.chunks_exact(self.bins) {
            let k = self.next;
            self.next += 1;
            let s = match self.mode {
                CaptureMode::Exhaustive => k % self.n_sensors,
                _ => k,
            };
            let Some(total) = self.total.get_mut(s) else {
                continue;
            };
            *total += tr.iter().map(|&x| x as f64).sum::<f64>();
            if let Some(c) = self.col_of[s] {
                let dst = &mut self.slice[c * self.bins..(c + 1) * self.bins];
                for (o, &x) in dst.iter_mut().zip(tr) {
                    *o += x as f64;
                }
            }
        }
    }

    /// Transients added so far, of the capture's [`Capture::n_transients`].
    pub fn progress(&self) -> (usize, usize) {
        (self.next, self.n)
    }

    /// Writes the previews of [`write_previews`] (the capture must be complete).
    pub fn write(&self, dir: impl AsRef<Path>, stem: &str) -> Result<Vec<PathBuf>, IoError> {
        let dir = dir.as_ref();
        if self.next != self.n {
            return Err(IoError::Image {
                path: dir.join(stem),
                detail: format!("previews of {} of {} transients", self.next, self.n),
            });
        }
        let (w, h, steady) = self.steady();
        let p_steady = dir.join(format!("{stem}_steady.png"));
        // PNGs are for looking at (axes, colour bar, title); the EXR keeps the raw grid.
        self.steady_figure(
            &format!("{stem}: steady-state image"),
            ColourBar::new("counts (summed over time)", Scale::Gamma(0.5), None)?,
        )?
        .write_png(&p_steady)?;
        let p_exr = dir.join(format!("{stem}_steady.exr"));
        let steady32: Vec<f32> = steady.iter().map(|&v| v as f32).collect();
        write_exr(&p_exr, w, h, &steady32)?;
        let p_xt = dir.join(format!("{stem}_xt.png"));
        let (_, _, _, _, per_row) = self.xt();
        self.xt_figure(
            &format!("{stem}: x–t slice through the middle row"),
            ColourBar::new(&counts_per_row(per_row), Scale::Log { floor: 1e-3 }, None)?,
        )?
        .write_png(&p_xt)?;
        Ok(vec![p_steady, p_xt, p_exr])
    }

    /// See [`steady_image`].
    pub fn steady(&self) -> (usize, usize, Vec<f64>) {
        let lay = &self.lay;
        let mut sum = vec![0.0; lay.width * lay.height];
        let mut cnt = vec![0u32; lay.width * lay.height];
        for (s, p) in lay.pixel_of.iter().enumerate() {
            if let Some(p) = *p {
                sum[p] += self.total[s];
                cnt[p] += 1;
            }
        }
        let img = sum
            .iter()
            .zip(&cnt)
            .map(|(&s, &c)| if c == 0 { f64::NAN } else { s / c as f64 })
            .collect();
        (lay.width, lay.height, img)
    }

    /// See [`xt_image`].
    pub fn xt(&self) -> (usize, usize, Vec<f64>, usize, usize) {
        let bins = self.bins;
        let slice = &self.slice;
        let width = self.lay.middle_row.len();
        let mut per_bin = vec![0.0f64; bins];
        for c in 0..width {
            for (t, p) in per_bin.iter_mut().enumerate() {
                *p += slice[c * bins + t].abs();
            }
        }
        let (t0, t1) = signal_range(&per_bin);
        let span = t1 - t0;
        let per_row = span.div_ceil(1024).max(1);
        let height = span.div_ceil(per_row);
        let mut img = vec![0.0; width * height];
        for c in 0..width {
            for t in t0..t1 {
                img[((t - t0) / per_row) * width + c] += slice[c * bins + t];
            }
        }
        (width, height, img, t0, per_row)
    }

    /// The steady image as a figure: wall x / y in metres (the wall frame of
    /// [`steady_image`]), colours by `bar`.
    pub fn steady_figure(&self, title: &str, bar: ColourBar) -> Result<HeatMap, FigureError> {
        let (w, h, img) = self.steady();
        let [l, r, b, t] = self.lay.extent;
        HeatMap::new(
            title,
            Axis::new("wall x", Unit::Metre, l, r)?,
            Axis::new("wall y", Unit::Metre, b, t)?,
            bar,
            w,
            h,
            img,
        )
    }

    /// The x–t slice as a figure: wall x in metres along the middle row of a grid (the
    /// scan index for a point list), path time in ps or ns downwards.
    pub fn xt_figure(&self, title: &str, bar: ColourBar) -> Result<HeatMap, FigureError> {
        let (w, h, img, t0, per_row) = self.xt();
        let x = if self.lay.row_is_wall {
            let [l, r, _, _] = self.lay.extent;
            Axis::new("wall x", Unit::Metre, l, r)?
        } else {
            Axis::new("scan point", Unit::ScanIndex, -0.5, w as f64 - 0.5)?
        };
        let ps = |bin: usize| (self.time.t_start_m + bin as f64 * self.time.bin_width_m) / M_PER_PS;
        let (top, bottom) = (ps(t0), ps(t0 + h * per_row));
        let (unit, f) = Unit::time_for_span(bottom - top);
        let y = Axis::new("path time", unit, bottom * f, top * f)?;
        HeatMap::new(title, x, y, bar, w, h, img)
    }
}

/// The colour-bar label of an x–t slice whose rows sum `per_row` bins.
pub fn counts_per_row(per_row: usize) -> String {
    if per_row > 1 {
        format!("counts per {per_row} bins")
    } else {
        "counts per bin".into()
    }
}

/// [`Previews::steady_figure`] of a whole capture.
pub fn steady_figure(cap: &Capture, title: &str, bar: ColourBar) -> Result<HeatMap, FigureError> {
    Previews::of(cap).steady_figure(title, bar)
}

/// [`Previews::xt_figure`] of a whole capture.
pub fn xt_figure(cap: &Capture, title: &str, bar: ColourBar) -> Result<HeatMap, FigureError> {
    Previews::of(cap).xt_figure(title, bar)
}

/// The steady-state (time-summed) image over the wall: `(width, height, values)`, row 0
/// at the top, x to the right and y up as seen from the side the wall normals face.
/// Pixels no scan point falls in are NaN.
pub fn steady_image(cap: &Capture) -> (usize, usize, Vec<f64>) {
    Previews::of(cap).steady()
}

/// The bins `[t0, t1)` that hold signal: the slice summed over its columns, smoothed over
/// ±bins/200, compared with its median (the background floor) plus five Poisson standard
/// deviations of the smoothed floor plus 0.2% of the peak above it; then widened by a
/// margin. All bins when nothing rises above the floor.
fn signal_range(per_bin: &[f64]) -> (usize, usize) {
    let bins = per_bin.len();
    let r = (bins / 200).max(1);
    let mut prefix = vec![0.0; bins + 1];
    for (i, &v) in per_bin.iter().enumerate() {
        prefix[i + 1] = prefix[i] + v;
    }
    let smooth: Vec<f64> = (0..bins)
        .map(|i| {
            let (a, b) = (i.saturating_sub(r), (i + r + 1).min(bins));
            (prefix[b] - prefix[a]) / (b - a) as f64
        })
        .collect();
    let mut sorted: Vec<f64> = smooth.iter().copied().filter(|v| v.is_finite()).collect();
    if sorted.is_empty() {
        return (0, bins);
    }
    sorted.sort_by(f64::total_cmp);
    let med = sorted[sorted.len() / 2];
    let peak = sorted[sorted.len() - 1];
    let thr = med + 5.0 * (med.max(1.0) / (2 * r + 1) as f64).sqrt() + 0.002 * (peak - med);
    let (Some(first), Some(last)) = (
        smooth.iter().position(|&v| v > thr),
        smooth.iter().rposition(|&v| v > thr),
    ) else {
        return (0, bins);
    };
    let margin = ((last + 1 - first) / 20).max(r).max(2);
    (first.saturating_sub(margin), (last + 1 + margin).min(bins))
}

/// The x–t slice through the middle row of the steady image: one column per point
/// along that row, time downwards, cropped to the bins that hold signal (see
/// `signal_range`) and binned to at most 1024 rows.
/// Returns `(width, height, values, first_bin, bins_per_row)`.
pub fn xt_image(cap: &Capture) -> (usize, usize, Vec<f64>, usize, usize) {
    Previews::of(cap).xt()
}

/// Nearest-neighbour enlargement of a row-major image by integer factors.
pub fn upscale(w: usize, h: usize, img: &[f64], fx: usize, fy: usize) -> (usize, usize, Vec<f64>) {
    let (nw, nh) = (w * fx, h * fy);
    let mut out = Vec::with_capacity(nw * nh);
    for y in 0..nh {
        let row = &img[(y / fy) * w..(y / fy + 1) * w];
        for x in 0..nw {
            out.push(row[x / fx]);
        }
    }
    (nw, nh, out)
}

/// Writes `<stem>_steady.png` (steady-state image over the wall, gamma 0.5),
/// `<stem>_xt.png` (x–t slice through the middle row, log scale, time downwards), both
/// figures with axes, colour bar and title ([`crate::figure`]), and
/// `<stem>_steady.exr` (the raw steady-state values) into `dir` and returns their paths.
pub fn write_previews(
    cap: &Capture,
    dir: impl AsRef<Path>,
    stem: &str,
) -> Result<Vec<PathBuf>, IoError> {
    let dir = dir.as_ref();
    let expected = cap.n_transients().checked_mul(cap.time.bins);
    if expected != Some(cap.data.len())
        || cap.sensors.is_empty()
        || cap.sensors.points.len() != cap.sensors.normals.len()
    {
        return Err(IoError::Image {
            path: dir.join(stem),
            detail: format!(
                "inconsistent capture: {} samples for {} transients x {} bins",
                cap.data.len(),
                cap.n_transients(),
                cap.time.bins
            ),
        });
    }
    Previews::of(cap).write(dir, stem)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn viridis_ends_and_middle_match_matplotlib() {
        // matplotlib: viridis(0) = (0.267, 0.0049, 0.3294), viridis(1) = (0.9932, 0.9062, 0.1439),
        // viridis(0.5) = (0.1276, 0.5669, 0.5506).
        assert_eq!(viridis(0.0), [68, 1, 84]);
        assert_eq!(viridis(1.0), [253, 231, 37]);
        assert_eq!(viridis(0.5), [33, 145, 140]);
        assert_eq!(viridis(f64::NAN), [0, 0, 0]);
    }

    #[test]
    fn log_and_gamma_scales() {
        let o = PngOptions {
            scale: Scale::Log { floor: 1e-3 },
            range: None,
        };
        let u = normalise(&[1000.0, 10.0, 1.0, 0.0], &o);
        assert_eq!(u, vec![1.0, 1.0 / 3.0, 0.0, 0.0]);
        let g = normalise(
            &[0.0, 0.25, 1.0],
            &PngOptions {
                scale: Scale::Gamma(0.5),
                range: None,
            },
        );
        assert_eq!(g, vec![0.0, 0.5, 1.0]);
    }
}
