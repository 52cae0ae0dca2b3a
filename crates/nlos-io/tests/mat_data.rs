//! Every file in the shared data folder, read with `read_mat` and checked against the
//! numbers scipy.io.loadmat(mat_dtype=True) (h5py for the v7.3 file, transposed to
//! MATLAB order) gives. The expected values were printed by a one-off python script:
//! dims, sum, and the first / middle / last value in column-major order.

use nlos_io::mat::{read_mat, MatFile};

fn open(rel: &str) -> Option<MatFile> {
    let p = nlos_testkit::data::shared_data_file(rel)?;
    Some(read_mat(&p).unwrap_or_else(|e| panic!("{e}")))
}

/// (name, dims, sum, first, middle (index numel/2), last), all from scipy/h5py.
fn check(m: &MatFile, name: &str, dims: &[usize], sum: f64, first: f64, mid: f64, last: f64) {
    let a = m.get(name).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(a.dims, dims, "{name} dims");
    let tol = |x: f64| {
        1e-9 * x.abs().max(1e-300)
            + 1e-12 * a.numel() as f64 * a.data.iter().fold(0.0f64, |m, v| m.max(v.abs()))
    };
    assert!(
        (a.sum() - sum).abs() <= tol(sum),
        "{name} sum {} vs scipy {sum}",
        a.sum()
    );
    assert_eq!(a.data[0], first, "{name} first");
    assert_eq!(a.data[a.numel() / 2], mid, "{name} middle");
    assert_eq!(a.data[a.numel() - 1], last, "{name} last");
}

/// Expected numbers: h5py (transposed) on jitter/cmu_spad_jitter.mat.
#[test]
fn file_jitter_cmu_spad_jitter() {
    let Some(m) = open("jitter/cmu_spad_jitter.mat") else {
        return;
    };
    check(&m, "counts_1", &[901, 1], 3568386.0, 15.0, 125.0, 15.0);
    check(
        &m,
        "t_1",
        &[901, 1],
        2.5458487799999995e-07,
        -8.387200000000006e-11,
        2.82558e-10,
        6.489879999999999e-10,
    );
    assert_eq!(m.names().count(), 2);
}

/// Expected numbers: scipy.io.loadmat(mat_dtype=True) on jitter/cmu_spad_jitter_info.mat.
#[test]
fn file_jitter_cmu_spad_jitter_info() {
    let Some(m) = open("jitter/cmu_spad_jitter_info.mat") else {
        return;
    };
    check(
        &m,
        "jitter_grad",
        &[40, 1],
        0.00010507928649101592,
        0.0016275548741286972,
        -0.002947337470396082,
        -9.3575455351421e-05,
    );
    check(&m, "jitter_offset", &[1, 1], 8.0, 8.0, 8.0, 8.0);
    check(&m, "jitter_time", &[40, 1], 463.0, -8.0, 12.0, 32.0);
    check(
        &m,
        "jitter_weight",
        &[40, 1],
        0.9713562487287501,
        0.0019149950209269608,
        0.01412172808248054,
        0.0014591350671993677,
    );
    assert_eq!(m.names().count(), 4);
}

/// Expected numbers: scipy.io.loadmat(mat_dtype=True) on lct/data_resolution_chart_40cm.mat.
#[test]
fn file_lct_data_resolution_chart_40cm() {
    let Some(m) = open("lct/data_resolution_chart_40cm.mat") else {
        return;
    };
    check(
        &m,
        "rect_data",
        &[64, 64, 2048],
        239775059.0,
        3312.0,
        0.0,
        0.0,
    );
    check(&m, "width", &[1, 1], 0.2, 0.2, 0.2, 0.2);
    assert_eq!(m.names().count(), 2);
}

/// Expected numbers: scipy.io.loadmat(mat_dtype=True) on lct/data_s_u.mat.
#[test]
fn file_lct_data_s_u() {
    let Some(m) = open("lct/data_s_u.mat") else {
        return;
    };
    check(
        &m,
        "rect_data",
        &[64, 64, 2048],
        53190216.0,
        704.0,
        0.0,
        0.0,
    );
    check(&m, "width", &[1, 1], 0.35, 0.35, 0.35, 0.35);
    assert_eq!(m.names().count(), 2);
}

/// Expected numbers: scipy.io.loadmat(mat_dtype=True) on onsite/checkerboard_grid.mat.
#[test]
fn file_onsite_checkerboard_grid() {
    let Some(m) = open("onsite/checkerboard_grid.mat") else {
        return;
    };
    check(
        &m,
        "coordinates",
        &[3, 4096],
        5797.071656455513,
        -0.19567045108575212,
        -0.19719144700198807,
        1.5776464156808585,
    );
    check(
        &m,
        "positions",
        &[2, 4096],
        -1.1368683772161603e-13,
        0.5,
        0.5,
        -0.5,
    );
    check(
        &m,
        "speed_light",
        &[1, 1],
        300000000.0,
        300000000.0,
        300000000.0,
        300000000.0,
    );
    check(&m, "time_bin", &[1, 1], 4e-12, 4e-12, 4e-12, 4e-12);
    check(&m, "data", &[4096, 6411], 58927806.0, 0.0, 0.0, 0.0);
    assert_eq!(m.names().count(), 5);
}

