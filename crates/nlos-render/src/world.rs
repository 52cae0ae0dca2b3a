//! The compiled scene the integrators consume: triangles with materials, the relay wall,
//! the capture setup, Γ(s), the sensor and the render settings. The JSON scene loader
//! (`scene` module) produces a [`RenderJob`]; tests build one directly.

use glam::{DVec3, Vec3};
use nlos_core::{Capture, CaptureMode, ScanPoints, SensorModel, TimeAxis};
use serde::{Deserialize, Serialize};

/// A reflectance model f(p; ω_i, ω_o) of a hidden surface (the BRDF of Eq. S13).
///
/// All lobes are normalised so that `albedo`/`ks` are the fractions of energy reflected
/// at normal incidence (≤ 1 keeps the material energy-conserving).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum Material {
    /// f = ρ/π.
    Lambertian { albedo: f64 },
    /// Diffuse plus a normalised Phong lobe about the mirror direction:
    /// f = kd/π + ks·(n+2)/(2π)·max(0, ω_r·ω_o)^n, ω_r the mirror of ω_i about the normal.
    Phong { kd: f64, ks: f64, exponent: f64 },
    /// Diffuse plus a lobe about the incident direction (retroreflection):
    /// f = kd/π + ks·(n+2)/(2π)·max(0, ω_i·ω_o)^n, ω_i pointing back toward the light.
    Retroreflective { kd: f64, ks: f64, exponent: f64 },
    /// A corner-cube sheet (a physical retroreflector): every photon reaching the
    /// surface returns along its own ray, displaced by at most the cubes' aperture, so the
    /// light from laser spot l comes back as a beam onto a disk of radius `beam_radius_m`
    /// about l on the wall — a beam, not a lobe of fixed angle. A fraction `albedo` of
    /// the incident power is returned, spread evenly over the disk: the irradiance at a
    /// sensor point s within the disk is ρ·E_p/(π R²) with E_p = cos_p,l·cos_l/|l−p|²,
    /// so a confocal scan falls as 1/r² where a diffuse one falls as 1/r⁴; outside the
    /// disk s receives nothing. In Eq. S13's form this is
    /// f = ρ·|s−p|²/(π R²·cos_p,s·cos_s) for |s−l| ≤ R, which the single-bounce
    /// integrand of every integrator evaluates with the geometry it has; the
    /// direction-only [`Material::eval`] (interreflections, the Monte Carlo integrator's
    /// later bounces) returns 0 for it: a beam aimed back at its source never reaches a
    /// second hidden surface by cosine sampling.
    CornerCube { albedo: f64, beam_radius_m: f64 },
}

impl Material {
    /// BRDF value; `to_light` and `to_viewer` are unit vectors pointing away from the
    /// surface, `n` the unit normal on their side.
    #[inline]
    pub fn eval(&self, n: DVec3, to_light: DVec3, to_viewer: DVec3) -> f64 {
        use std::f64::consts::PI;
        match *self {
            Material::Lambertian { albedo } => albedo / PI,
            Material::Phong { kd, ks, exponent } => {
                let r = 2.0 * n.dot(to_light) * n - to_light;
                let c = r.dot(to_viewer).max(0.0);
                kd / PI + ks * (exponent + 2.0) / (2.0 * PI) * c.powf(exponent)
            }
            Material::Retroreflective { kd, ks, exponent } => {
                let c = to_light.dot(to_viewer).max(0.0);
                kd / PI + ks * (exponent + 2.0) / (2.0 * PI) * c.powf(exponent)
            }
            Material::CornerCube { .. } => 0.0,
        }
    }

    /// The material with its reflectance (albedo; kd and ks) multiplied by `f`.
    pub fn scaled(&self, f: f64) -> Material {
        match *self {
            Material::Lambertian { albedo } => Material::Lambertian { albedo: albedo * f },
            Material::Phong { kd, ks, exponent } => Material::Phong {
                kd: kd * f,
                ks: ks * f,
                exponent,
            },
            Material::Retroreflective { kd, ks, exponent } => Material::Retroreflective {
                kd: kd * f,
                ks: ks * f,
                exponent,
            },
            Material::CornerCube {
                albedo,
                beam_radius_m,
            } => Material::CornerCube {
                albedo: albedo * f,
                beam_radius_m,
            },
        }
    }

    /// The view-independent (diffuse) part, for the "BRDF view dependence off" toggle.
    pub fn diffuse_only(&self) -> Material {
        Material::Lambertian {
            albedo: self.diffuse_albedo(),
        }
    }

