//! The second, independent renderer (`render::analytic`): exact area coverage, checked against
//! closed-form answers and against the supersampling renderer; then the project's detector and
//! corner refinement measured on its images (issue 15, item 3).

mod common;

use common::*;
use digsight_vision::render::analytic::{
    self, AnalyticSettings, CHORD_TOLERANCE_PX, LinearRender, Psf, pixel_coverage, signed_area,
};
use digsight_vision::render::placement::turned;
use digsight_vision::render::{RenderSettings, Scene, render};
use digsight_vision::{CameraModel, Distortion};
use nalgebra::{Point2, Point3};

fn quad(points: [(f64, f64); 4]) -> Vec<Point2<f64>> {
    points.iter().map(|&(x, y)| Point2::new(x, y)).collect()
}

#[test]
fn coverage_is_exact_inside_outside_and_across_an_edge() {
    let big = quad([(-10.0, -10.0), (10.0, -10.0), (10.0, 10.0), (-10.0, 10.0)]);
    assert_eq!(pixel_coverage(&big, 0, 0), 1.0);
    assert_eq!(pixel_coverage(&big, 3, -7), 1.0);
    assert_eq!(pixel_coverage(&big, 20, 0), 0.0);
    assert_eq!(pixel_coverage(&big, 0, -11), 0.0);
    // A half-plane x >= u + d covers 1/2 − d of pixel u, for pixels near the origin and far out
    // (where whole-image coordinates would cost digits to the shoelace sum).
    for u in [0i64, 700, 1279] {
        for d in [-0.5, -0.37, -0.123_456_789, 0.0, 0.25, 0.4999, 0.5] {
            let e = u as f64 + d;
            let half = quad([
                (e, -50.0),
                (e + 3000.0, -50.0),
                (e + 3000.0, 50.0),
                (e, 50.0),
            ]);
            let got = pixel_coverage(&half, u, 3);
            assert!((got - (0.5 - d)).abs() < 1e-12, "u {u} d {d}: {got}");
        }
    }
    // A slanted edge cutting off a corner: x' + y' <= c (pixel-local, corner at (0, 0)) leaves the
    // triangle of area c²/2; a line through the centre halves the pixel at any angle.
    for c in [0.1, 0.5, 0.77, 1.0] {
        let (x0, y0) = (699.5, 99.5);
        let tri = quad([
            (x0 - 5.0, y0 - 5.0),
            (x0 + c + 10.0, y0 - 10.0),
            (x0 + c + 10.0, y0 - 10.0),
            (x0 - 10.0, y0 + c + 10.0),
        ]);
        let got = pixel_coverage(&tri, 700, 100);
        assert!((got - c * c / 2.0).abs() < 1e-12, "c {c}: {got}");
    }
    for angle in [0.1f64, 0.7, 1.3, 2.9] {
        let (dx, dy) = (angle.cos(), angle.sin());
        let (cx, cy) = (412.0, 77.0);
        let far = 40.0;
        let half = quad([
            (cx - far * dx, cy - far * dy),
            (cx + far * dx, cy + far * dy),
            (cx + far * dx - far * dy, cy + far * dy + far * dx),
            (cx - far * dx - far * dy, cy - far * dy + far * dx),
        ]);
        let got = pixel_coverage(&half, 412, 77);
        assert!((got - 0.5).abs() < 1e-12, "angle {angle}: {got}");
    }
}

/// Black = 1, everything else 0: the image's total is the black area.
fn black_only() -> AnalyticSettings {
    AnalyticSettings {
        black_reflectance: 1.0,
        white_reflectance: 0.0,
        background_reflectance: 0.0,
        ..AnalyticSettings::default()
    }
}

