//! The real recordings as [`Capture`]s.
//!
//! - [`load_lct`]: Stanford's confocal captures (O'Toole, Lindell, Wetzstein, Nature 2018),
//!   `rect_data` + `width`.
//! - [`load_onsite`] / [`load_onsite_with_coordinates`]: the Onsite checkerboard capture
//!   (`data`, `positions`, `coordinates`, `speed_light`, `time_bin`).
//! - [`load_any`]: picks one of the above, or the y-tal HDF5 reader, from the file's content.
//!
//! Both recordings are shifted so that the direct wall return sits at bin 0, so their time
//! axes start at 0 and measure only the wall-to-wall part of the path
//! ([`PathTiming::ExcludeDeviceLegs`]).

use crate::mat::{read_mat, MatFile};
use crate::IoError;
use glam::{DMat3, DVec3};
use nlos_core::{Capture, CaptureMode, PathTiming, ScanPoints, TimeAxis, M_PER_PS};
use std::path::Path;

/// LCT bin width. The files do not store it; the authors' code hard-codes
/// `bin_resolution = 4e-12` (4 ps).
pub const LCT_BIN_PS: f64 = 4.0;

/// Reads an LCT confocal capture (`rect_data` (N1, N2, T), `width`).
///
/// Geometry: the wall is the plane z = 0 with normal +z (towards the hidden scene and the
/// device); the scanned square is x, y ∈ [−width, width] and the points are the centres
/// of an N1 × N2 grid of cells. Axes: `rect_data(i, j, t)` has x increasing with i and y
/// *decreasing* with j: `ix = i`, `iy = N2 − 1 − j` (0-based), transient `k = ix·N2 + iy`.
/// Why: a port of the authors' `cnlos_reconstruction.m` on `data_s_u.mat` reads "SU"
/// when drawn with rows = j downwards and columns = i decreasing rightwards (their own
/// front view: they permute to `(t, j, i)` and flip i). The letters face the wall, so
/// that view is the one from the wall towards the scene, whose right is −x and up is +y
/// in a right-handed frame with +z towards the scene; hence x ∥ +i and y ∥ −j. (Their
/// axis labels, x = flipped i and y = j, describe the mirror image of this frame.)
///
/// Time: 4 ps bins from t = 0 with [`PathTiming::ExcludeDeviceLegs`] (the direct return is
/// at bin 0). All bins are kept; the authors' reconstruction zeroes the first 600 bins,
/// which is the reconstruction's job, not the loader's (said in `scene_info`). The device
/// position is not recorded; both origins are set to the wall centre.
pub fn load_lct(path: impl AsRef<Path>) -> Result<Capture, IoError> {
    let m = read_mat(path.as_ref())?;
    lct_from_mat(&m)
}

