//! PNG / EXR output, read back and checked pixel by pixel.

use nlos_core::{Capture, CaptureMode, DVec3, PathTiming, ScanPoints, TimeAxis};
use nlos_io::image::{
    steady_image, viridis, write_exr, write_png, write_previews, xt_image, PngOptions,
};

fn decode_png(p: &std::path::Path) -> (u32, u32, Vec<u8>) {
    let dec = png::Decoder::new(std::io::BufReader::new(
        std::fs::File::open(p).expect("open"),
    ));
    let mut r = dec.read_info().expect("png header");
    let mut buf = vec![0; r.output_buffer_size().expect("size")];
    let info = r.next_frame(&mut buf).expect("frame");
    buf.truncate(info.buffer_size());
    assert_eq!(info.color_type, png::ColorType::Rgb);
    (info.width, info.height, buf)
}

/// A 5 x 4 confocal grid (x right, y up) whose transient k has a single pulse of height
/// k + 1 at bin 100 + 2·ix.
fn grid_capture() -> Capture {
    let wall = ScanPoints::grid_on_plane(DVec3::ZERO, DVec3::Z, DVec3::X, [1.0, 0.8], [5, 4]);
    let time = TimeAxis::from_ps(400, 4.0, 0.0, PathTiming::ExcludeDeviceLegs);
    let mut c = Capture::zeros(
        CaptureMode::Confocal,
        DVec3::Z,
        DVec3::Z,
        wall.clone(),
        wall,
        time,
    )
    .expect("capture");
    for ix in 0..5 {
        for iy in 0..4 {
            let k = ix * 4 + iy;
            c.transient_mut(k)[100 + 2 * ix] = (k + 1) as f32;
        }
    }
    c
}

#[test]
fn png_pixels_are_the_colour_map_of_the_values() {
    let dir = tempfile::tempdir().expect("tempdir");
    let p = dir.path().join("a.png");
    write_png(
        &p,
        3,
        2,
        &[0.0, 0.5, 1.0, f64::NAN, 0.25, 1.0],
        &PngOptions::default(),
    )
    .expect("png");
    let (w, h, px) = decode_png(&p);
    assert_eq!((w, h), (3, 2));
    let at = |i: usize| [px[3 * i], px[3 * i + 1], px[3 * i + 2]];
    assert_eq!(at(0), viridis(0.0));
    assert_eq!(at(1), viridis(0.5));
    assert_eq!(at(2), viridis(1.0));
    assert_eq!(at(3), [0, 0, 0]);
    assert_eq!(at(4), viridis(0.25));
    // Wrong sizes are errors and leave nothing behind.
    let q = dir.path().join("b.png");
    assert!(write_png(&q, 3, 3, &[0.0; 6], &PngOptions::default()).is_err());
    assert!(write_exr(&q, 0, 3, &[]).is_err());
    assert!(!q.exists());
}

#[test]
fn steady_image_is_oriented_x_right_y_up() {
    let c = grid_capture();
    let (w, h, img) = steady_image(&c);
    assert_eq!((w, h), (5, 4));
    // Top-left pixel = smallest x, largest y = ix 0, iy 3 → k = 3 → total 4.
    assert_eq!(img[0], 4.0);
    // Bottom-right = ix 4, iy 0 → k = 16 → 17.
    assert_eq!(img[3 * 5 + 4], 17.0);
    // Every pixel is the time sum of its transient.
    let ss = c.steady_state();
    for ix in 0..5 {
        for iy in 0..4 {
            assert_eq!(img[(3 - iy) * 5 + ix], ss[ix * 4 + iy]);
        }
    }
}

