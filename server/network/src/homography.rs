//! Plane-to-image homography by the normalised direct linear transform (Hartley & Zisserman,
//! algorithm 4.2).
//!
//! The DLT minimises an algebraic error whose conditioning depends on the coordinates' origin and
//! scale: with raw pixels (~10³) the 9 unknowns span six orders of magnitude and the solution
//! drifts with the noise. Hartley's normalisation (each point set centred, mean distance √2)
//! makes the problem well conditioned and the estimate independent of the coordinate frames.

use nalgebra::{DMatrix, Matrix2, Matrix3, Point2, SymmetricEigen};

/// Thickness-to-length ratio of a point set (√(λ_min/λ_max) of its scatter) below which it is
/// taken as collinear. Real views of a tag are far from it (0.2 px of noise on a 20 px edge is
/// 1e-2); exactly collinear points give ~1e-16.
pub const COLLINEARITY_TOLERANCE: f64 = 1e-6;

/// Ratio of the DLT system's second-smallest to largest singular value below which its null
/// space is taken as two-dimensional, i.e. the homography is not determined (three of four points
/// collinear, or points repeated).
pub const RANK_TOLERANCE: f64 = 1e-9;

/// Smallest |det H| for the normalised H (unit Frobenius norm) that still maps the plane onto the
/// image rather than onto a line.
pub const SINGULARITY_TOLERANCE: f64 = 1e-12;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum HomographyError {
    #[error("a homography needs at least 4 correspondences, got {got}")]
    TooFewPoints { got: usize },
    #[error("{plane} plane points but {image} image points")]
    LengthMismatch { plane: usize, image: usize },
    #[error("correspondence {index} is not finite")]
    NonFinite { index: usize },
    #[error("the {which} points are collinear (thickness/length {ratio:e})")]
    Collinear { which: &'static str, ratio: f64 },
    #[error(
        "the correspondences do not determine a unique homography \
         (singular value ratio {ratio:e}): are three of the points collinear?"
    )]
    NotUnique { ratio: f64 },
    #[error("the best-fitting homography is singular (det {det:e}): it maps the plane to a line")]
    Singular { det: f64 },
    #[error("the point ({x}, {y}) maps to infinity")]
    AtInfinity { x: f64, y: f64 },
}

/// A homography `H` with `image ~ H · (x, y, 1)` for plane points (x, y).
///
/// H is defined up to scale; it is stored with unit Frobenius norm and `h33 ≥ 0`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Homography {
    matrix: Matrix3<f64>,
}

impl Homography {
    /// Wraps a matrix, normalising its scale.
    pub fn from_matrix(matrix: Matrix3<f64>) -> Self {
        let n = matrix.norm();
        let sign = if matrix[(2, 2)] < 0.0 { -1.0 } else { 1.0 };
        Homography {
            matrix: matrix * (sign / n),
        }
    }

    pub fn matrix(&self) -> &Matrix3<f64> {
        &self.matrix
    }