pub(crate) fn lct_from_mat(m: &MatFile) -> Result<Capture, IoError> {
    let path = m.path();
    let width = m.scalar("width")?;
    if !(width.is_finite() && width > 0.0) {
        return Err(IoError::unexpected(
            path,
            "width",
            "a positive half side in metres",
            format!("{width}"),
        ));
    }
    let r = m.get("rect_data")?;
    let &[n1, n2, bins] = r.dims.as_slice() else {
        return Err(IoError::unexpected(
            path,
            "rect_data",
            "a 3-D array (N1, N2, T)",
            format!("size {:?}", r.dims),
        ));
    };
    if n1 == 0 || n2 == 0 || bins == 0 {
        return Err(IoError::unexpected(
            path,
            "rect_data",
            "a non-empty array",
            format!("size {:?}", r.dims),
        ));
    }
    if let Some(i) = r.data.iter().position(|v| !v.is_finite()) {
        return Err(IoError::unexpected(
            path,
            "rect_data",
            "finite counts",
            format!("{} at element {i}", r.data[i]),
        ));
    }
    let n = n1 * n2;
    Capture::check_size(n, bins, crate::CAPTURE_LIMIT_BYTES)
        .map_err(|e| IoError::capture(path, e))?;
    let mut data = vec![0f32; n * bins];
    // MATLAB linear index of rect_data(i, j, t) with i = ix, j = n2 - 1 - iy, for
    // transient k = ix·n2 + iy. The transpose goes in blocks of bins, so that both the
    // reads (one (N1, N2) slice per bin) and the writes stay in cache.
    const BLOCK: usize = 16;
    for t0 in (0..bins).step_by(BLOCK) {
        let t1 = (t0 + BLOCK).min(bins);
        for (k, tr) in data.chunks_exact_mut(bins).enumerate() {
            let (ix, iy) = (k / n2, k % n2);
            let base = ix + n1 * (n2 - 1 - iy);
            for (t, v) in tr[t0..t1].iter_mut().enumerate() {
                *v = r.data[base + n * (t0 + t)] as f32;
            }
        }
    }
    let wall = ScanPoints::grid_on_plane(
        DVec3::ZERO,
        DVec3::Z,
        DVec3::X,
        [2.0 * width, 2.0 * width],
        [n1, n2],
    );
    let time = TimeAxis::new(
        bins,
        LCT_BIN_PS * M_PER_PS,
        0.0,
        PathTiming::ExcludeDeviceLegs,
    )
    .map_err(|e| IoError::capture(path, e))?;
    let mut cap = Capture::from_data(
        CaptureMode::Confocal,
        DVec3::ZERO,
        DVec3::ZERO,
        wall.clone(),
        wall,
        time,
        data,
    )
    .map_err(|e| IoError::capture(path, e))?;
    cap.scene_info = Some(format!(
        "{{\"original_format\": \"LCT_MAT\", \"source\": {src}, \"width_m\": {width}, \
         \"bin_width_ps\": {LCT_BIN_PS}, \"grid\": \"ix = i (x), iy = N2-1-j (y) for rect_data(i, j, t); +z towards the scene\", \
         \"note\": \"bin width hard-coded by the authors (not in the file); direct return at bin 0; \
         the authors' reconstruction zeroes bins 1-600, not done here; device position unknown (origins = wall centre)\"}}",
        src = json_str(&file_name(path)),
    ));
    Ok(cap)
}

/// Reads the Onsite checkerboard capture with wall-coordinate scan points; see
/// [`load_onsite_with_coordinates`].
pub fn load_onsite(path: impl AsRef<Path>) -> Result<Capture, IoError> {
    load_onsite_with_coordinates(path).map(|(c, _)| c)
}

/// Reads an Onsite capture (`data` (N, T) counts, one row per scan point; `positions`
/// (2, N) wall coordinates; `coordinates` (3, N) the same points in the scanner frame;
/// `speed_light`, `time_bin`).
///
/// The capture's points are the wall coordinates `(x, y, 0)` with normal +z, in the
/// file's order (transient k = data row k = column k of `positions`). When the positions
/// form a regular grid it is detected and set as `[slow, fast]`: axis 0 is the
/// coordinate that changes between runs of the file order, axis 1 the one that changes
/// within a run (for `checkerboard_grid.mat`: axis 0 = wall y, axis 1 = wall x, both
/// decreasing from 0.5 to −0.5, spacing 1/63 m). `scene_info` says which.
///
/// Time: bin width = `time_bin · speed_light` metres of path with the file's own c
/// (3e8, so 1.2 mm for 4 ps, not 4 ps·299 792 458 m/s); t = 0 at the direct wall return,
/// [`PathTiming::ExcludeDeviceLegs`].
///
/// The device origin is the scanner-frame origin carried into wall coordinates by a
/// least-squares rigid fit of `coordinates` against `positions` (the residual is in
/// `scene_info`); if the fit is poor the origins are left at the wall origin.
///
/// Returns the capture and the scanner-frame points (metres), in the same order.
pub fn load_onsite_with_coordinates(
    path: impl AsRef<Path>,
) -> Result<(Capture, Vec<DVec3>), IoError> {
    let m = read_mat(path.as_ref())?;
    onsite_from_mat(&m)
}