/// Expected numbers: scipy.io.loadmat(mat_dtype=True) on onsite/galvo_parameters.mat.
#[test]
fn file_onsite_galvo_parameters() {
    let Some(m) = open("onsite/galvo_parameters.mat") else {
        return;
    };
    check(
        &m,
        "beta",
        &[2, 2],
        3.6537733145547424e-05,
        -0.06971906211391214,
        -5.806144142651829e-06,
        0.06975761938589303,
    );
    check(
        &m,
        "epsilon",
        &[2, 1],
        -3.0131559967596895e-05,
        -2.4107482355543303e-05,
        -6.024077612053593e-06,
        -6.024077612053593e-06,
    );
    assert_eq!(m.names().count(), 2);
}

/// Expected numbers: scipy.io.loadmat(mat_dtype=True) on onsite/global_parameters.mat.
#[test]
fn file_onsite_global_parameters() {
    let Some(m) = open("onsite/global_parameters.mat") else {
        return;
    };
    check(
        &m,
        "speed_light",
        &[1, 1],
        300000000.0,
        300000000.0,
        300000000.0,
        300000000.0,
    );
    check(
        &m,
        "r_freq",
        &[1, 1],
        39000000.0,
        39000000.0,
        39000000.0,
        39000000.0,
    );
    check(&m, "time_bin", &[1, 1], 4e-12, 4e-12, 4e-12, 4e-12);
    check(&m, "num_bin", &[1, 1], 6411.0, 6411.0, 6411.0, 6411.0);
    check(
        &m,
        "galvanometer_peak",
        &[1, 1],
        5000.0,
        5000.0,
        5000.0,
        5000.0,
    );
    check(&m, "delay_offset", &[1, 1], 6000.0, 6000.0, 6000.0, 6000.0);
    assert_eq!(m.names().count(), 6);
}

/// Expected numbers: scipy.io.loadmat(mat_dtype=True) on onsite/jitter_fit_reference.mat.
#[test]
fn file_onsite_jitter_fit_reference() {
    let Some(m) = open("onsite/jitter_fit_reference.mat") else {
        return;
    };
    check(
        &m,
        "mu",
        &[1, 1],
        300.53930111050846,
        300.53930111050846,
        300.53930111050846,
        300.53930111050846,
    );
    check(
        &m,
        "sigma",
        &[1, 1],
        13.499198382891127,
        13.499198382891127,
        13.499198382891127,
        13.499198382891127,
    );
    check(
        &m,
        "kappa_0",
        &[1, 1],
        -29.796131330594047,
        -29.796131330594047,
        -29.796131330594047,
        -29.796131330594047,
    );
    check(
        &m,
        "kappa_1",
        &[1, 1],
        -0.04916357823778124,
        -0.04916357823778124,
        -0.04916357823778124,
        -0.04916357823778124,
    );
    check(
        &m,
        "gamma",
        &[1, 1],
        4.778403205051429,
        4.778403205051429,
        4.778403205051429,
        4.778403205051429,
    );
    check(
        &m,
        "t_0",
        &[1, 1],
        219.12532067008019,
        219.12532067008019,
        219.12532067008019,
        219.12532067008019,
    );
    check(
        &m,
        "b",
        &[1, 1],
        0.00013156761607000352,
        0.00013156761607000352,
        0.00013156761607000352,
        0.00013156761607000352,
    );
    check(
        &m,
        "hist",
        &[1, 1024],
        1.0,
        3.664345914254306e-05,
        0.01353975815316966,
        5.496518871381458e-05,
    );
    check(
        &m,
        "loss",
        &[1, 1],
        5.719678684149509,
        5.719678684149509,
        5.719678684149509,
        5.719678684149509,
    );
    check(
        &m,
        "sample_jitter",
        &[1, 1024],
        1.1347252388556837,
        0.00013156761607000352,
        0.015340381755317831,
        0.0001316618674650867,
    );
    check(&m, "FWHM", &[1, 1], 46.0, 46.0, 46.0, 46.0);
    assert_eq!(m.names().count(), 11);
}

/// Expected numbers: scipy.io.loadmat(mat_dtype=True) on onsite/jitter_galvo_voltages.mat.
#[test]
fn file_onsite_jitter_galvo_voltages() {
    let Some(m) = open("onsite/jitter_galvo_voltages.mat") else {
        return;
    };
    check(
        &m,
        "voltage_jitter",
        &[2, 16],
        -31.999999999999996,
        -2.1,
        -2.1,
        0.1,
    );
    assert_eq!(m.names().count(), 1);
}