    /// The albedo of the diffuse part: ρ of a Lambertian surface, kd of the lobed ones,
    /// the returned fraction ρ of a corner-cube sheet (f = albedo/π is
    /// [`Self::diffuse_only`]'s BRDF: the same power, reflected diffusely).
    pub fn diffuse_albedo(&self) -> f64 {
        match *self {
            Material::Lambertian { albedo } | Material::CornerCube { albedo, .. } => albedo,
            Material::Phong { kd, .. } | Material::Retroreflective { kd, .. } => kd,
        }
    }
}

/// Whether a triangle is part of the hidden scene (integrated in S13) or of the relay
/// wall (blocks light only).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    Hidden,
    Wall,
}

/// Triangle soup with per-triangle material and role. Winding does not matter: hidden
/// surfaces are two-sided.
#[derive(Debug, Clone, Default)]
pub struct Geometry {
    pub triangles: Vec<[Vec3; 3]>,
    pub material: Vec<u32>,
    pub role: Vec<Role>,
    pub materials: Vec<Material>,
}

impl Geometry {
    /// Triangles with one material each (a material entry per triangle).
    pub fn push_faces(
        &mut self,
        faces: impl IntoIterator<Item = ([Vec3; 3], Material)>,
        role: Role,
    ) {
        for (t, m) in faces {
            self.material.push(self.materials.len() as u32);
            self.materials.push(m);
            self.triangles.push(t);
            self.role.push(role);
        }
    }

    pub fn push_mesh(
        &mut self,
        tris: impl IntoIterator<Item = [Vec3; 3]>,
        material: Material,
        role: Role,
    ) {
        let id = self.materials.len() as u32;
        self.materials.push(material);
        for t in tris {
            self.triangles.push(t);
            self.material.push(id);
            self.role.push(role);
        }
    }
}

/// The relay wall: a planar rectangle with albedo ρ (Eq. S1–S2, S14).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Wall {
    pub centre: DVec3,
    /// Unit normal pointing toward the hidden scene and the devices.
    pub normal: DVec3,
    /// Unit in-plane axis (the grid's x direction).
    pub u_axis: DVec3,
    pub size: [f64; 2],
    pub albedo: f64,
}

impl Wall {
    pub fn v_axis(&self) -> DVec3 {
        self.normal.cross(self.u_axis)
    }
    /// The wall's two triangles, slightly behind the plane so that rays leaving a wall
    /// point are not blocked by the wall itself.
    pub fn triangles(&self) -> [[Vec3; 3]; 2] {
        let c = self.centre - self.normal * 1e-5;
        let u = self.u_axis * (self.size[0] * 0.5);
        let v = self.v_axis() * (self.size[1] * 0.5);
        let p = |a: DVec3| a.as_vec3();
        let (a, b, cc, d) = (p(c - u - v), p(c + u - v), p(c + u + v), p(c - u + v));
        [[a, b, cc], [a, cc, d]]
    }
}

/// Γ(s) of Eq. S14.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Gamma {
    /// Γ(s) = N_o (ρ/π)² (ω_s→d·n_s) A_d A_s / |s−d|², computed from the geometry.
    FromGeometry {
        photons_per_pulse: f64,
        detector_area_m2: f64,
        spot_area_m2: f64,
    },
    /// One value per sensor point.
    Map(Vec<f64>),
}

/// Every factor of S13/S15 that can be switched off by name (issue: term toggles).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Terms {
    /// (ω_l→p·n_l)
    pub wall_cos_laser: bool,
    /// (ω_s→p·n_s)
    pub wall_cos_sensor: bool,
    /// (ω_p→l·n_p)
    pub object_cos_laser: bool,
    /// (ω_p→s·n_p)
    pub object_cos_sensor: bool,
    /// |l−p|⁻²
    pub falloff_laser: bool,
    /// |p−s|⁻²
    pub falloff_sensor: bool,
    /// v(p; l, s)
    pub visibility: bool,
    /// f depends on ω_l→p, ω_p→s (off: the diffuse part only)
    pub brdf_view_dependence: bool,
    /// Γ(s) varies with s (off: Γ at the wall centre for every s)
    pub gamma_variation: bool,
    /// |l−o| and |d−s| delay the transient (when the time axis includes device legs)
    pub device_leg_delays: bool,
    /// paths with more than one hidden-surface bounce (Monte Carlo only)
    pub interreflection: bool,
}

impl Default for Terms {
    fn default() -> Self {
        Self {
            wall_cos_laser: true,
            wall_cos_sensor: true,
            object_cos_laser: true,
            object_cos_sensor: true,
            falloff_laser: true,
            falloff_sensor: true,
            visibility: true,
            brdf_view_dependence: true,
            gamma_variation: true,
            device_leg_delays: true,
            interreflection: false,
        }
    }
}

