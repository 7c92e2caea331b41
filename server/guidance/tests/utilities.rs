//! Buried utilities: loading (LandXML pipe networks, GeoJSON), clearance against hand-computed
//! geometry, the k-σ buffer, and alarm hysteresis. Run with `--nocapture` to see the figures.

use digsight_guidance::utilities::clearance::closest_segment_segment;
use digsight_guidance::utilities::{
    AlarmLevel, AlarmState, AlarmThresholds, BucketGeometry, BucketPart, BucketPoint, BucketRef,
    Source, Utility, UtilityAlarms, UtilityError, UtilityKind, UtilityMap, parse_geojson,
    parse_pipe_network_file,
};
use nalgebra::{Matrix3, Point3, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

const NOVAPOINT: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../../shared/landxml/novapoint_inframodel_metric_storm_pipenetwork.xml"
);
const SAMPLE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../design_profiles/utilities.geojson"
);

fn p(x: f64, y: f64, z: f64) -> Point3<f64> {
    Point3::new(x, y, z)
}

fn iso(sigma: f64) -> Matrix3<f64> {
    Matrix3::identity() * sigma * sigma
}

fn bucket(teeth: [Point3<f64>; 3], cov: [Matrix3<f64>; 3]) -> BucketGeometry {
    BucketGeometry::teeth([
        BucketPoint::new(teeth[0], cov[0]),
        BucketPoint::new(teeth[1], cov[1]),
        BucketPoint::new(teeth[2], cov[2]),
    ])
}

fn pipe(name: &str, kind: UtilityKind, axis: Vec<Point3<f64>>, diameter: f64) -> Utility {
    let source = Source {
        file: "test".into(),
        element: name.into(),
    };
    Utility::new(name, kind, axis, diameter, source)
}

fn map(utilities: Vec<Utility>) -> UtilityMap {
    UtilityMap::from_utilities(utilities).expect("valid test utilities")
}

fn close(a: f64, b: f64, tol: f64, what: &str) {
    assert!(
        (a - b).abs() <= tol,
        "{what}: {a} vs {b} (diff {:e})",
        a - b
    );
}

fn close_point(a: &Point3<f64>, b: &Point3<f64>, tol: f64, what: &str) {
    assert!((a - b).norm() <= tol, "{what}: {a:?} vs {b:?}");
}

// ---------------------------------------------------------------------------------------------
// Clearance against hand-computed geometry.

/// Teeth 0.3 m apart along y at x = 1, z = −1, over a gas pipe along x at y = 0, z = −2, d = 0.4.
fn over_pipe(cov: Matrix3<f64>) -> (UtilityMap, BucketGeometry) {
    let m = map(vec![pipe(
        "gas",
        UtilityKind::Gas,
        vec![p(-5.0, 0.0, -2.0), p(5.0, 0.0, -2.0)],
        0.4,
    )]);
    let b = bucket(
        [p(1.0, -0.3, -1.0), p(1.0, 0.0, -1.0), p(1.0, 0.3, -1.0)],
        [cov; 3],
    );
    (m, b)
}

