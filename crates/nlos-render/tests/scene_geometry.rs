//! Transforms, procedural shapes and mesh files do what docs/scene-format.md says.
#![allow(clippy::unwrap_used)]

use glam::{DVec3, Vec3};
use nlos_render::scene::{load_mesh, shape_triangles, ShapeKind, ShapeSpec};
use nlos_render::{Material, Role};
use nlos_testkit::scene::*;
use serde_json::{json, Value};

/// The hidden triangles of a scene with one object `obj`.
fn tris(obj: Value) -> Vec<[Vec3; 3]> {
    let mut v = base();
    set(&mut v, "/hidden", json!([obj]));
    let job = parse_in(&v, &scenes_dir()).unwrap_or_else(|e| panic!("{e}"));
    job.geometry
        .triangles
        .iter()
        .zip(&job.geometry.role)
        .filter(|(_, r)| **r == Role::Hidden)
        .map(|(t, _)| *t)
        .collect()
}

fn close(a: Vec3, b: [f32; 3]) -> bool {
    (a - Vec3::from_array(b)).length() < 1e-6
}

fn unit_rect() -> Value {
    json!({"shape": {"type": "rectangle", "size_m": [1, 1]}})
}

#[test]
fn unit_rectangle_lies_in_xy_with_known_vertices() {
    let t = tris(unit_rect());
    assert_eq!(t.len(), 2);
    assert!(
        close(t[0][0], [-0.5, -0.5, 0.0])
            && close(t[0][1], [0.5, -0.5, 0.0])
            && close(t[0][2], [0.5, 0.5, 0.0])
    );
    assert!(close(t[1][2], [-0.5, 0.5, 0.0]));
}

#[test]
fn rotation_90_about_x_maps_y_to_z() {
    // Rx(90°): (x, y, z) → (x, −z, y).
    let mut o = unit_rect();
    set(&mut o, "/rotation", json!({"euler_deg": [90, 0, 0]}));
    let t = tris(o.clone());
    assert!(close(t[0][0], [-0.5, 0.0, -0.5]), "{:?}", t[0][0]);
    assert!(close(t[0][2], [0.5, 0.0, 0.5]), "{:?}", t[0][2]);
    // The same as axis-angle.
    set(
        &mut o,
        "/rotation",
        json!({"axis": [2, 0, 0], "angle_deg": 90}),
    );
    let u = tris(o);
    for (a, b) in t.iter().flatten().zip(u.iter().flatten()) {
        assert!((*a - *b).length() < 1e-6);
    }
}

#[test]
fn euler_order_is_x_then_y_then_z() {
    // R = Rz(90)·Ry(90)·Rx(90) applied to the corner (0.5, 0.5, 0):
    // Rx: (0.5, 0, 0.5); Ry(90): (x, y, z) → (z, y, −x) = (0.5, 0, −0.5);
    // Rz(90): (x, y, z) → (−y, x, z) = (0, 0.5, −0.5).
    let mut o = unit_rect();
    set(&mut o, "/rotation", json!({"euler_deg": [90, 90, 90]}));
    let t = tris(o);
    assert!(close(t[0][2], [0.0, 0.5, -0.5]), "{:?}", t[0][2]);
}

#[test]
fn scale_then_rotate_then_translate() {
    // p' = T + R·(S·p): scale x by 2, rotate 90° about z, move by (1, 2, 3).
    let mut o = unit_rect();
    set(&mut o, "/scale", json!([2, 1, 1]));
    set(
        &mut o,
        "/rotation",
        json!({"axis": [0, 0, 1], "angle_deg": 90}),
    );
    set(&mut o, "/translation", json!([1, 2, 3]));
    let t = tris(o);
    // (0.5, 0.5, 0) → S (1, 0.5, 0) → Rz (−0.5, 1, 0) → T (0.5, 3, 3).
    assert!(close(t[0][2], [0.5, 3.0, 3.0]), "{:?}", t[0][2]);
    let mut o = unit_rect();
    set(&mut o, "/scale", json!(3));
    let t = tris(o);
    assert!(close(t[0][2], [1.5, 1.5, 0.0]));
}

#[test]
fn fit_normalises_the_bounding_box_before_the_transform() {
    let obj = json!({"mesh": "meshes/spot.obj", "fit": {"size_m": 0.5, "center": [0.1, 0.2, 0.6]}});
    let t = tris(obj);
    let (lo, hi) = t
        .iter()
        .flatten()
        .fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(l, h), v| {
            (l.min(*v), h.max(*v))
        });
    assert!(((hi - lo).max_element() - 0.5).abs() < 1e-5);
    assert!(((lo + hi) * 0.5 - Vec3::new(0.1, 0.2, 0.6)).length() < 1e-5);

    // fit, then rotate about the box centre, then move to fit.center.
    let obj = json!({"mesh": "meshes/spot.obj", "fit": {"size_m": 0.5, "center": [0, 0, 1]},
                     "rotation": {"euler_deg": [0, 0, 90]}});
    let t = tris(obj);
    let (lo, hi) = t
        .iter()
        .flatten()
        .fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(l, h), v| {
            (l.min(*v), h.max(*v))
        });
    assert!(((lo + hi) * 0.5 - Vec3::new(0.0, 0.0, 1.0)).length() < 1e-5);
    // Spot's largest extent is along z, so a rotation about z keeps it 0.5 m deep.
    assert!(((hi - lo).z - 0.5).abs() < 1e-5);
}

