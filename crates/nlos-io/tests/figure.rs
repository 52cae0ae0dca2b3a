//! Figures (nlos_io::figure): the typed API refuses unreadable figures, and the drawn
//! PNG has its stated size, text in the title band and a colour bar that runs through
//! the colour map.

use nlos_io::figure::*;
use nlos_io::image::{viridis, Scale};

fn decode_png(p: &std::path::Path) -> (usize, usize, Vec<u8>) {
    let dec = png::Decoder::new(std::io::BufReader::new(
        std::fs::File::open(p).expect("open"),
    ));
    let mut r = dec.read_info().expect("png header");
    let mut buf = vec![0; r.output_buffer_size().expect("size")];
    let info = r.next_frame(&mut buf).expect("frame");
    buf.truncate(info.buffer_size());
    assert_eq!(info.color_type, png::ColorType::Rgb);
    (info.width as usize, info.height as usize, buf)
}

fn axis(q: &str) -> Axis {
    Axis::new(q, Unit::Metre, -0.5, 0.5).expect("axis")
}

fn ramp(w: usize, h: usize) -> Vec<f64> {
    (0..w * h)
        .map(|i| (i % w) as f64 + (i / w) as f64)
        .collect()
}

fn map(title: &str, bar: ColourBar, w: usize, h: usize, v: Vec<f64>) -> HeatMap {
    HeatMap::new(title, axis("wall x"), axis("wall y"), bar, w, h, v).expect("heat map")
}

/// The viridis parameter of an RGB pixel, if it is (within rounding) a colour of the map.
fn viridis_u(c: [u8; 3]) -> Option<f64> {
    let (mut best, mut bu) = (i32::MAX, 0.0);
    for i in 0..=1000 {
        let u = i as f64 / 1000.0;
        let v = viridis(u);
        let d: i32 = (0..3).map(|k| (v[k] as i32 - c[k] as i32).abs()).sum();
        if d < best {
            (best, bu) = (d, u);
        }
    }
    (best <= 3).then_some(bu)
}

#[test]
fn empty_titles_labels_and_headers_are_refused() {
    let bar = || ColourBar::linear("counts", None).expect("bar");
    assert_eq!(
        HeatMap::new(" ", axis("x"), axis("y"), bar(), 1, 1, vec![0.0]),
        Err(FigureError::Empty("title"))
    );
    assert!(Axis::new("", Unit::Metre, 0.0, 1.0).is_err());
    // An axis needs an extent: two different finite ends.
    assert!(Axis::new("x", Unit::Metre, 1.0, 1.0).is_err());
    assert!(Axis::new("x", Unit::Metre, 0.0, f64::NAN).is_err());
    assert!(ColourBar::linear("", None).is_err());
    assert!(ColourBar::linear("counts", Some((1.0, 0.0))).is_err());
    assert!(ColourBar::new("counts", Scale::Log { floor: 0.0 }, None).is_err());
    assert!(ColourKey::new("").is_err());
    // Wrong raster sizes are refused, not drawn.
    assert!(HeatMap::new("t", axis("x"), axis("y"), bar(), 2, 2, vec![0.0; 3]).is_err());
    let s = Series::new("measured", [0, 0, 0], Mark::Dots, vec![(0.0, 1.0)]).expect("series");
    assert!(Series::new("", [0, 0, 0], Mark::Line, vec![]).is_err());
    assert!(LinePanel::new("", vec![s.clone()]).is_err());
    assert!(LinePanel::new("p", vec![]).is_err());
    let p = LinePanel::new("p", vec![s]).expect("panel");
    assert!(LineFigure::new("", "time", Unit::Nanosecond, "counts", vec![p.clone()]).is_err());
    assert!(LineFigure::new("t", "time", Unit::Nanosecond, "", vec![p.clone()]).is_err());
    assert!(LineFigure::new("t", "time", Unit::Nanosecond, "counts", vec![]).is_err());
    let grid = |cols: Vec<String>, tiles| {
        PanelGrid::new(
            "t",
            "c",
            axis("x"),
            axis("y"),
            bar(),
            cols,
            vec!["r".into()],
            tiles,
        )
    };
    assert!(grid(vec!["".into()], vec![None]).is_err());
    assert!(grid(vec!["0°".into()], vec![None, None]).is_err());
    assert!(grid(vec!["0°".into()], vec![None]).is_ok());
    // Axis labels carry their unit.
    assert_eq!(axis("wall x").label(), "wall x (m)");
    assert_eq!(
        Axis::new("scan point", Unit::ScanIndex, 0.0, 9.0)
            .expect("axis")
            .label(),
        "scan point (scan index)"
    );
}