pub(crate) fn onsite_from_mat(m: &MatFile) -> Result<(Capture, Vec<DVec3>), IoError> {
    let path = m.path();
    let d = m.get("data")?;
    let &[n, bins] = d.dims.as_slice() else {
        return Err(IoError::unexpected(
            path,
            "data",
            "a 2-D array (points, bins)",
            format!("size {:?}", d.dims),
        ));
    };
    if n == 0 || bins == 0 {
        return Err(IoError::unexpected(
            path,
            "data",
            "a non-empty array",
            format!("size {:?}", d.dims),
        ));
    }
    let pos = m.get_dims("positions", &[2, n])?;
    let coords = m.get_dims("coordinates", &[3, n])?;
    let c = m.scalar("speed_light")?;
    let bin_s = m.scalar("time_bin")?;
    let bin_m = c * bin_s;
    if !(bin_m.is_finite() && bin_m > 0.0) {
        return Err(IoError::unexpected(
            path,
            "time_bin",
            "a positive bin width (time_bin · speed_light)",
            format!("time_bin {bin_s}, speed_light {c}"),
        ));
    }
    for (name, a) in [("data", d), ("positions", pos), ("coordinates", coords)] {
        if let Some(i) = a.data.iter().position(|v| !v.is_finite()) {
            return Err(IoError::unexpected(
                path,
                name,
                "finite values",
                format!("{} at element {i}", a.data[i]),
            ));
        }
    }
    Capture::check_size(n, bins, crate::CAPTURE_LIMIT_BYTES)
        .map_err(|e| IoError::capture(path, e))?;
    let mut data = vec![0f32; n * bins];
    for (k, tr) in data.chunks_exact_mut(bins).enumerate() {
        for (t, v) in tr.iter_mut().enumerate() {
            *v = d.data[k + n * t] as f32;
        }
    }
    let p2: Vec<[f64; 2]> = pos.data.chunks_exact(2).map(|c| [c[0], c[1]]).collect();
    let scanner: Vec<DVec3> = coords
        .data
        .chunks_exact(3)
        .map(|c| DVec3::new(c[0], c[1], c[2]))
        .collect();
    let grid = detect_grid(&p2);
    let points: Vec<DVec3> = p2.iter().map(|p| DVec3::new(p[0], p[1], 0.0)).collect();
    let wall = ScanPoints::new(points, vec![DVec3::Z; n], grid.map(|g| g.dims))
        .map_err(|e| IoError::capture(path, e))?;
    let fit = fit_wall_frame(&p2, &scanner);
    let (origin, fit_note) = match fit {
        Some((o, rms)) if rms < 1e-3 => (
            o,
            format!(
                "\"device_origin_wall_m\": [{}, {}, {}], \"wall_fit_rms_m\": {rms:e}",
                o.x, o.y, o.z
            ),
        ),
        Some((_, rms)) => (
            DVec3::ZERO,
            format!("\"device_origin_wall_m\": null, \"wall_fit_rms_m\": {rms:e}"),
        ),
        None => (DVec3::ZERO, "\"device_origin_wall_m\": null".to_string()),
    };
    let time = TimeAxis::new(bins, bin_m, 0.0, PathTiming::ExcludeDeviceLegs)
        .map_err(|e| IoError::capture(path, e))?;
    let mut cap = Capture::from_data(
        CaptureMode::Confocal,
        origin,
        origin,
        wall.clone(),
        wall,
        time,
        data,
    )
    .map_err(|e| IoError::capture(path, e))?;
    let grid_note = match grid {
        Some(g) => json_str(&g.describe()),
        None => "null".to_string(),
    };
    cap.scene_info = Some(format!(
        "{{\"original_format\": \"ONSITE_MAT\", \"source\": {src}, \"speed_light_m_per_s\": {c}, \
         \"time_bin_s\": {bin_s:e}, \"bin_width_m\": {bin_m}, \"grid\": {grid_note}, {fit_note}, \
         \"note\": \"points are the wall coordinates (positions, z = 0); each row shifted so the direct wall \
         return is at bin 0 and the wall peak zeroed by the authors\"}}",
        src = json_str(&file_name(path)),
    ));
    Ok((cap, scanner))
}

#[derive(Debug, Clone, Copy)]
struct Grid2 {
    dims: [usize; 2],
    /// Which coordinate (0 = x, 1 = y) varies along grid axis 1 (fast).
    fast: usize,
    step_fast: f64,
    step_slow: f64,
}