#[test]
fn procedural_shapes_have_the_documented_resolution() {
    let shape =
        |kind, size: Option<[f64; 2]>, r: Option<f64>, sub: Option<u32>, seg: Option<u32>| {
            ShapeSpec {
                kind,
                size_m: size,
                radius_m: r,
                subdivisions: sub,
                segments: seg,
            }
        };
    assert_eq!(
        shape_triangles(&shape(
            ShapeKind::Rectangle,
            Some([1.0, 2.0]),
            None,
            Some(3),
            None
        ))
        .unwrap()
        .len(),
        18
    );
    assert_eq!(
        shape_triangles(&shape(ShapeKind::Disk, None, Some(0.2), None, None))
            .unwrap()
            .len(),
        64
    );
    assert_eq!(
        shape_triangles(&shape(ShapeKind::Disk, None, Some(0.2), None, Some(8)))
            .unwrap()
            .len(),
        8
    );
    let sphere = shape_triangles(&shape(ShapeKind::Sphere, None, Some(0.3), None, None)).unwrap();
    assert_eq!(sphere.len(), 20 * 4usize.pow(3));
    for v in sphere.iter().flatten() {
        assert!((v.length() - 0.3).abs() < 1e-12);
    }
    let area: f64 = sphere
        .iter()
        .map(|[a, b, c]| 0.5 * (*b - *a).cross(*c - *a).length())
        .sum();
    let exact = 4.0 * std::f64::consts::PI * 0.09;
    assert!((area / exact - 1.0).abs() < 0.01, "{area} vs {exact}");
    assert_eq!(
        shape_triangles(&shape(ShapeKind::Sphere, None, Some(1.0), Some(0), None))
            .unwrap()
            .len(),
        20
    );
    let disk = shape_triangles(&shape(ShapeKind::Disk, None, Some(0.2), None, Some(4))).unwrap();
    assert!((disk[0][1] - DVec3::new(0.2, 0.0, 0.0)).length() < 1e-12);
}

#[test]
fn gltf_and_obj_give_the_same_triangles() {
    let obj = load_mesh(&scenes_dir().join("meshes/spot.obj")).unwrap();
    let glb = load_mesh(&scenes_dir().join("meshes/spot.glb")).unwrap();
    assert_eq!(obj.len(), 5856);
    assert_eq!(obj.len(), glb.len());
    for (a, b) in obj.iter().zip(&glb) {
        for k in 0..3 {
            assert!((a[k] - b[k]).length() < 1e-6, "{a:?} vs {b:?}");
        }
    }
    // Through the scene loader too, with the same transform.
    let mut o = json!({"mesh": "meshes/spot.obj", "fit": {"size_m": 0.5, "center": [0, 0, 0.6]},
                       "rotation": {"euler_deg": [0, 180, 0]}});
    let a = tris(o.clone());
    set(&mut o, "/mesh", json!("meshes/spot.glb"));
    let b = tris(o);
    assert_eq!(a, b);
}

#[test]
fn gltf_node_transforms_are_applied() {
    // quad.gltf: a unit square on a node translated by (0, 0, 0.5).
    let t = tris(json!({"mesh": "meshes/quad.gltf"}));
    assert_eq!(t.len(), 2);
    assert!(close(t[0][0], [-0.5, -0.5, 0.5]) && close(t[0][2], [0.5, 0.5, 0.5]));
}

#[test]
fn wall_triangles_and_materials_are_added() {
    let mut v = base();
    set(&mut v, "/wall/albedo", json!(0.6));
    set(
        &mut v,
        "/hidden/0/material",
        json!({"type": "retroreflective", "kd": 0.1, "ks": 0.8, "exponent": 40}),
    );
    let job = parse(&v).unwrap();
    let g = &job.geometry;
    assert_eq!(g.triangles.len(), 4);
    assert_eq!(
        g.role,
        vec![Role::Hidden, Role::Hidden, Role::Wall, Role::Wall]
    );
    assert_eq!(
        g.materials,
        vec![
            Material::Retroreflective {
                kd: 0.1,
                ks: 0.8,
                exponent: 40.0
            },
            Material::Lambertian { albedo: 0.6 },
        ]
    );
    assert_eq!(&g.triangles[2..], &job.wall.triangles());
    // A corner-cube sheet (albedo defaults to 1, as a Lambertian's does).
    let mut v = base();
    set(
        &mut v,
        "/hidden/0/material",
        json!({"type": "corner_cube", "beam_radius_m": 0.01}),
    );
    assert_eq!(
        parse(&v).unwrap().geometry.materials[0],
        Material::CornerCube {
            albedo: 1.0,
            beam_radius_m: 0.01
        }
    );
    // Default material: Lambertian, albedo 1.
    let job = parse(&base()).unwrap();
    assert_eq!(
        job.geometry.materials[0],
        Material::Lambertian { albedo: 1.0 }
    );
}