#[test]
fn a_rendered_tags_black_adds_up_to_its_polygons() {
    let camera = paper_camera();
    for (distance, yaw) in [(3.0, 0.0), (5.0, 0.6), (9.0, -0.9)] {
        let mut scene = board_ahead(tag36h11(7, 0.46), distance, yaw);
        scene.markers[0].pose = turned(&scene.markers[0].pose, 0.0, 0.3);
        let polygons =
            analytic::scene_polygons(&camera, &camera_pose(), &scene, &black_only()).unwrap();
        let area: f64 = polygons[0]
            .black_cells
            .iter()
            .map(|c| signed_area(c).abs())
            .sum();
        for psf in [
            Psf::None,
            Psf::Gaussian { sigma_px: 1.3 },
            Psf::Disk { radius_px: 2.0 },
        ] {
            let settings = AnalyticSettings {
                psf,
                psf_subcells: Some(4),
                ..black_only()
            };
            let r = analytic::render_linear(&camera, &camera_pose(), &scene, &settings).unwrap();
            let total: f64 = r.signal.iter().sum();
            println!("{distance} m yaw {yaw}: polygons {area:.9} px², image {total:.9} ({psf:?})");
            // Exact without blur; with it, the sum of a million sub-cells rounds at ~1e-14.
            let tolerance = if psf == Psf::None { 1e-9 } else { 1e-13 * area };
            assert!((total - area).abs() < tolerance, "{total} vs {area}");
            // A black pixel holds exactly 1, nowhere more: cells tile without overlap.
            let max = r.signal.iter().cloned().fold(0.0, f64::max);
            assert!(max <= 1.0 + 1e-12, "{max}");
            if psf == Psf::None {
                assert!(
                    r.signal
                        .iter()
                        .filter(|&&v| (v - 1.0).abs() < 1e-12)
                        .count()
                        > 100
                );
            }
        }
    }
}

/// Grey level differences old − new on the pixels an edge crosses and on the others.
struct Agreement {
    edge_pixels: usize,
    edge_mean: f64,
    edge_rms: f64,
    edge_worst: f64,
    flat_worst: f64,
}

fn compare_with_supersampling(camera: &CameraModel, scene: &Scene, n: u32) -> Agreement {
    let old = RenderSettings {
        supersampling: n,
        ..RenderSettings::clean()
    };
    let new = AnalyticSettings {
        black_reflectance: old.black_reflectance,
        white_reflectance: old.white_reflectance,
        // The old renderer's plain background.
        background_reflectance: 0.35,
        plate_margin_cells: old.plate_margin_cells,
        ..AnalyticSettings::default()
    };
    let a = render(camera, &camera_pose(), scene, &old).unwrap();
    let b = analytic::render_linear(camera, &camera_pose(), scene, &new).unwrap();
    let levels = [
        new.black_reflectance,
        new.white_reflectance,
        new.background_reflectance,
    ];
    let (mut n_edge, mut sum, mut ss, mut worst, mut flat): (usize, f64, f64, f64, f64) =
        (0, 0.0, 0.0, 0.0, 0.0);
    for (&o, &s) in a.image.as_raw().iter().zip(&b.signal) {
        let d = o as f64 - 255.0 * s;
        if levels.iter().any(|l| (s - l).abs() < 1e-9) {
            flat = flat.max(d.abs());
        } else {
            n_edge += 1;
            sum += d;
            ss += d * d;
            worst = worst.max(d.abs());
        }
    }
    Agreement {
        edge_pixels: n_edge,
        edge_mean: sum / n_edge as f64,
        edge_rms: (ss / n_edge as f64).sqrt(),
        edge_worst: worst,
        flat_worst: flat,
    }
}

