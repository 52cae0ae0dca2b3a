//! Hidden objects: mesh files (OBJ, glTF/GLB), procedural shapes, transforms, materials.

use std::collections::HashMap;
use std::f64::consts::PI;
use std::path::Path;

use glam::{DAffine3, DMat3, DMat4, DVec3, Vec3};

use super::spec::{
    HiddenSpec, MaterialKind, MaterialSpec, RotationSpec, Scale, ShapeKind, ShapeSpec,
};
use super::{Ctx, SceneError};
use crate::world::Material;

/// A triangle with this area or less (m², after the transform) is degenerate.
pub const DEGENERATE_AREA_M2: f64 = 1e-12;

/// Default and largest tessellation resolutions of the procedural shapes.
pub const RECTANGLE_SUBDIVISIONS: (u32, u32) = (1, 1024);
pub const DISK_SEGMENTS: (u32, u32) = (64, 1 << 16);
pub const SPHERE_SUBDIVISIONS: (u32, u32) = (3, 7);

type Tri = [DVec3; 3];

/// Triangles of a procedural shape in its local frame (see [`ShapeSpec`]).
pub fn shape_triangles(s: &ShapeSpec) -> Result<Vec<Tri>, (String, String)> {
    let err = |f: &str, m: String| Err((f.to_string(), m));
    let positive = |f: &str, v: f64| -> Result<f64, (String, String)> {
        if v.is_finite() && v > 0.0 {
            Ok(v)
        } else {
            Err((
                f.to_string(),
                format!("expected a positive number, got {v}"),
            ))
        }
    };
    let (allowed, name): (&[&str], &str) = match s.kind {
        ShapeKind::Rectangle => (&["size_m", "subdivisions"], "rectangle"),
        ShapeKind::Disk => (&["radius_m", "segments"], "disk"),
        ShapeKind::Sphere => (&["radius_m", "subdivisions"], "sphere"),
    };
    for (f, set) in [
        ("size_m", s.size_m.is_some()),
        ("radius_m", s.radius_m.is_some()),
        ("subdivisions", s.subdivisions.is_some()),
        ("segments", s.segments.is_some()),
    ] {
        if set && !allowed.contains(&f) {
            return err(
                f,
                format!(
                    "does not apply to a {name} (it takes: type, {})",
                    allowed.join(", ")
                ),
            );
        }
    }
    let limit = |f: &str,
                 v: Option<u32>,
                 (def, max): (u32, u32),
                 min: u32|
     -> Result<u32, (String, String)> {
        let v = v.unwrap_or(def);
        if v < min || v > max {
            return Err((
                f.to_string(),
                format!("expected an integer in [{min}, {max}], got {v}"),
            ));
        }
        Ok(v)
    };
    match s.kind {
        ShapeKind::Rectangle => {
            let Some(size) = s.size_m else {
                return err("size_m", "is required by a rectangle".into());
            };
            let w = positive("size_m[0]", size[0])?;
            let h = positive("size_m[1]", size[1])?;
            let n = limit("subdivisions", s.subdivisions, RECTANGLE_SUBDIVISIONS, 1)? as usize;
            let p = |i: usize, j: usize| {
                DVec3::new(
                    (i as f64 / n as f64 - 0.5) * w,
                    (j as f64 / n as f64 - 0.5) * h,
                    0.0,
                )
            };
            let mut t = Vec::with_capacity(2 * n * n);
            for i in 0..n {
                for j in 0..n {
                    let (a, b, c, d) = (p(i, j), p(i + 1, j), p(i + 1, j + 1), p(i, j + 1));
                    t.push([a, b, c]);
                    t.push([a, c, d]);
                }
            }
            Ok(t)
        }
        ShapeKind::Disk => {
            let Some(r) = s.radius_m else {
                return err("radius_m", "is required by a disk".into());
            };
            let r = positive("radius_m", r)?;
            let n = limit("segments", s.segments, DISK_SEGMENTS, 3)? as usize;
            let p = |k: usize| {
                let a = 2.0 * PI * k as f64 / n as f64;
                DVec3::new(r * a.cos(), r * a.sin(), 0.0)
            };
            Ok((0..n).map(|k| [DVec3::ZERO, p(k), p(k + 1)]).collect())
        }
        ShapeKind::Sphere => {
            let Some(r) = s.radius_m else {
                return err("radius_m", "is required by a sphere".into());
            };
            let r = positive("radius_m", r)?;
            let n = limit("subdivisions", s.subdivisions, SPHERE_SUBDIVISIONS, 0)?;
            Ok(icosphere(n).into_iter().map(|t| t.map(|v| v * r)).collect())
        }
    }
}

