//! Scan patterns on the wall and the point / number files they may read.

use std::f64::consts::PI;
use std::path::Path;

use glam::DVec3;
use nlos_core::rng::{domain, stream};
use nlos_core::ScanPoints;
use rand::RngExt;

use super::spec::{PatternKind, PatternSpec};
use super::{Ctx, SceneError};
use crate::world::Wall;

/// How far a point may be from the wall plane (it is then projected onto it), metres.
pub const PLANE_TOLERANCE_M: f64 = 1e-4;
/// How far a point may be outside the wall rectangle, metres.
pub const EDGE_TOLERANCE_M: f64 = 1e-6;

/// Checks that `p` lies on the wall patch; returns it projected onto the plane.
pub fn on_wall(p: DVec3, wall: &Wall) -> Result<DVec3, String> {
    let d = p - wall.centre;
    let off = d.dot(wall.normal);
    if off.abs() > PLANE_TOLERANCE_M {
        return Err(format!(
            "point {p} is {off:.3e} m off the wall plane (tolerance {PLANE_TOLERANCE_M} m)"
        ));
    }
    let a = d.dot(wall.u_axis);
    let b = d.dot(wall.v_axis());
    let (hu, hv) = (wall.size[0] * 0.5, wall.size[1] * 0.5);
    if a.abs() > hu + EDGE_TOLERANCE_M || b.abs() > hv + EDGE_TOLERANCE_M {
        return Err(format!(
            "point {p} (u = {a:.4}, v = {b:.4} m) lies outside the {} m × {} m wall patch",
            wall.size[0], wall.size[1]
        ));
    }
    Ok(p - wall.normal * off)
}

fn fields_set(p: &PatternSpec) -> Vec<&'static str> {
    let mut v = Vec::new();
    let mut f = |set: bool, name: &'static str| {
        if set {
            v.push(name)
        }
    };
    f(p.n.is_some(), "n");
    f(p.count.is_some(), "count");
    f(p.size_m.is_some(), "size_m");
    f(p.center_uv.is_some(), "center_uv");
    f(p.rings.is_some(), "rings");
    f(p.points_per_ring.is_some(), "points_per_ring");
    f(p.radius_m.is_some(), "radius_m");
    f(p.seed.is_some(), "seed");
    f(p.path.is_some(), "path");
    f(p.points.is_some(), "points");
    v
}

/// (name, required fields, optional fields)
fn kind_fields(
    k: PatternKind,
) -> (
    &'static str,
    &'static [&'static str],
    &'static [&'static str],
) {
    match k {
        PatternKind::Grid => ("grid", &["n"], &["size_m", "center_uv"]),
        PatternKind::Circles => (
            "circles",
            &["rings", "points_per_ring", "radius_m"],
            &["center_uv"],
        ),
        PatternKind::Random => ("random", &["count"], &["size_m", "center_uv", "seed"]),
        PatternKind::Spiral => ("spiral", &["count", "radius_m"], &["center_uv"]),
        PatternKind::File => ("file", &["path"], &[]),
        PatternKind::List => ("list", &["points"], &[]),
    }
}