/// Expected numbers: scipy.io.loadmat(mat_dtype=True) on onsite/jitter_histograms.mat.
#[test]
fn file_onsite_jitter_histograms() {
    let Some(m) = open("onsite/jitter_histograms.mat") else {
        return;
    };
    check(&m, "data", &[16, 6411], 1685214.0, 3.0, 1.0, 6.0);
    assert_eq!(m.names().count(), 1);
}

/// Expected numbers: scipy.io.loadmat(mat_dtype=True) on onsite/miscali_-10.mat.
#[test]
fn file_onsite_miscali_m10() {
    let Some(m) = open("onsite/miscali_-10.mat") else {
        return;
    };
    check(
        &m,
        "w_miscali",
        &[1, 1],
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
    );
    check(
        &m,
        "w",
        &[1, 1],
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
    );
    check(
        &m,
        "z_basis",
        &[1, 3],
        -0.07746940980569494,
        0.6696581727535459,
        -0.004471581016402918,
        -0.742656001542838,
    );
    check(
        &m,
        "z_basis_miscali",
        &[1, 3],
        0.16888537389858693,
        0.7884454216970034,
        -0.004471581016402918,
        -0.6150884667820136,
    );
    check(
        &m,
        "coordinates",
        &[3, 4096],
        5797.071656455514,
        -0.4915380373502036,
        -0.4942758299994283,
        1.846840714661972,
    );
    check(
        &m,
        "positions",
        &[2, 4096],
        -5.684341886080802e-14,
        0.4,
        0.4,
        -0.4,
    );
    check(
        &m,
        "coordinates_delay",
        &[3, 4096],
        5764.683105250591,
        -0.017225494475675136,
        -0.018420194255189253,
        1.393793849558367,
    );
    check(
        &m,
        "coordinates_miscali",
        &[3, 4096],
        7454.614459583037,
        -0.020665257492082614,
        -0.022097895593572538,
        1.9125150990445712,
    );
    check(
        &m,
        "positions_miscali",
        &[2, 4096],
        22.912819915354248,
        0.25905131053296415,
        0.2592942741981751,
        -0.2915090770244444,
    );
    check(
        &m,
        "positions_error",
        &[1, 1],
        0.10640931835719089,
        0.10640931835719089,
        0.10640931835719089,
        0.10640931835719089,
    );
    assert_eq!(m.names().count(), 10);
}

/// Expected numbers: scipy.io.loadmat(mat_dtype=True) on onsite/miscali_-2.5.mat.
#[test]
fn file_onsite_miscali_m2_5() {
    let Some(m) = open("onsite/miscali_-2.5.mat") else {
        return;
    };
    check(
        &m,
        "w_miscali",
        &[1, 1],
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
    );
    check(
        &m,
        "w",
        &[1, 1],
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
    );
    check(
        &m,
        "z_basis",
        &[1, 3],
        -0.07746940980569494,
        0.6696581727535459,
        -0.004471581016402918,
        -0.742656001542838,
    );
    check(
        &m,
        "z_basis_miscali",
        &[1, 3],
        -0.015795652997493415,
        0.7014150063676752,
        -0.004471581016402918,
        -0.7127390783487657,
    );
    check(
        &m,
        "coordinates",
        &[3, 4096],
        5797.071656455514,
        -0.4915380373502036,
        -0.4942758299994283,
        1.846840714661972,
    );
    check(
        &m,
        "positions",
        &[2, 4096],
        -5.684341886080802e-14,
        0.4,
        0.4,
        -0.4,
    );
    check(
        &m,
        "coordinates_delay",
        &[3, 4096],
        5782.419810480291,
        -0.09662202260636472,
        -0.09785447811001315,
        1.47773870594309,
    );
    check(
        &m,
        "coordinates_miscali",
        &[3, 4096],
        6121.4399251985105,
        -0.09993472190889806,
        -0.10120922212847734,
        1.5924444647976186,
    );
    check(
        &m,
        "positions_miscali",
        &[2, 4096],
        10.372406719838864,
        0.3661741281578921,
        0.36624952419503237,
        -0.3711871622827805,
    );
    check(
        &m,
        "positions_error",
        &[1, 1],
        0.027485538607370463,
        0.027485538607370463,
        0.027485538607370463,
        0.027485538607370463,
    );
    assert_eq!(m.names().count(), 10);
}