/// Unit icosphere: the icosahedron with each triangle split in four `levels` times,
/// vertices pushed onto the sphere.
fn icosphere(levels: u32) -> Vec<Tri> {
    let g = (1.0 + 5f64.sqrt()) / 2.0;
    let mut v: Vec<DVec3> = [
        [-1.0, g, 0.0],
        [1.0, g, 0.0],
        [-1.0, -g, 0.0],
        [1.0, -g, 0.0],
        [0.0, -1.0, g],
        [0.0, 1.0, g],
        [0.0, -1.0, -g],
        [0.0, 1.0, -g],
        [g, 0.0, -1.0],
        [g, 0.0, 1.0],
        [-g, 0.0, -1.0],
        [-g, 0.0, 1.0],
    ]
    .iter()
    .map(|a| DVec3::from_array(*a).normalize())
    .collect();
    let mut f: Vec<[usize; 3]> = vec![
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ];
    for _ in 0..levels {
        let mut mid: HashMap<(usize, usize), usize> = HashMap::new();
        let mut m = |a: usize, b: usize, v: &mut Vec<DVec3>| {
            let key = (a.min(b), a.max(b));
            *mid.entry(key).or_insert_with(|| {
                v.push(((v[a] + v[b]) * 0.5).normalize());
                v.len() - 1
            })
        };
        let mut nf = Vec::with_capacity(f.len() * 4);
        for [a, b, c] in f {
            let ab = m(a, b, &mut v);
            let bc = m(b, c, &mut v);
            let ca = m(c, a, &mut v);
            nf.extend_from_slice(&[[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]);
        }
        f = nf;
    }
    f.into_iter().map(|[a, b, c]| [v[a], v[b], v[c]]).collect()
}

/// R of a rotation spec: Euler degrees as R = Rz·Ry·Rx (x first, fixed axes) or a
/// right-handed axis-angle.
pub fn rotation_matrix(r: &RotationSpec) -> Result<DMat3, (String, String)> {
    match (r.euler_deg, r.axis, r.angle_deg) {
        (Some(e), None, None) => {
            if e.iter().any(|v| !v.is_finite()) {
                return Err(("euler_deg".into(), "expected finite numbers".into()));
            }
            let [x, y, z] = e.map(f64::to_radians);
            Ok(DMat3::from_rotation_z(z) * DMat3::from_rotation_y(y) * DMat3::from_rotation_x(x))
        }
        (None, Some(axis), Some(angle)) => {
            let a = DVec3::from_array(axis);
            let len = a.length();
            if !len.is_finite() || len < 1e-12 {
                return Err((
                    "axis".into(),
                    "is a zero vector; expected a direction".into(),
                ));
            }
            if !angle.is_finite() {
                return Err(("angle_deg".into(), "expected a finite number".into()));
            }
            Ok(DMat3::from_axis_angle(a / len, angle.to_radians()))
        }
        (None, Some(_), None) => Err(("angle_deg".into(), "is required with axis".into())),
        (None, None, Some(_)) => Err(("axis".into(), "is required with angle_deg".into())),
        (None, None, None) => Err((
            "euler_deg".into(),
            "give euler_deg, or axis and angle_deg".into(),
        )),
        _ => Err((
            "euler_deg".into(),
            "give either euler_deg or axis + angle_deg, not both".into(),
        )),
    }
}

fn material(m: Option<&MaterialSpec>, path: &str, ctx: &Ctx) -> Result<Material, SceneError> {
    let Some(m) = m else {
        return Ok(Material::Lambertian { albedo: 1.0 });
    };
    let (name, allowed): (&str, &[&str]) = match m.kind {
        MaterialKind::Lambertian => ("lambertian", &["albedo"]),
        MaterialKind::Phong => ("phong", &["kd", "ks", "exponent"]),
        MaterialKind::Retroreflective => ("retroreflective", &["kd", "ks", "exponent"]),
        MaterialKind::CornerCube => ("corner_cube", &["albedo", "beam_radius_m"]),
    };
    for (f, v) in [
        ("albedo", m.albedo),
        ("kd", m.kd),
        ("ks", m.ks),
        ("exponent", m.exponent),
        ("beam_radius_m", m.beam_radius_m),
    ] {
        if v.is_some() && !allowed.contains(&f) {
            return Err(ctx.field(
                format!("{path}.{f}"),
                format!(
                    "does not apply to a {name} material (it takes: type, {})",
                    allowed.join(", ")
                ),
            ));
        }
    }
    let req = |f: &str, v: Option<f64>| {
        v.ok_or_else(|| {
            ctx.field(
                format!("{path}.{f}"),
                format!("is required by a {name} material"),
            )
        })
    };
    Ok(match m.kind {
        MaterialKind::Lambertian => Material::Lambertian {
            albedo: ctx.in01(&format!("{path}.albedo"), m.albedo.unwrap_or(1.0))?,
        },
        MaterialKind::CornerCube => Material::CornerCube {
            albedo: ctx.in01(&format!("{path}.albedo"), m.albedo.unwrap_or(1.0))?,
            beam_radius_m: ctx.positive(
                &format!("{path}.beam_radius_m"),
                req("beam_radius_m", m.beam_radius_m)?,
            )?,
        },
        MaterialKind::Phong | MaterialKind::Retroreflective => {
            let kd = ctx.in01(&format!("{path}.kd"), req("kd", m.kd)?)?;
            let ks = ctx.in01(&format!("{path}.ks"), req("ks", m.ks)?)?;
            let exponent =
                ctx.non_negative(&format!("{path}.exponent"), req("exponent", m.exponent)?)?;
            if m.kind == MaterialKind::Phong {
                Material::Phong { kd, ks, exponent }
            } else {
                Material::Retroreflective { kd, ks, exponent }
            }
        }
    })
}

/// The triangles (world frame, f32) of one hidden object, each with its material (the
/// object's, scaled by `face_albedo` when given).
pub(crate) fn build_hidden(
    h: &HiddenSpec,
    path: &str,
    ctx: &Ctx,
) -> Result<Vec<([Vec3; 3], Material)>, SceneError> {
    let material = material(h.material.as_ref(), &format!("{path}.material"), ctx)?;
    let (tris, source) = match (&h.mesh, &h.shape) {
        (Some(_), Some(_)) => {
            return Err(ctx.field(
                format!("{path}.shape"),
                "give either mesh or shape, not both",
            ))
        }
        (None, None) => return Err(ctx.field(path, "needs a mesh (file) or a shape")),
        (Some(rel), None) => {
            let file = ctx.resolve(rel);
            let tris =
                load_mesh(&file).map_err(|m| ctx.referenced(format!("{path}.mesh"), &file, m))?;
            (tris, Some(file))
        }
        (None, Some(s)) => {
            let tris =
                shape_triangles(s).map_err(|(f, m)| ctx.field(format!("{path}.shape.{f}"), m))?;
            (tris, None)
        }
    };
    let src_err = |m: String| match &source {
        Some(f) => ctx.referenced(format!("{path}.mesh"), f, m),
        None => ctx.field(format!("{path}.shape"), m),
    };
    if tris.is_empty() {
        return Err(src_err("has no triangles".into()));
    }

    // Fit: bounding-box centre to the origin, largest extent size_m.
    let mut pre = DAffine3::IDENTITY;
    if let Some(fit) = &h.fit {
        let size = ctx.positive(&format!("{path}.fit.size_m"), fit.size_m)?;
        let (lo, hi) = tris
            .iter()
            .flatten()
            .fold((DVec3::INFINITY, DVec3::NEG_INFINITY), |(lo, hi), v| {
                (lo.min(*v), hi.max(*v))
            });
        let ext = (hi - lo).max_element();
        if !(ext.is_finite() && ext > 0.0) {
            return Err(src_err(format!(
                "cannot fit a mesh whose bounding box has extent {ext}"
            )));
        }
        let k = size / ext;
        pre = DAffine3::from_scale(DVec3::splat(k)) * DAffine3::from_translation(-(lo + hi) * 0.5);
    }
    let s = match h.scale {
        None => DVec3::ONE,
        Some(Scale::Uniform(k)) => DVec3::splat(ctx.positive(&format!("{path}.scale"), k)?),
        Some(Scale::PerAxis(v)) => {
            for (k, x) in v.iter().enumerate() {
                ctx.positive(&format!("{path}.scale[{k}]"), *x)?;
            }
            DVec3::from_array(v)
        }
    };
    let r = match &h.rotation {
        None => DMat3::IDENTITY,
        Some(r) => {
            rotation_matrix(r).map_err(|(f, m)| ctx.field(format!("{path}.rotation.{f}"), m))?
        }
    };
    let centre = h.fit.as_ref().and_then(|f| f.center);
    let t = match (h.translation, centre) {
        (Some(_), Some(_)) => {
            return Err(ctx.field(
                format!("{path}.translation"),
                "give either translation or fit.center, not both",
            ))
        }
        (Some(t), None) => ctx.finite3(&format!("{path}.translation"), t)?,
        (None, Some(c)) => ctx.finite3(&format!("{path}.fit.center"), c)?,
        (None, None) => DVec3::ZERO,
    };
    // p' = T + R·(S·fit(p))
    let m = DAffine3::from_translation(t) * DAffine3::from_mat3(r) * DAffine3::from_scale(s) * pre;

    let mut out = Vec::with_capacity(tris.len());
    let mut degenerate = 0usize;
    let mut first = None;
    for (i, tri) in tris.iter().enumerate() {
        let w = tri.map(|v| m.transform_point3(v).as_vec3());
        if w.iter().any(|v| !v.is_finite()) {
            return Err(src_err(format!(
                "triangle {i} has a non-finite vertex after the transform (overflow?)"
            )));
        }
        let [a, b, c] = w.map(|v| v.as_dvec3());
        let area = 0.5 * (b - a).cross(c - a).length();
        if area.is_nan() || area <= DEGENERATE_AREA_M2 {
            degenerate += 1;
            first.get_or_insert(i);
            continue;
        }
        out.push((w, i));
    }
    if degenerate > 0 && !h.drop_degenerate {
        return Err(src_err(format!(
            "{degenerate} degenerate (zero-area, ≤ {DEGENERATE_AREA_M2:e} m²) triangle(s) of {}, the first is triangle {}; \
             fix the mesh or set \"drop_degenerate\": true on this object to drop them",
            tris.len(),
            first.unwrap_or(0)
        )));
    }
    if out.is_empty() {
        return Err(src_err(
            "has no triangles left after dropping degenerate ones".into(),
        ));
    }
    let Some(fa) = &h.face_albedo else {
        return Ok(out.into_iter().map(|(t, _)| (t, material)).collect());
    };
    if fa.len() != tris.len() {
        return Err(ctx.field(
            format!("{path}.face_albedo"),
            format!(
                "expected one factor per triangle of the object ({}), got {}",
                tris.len(),
                fa.len()
            ),
        ));
    }
    if let Some(k) = fa
        .iter()
        .position(|f| !(f.is_finite() && (0.0..=1.0).contains(f)))
    {
        return Err(ctx.field(
            format!("{path}.face_albedo[{k}]"),
            format!("expected a factor in [0, 1], got {}", fa[k]),
        ));
    }
    Ok(out
        .into_iter()
        .map(|(t, i)| (t, material.scaled(fa[i])))
        .collect())
}

/// Loads a mesh file by extension: `.obj`, `.gltf`, `.glb`. Positions only.
pub fn load_mesh(file: &Path) -> Result<Vec<[DVec3; 3]>, String> {
    let bytes = super::read_input(file, "mesh file", true)
        .map_err(|e| format!("cannot read the mesh file: {e}"))?;
    let ext = file
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    let dir = file.parent().unwrap_or(Path::new("."));
    // Last line of defence: a panic inside a mesh library becomes an error.
    let load = std::panic::AssertUnwindSafe(|| match ext.as_str() {
        "obj" => load_obj(&bytes),
        "gltf" | "glb" => load_gltf(&bytes, dir),
        other => Err(format!(
            "unsupported mesh format {other:?} (use .obj, .gltf or .glb)"
        )),
    });
    std::panic::catch_unwind(load)
        .unwrap_or_else(|_| Err("the mesh library panicked on this file (malformed?)".into()))
}

fn check_vertices(pos: &[[f64; 3]]) -> Result<(), String> {
    if let Some(i) = pos.iter().position(|p| p.iter().any(|v| !v.is_finite())) {
        return Err(format!("vertex {i} is not finite: {:?}", pos[i]));
    }
    Ok(())
}

fn index_tris(pos: &[[f64; 3]], idx: &[u32], what: &str) -> Result<Vec<Tri>, String> {
    if !idx.len().is_multiple_of(3) {
        return Err(format!(
            "{what}: index count {} is not a multiple of 3",
            idx.len()
        ));
    }
    let mut out = Vec::with_capacity(idx.len() / 3);
    for (t, c) in idx.chunks_exact(3).enumerate() {
        let mut tri = [DVec3::ZERO; 3];
        for k in 0..3 {
            let i = c[k] as usize;
            let p = pos.get(i).ok_or_else(|| {
                format!(
                    "{what}: triangle {t} refers to vertex {i}, but there are {} vertices",
                    pos.len()
                )
            })?;
            tri[k] = DVec3::from_array(*p);
        }
        out.push(tri);
    }
    Ok(out)
}

/// The 1-based line of an OBJ file that `err` (tobj's error, which names no line) is
/// about: the first line that is not UTF-8, the first `v`/`vn`/`vt` line whose numbers
/// do not parse, or the first `f` line with a bad or out-of-range index.
fn obj_error_line(bytes: &[u8], err: &tobj::LoadError) -> Option<usize> {
    use tobj::LoadError as E;
    let lines = bytes.split(|&b| b == b'\n');
    let numbers = |rest: &[&str], min: usize| {
        rest.len() >= min && rest.iter().all(|t| t.parse::<f32>().is_ok())
    };
    let mut counts = [0usize; 3]; // v, vt, vn
    for (i, raw) in lines.enumerate() {
        let Ok(text) = std::str::from_utf8(raw) else {
            return Some(i + 1);
        };
        let mut toks = text.split_whitespace();
        let key = toks.next().unwrap_or("");
        let rest: Vec<&str> = toks.collect();
        let bad = match (key, err) {
            ("v", E::PositionParseError) => !numbers(&rest, 3),
            ("vt", E::TexcoordParseError) => !numbers(&rest, 1),
            ("vn", E::NormalParseError) => !numbers(&rest, 3),
            (
                "f",
                E::FaceParseError
                | E::FaceVertexOutOfBounds
                | E::FaceTexCoordOutOfBounds
                | E::FaceNormalOutOfBounds
                | E::InvalidPolygon,
            ) => {
                rest.len() < 3
                    || rest.iter().any(|t| {
                        t.split('/').zip(counts).any(|(ix, n)| {
                            !ix.is_empty()
                                && match ix.parse::<i64>() {
                                    Ok(v) => v == 0 || v.unsigned_abs() as usize > n,
                                    Err(_) => true,
                                }
                        })
                    })
            }
            _ => false,
        };
        if bad {
            return Some(i + 1);
        }
        match key {
            "v" => counts[0] += 1,
            "vt" => counts[1] += 1,
            "vn" => counts[2] += 1,
            _ => {}
        }
    }
    None
}

/// OBJ via tobj: faces triangulated as fans, materials ignored.
fn load_obj(bytes: &[u8]) -> Result<Vec<Tri>, String> {
    let opts = tobj::LoadOptions {
        triangulate: true,
        single_index: false,
        ignore_points: true,
        ignore_lines: true,
    };
    let mut reader = std::io::BufReader::new(bytes);
    let (models, _materials) =
        tobj::load_obj_buf(&mut reader, &opts, |_| Err(tobj::LoadError::OpenFileFailed)).map_err(
            |e| match obj_error_line(bytes, &e) {
                Some(line) => format!("malformed OBJ: line {line}: {e}"),
                None => format!("malformed OBJ: {e}"),
            },
        )?;
    let mut out = Vec::new();
    for (mi, m) in models.iter().enumerate() {
        let pos: Vec<[f64; 3]> = m
            .mesh
            .positions
            .chunks_exact(3)
            .map(|c| [c[0] as f64, c[1] as f64, c[2] as f64])
            .collect();
        check_vertices(&pos).map_err(|e| format!("object {mi} ({}): {e}", m.name))?;
        out.extend(index_tris(
            &pos,
            &m.mesh.indices,
            &format!("object {mi} ({})", m.name),
        )?);
    }
    if out.is_empty() {
        return Err("the OBJ file has no faces".into());
    }
    Ok(out)
}

/// glTF 2.0 (JSON with external or embedded buffers, or GLB): the triangles of every
/// mesh reachable from the default scene (else the first scene; else every mesh
/// untransformed), with node transforms applied.
fn load_gltf(bytes: &[u8], dir: &Path) -> Result<Vec<Tri>, String> {
    // gltf-json 1.4's validation indexes `accessors` with the POSITION index unchecked, so
    // check every accessor reference first on the unvalidated document.
    let raw = gltf::Gltf::from_slice_without_validation(bytes)
        .map_err(|e| format!("malformed glTF: {e}"))?;
    let root = raw.document.as_json();
    let n_acc = root.accessors.len();
    for (mi, m) in root.meshes.iter().enumerate() {
        for (pi, p) in m.primitives.iter().enumerate() {
            let mut refs: Vec<usize> = p.attributes.values().map(|i| i.value()).collect();
            refs.extend(p.indices.iter().map(|i| i.value()));
            for t in p.targets.iter().flatten() {
                refs.extend(
                    [&t.positions, &t.normals, &t.tangents]
                        .into_iter()
                        .flatten()
                        .map(|i| i.value()),
                );
            }
            if let Some(bad) = refs.into_iter().find(|&i| i >= n_acc) {
                return Err(format!(
                    "malformed glTF: mesh {mi} primitive {pi} refers to accessor {bad}, but there are {n_acc}"
                ));
            }
        }
    }
    let g = gltf::Gltf::from_slice(bytes).map_err(|e| format!("malformed glTF: {e}"))?;
    let buffers = gltf::import_buffers(&g.document, Some(dir), g.blob.clone())
        .map_err(|e| format!("cannot load the glTF buffers: {e}"))?;
    let mut out = Vec::new();
    let scene = g
        .document
        .default_scene()
        .or_else(|| g.document.scenes().next());
    match scene {
        Some(s) => {
            for n in s.nodes() {
                gltf_node(&n, DMat4::IDENTITY, &buffers, &mut out, 0)?;
            }
        }
        None => {
            for m in g.document.meshes() {
                gltf_mesh(&m, DMat4::IDENTITY, &buffers, &mut out)?;
            }
        }
    }
    if out.is_empty() {
        return Err("the glTF file has no triangles".into());
    }
    Ok(out)
}

fn gltf_node(
    n: &gltf::Node,
    parent: DMat4,
    buffers: &[gltf::buffer::Data],
    out: &mut Vec<Tri>,
    depth: usize,
) -> Result<(), String> {
    if depth > 64 {
        return Err("glTF node hierarchy deeper than 64 (a cycle?)".into());
    }
    let cols = n.transform().matrix().map(|c| c.map(f64::from));
    let m = parent * DMat4::from_cols_array_2d(&cols);
    if let Some(mesh) = n.mesh() {
        gltf_mesh(&mesh, m, buffers, out)?;
    }
    for c in n.children() {
        gltf_node(&c, m, buffers, out, depth + 1)?;
    }
    Ok(())
}

fn gltf_mesh(
    mesh: &gltf::Mesh,
    m: DMat4,
    buffers: &[gltf::buffer::Data],
    out: &mut Vec<Tri>,
) -> Result<(), String> {
    for (pi, p) in mesh.primitives().enumerate() {
        let what = format!("mesh {} primitive {pi}", mesh.index());
        if p.mode() != gltf::mesh::Mode::Triangles {
            return Err(format!(
                "{what}: mode {:?} is not supported (triangles only)",
                p.mode()
            ));
        }
        let reader = p.reader(|b| buffers.get(b.index()).map(|d| d.0.as_slice()));
        let pos: Vec<[f64; 3]> = reader
            .read_positions()
            .ok_or_else(|| format!("{what}: no POSITION attribute"))?
            .map(|v| {
                m.transform_point3(DVec3::new(v[0] as f64, v[1] as f64, v[2] as f64))
                    .to_array()
            })
            .collect();
        check_vertices(&pos).map_err(|e| format!("{what}: {e}"))?;
        let idx: Vec<u32> = match reader.read_indices() {
            Some(i) => i.into_u32().collect(),
            None => (0..pos.len() as u32).collect(),
        };
        out.extend(index_tris(&pos, &idx, &what)?);
    }
    Ok(())
}