#[test]
fn a_point_above_a_horizontal_pipe() {
    // By hand: the centre tooth (1, 0, −1) is straight above the axis point (1, 0, −2): axis
    // distance 1, surface distance 1 − 0.2 = 0.8, n = (0, 0, −1), σ_n = 0.02, buffer 3·0.02 =
    // 0.06, clearance 0.74; gas requires 0.5: margin 0.24, caution (0.74 < 0.5 + 1.0).
    let (m, b) = over_pipe(iso(0.02));
    let c = &m.clearances(&b, 3.0)[0];
    println!(
        "point above pipe: surface {:.6} σ {:.6} buffer {:.6} clearance {:.6} margin {:.6} {:?}",
        c.surface_distance_m, c.sigma_m, c.buffer_m, c.clearance_m, c.margin_m, c.level
    );
    close(c.surface_distance_m, 0.8, 1e-9, "surface");
    close(c.sigma_m, 0.02, 1e-9, "σ");
    close(c.buffer_m, 0.06, 1e-9, "buffer");
    close(c.clearance_m, 0.74, 1e-9, "clearance");
    close(c.required_m, 0.5, 0.0, "required");
    close(c.margin_m, 0.24, 1e-9, "margin");
    close_point(
        &c.closest_bucket_point,
        &p(1.0, 0.0, -1.0),
        1e-9,
        "bucket point",
    );
    close_point(
        &c.closest_axis_point,
        &p(1.0, 0.0, -2.0),
        1e-9,
        "axis point",
    );
    close_point(
        &c.closest_utility_point,
        &p(1.0, 0.0, -1.8),
        1e-9,
        "surface point",
    );
    assert!((c.direction - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-9);
    assert_eq!(c.level, AlarmLevel::Caution);
    assert_eq!(c.kind, UtilityKind::Gas);
}

#[test]
fn an_oblique_cutting_edge_over_a_pipe() {
    // Pipe along the x axis (y = z = 0), d = 0.2. Cutting edge L = (−1, −2, 0.5), C = (0, 0, 1),
    // R = (1, 2, 1.5): the line L + s'(2, 4, 1), s' ∈ [0, 1]. Its squared distance to the x axis
    // is (−2 + 4s')² + (0.5 + s')², least where 8(−2 + 4s') + 2(0.5 + s') = 0, s' = 15/34: the
    // point (−4/34, −8/34, 32/34) on segment L–C at t = 2s' = 15/17, over the axis point
    // (−4/34, 0, 0). Distance sqrt(64 + 1024)/34 = 4/√17 (the common normal is (0, 1, −4)/√17).
    // σ: isotropic 0.01 at L, 0.03 at C → (2/17)·0.01 + (15/17)·0.03 = 0.47/17.
    // Clearance = 4/√17 − 0.1 − 3·0.47/17.
    let m = map(vec![pipe(
        "water",
        UtilityKind::Water,
        vec![p(-5.0, 0.0, 0.0), p(5.0, 0.0, 0.0)],
        0.2,
    )]);
    let b = bucket(
        [p(-1.0, -2.0, 0.5), p(0.0, 0.0, 1.0), p(1.0, 2.0, 1.5)],
        [iso(0.01), iso(0.03), iso(0.03)],
    );
    let c = &m.clearances(&b, 3.0)[0];
    let d = 4.0 / 17f64.sqrt();
    let sigma = 0.47 / 17.0;
    println!(
        "oblique edge: axis distance {:.9} surface {:.9} σ {:.9} clearance {:.9} at {:?}",
        d, c.surface_distance_m, c.sigma_m, c.clearance_m, c.bucket_part
    );
    close(c.surface_distance_m, d - 0.1, 1e-9, "surface");
    close(c.sigma_m, sigma, 1e-9, "σ interpolated");
    close(c.clearance_m, d - 0.1 - 3.0 * sigma, 1e-9, "clearance");
    close_point(
        &c.closest_bucket_point,
        &p(-4.0 / 34.0, -8.0 / 34.0, 32.0 / 34.0),
        1e-9,
        "bucket point",
    );
    close_point(
        &c.closest_axis_point,
        &p(-4.0 / 34.0, 0.0, 0.0),
        1e-9,
        "axis point",
    );
    let n = Vector3::new(0.0, 1.0, -4.0) / 17f64.sqrt();
    assert!((c.direction - n).norm() < 1e-9, "{:?}", c.direction);
    match c.bucket_part {
        BucketPart::Segment { from, to, t } => {
            assert_eq!((from, to), (BucketRef::LeftTooth, BucketRef::CentreTooth));
            close(t, 15.0 / 17.0, 1e-9, "t on L–C");
        }
        other => panic!("expected the L–C edge, got {other:?}"),
    }
}

#[test]
fn the_closest_point_at_the_polyline_end() {
    // Pipe (0,0,0) → (4,0,0) → (4,3,0), d = 0.2. Teeth along x at y = 5, z = 1 from 5.8 to 6.2.
    // Every point of the edge is beyond the end (4, 3, 0) in y (5 > 3) and in x (≥ 5.8 > 4), so
    // the axis point is the end; the nearest bucket point is L = (5.8, 5, 1): distance
    // sqrt(1.8² + 2² + 1²) = sqrt(8.24). σ = 0.02: clearance sqrt(8.24) − 0.1 − 0.06.
    let m = map(vec![pipe(
        "sewer",
        UtilityKind::Sewer,
        vec![p(0.0, 0.0, 0.0), p(4.0, 0.0, 0.0), p(4.0, 3.0, 0.0)],
        0.2,
    )]);
    let b = bucket(
        [p(5.8, 5.0, 1.0), p(6.0, 5.0, 1.0), p(6.2, 5.0, 1.0)],
        [iso(0.02); 3],
    );
    let c = &m.clearances(&b, 3.0)[0];
    println!(
        "pipe end: surface {:.9} (sqrt(8.24) − 0.1 = {:.9}) clearance {:.9}",
        c.surface_distance_m,
        8.24f64.sqrt() - 0.1,
        c.clearance_m
    );
    close(c.surface_distance_m, 8.24f64.sqrt() - 0.1, 1e-9, "surface");
    close(c.clearance_m, 8.24f64.sqrt() - 0.16, 1e-9, "clearance");
    close_point(
        &c.closest_axis_point,
        &p(4.0, 3.0, 0.0),
        1e-9,
        "axis at the end",
    );
    close_point(
        &c.closest_bucket_point,
        &p(5.8, 5.0, 1.0),
        1e-9,
        "left tooth",
    );
    assert_eq!(c.level, AlarmLevel::Clear);
}

#[test]
fn a_bucket_on_the_axis_uses_the_largest_sigma() {
    // The centre tooth on the axis: the direction is undefined, so σ is the largest of any
    // direction (0.05 here): surface −0.1, clearance −0.1 − 0.15.
    let m = map(vec![pipe(
        "power",
        UtilityKind::Electric,
        vec![p(-1.0, 0.0, 0.0), p(1.0, 0.0, 0.0)],
        0.2,
    )]);
    let cov = Matrix3::from_diagonal(&Vector3::new(
        0.01f64.powi(2),
        0.05f64.powi(2),
        0.02f64.powi(2),
    ));
    let b = bucket(
        [p(0.0, -0.3, 0.0), p(0.0, 0.0, 0.0), p(0.0, 0.3, 0.0)],
        [cov; 3],
    );
    let c = &m.clearances(&b, 3.0)[0];
    close(c.surface_distance_m, -0.1, 1e-12, "surface");
    close(c.sigma_m, 0.05, 1e-12, "σ max");
    close(c.clearance_m, -0.25, 1e-12, "clearance");
    assert_eq!(c.level, AlarmLevel::Stop);
}

#[test]
fn the_envelope_radius_and_the_back_point() {
    // The over-pipe case with a 0.1 m envelope and a back point 0.5 m lower than the teeth,
    // straight over the axis at (1, 0, −1.5): the back is now closest, 0.5 from the axis:
    // surface 0.5 − 0.2 − 0.1 = 0.2, buffer 0.06, clearance 0.14 < 0.5: stop.
    let (m, mut b) = over_pipe(iso(0.02));
    b.envelope_radius_m = 0.1;
    b.back = Some(BucketPoint::new(p(1.0, 0.0, -1.5), iso(0.02)));
    let c = &m.clearances(&b, 3.0)[0];
    close(c.surface_distance_m, 0.2, 1e-9, "surface");
    close(c.clearance_m, 0.14, 1e-9, "clearance");
    assert_eq!(c.bucket_part, BucketPart::Point(BucketRef::Back));
    assert_eq!(c.level, AlarmLevel::Stop);
}

#[test]
fn segment_distances_match_brute_force() {
    // Random segments (some nearly parallel, some points): the exact closest distance is never
    // above a dense sampling's and within its resolution.
    let mut rng = StdRng::seed_from_u64(5);
    let mut worst = 0.0f64;
    for case in 0..300 {
        let mut q = || {
            p(
                rng.random_range(-2.0..2.0),
                rng.random_range(-2.0..2.0),
                rng.random_range(-2.0..2.0),
            )
        };
        let (p1, mut q1, p2, q2) = (q(), q(), q(), q());
        if case % 10 == 0 {
            q1 = p1; // a point
        }
        let q2 = if case % 10 == 1 {
            p2 + (q1 - p1) * 0.7
        } else {
            q2
        }; // parallel
        let (s, t) = closest_segment_segment(&p1, &q1, &p2, &q2);
        assert!((0.0..=1.0).contains(&s) && (0.0..=1.0).contains(&t));
        let exact = ((p1 + (q1 - p1) * s) - (p2 + (q2 - p2) * t)).norm();
        let n = 400;
        let mut sampled = f64::INFINITY;
        for i in 0..=n {
            let a = p1 + (q1 - p1) * (i as f64 / n as f64);
            // The closest point of segment 2 to a (a point–segment distance, exact).
            let d2 = q2 - p2;
            let u = if d2.norm_squared() > 0.0 {
                ((a - p2).dot(&d2) / d2.norm_squared()).clamp(0.0, 1.0)
            } else {
                0.0
            };
            sampled = sampled.min((a - (p2 + d2 * u)).norm());
        }
        assert!(
            exact <= sampled + 1e-12,
            "case {case}: exact {exact} > sampled {sampled}"
        );
        let resolution = (q1 - p1).norm() / n as f64;
        assert!(
            sampled - exact <= resolution,
            "case {case}: {exact} vs {sampled}"
        );
        worst = worst.max(sampled - exact);
    }
    println!("segment–segment: sampled − exact at most {worst:.2e} m over 300 cases");
}

// ---------------------------------------------------------------------------------------------
// The buffer and the covariance.

#[test]
fn the_buffer_grows_with_the_covariance() {
    let (m, b1) = over_pipe(iso(0.02));
    let (_, b4) = over_pipe(iso(0.02) * 4.0);
    let c1 = &m.clearances(&b1, 3.0)[0];
    let c4 = &m.clearances(&b4, 3.0)[0];
    println!(
        "covariance ×4: buffer {:.4} → {:.4}, clearance {:.4} → {:.4}",
        c1.buffer_m, c4.buffer_m, c1.clearance_m, c4.clearance_m
    );
    close(c4.buffer_m, 2.0 * c1.buffer_m, 1e-12, "buffer ×2");
    close(
        c4.clearance_m,
        c1.clearance_m - c1.buffer_m,
        1e-12,
        "smaller clearance",
    );
    close(
        c4.surface_distance_m,
        c1.surface_distance_m,
        1e-12,
        "same geometry",
    );

    // k scales the buffer too.
    let c6 = &m.clearances(&b1, 6.0)[0];
    close(c6.buffer_m, 2.0 * c1.buffer_m, 1e-12, "k = 6");

    // σ = 10 cm along the pipe (x), 2 cm across: the approach is vertical, so only the 2 cm
    // counts and the buffer is unchanged.
    let along = Matrix3::from_diagonal(&Vector3::new(
        0.1f64.powi(2),
        0.02f64.powi(2),
        0.02f64.powi(2),
    ));
    let (_, ba) = over_pipe(along);
    let ca = &m.clearances(&ba, 3.0)[0];
    close(
        ca.buffer_m,
        c1.buffer_m,
        1e-12,
        "anisotropic along the pipe",
    );
    // The same 10 cm vertically (the approach direction) triples… no: ×5 the buffer.
    let vertical = Matrix3::from_diagonal(&Vector3::new(
        0.02f64.powi(2),
        0.02f64.powi(2),
        0.1f64.powi(2),
    ));
    let (_, bv) = over_pipe(vertical);
    let cv = &m.clearances(&bv, 3.0)[0];
    close(
        cv.buffer_m,
        5.0 * c1.buffer_m,
        1e-12,
        "anisotropic along the approach",
    );
    println!(
        "anisotropic σ: along the pipe buffer {:.4}, along the approach buffer {:.4}",
        ca.buffer_m, cv.buffer_m
    );
}

// ---------------------------------------------------------------------------------------------
// Alarm hysteresis.

#[test]
fn the_alarm_does_not_chatter_at_the_caution_threshold() {
    // Gas: required 0.5, caution below 1.5. The clearance oscillates ±5 cm around 1.5.
    let mut alarm = AlarmState::new(AlarmThresholds::default());
    let mut levels = vec![alarm.update(1.6, 0.5, 0.0)];
    for (i, c) in [1.45, 1.55, 1.45, 1.55, 1.45, 1.55, 1.58]
        .iter()
        .enumerate()
    {
        levels.push(alarm.update(*c, 0.5, 0.2 * (i + 1) as f64));
    }
    let transitions = levels.windows(2).filter(|w| w[0] != w[1]).count();
    println!("hysteresis: {levels:?}");
    assert_eq!(levels[0], AlarmLevel::Clear);
    assert_eq!(transitions, 1, "one transition up, none back");
    assert!(levels[1..].iter().all(|l| *l == AlarmLevel::Caution));
    // Beyond the threshold by more than the 0.1 m margin: lowered.
    assert_eq!(alarm.update(1.61, 0.5, 2.0), AlarmLevel::Clear);
}

#[test]
fn stop_is_raised_at_once_and_lowered_by_steps() {
    let mut alarm = AlarmState::new(AlarmThresholds::default());
    assert_eq!(alarm.update(3.0, 0.5, 0.0), AlarmLevel::Clear);
    assert_eq!(
        alarm.update(0.45, 0.5, 0.2),
        AlarmLevel::Stop,
        "stop at once from clear"
    );
    assert_eq!(
        alarm.update(0.55, 0.5, 0.4),
        AlarmLevel::Stop,
        "within the margin"
    );
    assert_eq!(alarm.update(0.65, 0.5, 0.6), AlarmLevel::Caution);
    assert_eq!(
        alarm.update(f64::NAN, 0.5, 0.8),
        AlarmLevel::Stop,
        "a lost fix fails safe"
    );
}

#[test]
fn a_hold_time_delays_lowering() {
    let thresholds = AlarmThresholds {
        hold_s: 1.0,
        ..AlarmThresholds::default()
    };
    let mut alarm = AlarmState::new(thresholds);
    alarm.update(1.0, 0.5, 0.0); // caution
    let lowered: Vec<_> = (1..=7)
        .map(|i| alarm.update(2.0, 0.5, 0.2 * i as f64))
        .collect();
    println!("hold 1 s at 5 Hz: {lowered:?}");
    // Past the margin from t = 0.2; lowered when 1.0 s has passed, at t = 1.2 (frame 6).
    assert_eq!(&lowered[..5], &[AlarmLevel::Caution; 5]);
    assert_eq!(lowered[5], AlarmLevel::Clear);
    // A dip back within the margin restarts the hold.
    alarm.update(1.2, 0.5, 2.0);
    alarm.update(2.0, 0.5, 2.2);
    assert_eq!(alarm.update(2.0, 0.5, 2.4), AlarmLevel::Caution);
    assert_eq!(alarm.update(2.0, 0.5, 3.2), AlarmLevel::Clear);
}

// ---------------------------------------------------------------------------------------------
// LandXML pipe networks.

fn novapoint_text() -> String {
    let bytes = std::fs::read(NOVAPOINT).expect("the shared Novapoint fixture");
    digsight_guidance::utilities::decode_text(&bytes)
}

fn line_of(text: &str, needle: &str) -> u32 {
    let at = text.find(needle).expect("needle in the fixture");
    text[..at].matches('\n').count() as u32 + 1
}

#[test]
fn the_novapoint_storm_network() {
    let m = UtilityMap::load(NOVAPOINT).expect("loads");
    let text = novapoint_text();
    let file = parse_pipe_network_file("novapoint.xml", &text).expect("parses");
    assert_eq!(file.network_names, ["Hulevesiviemäri"], "Latin-1 decoded");
    assert_eq!(file.structures.len(), 7);
    assert_eq!(m.len(), 6);
    let names: Vec<&str> = m.utilities().iter().map(|u| u.name.as_str()).collect();
    assert_eq!(names, ["8", "54", "60", "109", "191", "210"]);
    let diameters: Vec<f64> = m.utilities().iter().map(|u| u.diameter_m).collect();
    // diameterUnit="meter": the concrete mains are 0.4 m, the two PVC laterals 0.239 m.
    assert_eq!(diameters, [0.4, 0.4, 0.4, 0.4, 0.239, 0.239]);
    assert!(m.utilities().iter().all(|u| u.kind == UtilityKind::Storm));
    assert!(m.utilities().iter().all(|u| u.required_clearance_m == 0.3));

    // Pipe 8 runs from struct 10 to struct 51 (N E → x = E, y = N), axis = invert + 0.2.
    let u = &m.utilities()[0];
    close_point(
        &u.centreline[0],
        &p(24525622.894716, 6876920.244796, 124.984735 + 0.2),
        1e-6,
        "8 start",
    );
    close_point(
        &u.centreline[1],
        &p(24525638.859850, 6876915.184007, 124.927521 + 0.2),
        1e-6,
        "8 end",
    );
    // Pipe 109 ends at struct 111, whose Invert for 109 (124.286302) is not the sump's (191's).
    let u109 = &m.utilities()[3];
    close(
        u109.centreline[1].z,
        124.286302 + 0.2,
        1e-9,
        "109 end invert",
    );
    assert!(
        u.source.element.contains("Hulevesiviemäri") && u.source.element.contains("Pipe \"8\"")
    );
    let s10 = &file.structures[0];
    assert_eq!(s10.name, "10");
    close(s10.elev_rim_m.unwrap_or(f64::NAN), 126.944735, 1e-9, "rim");
    close(
        s10.diameter_m.unwrap_or(f64::NAN),
        0.6,
        1e-12,
        "struct diameter",
    );

    // The plan lengths agree with the file's slopes (percent): pipe 8 drops 0.057214 m.
    let plan = (u.centreline[1].xy() - u.centreline[0].xy()).norm();
    let slope = (u.centreline[0].z - u.centreline[1].z) / plan * 100.0;
    println!(
        "novapoint: {} pipes, {} structures; pipe 8 plan length {plan:.3} m, slope {slope:.4} % (file 0.3416)",
        m.len(),
        file.structures.len()
    );
    close(slope, 0.3416159443, 1e-4, "slope of pipe 8");
    for u in m.utilities() {
        println!(
            "  pipe {:>4}: d {:.3} m, length {:.3} m, axis z {:.3} → {:.3}",
            u.name,
            u.diameter_m,
            u.length_m(),
            u.centreline[0].z,
            u.centreline[1].z
        );
    }

    // A bucket 1 m over the middle of pipe 8 with σ = 2 cm: surface 1 − 0.2, clearance 0.74.
    let mid = nalgebra::center(&u.centreline[0], &u.centreline[1]);
    let along = (u.centreline[1] - u.centreline[0]).normalize();
    let across = Vector3::z().cross(&along).normalize() * 0.3;
    let up = Vector3::new(0.0, 0.0, 1.0);
    let b = bucket(
        [mid + up - across, mid + up, mid + up + across],
        [iso(0.02); 3],
    );
    let near = m.nearest(&b, 3.0, 2);
    println!(
        "  over pipe 8: nearest {} clearance {:.4}, then {} {:.4}",
        near[0].name, near[0].clearance_m, near[1].name, near[1].clearance_m
    );
    assert_eq!(near[0].name, "8");
    // 1 m above the axis of a sloping pipe: the perpendicular distance is 1·cos(slope angle).
    let cos = (1.0 - (along.z).powi(2)).sqrt();
    close(near[0].clearance_m, cos - 0.2 - 0.06, 1e-6, "over pipe 8");
}

fn refused(text: &str) -> digsight_guidance::landxml::LandXmlError {
    parse_pipe_network_file("nova.xml", text).expect_err("must be refused")
}

#[test]
fn dangling_references_and_missing_sizes_are_refused_with_file_and_line() {
    let text = novapoint_text();

    let bad = text.replacen("refStart=\"10\"", "refStart=\"999\"", 1);
    let e = refused(&bad);
    println!("{e}");
    assert_eq!(
        (e.element.as_str(), e.line),
        ("Pipe", line_of(&text, "<Pipe name=\"8\""))
    );
    assert!(e.file == "nova.xml" && e.message.contains("\"999\""), "{e}");

    let bad = text.replacen(
        "flowDir=\"out\" refPipe=\"8\"",
        "flowDir=\"out\" refPipe=\"888\"",
        1,
    );
    let e = refused(&bad);
    println!("{e}");
    assert_eq!(e.element, "Invert");
    assert_eq!(
        e.line,
        line_of(&text, "<Invert elev=\"124.984735\" flowDir=\"out\"")
    );
    assert!(e.message.contains("\"888\""), "{e}");

    let bad = text.replacen(
        "<CircPipe diameter=\"0.4\" desc=\"Kaivanto1 Johto 1 - 2",
        "<CircPipe desc=\"Kaivanto1 Johto 1 - 2",
        1,
    );
    let e = refused(&bad);
    println!("{e}");
    assert_eq!(e.element, "CircPipe");
    assert_eq!(
        e.line,
        line_of(
            &text,
            "<CircPipe diameter=\"0.4\" desc=\"Kaivanto1 Johto 1 - 2"
        )
    );
    assert!(e.message.contains("diameter"), "{e}");

    // No Invert for pipe 8 at struct 10 and no elevStart: refused by name…
    let no_invert = text.replacen(
        "<Invert elev=\"124.984735\" flowDir=\"out\" refPipe=\"8\"/>",
        "",
        1,
    );
    let e = refused(&no_invert);
    println!("{e}");
    assert!(
        e.element == "Pipe" && e.message.contains("\"8\"") && e.message.contains("elevStart"),
        "{e}"
    );
    // …and read from elevStart when the pipe has it (taken as its invert there).
    let with_elev = no_invert.replacen("refStart=\"10\"", "refStart=\"10\" elevStart=\"124.5\"", 1);
    let f = parse_pipe_network_file("nova.xml", &with_elev).expect("elevStart used");
    close(f.pipes[0].centreline[0].z, 124.7, 1e-9, "elevStart + d/2");
}

#[test]
fn egg_and_box_sections_and_the_network_kind() {
    let text = r#"<?xml version="1.0"?>
<LandXML xmlns="http://www.landxml.org/schema/LandXML-1.2">
  <Units><Metric linearUnit="meter" diameterUnit="millimeter"/></Units>
  <PipeNetworks><PipeNetwork name="S" pipeNetType="sanitary">
    <Structs>
      <Struct name="A"><Center>100 200</Center><Invert elev="10" refPipe="P"/><Invert elev="11" refPipe="Q"/></Struct>
      <Struct name="B"><Center>110 200 12</Center><Invert elev="9.9" refPipe="P"/><Invert elev="10.9" refPipe="Q"/></Struct>
    </Structs>
    <Pipes>
      <Pipe name="P" refStart="A" refEnd="B"><EggPipe height="900" span="600"/></Pipe>
      <Pipe name="Q" refStart="A" refEnd="B"><RectPipe height="300" width="400"/></Pipe>
    </Pipes>
  </PipeNetwork></PipeNetworks>
</LandXML>"#;
    let m = UtilityMap::parse("egg.xml", text.as_bytes()).expect("parses");
    let u = &m.utilities()[0];
    assert_eq!(u.kind, UtilityKind::Sewer);
    close(
        u.diameter_m,
        0.9f64.hypot(0.6),
        1e-12,
        "egg: the box's diagonal",
    );
    close(
        m.utilities()[1].diameter_m,
        0.5,
        1e-12,
        "box 0.3 × 0.4: diagonal 0.5",
    );
    close_point(
        &u.centreline[0],
        &p(200.0, 100.0, 10.0 + 0.9f64.hypot(0.6) / 2.0),
        1e-12,
        "start",
    );
    close_point(
        &m.utilities()[1].centreline[1],
        &p(200.0, 110.0, 11.15),
        1e-12,
        "box end",
    );

    let unknown = text.replace("sanitary", "lava");
    let e = UtilityMap::parse("egg.xml", unknown.as_bytes()).expect_err("unknown kind");
    assert!(
        e.to_string().contains("egg.xml:4:") && e.to_string().contains("lava"),
        "{e}"
    );
}

// ---------------------------------------------------------------------------------------------
// GeoJSON.

fn feature(properties: &str, coordinates: &str) -> String {
    format!(
        r#"{{"type": "FeatureCollection", "features": [
  {{"type": "Feature", "properties": {{"type": "gas", "diameter_m": 0.2}},
    "geometry": {{"type": "LineString", "coordinates": [[0, 0, -1], [1, 0, -1]]}}}},
  {{"type": "Feature", "properties": {properties},
    "geometry": {{"type": "LineString", "coordinates": {coordinates}}}}}]}}"#
    )
}