/// Expected numbers: scipy.io.loadmat(mat_dtype=True) on onsite/miscali_-5.mat.
#[test]
fn file_onsite_miscali_m5() {
    let Some(m) = open("onsite/miscali_-5.mat") else {
        return;
    };
    check(
        &m,
        "w_miscali",
        &[1, 1],
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
    );
    check(
        &m,
        "w",
        &[1, 1],
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
    );
    check(
        &m,
        "z_basis",
        &[1, 3],
        -0.07746940980569494,
        0.6696581727535459,
        -0.004471581016402918,
        -0.742656001542838,
    );
    check(
        &m,
        "z_basis_miscali",
        &[1, 3],
        0.04589965982534239,
        0.7318366566513607,
        -0.004471581016402918,
        -0.6814654158096154,
    );
    check(
        &m,
        "coordinates",
        &[3, 4096],
        5797.071656455514,
        -0.4915380373502036,
        -0.4942758299994283,
        1.846840714661972,
    );
    check(
        &m,
        "positions",
        &[2, 4096],
        -5.684341886080802e-14,
        0.4,
        0.4,
        -0.4,
    );
    check(
        &m,
        "coordinates_delay",
        &[3, 4096],
        5772.570706812354,
        -0.07060434255684148,
        -0.0718390377503538,
        1.4475157312892992,
    );
    check(
        &m,
        "coordinates_miscali",
        &[3, 4096],
        6497.360098579643,
        -0.0760767792474173,
        -0.07740655686998132,
        1.6850418504879032,
    );
    check(
        &m,
        "positions_miscali",
        &[2, 4096],
        17.341367350028634,
        0.33107863874430465,
        0.331220595715328,
        -0.3436147504415939,
    );
    check(
        &m,
        "positions_error",
        &[1, 1],
        0.054413799047180064,
        0.054413799047180064,
        0.054413799047180064,
        0.054413799047180064,
    );
    assert_eq!(m.names().count(), 10);
}

/// Expected numbers: scipy.io.loadmat(mat_dtype=True) on onsite/miscali_-7.5.mat.
#[test]
fn file_onsite_miscali_m7_5() {
    let Some(m) = open("onsite/miscali_-7.5.mat") else {
        return;
    };
    check(
        &m,
        "w_miscali",
        &[1, 1],
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
    );
    check(
        &m,
        "w",
        &[1, 1],
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
    );
    check(
        &m,
        "z_basis",
        &[1, 3],
        -0.07746940980569494,
        0.6696581727535459,
        -0.004471581016402918,
        -0.742656001542838,
    );
    check(
        &m,
        "z_basis_miscali",
        &[1, 3],
        0.10749908812832154,
        0.7608652142642338,
        -0.004471581016402918,
        -0.6488945451195094,
    );
    check(
        &m,
        "coordinates",
        &[3, 4096],
        5797.071656455514,
        -0.4915380373502036,
        -0.4942758299994283,
        1.846840714661972,
    );
    check(
        &m,
        "positions",
        &[2, 4096],
        -5.684341886080802e-14,
        0.4,
        0.4,
        -0.4,
    );
    check(
        &m,
        "coordinates_delay",
        &[3, 4096],
        5766.886271313811,
        -0.04400507307300712,
        -0.04522744580197845,
        1.419566347802902,
    );
    check(
        &m,
        "coordinates_miscali",
        &[3, 4096],
        6936.540006726714,
        -0.04980189922285884,
        -0.05118442294112342,
        1.7906235879599786,
    );
    check(
        &m,
        "positions_miscali",
        &[2, 4096],
        21.35984999967144,
        0.29519087529525545,
        0.2953890916543184,
        -0.31711018989410156,
    );
    check(
        &m,
        "positions_error",
        &[1, 1],
        0.08074284736307913,
        0.08074284736307913,
        0.08074284736307913,
        0.08074284736307913,
    );
    assert_eq!(m.names().count(), 10);
}

/// Expected numbers: scipy.io.loadmat(mat_dtype=True) on onsite/miscali_0.mat.
#[test]
fn file_onsite_miscali_0() {
    let Some(m) = open("onsite/miscali_0.mat") else {
        return;
    };
    check(
        &m,
        "w_miscali",
        &[1, 1],
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
    );
    check(
        &m,
        "w",
        &[1, 1],
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
    );
    check(
        &m,
        "z_basis",
        &[1, 3],
        -0.07746940980569494,
        0.6696581727535459,
        -0.004471581016402918,
        -0.742656001542838,
    );
    check(
        &m,
        "z_basis_miscali",
        &[1, 3],
        -0.07746940980569494,
        0.6696581727535459,
        -0.004471581016402918,
        -0.742656001542838,
    );
    check(
        &m,
        "coordinates",
        &[3, 4096],
        5797.071656455514,
        -0.4915380373502036,
        -0.4942758299994283,
        1.846840714661972,
    );
    check(
        &m,
        "positions",
        &[2, 4096],
        -5.684341886080802e-14,
        0.4,
        0.4,
        -0.4,
    );
    check(
        &m,
        "coordinates_delay",
        &[3, 4096],
        5797.071656455511,
        -0.12170355451963918,
        -0.12292035125262789,
        1.5103478409355802,
    );
    check(
        &m,
        "coordinates_miscali",
        &[3, 4096],
        5797.071656455511,
        -0.12170355451963918,
        -0.12292035125262789,
        1.5103478409355802,
    );
    check(
        &m,
        "positions_miscali",
        &[2, 4096],
        4.547473508864641e-13,
        0.40000000000000013,
        0.40000000000000013,
        -0.4000000000000002,
    );
    assert_eq!(m.names().count(), 9);
}