/// Integration method.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum Method {
    /// Per triangle, adaptive subdivision until each piece's solid angle (sr, seen from l
    /// and s) and time footprint (in bins) are small; visibility per piece. Noise-free.
    Deterministic {
        max_solid_angle_sr: f64,
        max_footprint_bins: f64,
    },
    /// Hierarchical (clustered) deterministic integration (`integrators/hierarchical.rs`): clusters of
    /// Lambertian triangles whose bounding sphere subtends less than
    /// `cluster_solid_angle_sr` (from l and s), whose normal cone faces both points,
    /// whose time footprint is at most `cluster_footprint_bins` and whose visibility
    /// probes agree count as one element; the rest is subdivided as `Deterministic` with
    /// `max_solid_angle_sr` and `max_footprint_bins`. Noise-free, approximate to the
    /// cluster threshold.
    Hierarchical {
        cluster_solid_angle_sr: f64,
        cluster_footprint_bins: f64,
        max_solid_angle_sr: f64,
        max_footprint_bins: f64,
    },
    /// Area sampling of hidden surfaces with next-event connections to l and s.
    MonteCarlo {
        samples_per_point: u64,
        max_bounces: u32,
    },
}

/// How the Monte Carlo integrator places its samples on the hidden surfaces (both are
/// unbiased estimators of Eq. S13 with area sampling, pdf_A = 1/A_total).
/// Set per scene as `render.method.sampling` (→ `RenderSettings::sampling`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Sampling {
    /// Independent samples; standard errors from the per-sample second moments.
    #[default]
    Independent,
    /// Stratified along the (Morton-ordered) area CDF in independent replicates; standard
    /// errors from the spread of the replicates (see `integrators::montecarlo::render_transient`).
    /// Far less noise per sample on smooth surfaces (BENCHMARKS.md).
    Stratified,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RenderSettings {
    pub method: Method,
    pub seed: u64,
    /// 0 = all cores.
    pub threads: usize,
    pub terms: Terms,
    /// Also render the direct (first-bounce) return o → l → d.
    pub direct: bool,
    /// Monte Carlo sample placement (scene: `render.method.sampling`).
    pub sampling: Sampling,
}

/// What a capture is made of, before it is rendered.
#[derive(Debug, Clone, PartialEq)]
pub struct CaptureSetup {
    pub mode: CaptureMode,
    pub laser_origin: DVec3,
    pub sensor_origin: DVec3,
    pub lasers: ScanPoints,
    pub sensors: ScanPoints,
    pub time: TimeAxis,
}

impl CaptureSetup {
    pub fn empty_capture(&self) -> Result<Capture, nlos_core::CoreError> {
        Capture::zeros(
            self.mode,
            self.laser_origin,
            self.sensor_origin,
            self.lasers.clone(),
            self.sensors.clone(),
            self.time,
        )
    }
}

/// A complete render request.
#[derive(Debug, Clone)]
pub struct RenderJob {
    pub geometry: Geometry,
    pub wall: Wall,
    pub setup: CaptureSetup,
    pub gamma: Gamma,
    pub sensor: SensorModel,
    pub settings: RenderSettings,
}

impl RenderJob {
    /// Set-ups that render without error but are almost certainly not what was meant:
    /// no hidden surface (an all-zero capture unless direct returns are rendered), a
    /// laser or detector behind the wall (the side away from its normal, from which the
    /// wall's front cannot be lit or seen: every cosine of Eq. S13 at l or s is
    /// negative), or a time window starting at a negative path length. One sentence
    /// each, saying why; empty when none applies.
    pub fn warnings(&self) -> Vec<String> {
        let mut out = Vec::new();
        if !self.geometry.role.contains(&Role::Hidden) {
            out.push(if self.settings.direct {
                "the scene has no hidden objects: the main capture is all zero (only the \
                 direct returns hold signal)"
                    .to_string()
            } else {
                "the scene has no hidden objects: the capture will be all zero".to_string()
            });
        }
        for (name, o) in [
            ("laser origin", self.setup.laser_origin),
            ("sensor origin", self.setup.sensor_origin),
        ] {
            let h = (o - self.wall.centre).dot(self.wall.normal);
            if h <= 0.0 {
                out.push(format!(
                    "the {name} {:?} is {} the wall plane ({:.3} m along its normal): \
                     its rays would meet the wall from behind, which no real set-up does",
                    o.to_array(),
                    if h < 0.0 { "behind" } else { "in" },
                    h
                ));
            }
        }
        let t = self.setup.time;
        if t.t_start_m < 0.0 {
            out.push(format!(
                "the time window starts at a negative optical path ({:.4} m, {:.1} ps): \
                 its first {} bins can never receive light",
                t.t_start_m,
                t.t_start_m / nlos_core::M_PER_PS,
                ((-t.t_start_m / t.bin_width_m).ceil() as usize).min(t.bins)
            ));
        }
        out
    }
}