#[test]
fn xt_slice_holds_the_middle_row_cropped_to_the_signal() {
    let c = grid_capture();
    let (w, h, img, t0, per_row) = xt_image(&c);
    assert_eq!(w, 5);
    assert_eq!(per_row, 1);
    // Pulses span bins 100..=108 of 400: the crop keeps all of them and little else.
    assert!(t0 <= 100 && t0 + h > 108 && h < 20, "t0 {t0}, h {h}");
    // Middle image row is row 2 = iy 1; column ix holds k = ix*4 + 1 at bin 100 + 2 ix.
    for ix in 0..5 {
        let row = 100 + 2 * ix - t0;
        assert_eq!(img[row * w + ix], (ix * 4 + 2) as f64);
    }
    assert_eq!(
        img.iter().sum::<f64>(),
        (0..5).map(|ix| (ix * 4 + 2) as f64).sum::<f64>()
    );
}

#[test]
fn upscale_repeats_each_pixel_as_a_block() {
    let img = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
    let (w, h, up) = nlos_io::image::upscale(3, 2, &img, 2, 3);
    assert_eq!((w, h), (6, 6));
    assert_eq!(&up[0..6], &[1.0, 1.0, 2.0, 2.0, 3.0, 3.0]);
    assert_eq!(&up[12..18], &[1.0, 1.0, 2.0, 2.0, 3.0, 3.0]);
    assert_eq!(&up[18..24], &[4.0, 4.0, 5.0, 5.0, 6.0, 6.0]);
}

#[test]
fn previews_are_written_and_exr_holds_the_steady_values() {
    let c = grid_capture();
    let dir = tempfile::tempdir().expect("tempdir");
    let files = write_previews(&c, dir.path(), "cap").expect("previews");
    let names: Vec<String> = files
        .iter()
        .map(|p| p.file_name().expect("name").to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, ["cap_steady.png", "cap_xt.png", "cap_steady.exr"]);
    // PNG previews are figures: the 5x4 grid in a 400 x 320 plot, the x–t slice (5 columns,
    // < 20 rows) in a 200 x 400 plot (aspect clamped to 1/2), each with axes, colour bar,
    // title.
    use nlos_io::figure::{BAR_GAP, BAR_LABELS, BAR_W, MARGIN_B, MARGIN_L, PAD, TITLE_BAND};
    let frame = |pw: u32, ph: u32| {
        (
            PAD + MARGIN_L + pw + BAR_GAP + BAR_W + BAR_LABELS + PAD,
            TITLE_BAND + ph + MARGIN_B,
        )
    };
    let (w, h, _) = decode_png(&files[0]);
    assert_eq!((w, h), frame(400, 320));
    let (w, h, _) = decode_png(&files[1]);
    assert_eq!((w, h), frame(200, 400));
    // The axes span the wall: pixel centres on the scan points, edges half a pitch out.
    let f = nlos_io::image::steady_figure(
        &c,
        "t",
        nlos_io::figure::ColourBar::linear("counts", None).expect("bar"),
    )
    .expect("figure");
    let xs: Vec<f64> = c.sensors.points.iter().map(|p| p.x).collect();
    let ys: Vec<f64> = c.sensors.points.iter().map(|p| p.y).collect();
    let (x0, x1) = (
        xs.iter().cloned().fold(f64::INFINITY, f64::min),
        xs.iter().cloned().fold(f64::NEG_INFINITY, f64::max),
    );
    let (y0, y1) = (
        ys.iter().cloned().fold(f64::INFINITY, f64::min),
        ys.iter().cloned().fold(f64::NEG_INFINITY, f64::max),
    );
    let (px, py) = ((x1 - x0) / 4.0, (y1 - y0) / 3.0);
    let close = |a: (f64, f64), b: (f64, f64)| (a.0 - b.0).abs() < 1e-9 && (a.1 - b.1).abs() < 1e-9;
    assert!(
        close(f.x_axis().ends(), (x0 - px / 2.0, x1 + px / 2.0)),
        "{:?}",
        f.x_axis()
    );
    assert!(
        close(f.y_axis().ends(), (y0 - py / 2.0, y1 + py / 2.0)),
        "{:?}",
        f.y_axis()
    );
    // The x–t slice's time runs downwards over the cropped bins, in ps (the crop is
    // < 20 bins of 4 ps).
    let t = nlos_io::image::xt_figure(
        &c,
        "t",
        nlos_io::figure::ColourBar::linear("counts", None).expect("bar"),
    )
    .expect("figure");
    let (_, hh, _, t0, _) = xt_image(&c);
    assert_eq!(t.y_axis().label(), "path time (ps)");
    assert!(
        close(t.y_axis().ends(), (4.0 * (t0 + hh) as f64, 4.0 * t0 as f64)),
        "{:?}",
        t.y_axis()
    );
    use exr::prelude::*;
    let img = read_first_flat_layer_from_file(&files[2]).expect("exr");
    let ch = &img.layer_data.channel_data.list[0];
    assert_eq!(ch.name, Text::from("Y"));
    let vals: Vec<f32> = ch.sample_data.values_as_f32().collect();
    let (_, _, steady) = steady_image(&c);
    assert_eq!(vals, steady.iter().map(|&v| v as f32).collect::<Vec<_>>());
    // Only the three outputs: no temporary files left behind.
    assert_eq!(std::fs::read_dir(dir.path()).expect("ls").count(), 3);
}

