//! What every entry point does before integrating: refuse a job the integrators cannot
//! render (with the context needed to fix it) and build the job's local thread pool.

use crate::error::RenderError;
use crate::world::{Gamma, Method, RenderJob};

/// The local pool of `job.settings.threads` workers (0 = all cores).
pub(crate) fn thread_pool(job: &RenderJob) -> Result<rayon::ThreadPool, RenderError> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(job.settings.threads)
        .build()
        .map_err(|source| RenderError::ThreadPool {
            threads: job.settings.threads,
            source,
        })
}

/// Checks the job's geometry, sensor, wall, method parameters and Γ before any work.
pub(crate) fn validate(job: &RenderJob) -> Result<(), RenderError> {
    let g = &job.geometry;
    if g.material.len() != g.triangles.len() || g.role.len() != g.triangles.len() {
        return Err(RenderError::Geometry(format!(
            "{} triangles but {} material ids and {} roles",
            g.triangles.len(),
            g.material.len(),
            g.role.len()
        )));
    }
    for (i, (t, &m)) in g.triangles.iter().zip(&g.material).enumerate() {
        if !t.iter().all(|v| v.is_finite()) {
            return Err(RenderError::Geometry(format!(
                "triangle {i} has a non-finite vertex"
            )));
        }
        if m as usize >= g.materials.len() {
            return Err(RenderError::Geometry(format!(
                "triangle {i} uses material {m} of {}",
                g.materials.len()
            )));
        }
    }
    job.sensor.validate()?;
    let w = &job.wall;
    if !(w.albedo.is_finite() && w.albedo >= 0.0) || (w.normal.length() - 1.0).abs() > 1e-6 {
        return Err(RenderError::Geometry(format!(
            "wall needs albedo >= 0 and a unit normal, got {w:?}"
        )));
    }
    match job.settings.method {
        Method::Deterministic {
            max_solid_angle_sr,
            max_footprint_bins,
        } => {
            if !(max_solid_angle_sr > 0.0 && max_footprint_bins > 0.0) {
                return Err(RenderError::Settings(format!(
                    "deterministic max_solid_angle_sr ({max_solid_angle_sr}) and max_footprint_bins \
                     ({max_footprint_bins}) must be positive"
                )));
            }
            if job.settings.terms.interreflection {
                return Err(RenderError::Settings(
                    "terms.interreflection needs the monte_carlo method (the deterministic method is single-bounce)"
                        .into(),
                ));
            }
        }
        Method::Hierarchical {
            cluster_solid_angle_sr,
            cluster_footprint_bins,
            max_solid_angle_sr,
            max_footprint_bins,
        } => {
            let all = [
                cluster_solid_angle_sr,
                cluster_footprint_bins,
                max_solid_angle_sr,
                max_footprint_bins,
            ];
            if !all.iter().all(|v| v.is_finite() && *v > 0.0) {
                return Err(RenderError::Settings(format!(
                    "hierarchical cluster_solid_angle_sr ({cluster_solid_angle_sr}), \
                     cluster_footprint_bins ({cluster_footprint_bins}), max_solid_angle_sr \
                     ({max_solid_angle_sr}) and max_footprint_bins ({max_footprint_bins}) must be \
                     finite and positive"
                )));
            }
            if job.settings.terms.interreflection {
                return Err(RenderError::Settings(
                    "terms.interreflection needs the monte_carlo method (the hierarchical method is single-bounce)"
                        .into(),
                ));
            }
        }
        Method::MonteCarlo {
            samples_per_point,
            max_bounces,
        } => {
            if samples_per_point == 0 || max_bounces == 0 {
                return Err(RenderError::Settings(format!(
                    "monte_carlo needs samples_per_point >= 1 and max_bounces >= 1, got {samples_per_point} and {max_bounces}"
                )));
            }
        }
    }
    match &job.gamma {
        Gamma::Map(m) => {
            if m.len() != job.setup.sensors.len() {
                return Err(RenderError::Gamma(format!(
                    "the map has {} values for {} sensor points",
                    m.len(),
                    job.setup.sensors.len()
                )));
            }
            if job.settings.direct {
                return Err(RenderError::Gamma(
                    "the direct return needs Gamma::FromGeometry (N_o and A_d are not known from a map)".into(),
                ));
            }
        }
        Gamma::FromGeometry {
            photons_per_pulse,
            detector_area_m2,
            spot_area_m2,
        } => {
            if ![*photons_per_pulse, *detector_area_m2, *spot_area_m2]
                .iter()
                .all(|v| v.is_finite() && *v >= 0.0)
            {
                return Err(RenderError::Gamma(format!(
                    "FromGeometry values must be finite and >= 0: {:?}",
                    job.gamma
                )));
            }
        }
    }
    Ok(())
}