impl Grid2 {
    fn describe(&self) -> String {
        let name = |a: usize| if a == 0 { "x" } else { "y" };
        let sign = |s: f64| if s > 0.0 { "increasing" } else { "decreasing" };
        format!(
            "{}x{}: axis 0 = wall {} ({}, step {} m), axis 1 = wall {} ({}, step {} m)",
            self.dims[0],
            self.dims[1],
            name(1 - self.fast),
            sign(self.step_slow),
            self.step_slow.abs(),
            name(self.fast),
            sign(self.step_fast),
            self.step_fast.abs()
        )
    }
}

/// A regular grid in file order: runs of `r` points along one coordinate, the other
/// constant within a run and stepping regularly between runs.
fn detect_grid(p: &[[f64; 2]]) -> Option<Grid2> {
    let n = p.len();
    if n < 4 {
        return None;
    }
    let extent = p
        .iter()
        .flat_map(|q| q.iter())
        .fold(0.0f64, |m, v| m.max(v.abs()));
    let tol = 1e-9 * extent.max(1e-3);
    for fast in [0usize, 1] {
        let slow = 1 - fast;
        let r = p
            .iter()
            .take_while(|q| (q[slow] - p[0][slow]).abs() <= tol)
            .count();
        if r < 2 || !n.is_multiple_of(r) || n / r < 2 {
            continue;
        }
        let step_fast = p[1][fast] - p[0][fast];
        let step_slow = p[r][slow] - p[0][slow];
        if step_fast.abs() <= tol || step_slow.abs() <= tol {
            continue;
        }
        let ok = p.iter().enumerate().all(|(k, q)| {
            let (a, b) = (k / r, k % r);
            (q[fast] - (p[0][fast] + b as f64 * step_fast)).abs() <= tol * (1.0 + b as f64)
                && (q[slow] - (p[0][slow] + a as f64 * step_slow)).abs() <= tol * (1.0 + a as f64)
        });
        if ok {
            return Some(Grid2 {
                dims: [n / r, r],
                fast,
                step_fast,
                step_slow,
            });
        }
    }
    None
}

/// Least-squares affine fit `scanner ≈ a·x + b·y + t`, then the scanner origin in the
/// wall frame spanned by a, b and n = a×b. Returns (origin, rms residual in metres).
fn fit_wall_frame(p: &[[f64; 2]], s: &[DVec3]) -> Option<(DVec3, f64)> {
    // Normal equations of the design [x y 1].
    let mut ata = DMat3::ZERO;
    let mut atb = [DVec3::ZERO; 3];
    for (q, v) in p.iter().zip(s) {
        let row = DVec3::new(q[0], q[1], 1.0);
        ata += DMat3::from_cols(row * row.x, row * row.y, row * row.z);
        atb[0] += *v * row.x;
        atb[1] += *v * row.y;
        atb[2] += *v;
    }
    if ata.determinant().abs() < 1e-12 {
        return None;
    }
    let inv = ata.inverse();
    // Coefficients for each output coordinate: solve per component.
    let comp = |c: usize| -> DVec3 { inv * DVec3::new(atb[0][c], atb[1][c], atb[2][c]) };
    let (cx, cy, cz) = (comp(0), comp(1), comp(2));
    let a = DVec3::new(cx.x, cy.x, cz.x);
    let b = DVec3::new(cx.y, cy.y, cz.y);
    let t = DVec3::new(cx.z, cy.z, cz.z);
    let rss: f64 = p
        .iter()
        .zip(s)
        .map(|(q, v)| (a * q[0] + b * q[1] + t - *v).length_squared())
        .sum();
    let rms = (rss / p.len() as f64).sqrt();
    let nrm = a.cross(b);
    if nrm.length() < 1e-9 {
        return None;
    }
    let frame = DMat3::from_cols(a, b, nrm.normalize());
    if frame.determinant().abs() < 1e-9 {
        return None;
    }
    let o = frame.inverse() * (-t);
    o.is_finite().then_some((o, rms))
}