#[test]
fn point_lists_are_splatted_into_the_wall_bounding_box() {
    let pts = vec![
        DVec3::new(-1.0, -0.5, 0.0),
        DVec3::new(1.0, 0.5, 0.0),
        DVec3::new(0.0, 0.0, 0.0),
    ];
    let sp = ScanPoints::new(pts, vec![DVec3::Z; 3], None).expect("points");
    let time = TimeAxis::from_ps(10, 4.0, 0.0, PathTiming::ExcludeDeviceLegs);
    let mut c = Capture::zeros(
        CaptureMode::Confocal,
        DVec3::Z,
        DVec3::Z,
        sp.clone(),
        sp,
        time,
    )
    .expect("capture");
    c.transient_mut(0)[1] = 1.0;
    c.transient_mut(1)[2] = 2.0;
    c.transient_mut(2)[3] = 3.0;
    let (w, h, img) = steady_image(&c);
    assert_eq!((w, h), (16, 8)); // long side 16 (minimum), aspect 2:1
    assert_eq!(img[(h - 1) * w], 1.0); // (-1, -0.5): bottom-left
    assert_eq!(img[w - 1], 2.0); // (1, 0.5): top-right
    assert_eq!(img.iter().filter(|v| v.is_finite()).sum::<f64>(), 6.0);
}

#[test]
fn an_inconsistent_capture_is_an_error_not_a_panic() {
    let mut c = grid_capture();
    c.data.truncate(100);
    let dir = tempfile::tempdir().expect("tempdir");
    assert!(write_previews(&c, dir.path(), "bad").is_err());
    let mut c = grid_capture();
    c.sensors.grid = Some([7, 7]); // does not match the 20 points
    c.lasers = c.sensors.clone();
    assert!(write_previews(&c, dir.path(), "odd").is_ok());
    assert_eq!(std::fs::read_dir(dir.path()).expect("ls").count(), 3);
}

#[test]
fn a_per_point_map_is_drawn_at_the_size_of_the_previews() {
    // compare / validate / diagnose draw one value per scan point (a one-bin capture)
    // with steady_figure: the PNG must be as large as the capture's steady preview, not
    // the raw 5 x 4 grid.
    let c = grid_capture();
    let dir = tempfile::tempdir().expect("tempdir");
    let files = write_previews(&c, dir.path(), "cap").expect("previews");
    let (pw, ph, _) = decode_png(&files[0]);
    let mut per_point = c.clone();
    per_point.time.bins = 1;
    per_point.data = (0..c.n_transients()).map(|k| k as f32).collect();
    let p = dir.path().join("residual_map.png");
    nlos_io::image::steady_figure(
        &per_point,
        "Residual map",
        nlos_io::figure::ColourBar::symmetric("z", 3.0).expect("bar"),
    )
    .expect("figure")
    .write_png(&p)
    .expect("png");
    let (w, h, _) = decode_png(&p);
    assert!(
        w >= pw && h >= ph,
        "{w}x{h} against the preview's {pw}x{ph}"
    );
    assert!(w >= 400 && h >= 400, "{w}x{h}");
}