    /// Fits the homography mapping `plane[i]` to `image[i]` (at least 4 correspondences, no three
    /// collinear for exactly 4).
    pub fn fit(plane: &[Point2<f64>], image: &[Point2<f64>]) -> Result<Self, HomographyError> {
        if plane.len() != image.len() {
            return Err(HomographyError::LengthMismatch {
                plane: plane.len(),
                image: image.len(),
            });
        }
        let n = plane.len();
        if n < 4 {
            return Err(HomographyError::TooFewPoints { got: n });
        }
        if let Some(index) = (0..n).find(|&i| {
            !(plane[i].coords.iter().all(|v| v.is_finite())
                && image[i].coords.iter().all(|v| v.is_finite()))
        }) {
            return Err(HomographyError::NonFinite { index });
        }
        let t_plane = normalisation(plane, "plane")?;
        let t_image = normalisation(image, "image")?;

        // Each correspondence x ↔ x' gives two rows of A h = 0 from x' × H x = 0. The SVD's V
        // is only complete for at least as many rows as columns, so 4 points get a zero row.
        let rows = (2 * n).max(9);
        let mut a = DMatrix::<f64>::zeros(rows, 9);
        for i in 0..n {
            let p = apply(&t_plane, &plane[i]);
            let q = apply(&t_image, &image[i]);
            let (x, y, u, v) = (p.x, p.y, q.x, q.y);
            let r0 = [0.0, 0.0, 0.0, -x, -y, -1.0, v * x, v * y, v];
            let r1 = [x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y, -u];
            for k in 0..9 {
                a[(2 * i, k)] = r0[k];
                a[(2 * i + 1, k)] = r1[k];
            }
        }
        let svd = a.svd(false, true);
        let v_t = svd
            .v_t
            .as_ref()
            .ok_or(HomographyError::NotUnique { ratio: 0.0 })?;
        // Order the singular values ourselves rather than rely on the decomposition's order.
        let mut order: Vec<usize> = (0..svd.singular_values.len()).collect();
        order.sort_by(|&i, &j| svd.singular_values[i].total_cmp(&svd.singular_values[j]));
        let largest = svd.singular_values[order[order.len() - 1]];
        let second = svd.singular_values[order[1]];
        let ratio = if largest > 0.0 { second / largest } else { 0.0 };
        if ratio < RANK_TOLERANCE {
            return Err(HomographyError::NotUnique { ratio });
        }
        let h = v_t.row(order[0]);
        let hn = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]);
        let det = hn.determinant() / hn.norm().powi(3);
        if det.abs() < SINGULARITY_TOLERANCE {
            return Err(HomographyError::Singular { det });
        }
        // T_image⁻¹ Hn T_plane maps raw plane points to raw image points.
        let t_image_inv = inverse_normalisation(&t_image);
        Ok(Homography::from_matrix(t_image_inv * hn * t_plane))
    }

    /// The image of a plane point.
    pub fn map(&self, p: &Point2<f64>) -> Result<Point2<f64>, HomographyError> {
        let h = &self.matrix;
        let w = h[(2, 0)] * p.x + h[(2, 1)] * p.y + h[(2, 2)];
        let u = h[(0, 0)] * p.x + h[(0, 1)] * p.y + h[(0, 2)];
        let v = h[(1, 0)] * p.x + h[(1, 1)] * p.y + h[(1, 2)];
        let (mu, mv) = (u / w, v / w);
        if !(mu.is_finite() && mv.is_finite()) {
            return Err(HomographyError::AtInfinity { x: p.x, y: p.y });
        }
        Ok(Point2::new(mu, mv))
    }

    /// The 2×2 Jacobian of [`Homography::map`] at a plane point.
    pub fn jacobian(&self, p: &Point2<f64>) -> Result<Matrix2<f64>, HomographyError> {
        let h = &self.matrix;
        let w = h[(2, 0)] * p.x + h[(2, 1)] * p.y + h[(2, 2)];
        let m = self.map(p)?;
        Ok(Matrix2::new(
            h[(0, 0)] - h[(2, 0)] * m.x,
            h[(0, 1)] - h[(2, 1)] * m.x,
            h[(1, 0)] - h[(2, 0)] * m.y,
            h[(1, 1)] - h[(2, 1)] * m.y,
        ) / w)
    }
}

/// Hartley's similarity: centroid to the origin, mean distance from it √2. Refuses point sets
/// that are collinear, since a homography is then not determined by them.
fn normalisation(
    points: &[Point2<f64>],
    which: &'static str,
) -> Result<Matrix3<f64>, HomographyError> {
    let n = points.len() as f64;
    let centroid = points
        .iter()
        .fold(nalgebra::Vector2::zeros(), |s, p| s + p.coords)
        / n;
    let mut scatter = Matrix2::zeros();
    let mut mean_distance = 0.0;
    for p in points {
        let d = p.coords - centroid;
        scatter += d * d.transpose();
        mean_distance += d.norm();
    }
    mean_distance /= n;
    let eig = SymmetricEigen::new(scatter).eigenvalues;
    let (lo, hi) = (eig.min(), eig.max());
    let ratio = if hi > 0.0 {
        (lo.max(0.0) / hi).sqrt()
    } else {
        0.0
    };
    if ratio < COLLINEARITY_TOLERANCE || mean_distance <= 0.0 {
        return Err(HomographyError::Collinear { which, ratio });
    }
    let s = std::f64::consts::SQRT_2 / mean_distance;
    Ok(Matrix3::new(
        s,
        0.0,
        -s * centroid.x,
        0.0,
        s,
        -s * centroid.y,
        0.0,
        0.0,
        1.0,
    ))
}

fn inverse_normalisation(t: &Matrix3<f64>) -> Matrix3<f64> {
    // t = [s 0 −s cx; 0 s −s cy; 0 0 1] ⇒ t⁻¹ = [1/s 0 cx; 0 1/s cy; 0 0 1].
    let s = t[(0, 0)];
    Matrix3::new(
        1.0 / s,
        0.0,
        -t[(0, 2)] / s,
        0.0,
        1.0 / s,
        -t[(1, 2)] / s,
        0.0,
        0.0,
        1.0,
    )
}