/// Expected numbers: scipy.io.loadmat(mat_dtype=True) on onsite/miscali_10.mat.
#[test]
fn file_onsite_miscali_10() {
    let Some(m) = open("onsite/miscali_10.mat") else {
        return;
    };
    check(
        &m,
        "w_miscali",
        &[1, 1],
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
    );
    check(
        &m,
        "w",
        &[1, 1],
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
    );
    check(
        &m,
        "z_basis",
        &[1, 3],
        -0.07746940980569494,
        0.6696581727535459,
        -0.004471581016402918,
        -0.742656001542838,
    );
    check(
        &m,
        "z_basis_miscali",
        &[1, 3],
        -0.32160619142089786,
        0.5305236990943578,
        -0.004471581016402918,
        -0.8476583094988528,
    );
    check(
        &m,
        "coordinates",
        &[3, 4096],
        5797.071656455514,
        -0.4915380373502036,
        -0.4942758299994283,
        1.846840714661972,
    );
    check(
        &m,
        "positions",
        &[2, 4096],
        -5.684341886080802e-14,
        0.4,
        0.4,
        -0.4,
    );
    check(
        &m,
        "coordinates_delay",
        &[3, 4096],
        5914.080254567978,
        -0.20751367556718545,
        -0.20856326190397506,
        1.6674441373903435,
    );
    check(
        &m,
        "coordinates_miscali",
        &[3, 4096],
        4863.450819624359,
        -0.1920029513453995,
        -0.19296693495688405,
        1.25499300573196,
    );
    check(
        &m,
        "positions_miscali",
        &[2, 4096],
        -82.89510218964438,
        0.5156740513310147,
        0.5153165426806954,
        -0.5314611958641919,
    );
    check(
        &m,
        "positions_error",
        &[1, 1],
        0.1154601391791472,
        0.1154601391791472,
        0.1154601391791472,
        0.1154601391791472,
    );
    assert_eq!(m.names().count(), 10);
}

/// Expected numbers: scipy.io.loadmat(mat_dtype=True) on onsite/miscali_2.5.mat.
#[test]
fn file_onsite_miscali_2_5() {
    let Some(m) = open("onsite/miscali_2.5.mat") else {
        return;
    };
    check(
        &m,
        "w_miscali",
        &[1, 1],
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
    );
    check(
        &m,
        "w",
        &[1, 1],
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
    );
    check(
        &m,
        "z_basis",
        &[1, 3],
        -0.07746940980569494,
        0.6696581727535459,
        -0.004471581016402918,
        -0.742656001542838,
    );
    check(
        &m,
        "z_basis_miscali",
        &[1, 3],
        -0.13900421109787064,
        0.6366266067466979,
        -0.004471581016402918,
        -0.7711592368281657,
    );
    check(
        &m,
        "coordinates",
        &[3, 4096],
        5797.071656455514,
        -0.4915380373502036,
        -0.4942758299994283,
        1.846840714661972,
    );
    check(
        &m,
        "positions",
        &[2, 4096],
        -5.684341886080802e-14,
        0.4,
        0.4,
        -0.4,
    );
    check(
        &m,
        "coordinates_delay",
        &[3, 4096],
        5817.102835313731,
        -0.14554839663691918,
        -0.14673751114924694,
        1.5454715240153594,
    );
    check(
        &m,
        "coordinates_miscali",
        &[3, 4096],
        5515.319745080638,
        -0.1416288439673767,
        -0.14278562097203545,
        1.4368629562158817,
    );
    check(
        &m,
        "positions_miscali",
        &[2, 4096],
        -14.185359873447055,
        0.43215183467858254,
        0.4320692173158911,
        -0.43023530685896916,
    );
    check(
        &m,
        "positions_error",
        &[1, 1],
        0.0280237445867457,
        0.0280237445867457,
        0.0280237445867457,
        0.0280237445867457,
    );
    assert_eq!(m.names().count(), 10);
}