/// Builds the scan points of `spec` on `wall`; `path` is the JSON path of the pattern.
pub(crate) fn build(
    spec: &PatternSpec,
    path: &str,
    wall: &Wall,
    ctx: &Ctx,
) -> Result<ScanPoints, SceneError> {
    let (name, required, optional) = kind_fields(spec.kind);
    let set = fields_set(spec);
    for r in required {
        if !set.contains(r) {
            return Err(ctx.field(
                format!("{path}.{r}"),
                format!("is required by a {name} pattern"),
            ));
        }
    }
    if let Some(bad) = set
        .iter()
        .find(|f| !required.contains(f) && !optional.contains(f))
    {
        let mut all: Vec<&str> = required.to_vec();
        all.extend_from_slice(optional);
        return Err(ctx.field(
            format!("{path}.{bad}"),
            format!(
                "does not apply to a {name} pattern (it takes: type, {})",
                all.join(", ")
            ),
        ));
    }
    let c_uv = spec.center_uv.unwrap_or([0.0, 0.0]);
    if c_uv.iter().any(|v| !v.is_finite()) {
        return Err(ctx.field(format!("{path}.center_uv"), "expected finite numbers"));
    }
    let centre = wall.centre + wall.u_axis * c_uv[0] + wall.v_axis() * c_uv[1];
    let size = match spec.size_m {
        Some(s) => {
            for (k, v) in s.iter().enumerate() {
                ctx.positive(&format!("{path}.size_m[{k}]"), *v)?;
            }
            s
        }
        None => wall.size,
    };
    let radius = match spec.radius_m {
        Some(r) => ctx.positive(&format!("{path}.radius_m"), r)?,
        None => 0.0,
    };
    let check_count = |n: Option<usize>, what: &str| -> Result<usize, SceneError> {
        let n = n.ok_or_else(|| {
            ctx.too_large(format!("{path}.{what}"), "the number of points overflows")
        })?;
        if n == 0 {
            return Err(ctx.field(
                format!("{path}.{what}"),
                "the scan pattern is empty (0 points)",
            ));
        }
        // A point and its normal: 48 bytes.
        if n as u128 * 48 > ctx.memory_limit {
            return Err(ctx.too_large(
                format!("{path}.{what}"),
                format!(
                    "{n} points would need more memory than the limit of {} bytes",
                    ctx.memory_limit
                ),
            ));
        }
        Ok(n)
    };

    let (points, grid) = match spec.kind {
        PatternKind::Grid => {
            let n = spec.n.unwrap_or([0, 0]);
            check_count(n[0].checked_mul(n[1]), "n")?;
            let g = ScanPoints::grid_on_plane(centre, wall.normal, wall.u_axis, size, n);
            (g.points, Some(n))
        }
        PatternKind::Circles => {
            let rings = spec.rings.unwrap_or(0);
            let per = spec.points_per_ring.unwrap_or(0);
            check_count(rings.checked_mul(per), "rings")?;
            let (u, v) = (wall.u_axis, wall.v_axis());
            let mut pts = Vec::with_capacity(rings * per);
            for k in 1..=rings {
                let r = radius * k as f64 / rings as f64;
                for j in 0..per {
                    let a = 2.0 * PI * j as f64 / per as f64;
                    pts.push(centre + u * (r * a.cos()) + v * (r * a.sin()));
                }
            }
            (pts, None)
        }
        PatternKind::Random => {
            let n = check_count(spec.count, "count")?;
            let mut rng = stream(spec.seed.unwrap_or(0), domain::SCAN_PATTERN, 0);
            let (u, v) = (wall.u_axis, wall.v_axis());
            let pts = (0..n)
                .map(|_| {
                    let a = (rng.random::<f64>() - 0.5) * size[0];
                    let b = (rng.random::<f64>() - 0.5) * size[1];
                    centre + u * a + v * b
                })
                .collect();
            (pts, None)
        }
        PatternKind::Spiral => {
            // Golden-angle (Fermat) spiral: r_k = R·√((k+½)/n), θ_k = k·π(3−√5).
            let n = check_count(spec.count, "count")?;
            let golden = PI * (3.0 - 5f64.sqrt());
            let (u, v) = (wall.u_axis, wall.v_axis());
            let pts = (0..n)
                .map(|k| {
                    let r = radius * ((k as f64 + 0.5) / n as f64).sqrt();
                    let a = golden * k as f64;
                    centre + u * (r * a.cos()) + v * (r * a.sin())
                })
                .collect();
            (pts, None)
        }
        PatternKind::File => {
            let rel = spec.path.clone().unwrap_or_default();
            let file = ctx.resolve(&rel);
            let pts = read_points(&file, wall, ctx, &format!("{path}.path"))?;
            check_count(Some(pts.len()), "path")?;
            (pts, None)
        }
        PatternKind::List => {
            let pts: Vec<DVec3> = spec
                .points
                .clone()
                .unwrap_or_default()
                .into_iter()
                .map(DVec3::from_array)
                .collect();
            check_count(Some(pts.len()), "points")?;
            (pts, None)
        }
    };
    let mut projected = Vec::with_capacity(points.len());
    for (i, p) in points.iter().enumerate() {
        let q = on_wall(*p, wall).map_err(|m| {
            let where_ = match spec.kind {
                PatternKind::List => format!("{path}.points[{i}]"),
                PatternKind::File => format!("{path}.path"),
                _ => path.to_string(),
            };
            ctx.field(where_, format!("scan point {i}: {m}"))
        })?;
        projected.push(q);
    }
    let normals = vec![wall.normal; projected.len()];
    ScanPoints::new(projected, normals, grid).map_err(|e| ctx.field(path, e.to_string()))
}