/// Same scene, no blur, no noise, 16×16 jittered rays in the old renderer: the two differ by its
/// sampling error only. An edge crosses at most 2N − 1 of a pixel's N×N sub-cells (two edges at
/// a corner), each ray off by at most 1/N² of the contrast, with variance f(1 − f)/N⁴ ≤ 1/(4N⁴);
/// the 8-bit rounding adds ±0.5.
#[test]
fn the_two_renderers_agree_but_for_supersampling_error() {
    const N: u32 = 16;
    let n = N as f64;
    let contrast = 255.0 * (0.85 - 0.05);
    let hard = 0.5 + contrast * 2.0 * (2.0 * n - 1.0) / (n * n);
    let rms_bound = (contrast.powi(2) * (2.0 * n - 1.0) / (4.0 * n.powi(4)) + 1.0 / 12.0).sqrt();
    let distorted = paper_camera().with_distortion(Distortion {
        k1: -0.20,
        k2: 0.05,
        p1: 0.001,
        p2: -0.0015,
        k3: 0.0,
    });
    let mut off_axis = board_ahead(tag36h11(4, 0.46), 4.0, 0.4);
    off_axis.markers[0].pose.translation.vector.x += 1.3;
    off_axis.markers[0].pose.translation.vector.z -= 0.8;
    // Two boards, the nearer hiding part of the farther: compositing by coverage is exact but
    // in the few pixels where both boards' edges cross.
    let mut overlapping = board_ahead(tag36h11(5, 0.46), 6.0, 0.2);
    let mut near = board_ahead(tag36h11(6, 0.3), 4.0, -0.3);
    near.markers[0].pose.translation.vector.x += 0.2;
    near.markers[0].pose.translation.vector.z += 0.1;
    overlapping.markers.push(near.markers.remove(0));
    let plates = analytic::scene_polygons(
        &paper_camera(),
        &camera_pose(),
        &overlapping,
        &AnalyticSettings::default(),
    )
    .unwrap();
    let u_range = |k: usize| {
        let us = plates[k].plate.iter().map(|p| p.x);
        (
            us.clone().fold(f64::INFINITY, f64::min),
            us.fold(f64::NEG_INFINITY, f64::max),
        )
    };
    assert!(
        u_range(1).0 < u_range(0).1 && u_range(1).1 > u_range(0).1,
        "they overlap"
    );
    let cases = [
        ("two boards, overlapping", paper_camera(), overlapping),
        (
            "pinhole, 4 m, yaw 0.5",
            paper_camera(),
            board_ahead(tag36h11(0, 0.46), 4.0, 0.5),
        ),
        (
            "pinhole, 12 m",
            paper_camera(),
            board_ahead(tag36h11(3, 0.46), 12.0, 0.1),
        ),
        ("distorted, off-axis", distorted, off_axis),
    ];
    for (name, camera, scene) in cases {
        let a = compare_with_supersampling(&camera, &scene, N);
        println!(
            "{name}: {} edge pixels, old − new mean {:+.3} rms {:.3} worst {:.2} grey levels \
             (bounds rms {rms_bound:.2}, worst {hard:.1}); elsewhere worst {:.3}",
            a.edge_pixels, a.edge_mean, a.edge_rms, a.edge_worst, a.flat_worst
        );
        assert!(a.edge_pixels > 300);
        assert!(
            a.flat_worst <= 0.5 + 1e-3,
            "off the edges only rounding differs"
        );
        assert!(a.edge_worst <= hard);
        assert!(a.edge_rms <= rms_bound, "{} > {rms_bound}", a.edge_rms);
        // The jitter's errors are independent and zero-mean: 5σ of the mean.
        let mean_bound = 5.0 * rms_bound / (a.edge_pixels as f64).sqrt();
        assert!(
            a.edge_mean.abs() <= mean_bound,
            "{} > {mean_bound}",
            a.edge_mean
        );
    }
}

/// The paper's camera, moved so the tag's left edge (at 5 m, fronto-parallel) lands at u = `u`
/// and its top edge at v = `v`.
fn edge_camera(u: f64, v: f64) -> CameraModel {
    let half = 1731.0 * 0.23 / 5.0;
    CameraModel::pinhole(1280, 960, 1731.0, 1731.0, u + half, v + half)
}

/// Where a white-to-black step lies in `values[from..=to]`: the window [from − ½, to + ½] is
/// white over (edge − from + ½) of its width, whatever the blur inside it.
fn step_from_whiteness(values: &[f64], from: usize, to: usize, white: f64, black: f64) -> f64 {
    let whiteness: f64 = values[from..=to]
        .iter()
        .map(|v| (v - black) / (white - black))
        .sum();
    from as f64 - 0.5 + whiteness
}

fn row(r: &LinearRender, v: usize) -> Vec<f64> {
    r.signal[v * r.width..(v + 1) * r.width].to_vec()
}

fn column(r: &LinearRender, u: usize) -> Vec<f64> {
    (0..r.height).map(|v| r.signal[v * r.width + u]).collect()
}