/// Expected numbers: scipy.io.loadmat(mat_dtype=True) on onsite/miscali_5.mat.
#[test]
fn file_onsite_miscali_5() {
    let Some(m) = open("onsite/miscali_5.mat") else {
        return;
    };
    check(
        &m,
        "w_miscali",
        &[1, 1],
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
    );
    check(
        &m,
        "w",
        &[1, 1],
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
    );
    check(
        &m,
        "z_basis",
        &[1, 3],
        -0.07746940980569494,
        0.6696581727535459,
        -0.004471581016402918,
        -0.742656001542838,
    );
    check(
        &m,
        "z_basis_miscali",
        &[1, 3],
        -0.20028292188235153,
        0.6023831858104166,
        -0.004471581016402918,
        -0.7981945266763653,
    );
    check(
        &m,
        "coordinates",
        &[3, 4096],
        5797.071656455514,
        -0.4915380373502036,
        -0.4942758299994283,
        1.846840714661972,
    );
    check(
        &m,
        "positions",
        &[2, 4096],
        -5.684341886080802e-14,
        0.4,
        0.4,
        -0.4,
    );
    check(
        &m,
        "coordinates_delay",
        &[3, 4096],
        5843.0161012095805,
        -0.16791335023878723,
        -0.16906430475148823,
        1.5832537440839427,
    );
    check(
        &m,
        "coordinates_miscali",
        &[3, 4096],
        5269.251509028094,
        -0.15989705624354195,
        -0.16099161152909539,
        1.370530577003226,
    );
    check(
        &m,
        "positions_miscali",
        &[2, 4096],
        -32.5409568109053,
        0.46230258042071776,
        0.4621317824553582,
        -0.46208575383922246,
    );
    check(
        &m,
        "positions_error",
        &[1, 1],
        0.05658922203181724,
        0.05658922203181724,
        0.05658922203181724,
        0.05658922203181724,
    );
    assert_eq!(m.names().count(), 10);
}

/// Expected numbers: scipy.io.loadmat(mat_dtype=True) on onsite/miscali_7.5.mat.
#[test]
fn file_onsite_miscali_7_5() {
    let Some(m) = open("onsite/miscali_7.5.mat") else {
        return;
    };
    check(
        &m,
        "w_miscali",
        &[1, 1],
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
    );
    check(
        &m,
        "w",
        &[1, 1],
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
    );
    check(
        &m,
        "z_basis",
        &[1, 3],
        -0.07746940980569494,
        0.6696581727535459,
        -0.004471581016402918,
        -0.742656001542838,
    );
    check(
        &m,
        "z_basis_miscali",
        &[1, 3],
        -0.2611888946503049,
        0.566993094242723,
        -0.004471581016402918,
        -0.8237104078766251,
    );
    check(
        &m,
        "coordinates",
        &[3, 4096],
        5797.071656455514,
        -0.4915380373502036,
        -0.4942758299994283,
        1.846840714661972,
    );
    check(
        &m,
        "positions",
        &[2, 4096],
        -5.684341886080802e-14,
        0.4,
        0.4,
        -0.4,
    );
    check(
        &m,
        "coordinates_delay",
        &[3, 4096],
        5875.231489150563,
        -0.18861238739113906,
        -0.18971630607849185,
        1.6238535685858855,
    );
    check(
        &m,
        "coordinates_miscali",
        &[3, 4096],
        5053.410976584056,
        -0.17665140547880692,
        -0.17768165549705858,
        1.3102085612130119,
    );
    check(
        &m,
        "positions_miscali",
        &[2, 4096],
        -55.365554023940376,
        0.49020228463124915,
        0.48993935639059916,
        -0.49575557993215763,
    );
    check(
        &m,
        "positions_error",
        &[1, 1],
        0.08572072931232515,
        0.08572072931232515,
        0.08572072931232515,
        0.08572072931232515,
    );
    assert_eq!(m.names().count(), 10);
}

/// Expected numbers: scipy.io.loadmat(mat_dtype=True) on onsite/miscali_fwd-10.mat.
#[test]
fn file_onsite_miscali_fwdm10() {
    let Some(m) = open("onsite/miscali_fwd-10.mat") else {
        return;
    };
    check(
        &m,
        "w_miscali",
        &[1, 1],
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
    );
    check(
        &m,
        "w",
        &[1, 1],
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
    );
    check(
        &m,
        "z_basis",
        &[1, 3],
        -0.07746940980569494,
        0.6696581727535459,
        -0.004471581016402918,
        -0.742656001542838,
    );
    check(
        &m,
        "z_basis_miscali",
        &[1, 3],
        -0.24988223494623396,
        0.6589645777502782,
        -0.17805008926057778,
        -0.7307967234359344,
    );
    check(
        &m,
        "coordinates",
        &[3, 4096],
        5797.071656455514,
        -0.4915380373502036,
        -0.4942758299994283,
        1.846840714661972,
    );
    check(
        &m,
        "positions",
        &[2, 4096],
        -5.684341886080802e-14,
        0.4,
        0.4,
        -0.4,
    );
    check(
        &m,
        "coordinates_delay",
        &[3, 4096],
        5857.4169503649155,
        -0.07783221128662467,
        -0.11874144072727803,
        1.4349684948840085,
    );
    check(
        &m,
        "coordinates_miscali",
        &[3, 4096],
        5891.16760384014,
        -0.07238081613206201,
        -0.12083141249292295,
        1.5820579552622442,
    );
    check(
        &m,
        "positions_miscali",
        &[2, 4096],
        36.732054846857864,
        0.341020787683201,
        0.3943739208032566,
        -0.35701565369990756,
    );
    check(
        &m,
        "positions_error",
        &[1, 1],
        0.05229762594843756,
        0.05229762594843756,
        0.05229762594843756,
        0.05229762594843756,
    );
    assert_eq!(m.names().count(), 10);
}