/// Splits a CSV line on commas, semicolons, tabs or spaces.
fn cells(line: &str) -> impl Iterator<Item = &str> {
    line.split(|c: char| c == ',' || c == ';' || c.is_whitespace())
        .filter(|s| !s.is_empty())
}

/// Rows of numbers from a CSV file: `#` comments and blank lines skipped, a first row
/// that is not numeric taken as a header. NaN and infinities are errors.
fn csv_rows(
    text: &str,
    file: &Path,
    ctx: &Ctx,
    path: &str,
) -> Result<Vec<(usize, Vec<f64>)>, SceneError> {
    let mut rows = Vec::new();
    let mut first = true;
    for (ln, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let parsed: Result<Vec<f64>, _> = cells(line).map(str::parse::<f64>).collect();
        match parsed {
            Ok(vals) => {
                if let Some(c) = vals.iter().position(|v| !v.is_finite()) {
                    return Err(ctx.referenced(
                        path,
                        file,
                        format!(
                            "line {}: value {} is not finite ({})",
                            ln + 1,
                            c + 1,
                            vals[c]
                        ),
                    ));
                }
                rows.push((ln + 1, vals));
            }
            Err(_) if first => {}
            Err(e) => {
                return Err(ctx.referenced(
                    path,
                    file,
                    format!("line {}: not a number ({e}): {line:?}", ln + 1),
                ))
            }
        }
        first = false;
    }
    Ok(rows)
}

fn read_text(file: &Path, ctx: &Ctx, path: &str) -> Result<String, SceneError> {
    super::read_input_text(file, "point or Γ file")
        .map_err(|e| ctx.referenced(path, file, format!("cannot read: {e}")))
}

fn is_json(file: &Path) -> bool {
    file.extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("json"))
}

/// Wall points from a CSV or JSON file: rows of `x, y, z` (world metres) or `u, v`
/// (wall frame, metres from the wall centre), all rows the same width.
fn read_points(file: &Path, wall: &Wall, ctx: &Ctx, path: &str) -> Result<Vec<DVec3>, SceneError> {
    let text = read_text(file, ctx, path)?;
    let rows: Vec<(usize, Vec<f64>)> = if is_json(file) {
        let v: Vec<Vec<f64>> = serde_json::from_str(&text).map_err(|e| {
            ctx.referenced(
                path,
                file,
                format!("expected a JSON array of [x, y, z] or [u, v] points: {e}"),
            )
        })?;
        v.into_iter().enumerate().collect()
    } else {
        csv_rows(&text, file, ctx, path)?
    };
    let what = if is_json(file) { "point" } else { "line" };
    let width = rows.first().map(|r| r.1.len()).unwrap_or(3);
    let mut pts = Vec::with_capacity(rows.len());
    for (at, r) in rows {
        if r.len() != width || !(width == 2 || width == 3) {
            return Err(ctx.referenced(
                path,
                file,
                format!(
                    "{what} {at}: expected {} numbers (x, y, z or u, v), got {}",
                    width.clamp(2, 3),
                    r.len()
                ),
            ));
        }
        pts.push(if width == 3 {
            DVec3::new(r[0], r[1], r[2])
        } else {
            wall.centre + wall.u_axis * r[0] + wall.v_axis() * r[1]
        });
    }
    Ok(pts)
}

/// All numbers of a CSV file (row-major) or a JSON array (nested arrays flattened).
pub(crate) fn read_numbers(file: &Path, ctx: &Ctx, path: &str) -> Result<Vec<f64>, SceneError> {
    let text = read_text(file, ctx, path)?;
    if is_json(file) {
        let v: serde_json::Value = serde_json::from_str(&text)
            .map_err(|e| ctx.referenced(path, file, format!("malformed JSON: {e}")))?;
        let mut out = Vec::new();
        let mut stack = vec![&v];
        // Depth-first, preserving order.
        while let Some(x) = stack.pop() {
            match x {
                serde_json::Value::Number(n) => match n.as_f64() {
                    Some(f) => out.push(f),
                    None => {
                        return Err(ctx.referenced(
                            path,
                            file,
                            format!("number {n} is out of range"),
                        ))
                    }
                },
                serde_json::Value::Array(a) => stack.extend(a.iter().rev()),
                other => {
                    return Err(ctx.referenced(
                        path,
                        file,
                        format!("expected numbers or arrays of numbers, found {other}"),
                    ))
                }
            }
        }
        Ok(out)
    } else {
        Ok(csv_rows(&text, file, ctx, path)?
            .into_iter()
            .flat_map(|r| r.1)
            .collect())
    }
}