#[test]
fn geojson_errors_name_the_feature() {
    let cases = [
        (
            r#"{"name": "flat", "type": "water", "diameter_m": 0.1}"#,
            "[[0, 0], [1, 0]]",
            "depth",
        ),
        (
            r#"{"name": "gaz", "type": "gaz", "diameter_m": 0.1}"#,
            "[[0, 0, 0], [1, 0, 0]]",
            "\"gaz\"",
        ),
        (
            r#"{"name": "thin", "type": "water"}"#,
            "[[0, 0, 0], [1, 0, 0]]",
            "missing diameter",
        ),
        (
            r#"{"type": "water", "diameter": 3}"#,
            "[[0, 0, 0], [1, 0, 0]]",
            "diameter_unit",
        ),
        (
            r#"{"type": "water", "diameter_m": -1}"#,
            "[[0, 0, 0], [1, 0, 0]]",
            "diameter_m",
        ),
        (
            r#"{"type": "water", "diameter_m": 1}"#,
            "[[0, 0, 0]]",
            "at least 2",
        ),
        (
            r#"{"type": "water", "diameter_m": 1, "z_reference": "middle"}"#,
            "[[0, 0, 0], [1, 0, 0]]",
            "z_reference",
        ),
    ];
    for (props, coords, expected) in cases {
        let e = parse_geojson("u.geojson", &feature(props, coords)).expect_err(props);
        println!("{e}");
        assert_eq!(e.feature, Some(1), "{e}");
        let s = e.to_string();
        assert!(
            s.starts_with("u.geojson: feature 1") && s.contains(expected),
            "{s}"
        );
    }
    let e = UtilityMap::parse(
        "u.geojson",
        feature(
            r#"{"name": "flat", "type": "water", "diameter_m": 0.1}"#,
            "[[0, 0], [1, 0]]",
        )
        .as_bytes(),
    )
    .expect_err("2-D");
    assert!(
        matches!(e, UtilityError::GeoJson(_)) && e.to_string().contains("(\"flat\")"),
        "{e}"
    );
    let e = parse_geojson("u.geojson", "{\"type\": \"Point\"}").expect_err("not a collection");
    assert_eq!(e.feature, None);
}