#[test]
fn defaults_are_the_documented_ones() {
    let mut v = base();
    remove(&mut v, "/time");
    let job = parse(&v).unwrap();
    let t = job.setup.time;
    assert_eq!(t.bins, 2048);
    assert!((t.bin_width_ps() - 4.0).abs() < 1e-9);
    assert_eq!(t.t_start_m, 0.0);
    assert_eq!(t.timing, nlos_core::PathTiming::ExcludeDeviceLegs);
    assert_eq!(job.gamma, nlos_render::Gamma::Map(vec![1.0; 16]));
    assert_eq!(job.sensor, nlos_core::SensorModel::default());
    let s = &job.settings;
    assert_eq!(
        s.method,
        nlos_render::Method::Deterministic {
            max_solid_angle_sr: 1e-3,
            max_footprint_bins: 0.5
        }
    );
    assert_eq!((s.seed, s.threads, s.direct), (0, 0, false));
    assert_eq!(s.terms, nlos_render::Terms::default());
    assert!(!s.terms.interreflection && s.terms.visibility);

    let mut v = base();
    set(
        &mut v,
        "/render",
        json!({"method": {"type": "monte_carlo"}, "terms": {"visibility": false}, "direct": true}),
    );
    set(&mut v, "/sensor", json!({"jitter": {"sigma_ps": 50}}));
    set(&mut v, "/time/bin_width", json!({"ns": 0.008}));
    set(&mut v, "/time/start", json!({"m": 0.5}));
    let job = parse(&v).unwrap();
    assert_eq!(
        job.settings.method,
        nlos_render::Method::MonteCarlo {
            samples_per_point: 4096,
            max_bounces: 3
        }
    );
    assert!(
        !job.settings.terms.visibility && job.settings.terms.wall_cos_laser && job.settings.direct
    );
    assert_eq!(
        job.sensor.jitter,
        Some(nlos_core::JitterModel::gaussian(50.0))
    );
    assert!((job.setup.time.bin_width_ps() - 8.0).abs() < 1e-9);
    assert_eq!(job.setup.time.t_start_m, 0.5);

    // Default u axis: x projected onto the wall plane.
    let mut v = base();
    remove(&mut v, "/wall/u_axis");
    assert_eq!(parse(&v).unwrap().wall.u_axis, DVec3::X);
    set(&mut v, "/wall/normal", json!([1, 0, 0]));
    set(
        &mut v,
        "/capture/scan",
        json!({"type": "grid", "n": [1, 1]}),
    );
    assert_eq!(parse(&v).unwrap().wall.u_axis, DVec3::Y);
}

#[test]
fn face_albedo_scales_each_triangles_material_and_is_checked() {
    // Two triangles of a rectangle with factors 0.25 and 1 on a Phong material: each
    // gets its own material, kd and ks scaled, the exponent kept.
    let mut o = unit_rect();
    set(
        &mut o,
        "/material",
        json!({"type": "phong", "kd": 0.4, "ks": 0.4, "exponent": 10}),
    );
    set(&mut o, "/face_albedo", json!([0.25, 1.0]));
    let mut v = base();
    set(&mut v, "/hidden", json!([o.clone()]));
    let job = parse_in(&v, &scenes_dir()).unwrap();
    let g = &job.geometry;
    let hidden: Vec<Material> = (0..g.triangles.len())
        .filter(|&i| g.role[i] == Role::Hidden)
        .map(|i| g.materials[g.material[i] as usize])
        .collect();
    assert_eq!(
        hidden,
        vec![
            Material::Phong {
                kd: 0.1,
                ks: 0.1,
                exponent: 10.0
            },
            Material::Phong {
                kd: 0.4,
                ks: 0.4,
                exponent: 10.0
            }
        ]
    );
    // One factor per triangle, each in [0, 1]; the error names the field.
    for (fa, want) in [
        (json!([0.5]), "hidden[0].face_albedo"),
        (json!([0.5, 1.5]), "hidden[0].face_albedo[1]"),
    ] {
        set(&mut o, "/face_albedo", fa);
        set(&mut v, "/hidden", json!([o.clone()]));
        let e = parse_in(&v, &scenes_dir()).unwrap_err().to_string();
        assert!(e.contains(want), "{e}");
    }
}