/// Expected numbers: scipy.io.loadmat(mat_dtype=True) on onsite/miscali_fwd-2.5.mat.
#[test]
fn file_onsite_miscali_fwdm2_5() {
    let Some(m) = open("onsite/miscali_fwd-2.5.mat") else {
        return;
    };
    check(
        &m,
        "w_miscali",
        &[1, 1],
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
    );
    check(
        &m,
        "w",
        &[1, 1],
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
    );
    check(
        &m,
        "z_basis",
        &[1, 3],
        -0.07746940980569494,
        0.6696581727535459,
        -0.004471581016402918,
        -0.742656001542838,
    );
    check(
        &m,
        "z_basis_miscali",
        &[1, 3],
        -0.12100038917545874,
        0.6688901900155229,
        -0.04808627633962514,
        -0.7418043028513565,
    );
    check(
        &m,
        "coordinates",
        &[3, 4096],
        5797.071656455514,
        -0.4915380373502036,
        -0.4942758299994283,
        1.846840714661972,
    );
    check(
        &m,
        "positions",
        &[2, 4096],
        -5.684341886080802e-14,
        0.4,
        0.4,
        -0.4,
    );
    check(
        &m,
        "coordinates_delay",
        &[3, 4096],
        5810.1357138597705,
        -0.11212148894118777,
        -0.12272243868374817,
        1.4907122613055388,
    );
    check(
        &m,
        "coordinates_miscali",
        &[3, 4096],
        5803.7328462518035,
        -0.10982053772722336,
        -0.12290566885579195,
        1.5247304178734022,
    );
    check(
        &m,
        "positions_miscali",
        &[2, 4096],
        11.53835845774887,
        0.387129602847201,
        0.399733577245273,
        -0.390626773179859,
    );
    check(
        &m,
        "positions_error",
        &[1, 1],
        0.013183955235622132,
        0.013183955235622132,
        0.013183955235622132,
        0.013183955235622132,
    );
    assert_eq!(m.names().count(), 10);
}

/// Expected numbers: scipy.io.loadmat(mat_dtype=True) on onsite/miscali_fwd-5.mat.
#[test]
fn file_onsite_miscali_fwdm5() {
    let Some(m) = open("onsite/miscali_fwd-5.mat") else {
        return;
    };
    check(
        &m,
        "w_miscali",
        &[1, 1],
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
    );
    check(
        &m,
        "w",
        &[1, 1],
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
    );
    check(
        &m,
        "z_basis",
        &[1, 3],
        -0.07746940980569494,
        0.6696581727535459,
        -0.004471581016402918,
        -0.742656001542838,
    );
    check(
        &m,
        "z_basis_miscali",
        &[1, 3],
        -0.16430103742721425,
        0.6668489367835722,
        -0.09160943670278959,
        -0.7395405375079969,
    );
    check(
        &m,
        "coordinates",
        &[3, 4096],
        5797.071656455514,
        -0.4915380373502036,
        -0.4942758299994283,
        1.846840714661972,
    );
    check(
        &m,
        "positions",
        &[2, 4096],
        -5.684341886080802e-14,
        0.4,
        0.4,
        -0.4,
    );
    check(
        &m,
        "coordinates_delay",
        &[3, 4096],
        5824.741113393546,
        -0.1015994048046354,
        -0.1219589997183478,
        1.4715435328256277,
    );
    check(
        &m,
        "coordinates_miscali",
        &[3, 4096],
        5821.503673043335,
        -0.0976282682113577,
        -0.1225568254446926,
        1.5414643771838776,
    );
    check(
        &m,
        "positions_miscali",
        &[2, 4096],
        21.602037526977426,
        0.37298822155283884,
        0.39870576716837375,
        -0.38025339987280377,
    );
    check(
        &m,
        "positions_error",
        &[1, 1],
        0.026324100950733436,
        0.026324100950733436,
        0.026324100950733436,
        0.026324100950733436,
    );
    assert_eq!(m.names().count(), 10);
}