#[test]
fn an_edge_placed_at_a_sub_pixel_position_is_found_there() {
    let scene = board_ahead(tag36h11(0, 0.46), 5.0, 0.0);
    let base = AnalyticSettings::default();
    let (white, black) = (base.white_reflectance, base.black_reflectance);
    for (u, v) in [
        (100.25, 300.6),
        (100.0, 300.0),
        (100.5, 300.5),
        (100.75, 300.1),
    ] {
        let camera = edge_camera(u, v);
        for psf in [
            Psf::None,
            Psf::Gaussian { sigma_px: 1.0 },
            Psf::Disk { radius_px: 2.0 },
        ] {
            let settings = AnalyticSettings {
                psf,
                psf_subcells: Some(4),
                ..base.clone()
            };
            let r = analytic::render_linear(&camera, &camera_pose(), &scene, &settings).unwrap();
            let truth = r.truth[0].corners;
            // Corner 3 is the black square's top-left.
            assert!((truth[3].x - u).abs() < 1e-9 && (truth[3].y - v).abs() < 1e-9);
            // Rows through the middle cross the left edge from the white quiet zone (20 px
            // wide here) into the black border (20 px); ±9 px keeps the blur inside the window.
            let (from_u, from_v) = ((u - 9.0).round() as usize, (v - 9.0).round() as usize);
            let mid_v = (v + 80.0) as usize;
            let mid_u = (u + 80.0) as usize;
            let found_u = step_from_whiteness(&row(&r, mid_v), from_u, from_u + 18, white, black);
            let found_v =
                step_from_whiteness(&column(&r, mid_u), from_v, from_v + 18, white, black);
            assert!((found_u - u).abs() < 1e-9, "{psf:?}: u {found_u} vs {u}");
            assert!((found_v - v).abs() < 1e-9, "{psf:?}: v {found_v} vs {v}");
        }
    }
}

fn normal_cdf(t: f64) -> f64 {
    0.5 * libm::erfc(-t / std::f64::consts::SQRT_2)
}

/// ∫ₐᵇ f by Simpson's rule on 4000 intervals (f smooth on each pixel but for a kink or two: the
/// rule's error there is ~1e-10, far below what is measured).
fn integrate(f: impl Fn(f64) -> f64, a: f64, b: f64) -> f64 {
    let n = 4000;
    let h = (b - a) / n as f64;
    let mut sum = f(a) + f(b);
    for k in 1..n {
        sum += f(a + k as f64 * h) * if k % 2 == 1 { 4.0 } else { 2.0 };
    }
    sum * h / 3.0
}

/// The fraction of a pixel centred at `x` (edge at 0, black for x > 0) that is black after the
/// PSF: the closed-form edge-spread function integrated over the pixel.
fn exact_blackness(psf: Psf, x: f64) -> f64 {
    match psf {
        Psf::None => (x + 0.5).clamp(0.0, 1.0),
        Psf::Gaussian { sigma_px: s } => {
            // ∫Φ(t/σ)dt = σ·(τΦ(τ) + φ(τ)), τ = t/σ.
            let g = |t: f64| {
                let tau = t / s;
                s * (tau * normal_cdf(tau)
                    + (-0.5 * tau * tau).exp() / (2.0 * std::f64::consts::PI).sqrt())
            };
            g(x + 0.5) - g(x - 0.5)
        }
        Psf::Disk { radius_px: r } => integrate(
            |t| {
                let tau = (t / r).clamp(-1.0, 1.0);
                0.5 + (tau * (1.0 - tau * tau).sqrt() + tau.asin()) / std::f64::consts::PI
            },
            x - 0.5,
            x + 0.5,
        ),
        Psf::Box { width_px: w } => {
            integrate(|t| ((t + 0.5 * w) / w).clamp(0.0, 1.0), x - 0.5, x + 0.5)
        }
    }
}