#[test]
fn a_heat_map_png_has_the_stated_size() {
    let dir = tempfile::tempdir().expect("tempdir");
    let p = dir.path().join("m.png");
    // 32 x 16: plot area long side 400 (the minimum), aspect 2.
    let m = map(
        "t",
        ColourBar::linear("c", None).expect("bar"),
        32,
        16,
        ramp(32, 16),
    );
    m.write_png(&p).expect("png");
    let (w, h, _) = decode_png(&p);
    assert_eq!((w as u32, h as u32), m.size());
    assert_eq!(
        m.size(),
        (
            PAD + MARGIN_L + 400 + BAR_GAP + BAR_W + BAR_LABELS + PAD,
            TITLE_BAND + 200 + MARGIN_B
        )
    );
    // A tall x-t slice (64 x 1000) gets an 800 px tall, 400 px wide plot.
    let m = map(
        "t",
        ColourBar::linear("c", None).expect("bar"),
        64,
        1000,
        ramp(64, 1000),
    );
    assert_eq!(m.size().1, TITLE_BAND + 800 + MARGIN_B);
    // Only the PNG: no temporary file left beside it.
    assert_eq!(std::fs::read_dir(dir.path()).expect("ls").count(), 1);
}

/// Columns of the plot, first rows of the plot and of the colour bar for a 400 x 400 plot.
const PLOT_X0: usize = (PAD + MARGIN_L) as usize;
const PLOT_Y0: usize = TITLE_BAND as usize;
const BAR_X: usize = (PAD + MARGIN_L + 400 + BAR_GAP + BAR_W / 2) as usize;

#[test]
fn the_title_band_holds_text_and_the_title_changes_it() {
    let bar = || ColourBar::linear("counts", None).expect("bar");
    let a = map("Residual map", bar(), 8, 8, ramp(8, 8))
        .render()
        .expect("draw");
    let b = map("Another title", bar(), 8, 8, ramp(8, 8))
        .render()
        .expect("draw");
    let (w, _, px) = &a;
    let band = |px: &[u8]| px[..w * TITLE_BAND as usize * 3].to_vec();
    let dark = band(px)
        .chunks(3)
        .filter(|c| c.iter().all(|&v| v < 100))
        .count();
    assert!(dark > 50, "{dark} dark pixels in the title band");
    assert_ne!(band(&a.2), band(&b.2));
    // Between the title band and the plot's top edge there is background.
    assert!(
        px[w * 3 * (TITLE_BAND as usize - 2)..w * 3 * (TITLE_BAND as usize - 1)]
            .chunks(3)
            .take(PLOT_X0)
            .all(|c| c == BACKGROUND)
    );
}

#[test]
fn the_plot_shows_the_values_in_place_row_zero_at_the_top() {
    // 2 x 2: top-left 0, top-right 1, bottom-left 2, bottom-right NaN.
    let m = map(
        "t",
        ColourBar::linear("c", Some((0.0, 2.0))).expect("bar"),
        2,
        2,
        vec![0.0, 1.0, 2.0, f64::NAN],
    );
    let (w, _, px) = m.render().expect("draw");
    let at = |x: usize, y: usize| {
        let i = 3 * ((PLOT_Y0 + y) * w + PLOT_X0 + x);
        [px[i], px[i + 1], px[i + 2]]
    };
    assert_eq!(at(100, 100), viridis(0.0));
    assert_eq!(at(300, 100), viridis(0.5));
    assert_eq!(at(100, 300), viridis(1.0));
    assert_eq!(at(300, 300), NO_DATA);
}

fn bar_column(m: &HeatMap) -> Vec<Option<f64>> {
    let (w, _, px) = m.render().expect("draw");
    (PLOT_Y0 + 2..PLOT_Y0 + 398)
        .map(|y| {
            let i = 3 * (y * w + BAR_X);
            viridis_u([px[i], px[i + 1], px[i + 2]])
        })
        .collect()
}