#[test]
fn geojson_units_references_and_multilines() {
    let text = r#"{"type": "FeatureCollection", "features": [
  {"type": "Feature", "properties": {"type": "electric", "diameter": 160, "diameter_unit": "mm", "z_reference": "top", "required_clearance_m": 0.8},
   "geometry": {"type": "MultiLineString", "coordinates": [[[0, 0, -1], [1, 0, -1]], [[1, 0, -1], [1, 2, -1.2]]]}},
  {"type": "Feature", "properties": {"name": "W", "type": "Water", "diameter_m": 0.1, "z_reference": "invert"},
   "geometry": {"type": "LineString", "coordinates": [[0, 5, -2, 99], [3, 5, -2]]}}]}"#;
    let m = UtilityMap::parse("m.json", text.as_bytes()).expect("parses");
    assert_eq!(m.len(), 3);
    let e = &m.utilities()[1];
    assert_eq!(e.name, "feature 0 [1]");
    assert_eq!(e.kind, UtilityKind::Electric);
    close(e.diameter_m, 0.16, 1e-15, "mm");
    close(e.required_clearance_m, 0.8, 0.0, "override");
    close_point(&e.centreline[1], &p(1.0, 2.0, -1.28), 1e-12, "top − d/2");
    let w = &m.utilities()[2];
    close_point(
        &w.centreline[0],
        &p(0.0, 5.0, -1.95),
        1e-12,
        "invert + d/2, measure ignored",
    );
    assert_eq!(w.required_clearance_m, 0.3);
    let lines = m.polylines();
    assert_eq!(lines[2].points, vec![[0.0, 5.0, -1.95], [3.0, 5.0, -1.95]]);
}