/// The PSF stage against closed-form edge profiles: a straight edge at a sub-pixel position,
/// blurred, pixel-integrated. The lattice quadrature's error falls as 1/s² (s sub-cells per
/// pixel); the defaults' errors are bounded here.
#[test]
fn blurred_edges_match_their_closed_form_profiles() {
    let scene = board_ahead(tag36h11(0, 0.46), 5.0, 0.0);
    let base = AnalyticSettings::default();
    let (white, black) = (base.white_reflectance, base.black_reflectance);
    let psfs = [
        Psf::None,
        Psf::Gaussian { sigma_px: 0.4 },
        Psf::Gaussian { sigma_px: 1.0 },
        Psf::Gaussian { sigma_px: 2.0 },
        Psf::Disk { radius_px: 0.8 },
        Psf::Disk { radius_px: 2.0 },
        Psf::Disk { radius_px: 4.0 },
        Psf::Box { width_px: 1.5 },
    ];
    println!("worst |rendered − closed form| over the edge profile, fraction of the contrast");
    for psf in psfs {
        let mut line = format!("{psf:?}:");
        for s in [Some(2), Some(4), Some(8), None] {
            let mut worst: f64 = 0.0;
            for e in [100.25, 100.0, 100.6] {
                let camera = edge_camera(e, 300.0);
                let settings = AnalyticSettings {
                    psf,
                    psf_subcells: s,
                    ..base.clone()
                };
                let r =
                    analytic::render_linear(&camera, &camera_pose(), &scene, &settings).unwrap();
                let values = row(&r, 380);
                let from = (e - 9.0) as usize;
                for (u, value) in values.iter().enumerate().skip(from).take(19) {
                    let got = (white - value) / (white - black);
                    worst = worst.max((got - exact_blackness(psf, u as f64 - e)).abs());
                }
            }
            line += &match s {
                Some(s) => format!("  s={s}: {worst:.1e}"),
                None => format!("  default ({}): {worst:.1e}", psf.default_subcells()),
            };
            let bound = match (psf, s) {
                (Psf::None, _) => 1e-12,
                (_, Some(8) | None) => 1e-3,
                (_, Some(4)) => 6e-3,
                _ => 3e-2,
            };
            assert!(worst < bound, "{psf:?} s={s:?}: {worst}");
        }
        println!("{line}");
    }
}

/// With lens distortion a cell's edge is a curve; the polygons follow it within
/// CHORD_TOLERANCE_PX, checked by sampling the curve densely and measuring its distance to the
/// polygons' segments.
#[test]
fn distorted_edges_stay_within_the_chord_tolerance() {
    let strong = paper_camera().with_distortion(Distortion {
        k1: -0.30,
        k2: 0.10,
        p1: 0.002,
        p2: -0.0015,
        k3: 0.01,
    });
    let mut scene = board_ahead(tag36h11(4, 0.46), 3.0, 0.4);
    scene.markers[0].pose.translation.vector.x += 1.2;
    scene.markers[0].pose.translation.vector.z -= 0.6;
    let settings = AnalyticSettings::default();
    let pinhole =
        analytic::scene_polygons(&paper_camera(), &camera_pose(), &scene, &settings).unwrap();
    assert_eq!(
        (
            pinhole[0].cell_subdivisions[0],
            pinhole[0].plate_subdivisions
        ),
        (1, 1)
    );
    let polys = analytic::scene_polygons(&strong, &camera_pose(), &scene, &settings).unwrap();
    let b = &polys[0];
    let t_camera_marker = camera_pose().inverse() * scene.markers[0].pose;
    let board = &scene.markers[0].board;
    let corners = board.corners_of(4).unwrap();
    let distance_to = |p: Point2<f64>, shapes: &[Vec<Point2<f64>>]| -> f64 {
        let mut best = f64::INFINITY;
        for poly in shapes {
            for k in 0..poly.len() {
                let (a, c) = (poly[k], poly[(k + 1) % poly.len()]);
                let d = c - a;
                let t = ((p - a).dot(&d) / d.norm_squared()).clamp(0.0, 1.0);
                best = best.min((p - (a + t * d)).norm());
            }
        }
        best
    };
    let curve_error = |ends: [Point3<f64>; 4], shapes: &[Vec<Point2<f64>>]| -> f64 {
        let mut worst: f64 = 0.0;
        for k in 0..4 {
            let (a, c) = (ends[k], ends[(k + 1) % 4]);
            for i in 0..=1500 {
                let m = a + (c - a) * (i as f64 / 1500.0);
                let p = strong.project(&(t_camera_marker * m)).unwrap();
                worst = worst.max(distance_to(p, shapes));
            }
        }
        worst
    };
    let black = curve_error(corners, &b.black_cells);
    let (hx, hy) = board.half_extent();
    let cell = board.tag_size / 8.0;
    let (px, py) = (hx + cell, hy + cell);
    let plate_ends =
        [(-px, -py), (px, -py), (px, py), (-px, py)].map(|(x, y)| Point3::new(x, y, 0.0));
    let plate = curve_error(plate_ends, std::slice::from_ref(&b.plate));
    println!(
        "strong distortion: {} parts per cell edge, {} per plate edge; worst distance of the true \
         edge from the polygons: black square {black:.2e} px, plate {plate:.2e} px",
        b.cell_subdivisions[0], b.plate_subdivisions
    );
    assert!(b.cell_subdivisions[0] > 1 && b.plate_subdivisions > 1);
    assert!(black <= CHORD_TOLERANCE_PX && plate <= CHORD_TOLERANCE_PX);
    // The bound is not loose by orders of magnitude: the worst chord uses a good part of it.
    assert!(plate > 0.05 * CHORD_TOLERANCE_PX);
}