/// Reads any capture file nlos understands, deciding by content: an HDF5 file is read as
/// y-tal's layout ([`crate::hdf5::read_capture`]); a `.mat` with `rect_data` as LCT; a
/// `.mat` with `data` and `positions` as Onsite.
pub fn load_any(path: impl AsRef<Path>) -> Result<Capture, IoError> {
    let path = path.as_ref();
    crate::check_input(path, "capture file", true)?;
    let mut head = [0u8; 8];
    {
        use std::io::Read;
        let mut f = std::fs::File::open(path).map_err(|e| IoError::io(path, e))?;
        let mut got = 0;
        while got < head.len() {
            match f.read(&mut head[got..]) {
                Ok(0) => break,
                Ok(k) => got += k,
                Err(e) => return Err(IoError::io(path, e)),
            }
        }
    }
    if &head == b"\x89HDF\r\n\x1a\n" {
        return crate::hdf5::read_capture(path);
    }
    if head.starts_with(b"MATLAB") {
        let m = read_mat(path)?;
        if m.contains("rect_data") {
            return lct_from_mat(&m);
        }
        if m.contains("data") && m.contains("positions") {
            return onsite_from_mat(&m).map(|(c, _)| c);
        }
        let names: Vec<&str> = m.names().collect();
        return Err(IoError::UnknownFormat {
            path: path.to_path_buf(),
            detail: format!(
                "a MATLAB file, but neither LCT (`rect_data`) nor Onsite (`data` + `positions`); it holds: {}",
                names.join(", ")
            ),
        });
    }
    Err(IoError::UnknownFormat {
        path: path.to_path_buf(),
        detail: "neither HDF5 (y-tal capture) nor a MATLAB .mat file".into(),
    })
}

fn file_name(path: &Path) -> String {
    path.file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// A JSON string literal (also valid YAML, which is what y-tal parses `scene_info` with).
pub(crate) fn json_str(s: &str) -> String {
    let mut o = String::with_capacity(s.len() + 2);
    o.push('"');
    for ch in s.chars() {
        match ch {
            '"' => o.push_str("\\\""),
            '\\' => o.push_str("\\\\"),
            '\n' => o.push_str("\\n"),
            '\r' => o.push_str("\\r"),
            '\t' => o.push_str("\\t"),
            c if (c as u32) < 0x20 => o.push_str(&format!("\\u{:04x}", c as u32)),
            c => o.push(c),
        }
    }
    o.push('"');
    o
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn detects_a_fast_x_descending_grid_like_the_onsite_file() {
        let mut p = Vec::new();
        for a in 0..5 {
            for b in 0..4 {
                p.push([0.5 - b as f64 / 3.0, 0.5 - a as f64 * 0.25]);
            }
        }
        let g = detect_grid(&p).expect("a grid");
        assert_eq!(g.dims, [5, 4]);
        assert_eq!(g.fast, 0);
        assert!((g.step_fast + 1.0 / 3.0).abs() < 1e-12 && (g.step_slow + 0.25).abs() < 1e-12);
        p.swap(3, 7);
        assert!(detect_grid(&p).is_none());
    }

    #[test]
    fn rigid_fit_recovers_a_known_origin() {
        // Wall frame rotated 30° about y and shifted; the scanner sits at the scanner origin.
        let (s, c) = 30f64.to_radians().sin_cos();
        let a = DVec3::new(c, 0.0, -s);
        let b = DVec3::Y;
        let t = DVec3::new(0.2, -0.1, 1.3);
        let p: Vec<[f64; 2]> = (0..36)
            .map(|k| [(k % 6) as f64 * 0.1, (k / 6) as f64 * 0.1])
            .collect();
        let sc: Vec<DVec3> = p.iter().map(|q| a * q[0] + b * q[1] + t).collect();
        let (o, rms) = fit_wall_frame(&p, &sc).expect("fit");
        assert!(rms < 1e-12);
        // Check: a·o.x + b·o.y + n·o.z + t = 0.
        let n = a.cross(b).normalize();
        assert!((a * o.x + b * o.y + n * o.z + t).length() < 1e-12);
    }
}