// ---------------------------------------------------------------------------------------------
// The sample and a map of several sources.

/// The prototype's bucket: 0.6 m wide across the trench (x), at y, teeth at z, σ = 2 cm.
fn trench_bucket(y: f64, z: f64) -> BucketGeometry {
    bucket([p(0.2, y, z), p(0.5, y, z), p(0.8, y, z)], [iso(0.02); 3])
}

#[test]
fn the_sample_utilities_along_the_trench() {
    let mut m = UtilityMap::load(SAMPLE).expect("the sample loads");
    assert_eq!(m.len(), 3);
    let names: Vec<_> = m
        .utilities()
        .iter()
        .map(|u| (u.name.as_str(), u.kind))
        .collect();
    assert_eq!(
        names,
        [
            ("Gas main DN200", UtilityKind::Gas),
            ("Water main DN150", UtilityKind::Water),
            ("Telecom duct", UtilityKind::Telecom)
        ]
    );

    // At the trench bottom over the gas main: axis 0.4 below the teeth, surface 0.3, buffer
    // 0.06, clearance 0.24 < 0.5: stop. The water main: from the right tooth (0.8, 11, −1) to
    // its axis (2, 11, −0.9), sqrt(1.2² + 0.1²) − 0.075 − 0.06: caution (< 0.3 + 1.0).
    let c = m.clearances(&trench_bucket(11.0, -1.0), 3.0);
    for c in &c {
        println!(
            "sample at y 11, z −1.0: {:<17} surface {:.3} buffer {:.3} clearance {:.3} required {:.2} margin {:+.3} {:?}",
            c.name,
            c.surface_distance_m,
            c.buffer_m,
            c.clearance_m,
            c.required_m,
            c.margin_m,
            c.level
        );
    }
    assert_eq!(c[0].name, "Gas main DN200");
    close(c[0].clearance_m, 0.24, 1e-9, "gas");
    assert_eq!(c[0].level, AlarmLevel::Stop);
    assert_eq!(c[1].name, "Water main DN150");
    close(
        c[1].clearance_m,
        (1.44f64 + 0.01).sqrt() - 0.075 - 0.06,
        1e-9,
        "water",
    );
    assert_eq!(c[1].level, AlarmLevel::Caution);

    // Dig along the trench bottom, y from 4 to 16 at 5 Hz, with the alarm's hysteresis.
    let mut alarms = UtilityAlarms::new(m.len(), AlarmThresholds::default());
    let mut changes = Vec::new();
    let mut last = AlarmLevel::Clear;
    for i in 0..=120 {
        let y = 4.0 + 0.1 * i as f64;
        let mut frame = m.clearances(&trench_bucket(y, -1.0), 3.0);
        let level = alarms.update(&mut frame, 0.2 * i as f64);
        if i == 33 {
            // y = 7.3: past the telecom's stop threshold, not yet by the margin.
            let telecom = |c: &[digsight_guidance::utilities::UtilityClearance]| {
                c.iter()
                    .find(|c| c.kind == UtilityKind::Telecom)
                    .map(|c| c.level)
            };
            let raw = m.clearances(&trench_bucket(y, -1.0), 3.0);
            assert_eq!(
                telecom(&raw),
                Some(AlarmLevel::Caution),
                "without hysteresis"
            );
            assert_eq!(telecom(&frame), Some(AlarmLevel::Stop), "with hysteresis");
            let wire = serde_json::to_value(frame[0].to_fix()).expect("serialises");
            println!("fix entry at y 7.3: {wire}");
            assert_eq!(wire["level"], "stop");
            assert_eq!(wire["kind"], "telecom");
        }
        if level != last {
            changes.push((y, level));
            last = level;
        }
    }
    println!("along the trench bottom: worst level changes {changes:?}");
    // By hand (teeth at z = −1, σ = 2 cm, buffer 0.06), with the water main's caution all along:
    // - telecom (axis z −0.6, r 0.055, required 0.3): stop while sqrt(Δy² + 0.4²) < 0.415,
    //   |Δy| < 0.1106 → first at y = 6.9; lowered once the clearance reaches 0.3 + 0.1:
    //   sqrt(Δy² + 0.16) ≥ 0.515, |Δy| ≥ 0.3244 → y = 7.4 (without hysteresis: 7.2);
    // - gas (axis z −1.4, r 0.1, required 0.5): stop while sqrt(Δy² + 0.16) < 0.66, |Δy| < 0.525
    //   → y = 10.5; lowered at sqrt(Δy² + 0.16) ≥ 0.76, |Δy| ≥ 0.6462 → y = 11.7.
    let expected = [
        (4.0, AlarmLevel::Caution),
        (6.9, AlarmLevel::Stop),
        (7.4, AlarmLevel::Caution),
        (10.5, AlarmLevel::Stop),
        (11.7, AlarmLevel::Caution),
    ];
    assert_eq!(changes.len(), expected.len(), "{changes:?}");
    for ((y, level), (ey, el)) in changes.iter().zip(expected) {
        close(*y, ey, 1e-9, "y of a level change");
        assert_eq!(*level, el);
    }

    // The per-frame teeth convert to the same bucket.
    let pf = |x: f64| digsight_guidance::fix::PointFix {
        position: [x, 11.0, -1.0],
        covariance: [[4e-4, 0.0, 0.0], [0.0, 4e-4, 0.0], [0.0, 0.0, 4e-4]],
        sigma_z: 0.02,
    };
    let teeth = digsight_guidance::fix::Teeth {
        left: pf(0.2),
        centre: pf(0.5),
        right: pf(0.8),
    };
    let from_fix = BucketGeometry::from_fix_teeth(&teeth, 0.0);
    assert_eq!(from_fix, trench_bucket(11.0, -1.0));

    // Merging another source appends its utilities.
    let storm = UtilityMap::load(NOVAPOINT).expect("loads");
    m.merge(storm);
    assert_eq!(m.len(), 9);
    assert_eq!(
        m.nearest(&trench_bucket(11.0, -1.0), 3.0, 1)[0].name,
        "Gas main DN200"
    );
    assert_eq!(m.polylines().len(), 9);
}