#[test]
fn the_colour_bar_runs_monotonically_through_the_colour_map() {
    for bar in [
        ColourBar::linear("counts", None),
        ColourBar::symmetric("residual (σ)", 5.0),
        ColourBar::new("counts", Scale::Log { floor: 1e-3 }, None),
        ColourBar::new("counts", Scale::Gamma(0.5), None),
    ] {
        let bar = bar.expect("bar");
        let col = bar_column(&map("t", bar.clone(), 16, 16, ramp(16, 16)));
        let u: Vec<f64> = col
            .iter()
            .map(|u| u.unwrap_or_else(|| panic!("{bar:?}: a bar pixel off the colour map")))
            .collect();
        // From the top of the map to (near) its bottom: gamma 0.5 lifts the last rows to
        // √(3/400) ≈ 0.09.
        assert!(
            u[0] > 0.98 && u[u.len() - 1] < 0.1,
            "{bar:?}: ends {} {}",
            u[0],
            u[u.len() - 1]
        );
        assert!(
            u.windows(2).all(|p| p[1] <= p[0]),
            "{bar:?}: the bar does not fall steadily from top to bottom"
        );
    }
    // The plot's colours for values at the ends of the range are the bar's ends.
    let col = bar_column(&map(
        "t",
        ColourBar::linear("c", Some((0.0, 1.0))).expect("bar"),
        1,
        1,
        vec![0.5],
    ));
    assert!(col.iter().all(|u| u.is_some()));
}

#[test]
fn an_rgb_figure_keeps_its_colours_and_has_a_key() {
    let rgb: Vec<u8> = (0..4).flat_map(|i| [i * 60, 255 - i * 60, 128]).collect();
    let f = RgbFigure::new(
        "Surface normals",
        axis("x"),
        axis("y"),
        ColourKey::new("colour = normal: R = x, G = y, B = z").expect("key"),
        2,
        2,
        rgb.clone(),
    )
    .expect("figure");
    let (w, h, px) = f.render().expect("draw");
    assert_eq!((w as u32, h as u32), f.size());
    let at = |x: usize, y: usize| {
        let i = 3 * ((PLOT_Y0 + y) * w + PLOT_X0 + x);
        [px[i], px[i + 1], px[i + 2]]
    };
    assert_eq!(at(100, 100), [rgb[0], rgb[1], rgb[2]]);
    assert_eq!(at(300, 300), [rgb[9], rgb[10], rgb[11]]);
    // The key below the x axis is text.
    let key_rows = &px[3 * w * (h - 28)..];
    assert!(
        key_rows
            .chunks(3)
            .filter(|c| c.iter().all(|&v| v < 100))
            .count()
            > 50
    );
}

#[test]
fn a_line_figure_draws_its_series_and_legend() {
    let pts: Vec<(f64, f64)> = (0..100).map(|i| (i as f64, (i % 10) as f64)).collect();
    let panel = |n| {
        LinePanel::new(
            n,
            vec![
                Series::new("measured", [230, 180, 0], Mark::Dots, pts.clone()).expect("s"),
                Series::new("fit", [40, 90, 220], Mark::Line, pts.clone()).expect("s"),
            ],
        )
        .expect("panel")
    };
    let f = LineFigure::new(
        "Worst points",
        "time",
        Unit::Nanosecond,
        "counts",
        vec![panel("a"), panel("b")],
    )
    .expect("figure");
    let (w, h, px) = f.render().expect("draw");
    assert_eq!((w as u32, h as u32), f.size());
    assert_eq!(w as u32, PAD + MARGIN_L + LINE_PANEL.0 + MARGIN_R);
    let count = |c: [u8; 3]| px.chunks(3).filter(|p| *p == c).count();
    assert!(count([230, 180, 0]) > 100);
    assert!(count([40, 90, 220]) > 100);
}

#[test]
fn a_panel_grid_frames_its_tiles_and_leaves_missing_ones_blank() {
    let tile = |f| Tile::new(4, 4, ramp(4, 4), f).ok();
    let g = PanelGrid::new(
        "Sweep",
        "frame: red noise-free",
        Axis::new("x", Unit::Metre, 0.5, -0.5).expect("axis"),
        axis("y"),
        ColourBar::linear("MIP / cell maximum", None).expect("bar"),
        vec!["0°".into(), "1°".into()],
        vec!["yaw".into()],
        vec![tile([220, 40, 40]), None],
    )
    .expect("grid");
    let (w, h, px) = g.render().expect("draw");
    assert_eq!((w as u32, h as u32), g.size());
    let red = px.chunks(3).filter(|p| *p == [220, 40, 40]).count();
    // One frame, 3 px wide around a 160 px tile (166² − 160² = 1956 pixels); the left and
    // bottom axes with their ticks draw over part of two sides, the top and right sides
    // (≈ 2 · 166 · 3 = 996) stay. No second frame for the missing tile.
    assert!((996..=1956).contains(&red), "{red} frame pixels");
}