/// Expected numbers: scipy.io.loadmat(mat_dtype=True) on onsite/miscali_fwd-7.5.mat.
#[test]
fn file_onsite_miscali_fwdm7_5() {
    let Some(m) = open("onsite/miscali_fwd-7.5.mat") else {
        return;
    };
    check(
        &m,
        "w_miscali",
        &[1, 1],
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
    );
    check(
        &m,
        "w",
        &[1, 1],
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
        0.8051196840471704,
    );
    check(
        &m,
        "z_basis",
        &[1, 3],
        -0.07746940980569494,
        0.6696581727535459,
        -0.004471581016402918,
        -0.742656001542838,
    );
    check(
        &m,
        "z_basis_miscali",
        &[1, 3],
        -0.20728892931596687,
        0.663538298699238,
        -0.13495821329645027,
        -0.7358690147187545,
    );
    check(
        &m,
        "coordinates",
        &[3, 4096],
        5797.071656455514,
        -0.4915380373502036,
        -0.4942758299994283,
        1.846840714661972,
    );
    check(
        &m,
        "positions",
        &[2, 4096],
        -5.684341886080802e-14,
        0.4,
        0.4,
        -0.4,
    );
    check(
        &m,
        "coordinates_delay",
        &[3, 4096],
        5840.607788980497,
        -0.09015863629906541,
        -0.1206312445015516,
        1.452936829991511,
    );
    check(
        &m,
        "coordinates_miscali",
        &[3, 4096],
        5850.554730257333,
        -0.08514381313177077,
        -0.12186834354433179,
        1.560561631422221,
    );
    check(
        &m,
        "positions_miscali",
        &[2, 4096],
        30.03749340069237,
        0.35760399100613505,
        0.3969181978894024,
        -0.36900939313546144,
    );
    check(
        &m,
        "positions_error",
        &[1, 1],
        0.03937655031618474,
        0.03937655031618474,
        0.03937655031618474,
        0.03937655031618474,
    );
    assert_eq!(m.names().count(), 10);
}
/// Values at MATLAB subscripts, from scipy: rect_data[31,40,:].sum() = 11882 (data_s_u),
/// 56189 (resolution chart); max 2017 at (0,52,0) and 8594 at (1,62,0);
/// checkerboard data max 158 at (2458, 891), data[10,800] = 5, row 2000 sums to 19472.
#[test]
fn indexed_values_match_scipy() {
    for (rel, sum_31_40, max, at) in [
        ("lct/data_s_u.mat", 11882.0, 2017.0, [0usize, 52, 0]),
        (
            "lct/data_resolution_chart_40cm.mat",
            56189.0,
            8594.0,
            [1, 62, 0],
        ),
    ] {
        let Some(m) = open(rel) else { return };
        let r = m.get("rect_data").expect("rect_data");
        let s: f64 = (0..2048)
            .map(|t| r.at(&[31, 40, t]).expect("in range"))
            .sum();
        assert_eq!(s, sum_31_40, "{rel}");
        assert_eq!(r.at(&at), Some(max));
        assert_eq!(r.data.iter().cloned().fold(0.0, f64::max), max);
    }
    let Some(m) = open("onsite/checkerboard_grid.mat") else {
        return;
    };
    let d = m.get("data").expect("data");
    assert_eq!(d.at(&[2458, 891]), Some(158.0));
    assert_eq!(d.at(&[10, 800]), Some(5.0));
    let row: f64 = (0..6411).map(|t| d.at(&[2000, t]).expect("in range")).sum();
    assert_eq!(row, 19472.0);
    assert_eq!(m.scalar("speed_light").expect("c"), 3e8);
    assert_eq!(m.scalar("time_bin").expect("bin"), 4e-12);
}

/// Damaged copies of real files (truncated, or one byte flipped) are errors or smaller
/// files, never panics; v5 compressed and v7.3 (HDF5) alike.
#[test]
fn damaged_real_files_never_panic() {
    let dir = tempfile::tempdir().expect("tempdir");
    for rel in [
        "onsite/galvo_parameters.mat",
        "onsite/jitter_fit_reference.mat",
        "jitter/cmu_spad_jitter_info.mat",
        "jitter/cmu_spad_jitter.mat",
    ] {
        let Some(p) = nlos_testkit::data::shared_data_file(rel) else {
            return;
        };
        let bytes = std::fs::read(&p).expect("read");
        let q = dir.path().join("damaged.mat");
        let step = (bytes.len() / 150).max(1);
        for cut in (0..bytes.len()).step_by(step) {
            std::fs::write(&q, &bytes[..cut]).expect("write");
            if let Err(e) = read_mat(&q) {
                assert!(e.to_string().contains("damaged.mat"), "{e}");
            }
        }
        for i in (0..bytes.len()).step_by(step) {
            let mut b = bytes.clone();
            b[i] ^= 0xa5;
            std::fs::write(&q, &b).expect("write");
            let _ = read_mat(&q);
        }
    }
}