#[test]
fn invalid_utilities_and_files_are_refused() {
    let e = UtilityMap::from_utilities(vec![pipe(
        "one",
        UtilityKind::Gas,
        vec![p(0.0, 0.0, 0.0)],
        0.1,
    )])
    .expect_err("one point");
    assert!(
        e.to_string().contains("\"one\"") && e.to_string().contains("2 points"),
        "{e}"
    );
    let e = UtilityMap::parse("x.txt", b"hello").expect_err("unknown format");
    assert!(matches!(e, UtilityError::UnknownFormat { .. }), "{e}");
    let alignment = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../shared/landxml/civil3d2023_imperial_alignment_profile.xml"
    );
    let e = UtilityMap::load(alignment).expect_err("an alignment has no utilities");
    assert!(matches!(e, UtilityError::Empty { .. }), "{e}");
    let e = UtilityMap::parse(
        "e.geojson",
        b"\xef\xbb\xbf{\"type\": \"FeatureCollection\", \"features\": []}",
    )
    .expect_err("empty, BOM skipped");
    assert!(matches!(e, UtilityError::Empty { .. }), "{e}");
    let e = UtilityMap::load("/nonexistent/u.geojson").expect_err("no file");
    assert!(
        matches!(e, UtilityError::Io { .. }) && e.to_string().contains("/nonexistent/u.geojson"),
        "{e}"
    );
}
