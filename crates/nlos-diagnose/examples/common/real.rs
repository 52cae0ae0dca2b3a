//! Shared by the real-capture examples (`linear_nominal`, `rendered_nominal`) and the
//! test `tests/real_rendered.rs`: which file each named capture is, the bins its
//! reconstruction uses (docs/reconstruction.md), its surface model, our LCT
//! reconstruction of it and the hidden surface read off that reconstruction
//! (`nlos_diagnose::recon_scene`). Not every user calls every item.
#![allow(dead_code)]

use nlos_core::Capture;
use nlos_diagnose::recon_scene::{
    surface_from_volume, Surface, SurfaceModel, SurfaceOptions, VolumeView, WallFrame,
};
use nlos_fit::{reconstruct_with_report, Method, ReconParams, Volume};

/// A real capture of ../shared/data by name.
pub struct Real {
    /// Path below the shared data folder.
    pub rel: &'static str,
    /// Raw bins `[first, last)` the reconstruction (and the diagnosis) use.
    pub bins: [usize; 2],
    /// What the hidden surface is: the checkerboard a plane, S-U letters a height field.
    pub model: SurfaceModel,
}

/// `s_u` or `checkerboard`; `None` for any other name.
pub fn named(which: &str) -> Option<Real> {
    match which {
        "s_u" => Some(Real {
            rel: "lct/data_s_u.mat",
            bins: [600, 2048],
            model: SurfaceModel::HeightField,
        }),
        "checkerboard" => Some(Real {
            rel: "onsite/checkerboard_grid.mat",
            bins: [400, 2560],
            model: SurfaceModel::Plane,
        }),
        _ => None,
    }
}

impl Real {
    /// The capture, imported with its geometry; `None` (and a message) when the shared
    /// data folder does not have it.
    pub fn load(&self) -> Option<Capture> {
        let Some(path) = nlos_testkit::data::shared_data_file(self.rel) else {
            eprintln!("{} not found (shared data folder)", self.rel);
            return None;
        };
        let cap = if self.rel.starts_with("lct/") {
            nlos_io::import::load_lct(&path)
        } else {
            nlos_io::import::load_onsite(&path)
        };
        Some(cap.expect("a readable capture"))
    }

    /// Our LCT reconstruction of `cap` over this capture's bins.
    pub fn lct(&self, cap: &Capture) -> Volume {
        let params = ReconParams {
            bin_range: Some(self.bins),
            ..ReconParams::default()
        };
        reconstruct_with_report(cap, Method::Lct, &params, &|_, _| {})
            .expect("LCT")
            .0
    }
}

/// The wall frame of `cap` (nlos-fit's, in recon_scene's type).
pub fn frame(cap: &Capture) -> WallFrame {
    let f = nlos_fit::WallFrame::from_capture(cap).expect("wall frame");
    WallFrame {
        origin: f.origin,
        u: f.u,
        v: f.v,
        n: f.n,
    }
}

/// The hidden surface read off `vol` (`recon_scene::surface_from_volume`, threshold 0.2
/// of the peak) in `frame`.
pub fn surface(vol: &Volume, frame: &WallFrame, model: SurfaceModel) -> Surface {
    surface_from_volume(
        &VolumeView {
            data: &vol.data,
            dims: vol.dims,
            min: vol.bbox.min,
            max: vol.bbox.max,
        },
        frame,
        &SurfaceOptions {
            model,
            threshold: 0.2,
        },
    )
    .expect("surface")
}