fn apply(t: &Matrix3<f64>, p: &Point2<f64>) -> Point2<f64> {
    Point2::new(t[(0, 0)] * p.x + t[(0, 2)], t[(1, 1)] * p.y + t[(1, 2)])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::Gaussian;

    fn truth() -> Matrix3<f64> {
        // A strongly perspective map from metres on a plane to pixels.
        Matrix3::new(1500.0, 120.0, 640.0, -80.0, 1650.0, 480.0, 0.08, -0.05, 1.0)
    }

    fn grid() -> Vec<Point2<f64>> {
        let mut v = Vec::new();
        for i in 0..4 {
            for j in 0..3 {
                v.push(Point2::new(-0.3 + 0.2 * i as f64, -0.2 + 0.2 * j as f64));
            }
        }
        v
    }

    fn map_with(h: &Matrix3<f64>, p: &Point2<f64>) -> Point2<f64> {
        let x = h * p.to_homogeneous();
        Point2::new(x.x / x.z, x.y / x.z)
    }

    #[test]
    fn recovers_an_exact_homography_from_four_and_from_many_points() {
        let h_true = Homography::from_matrix(truth());
        let square = vec![
            Point2::new(-0.1, 0.1),
            Point2::new(0.1, 0.1),
            Point2::new(0.1, -0.1),
            Point2::new(-0.1, -0.1),
        ];
        for plane in [square, grid()] {
            let image: Vec<_> = plane.iter().map(|p| map_with(&truth(), p)).collect();
            let h = Homography::fit(&plane, &image).unwrap();
            let err = (h.matrix() - h_true.matrix()).abs().max();
            assert!(err < 1e-9, "{} points: matrix error {err:e}", plane.len());
            for (p, q) in plane.iter().zip(&image) {
                assert!((h.map(p).unwrap() - q).norm() < 1e-9);
            }
        }
    }

    #[test]
    fn noisy_fit_maps_within_the_noise() {
        let plane = grid();
        let mut noise = Gaussian::new(7);
        let sigma = 0.2;
        let image: Vec<_> = plane
            .iter()
            .map(|p| map_with(&truth(), p) + noise.vector2() * sigma)
            .collect();
        let h = Homography::fit(&plane, &image).unwrap();
        // The fit's error against the noise-free image: the noise averaged over 12 points.
        let rms = (plane
            .iter()
            .map(|p| (h.map(p).unwrap() - map_with(&truth(), p)).norm_squared())
            .sum::<f64>()
            / plane.len() as f64)
            .sqrt();
        assert!(rms < sigma, "rms error vs truth {rms} px");
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let h = Homography::from_matrix(truth());
        for p in grid() {
            let e = 1e-6;
            let mut numeric = Matrix2::zeros();
            for k in 0..2 {
                let mut d = nalgebra::Vector2::zeros();
                d[k] = e;
                let col = (h.map(&(p + d)).unwrap() - h.map(&(p - d)).unwrap()) / (2.0 * e);
                numeric.set_column(k, &col);
            }
            let analytic = h.jacobian(&p).unwrap();
            assert!(
                (analytic - numeric).abs().max() < 1e-6,
                "{analytic}{numeric}"
            );
        }
    }

    #[test]
    fn refuses_too_few_mismatched_non_finite_and_degenerate_sets() {
        let p3 = vec![
            Point2::new(0.0, 0.0),
            Point2::new(1.0, 0.0),
            Point2::new(0.0, 1.0),
        ];
        assert_eq!(
            Homography::fit(&p3, &p3),
            Err(HomographyError::TooFewPoints { got: 3 })
        );
        let p4 = vec![
            Point2::new(0.0, 0.0),
            Point2::new(1.0, 0.0),
            Point2::new(1.0, 1.0),
            Point2::new(0.0, 1.0),
        ];
        assert!(matches!(
            Homography::fit(&p4, &p3),
            Err(HomographyError::LengthMismatch { .. })
        ));
        let mut bad = p4.clone();
        bad[2].y = f64::NAN;
        assert_eq!(
            Homography::fit(&p4, &bad),
            Err(HomographyError::NonFinite { index: 2 })
        );
        let line: Vec<_> = (0..5)
            .map(|i| Point2::new(i as f64, 2.0 * i as f64))
            .collect();
        let p5: Vec<_> = (0..5)
            .map(|i| Point2::new(i as f64, (i * i) as f64))
            .collect();
        assert!(matches!(
            Homography::fit(&line, &p5),
            Err(HomographyError::Collinear { which: "plane", .. })
        ));
        assert!(matches!(
            Homography::fit(&p5, &line),
            Err(HomographyError::Collinear { which: "image", .. })
        ));
        // Three of four collinear, consistently in both sets: a one-parameter family fits.
        let three = vec![
            Point2::new(0.0, 0.0),
            Point2::new(1.0, 0.0),
            Point2::new(2.0, 0.0),
            Point2::new(0.0, 1.0),
        ];
        let image: Vec<_> = three.iter().map(|p| map_with(&truth(), p)).collect();
        assert!(matches!(
            Homography::fit(&three, &image),
            Err(HomographyError::NotUnique { .. })
        ));
        // Three of four collinear on the plane but not in the image: only a singular H fits.
        assert!(matches!(
            Homography::fit(&three, &p4),
            Err(HomographyError::Singular { .. })
        ));
    }
}