#[test]
fn the_sensor_applies_gamma_and_seeded_noise() {
    let flat = LinearRender {
        width: 200,
        height: 100,
        signal: vec![0.5; 200 * 100],
        truth: Vec::new(),
    };
    let gamma = AnalyticSettings {
        gamma: 2.2,
        ..AnalyticSettings::default()
    };
    let r = analytic::expose(&flat, &gamma).unwrap();
    let expected = (255.0 * 0.5f64.powf(1.0 / 2.2)).round() as u8;
    assert!(r.image.as_raw().iter().all(|&v| v == expected));
    let noisy = |seed| AnalyticSettings {
        noise_grey_levels: 2.0,
        seed,
        ..AnalyticSettings::default()
    };
    let a = analytic::expose(&flat, &noisy(5)).unwrap().image;
    let b = analytic::expose(&flat, &noisy(5)).unwrap().image;
    let c = analytic::expose(&flat, &noisy(6)).unwrap().image;
    assert_eq!(a, b, "same seed, same noise");
    assert_ne!(a, c);
    let values: Vec<f64> = a.as_raw().iter().map(|&v| v as f64).collect();
    let mean = values.iter().sum::<f64>() / values.len() as f64;
    let sd = (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / values.len() as f64).sqrt();
    // 20 000 samples: the mean within 0.05 of 127.5, σ (with rounding's 1/12) within 3 %.
    assert!((mean - 127.5).abs() < 0.05, "{mean}");
    assert!((sd - (4.0f64 + 1.0 / 12.0).sqrt()).abs() < 0.06, "{sd}");
}

#[test]
fn bad_settings_and_scenes_are_refused_with_a_reason() {
    let camera = paper_camera();
    let scene = board_ahead(tag36h11(0, 0.46), 5.0, 0.0);
    let bad = |settings: AnalyticSettings| {
        analytic::render(&camera, &camera_pose(), &scene, &settings).unwrap_err()
    };
    let field = |e: analytic::AnalyticError| match e {
        analytic::AnalyticError::Setting { field, .. } => field,
        other => panic!("{other}"),
    };
    assert_eq!(
        field(bad(AnalyticSettings {
            psf: Psf::Gaussian { sigma_px: -1.0 },
            ..AnalyticSettings::default()
        })),
        "psf"
    );
    assert_eq!(
        field(bad(AnalyticSettings {
            psf_subcells: Some(0),
            ..AnalyticSettings::default()
        })),
        "psf_subcells"
    );
    assert_eq!(
        field(bad(AnalyticSettings {
            noise_grey_levels: f64::NAN,
            ..AnalyticSettings::default()
        })),
        "noise_grey_levels"
    );
    // A board beside the camera reaching behind it.
    let mut straddling = board_ahead(tag36h11(0, 3.0), 0.5, 1.5);
    straddling.markers[0].pose.translation.vector.y = 0.0;
    assert!(matches!(
        analytic::render(
            &camera,
            &camera_pose(),
            &straddling,
            &AnalyticSettings::default()
        ),
        Err(analytic::AnalyticError::StraddlesCamera { index: 0 })
    ));
    // Wholly behind: nothing drawn, the truth says it is out of view.
    let behind = board_ahead(tag36h11(0, 0.46), -5.0, 0.0);
    let r = analytic::render(
        &camera,
        &camera_pose(),
        &behind,
        &AnalyticSettings::default(),
    )
    .unwrap();
    assert!(r.image.as_raw().iter().all(|&v| v == 89), "background only");
    assert!(!r.truth[0].in_view);
}
