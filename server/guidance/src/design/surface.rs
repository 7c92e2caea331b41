//! TIN surface: triangles over points in the project frame, elevation by barycentric
//! interpolation in the triangle containing (x, y). A uniform grid over the triangles'
//! bounding boxes finds the candidates in O(1) per query (the guidance asks every frame).

use nalgebra::{Point2, Point3};

/// A triangulated surface. Faces index into `points`.
#[derive(Debug, Clone, PartialEq)]
pub struct TinSurface {
    pub name: String,
    points: Vec<Point3<f64>>,
    faces: Vec<[usize; 3]>,
    grid: Grid,
}

/// Plan extents and elevation range.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Extents {
    pub min_x: f64,
    pub min_y: f64,
    pub max_x: f64,
    pub max_y: f64,
    pub min_z: f64,
    pub max_z: f64,
}

#[derive(Debug, Clone, PartialEq)]
struct Grid {
    origin: Point2<f64>,
    cell: f64,
    nx: usize,
    ny: usize,
    /// Face indices whose bounding box touches each cell, row-major.
    cells: Vec<Vec<u32>>,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SurfaceError {
    #[error("a TIN needs points and faces")]
    Empty,
    #[error("face {0} refers to point index {1}, beyond the {2} points")]
    BadIndex(usize, usize, usize),
}

impl TinSurface {
    pub fn new(
        name: &str,
        points: Vec<Point3<f64>>,
        faces: Vec<[usize; 3]>,
    ) -> Result<TinSurface, SurfaceError> {
        if points.is_empty() || faces.is_empty() {
            return Err(SurfaceError::Empty);
        }
        for (i, f) in faces.iter().enumerate() {
            if let Some(&v) = f.iter().find(|&&v| v >= points.len()) {
                return Err(SurfaceError::BadIndex(i, v, points.len()));
            }
        }
        let grid = Grid::build(&points, &faces);
        Ok(TinSurface {
            name: name.into(),
            points,
            faces,
            grid,
        })
    }

    pub fn point_count(&self) -> usize {
        self.points.len()
    }

    pub fn face_count(&self) -> usize {
        self.faces.len()
    }

    pub fn points(&self) -> &[Point3<f64>] {
        &self.points
    }

    pub fn faces(&self) -> &[[usize; 3]] {
        &self.faces
    }

    /// Extents of the points used by faces.
    pub fn extents(&self) -> Extents {
        let mut e = Extents {
            min_x: f64::INFINITY,
            min_y: f64::INFINITY,
            max_x: f64::NEG_INFINITY,
            max_y: f64::NEG_INFINITY,
            min_z: f64::INFINITY,
            max_z: f64::NEG_INFINITY,
        };
        for p in self.faces.iter().flatten().map(|&i| self.points[i]) {
            e.min_x = e.min_x.min(p.x);
            e.min_y = e.min_y.min(p.y);
            e.max_x = e.max_x.max(p.x);
            e.max_y = e.max_y.max(p.y);
            e.min_z = e.min_z.min(p.z);
            e.max_z = e.max_z.max(p.z);
        }
        e
    }

    /// Elevation and gradient (dz/dx, dz/dy) at (x, y); None outside every triangle.
    pub fn at(&self, x: f64, y: f64) -> Option<(f64, [f64; 2])> {
        let p = Point2::new(x, y);
        self.grid
            .candidates(p)
            .iter()
            .find_map(|&f| self.in_face(self.faces[f as usize], p))
    }

    pub fn elevation(&self, x: f64, y: f64) -> Option<f64> {
        self.at(x, y).map(|(z, _)| z)
    }

    fn in_face(&self, f: [usize; 3], p: Point2<f64>) -> Option<(f64, [f64; 2])> {
        let [a, b, c] = f.map(|i| self.points[i]);
        let det = (b.x - a.x) * (c.y - a.y) - (c.x - a.x) * (b.y - a.y);
        if det.abs() < 1e-12 {
            return None; // degenerate (sliver) triangle: no plane
        }
        let l1 = ((p.x - a.x) * (c.y - a.y) - (c.x - a.x) * (p.y - a.y)) / det;
        let l2 = ((b.x - a.x) * (p.y - a.y) - (p.x - a.x) * (b.y - a.y)) / det;
        let l0 = 1.0 - l1 - l2;
        // A hair of slack so a point on a shared edge is not lost to rounding.
        const EPS: f64 = -1e-9;
        if l0 < EPS || l1 < EPS || l2 < EPS {
            return None;
        }
        let z = l0 * a.z + l1 * b.z + l2 * c.z;
        let gx = ((b.z - a.z) * (c.y - a.y) - (c.z - a.z) * (b.y - a.y)) / det;
        let gy = ((b.x - a.x) * (c.z - a.z) - (c.x - a.x) * (b.z - a.z)) / det;
        Some((z, [gx, gy]))
    }
}

impl Grid {
    fn build(points: &[Point3<f64>], faces: &[[usize; 3]]) -> Grid {
        let (mut lo, mut hi) = (
            Point2::new(f64::INFINITY, f64::INFINITY),
            Point2::new(f64::NEG_INFINITY, f64::NEG_INFINITY),
        );
        for p in faces.iter().flatten().map(|&i| points[i]) {
            lo = Point2::new(lo.x.min(p.x), lo.y.min(p.y));
            hi = Point2::new(hi.x.max(p.x), hi.y.max(p.y));
        }
        // About one face per cell on average: the area over the face count sets the cell size.
        let area = ((hi.x - lo.x) * (hi.y - lo.y)).max(1e-6);
        let cell = (area / faces.len() as f64).sqrt().max(1e-3);
        // Saturating: a span of 1e300 m is usize::MAX cells, and + 1 must not wrap it to an
        // empty grid (found by fuzzing).
        let nx = (((hi.x - lo.x) / cell).floor() as usize)
            .saturating_add(1)
            .min(4096);
        let ny = (((hi.y - lo.y) / cell).floor() as usize)
            .saturating_add(1)
            .min(4096);
        let mut grid = Grid {
            origin: lo,
            cell,
            nx,
            ny,
            cells: vec![Vec::new(); nx * ny],
        };
        for (fi, f) in faces.iter().enumerate() {
            let xs = f.map(|i| points[i].x);
            let ys = f.map(|i| points[i].y);
            let (i0, j0) = grid.cell_of(
                xs.iter().copied().fold(f64::INFINITY, f64::min),
                ys.iter().copied().fold(f64::INFINITY, f64::min),
            );
            let (i1, j1) = grid.cell_of(
                xs.iter().copied().fold(f64::NEG_INFINITY, f64::max),
                ys.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            );
            for j in j0..=j1 {
                for i in i0..=i1 {
                    grid.cells[j * nx + i].push(fi as u32);
                }
            }
        }
        grid
    }

    /// The cell of a point, clamped to the grid.
    fn cell_of(&self, x: f64, y: f64) -> (usize, usize) {
        let i = ((x - self.origin.x) / self.cell).floor().max(0.0) as usize;
        let j = ((y - self.origin.y) / self.cell).floor().max(0.0) as usize;
        (i.min(self.nx - 1), j.min(self.ny - 1))
    }

    fn candidates(&self, p: Point2<f64>) -> &[u32] {
        let inside_x = p.x >= self.origin.x && p.x <= self.origin.x + self.cell * self.nx as f64;
        let inside_y = p.y >= self.origin.y && p.y <= self.origin.y + self.cell * self.ny as f64;
        if !(inside_x && inside_y) {
            return &[];
        }
        let (i, j) = self.cell_of(p.x, p.y);
        &self.cells[j * self.nx + i]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_surface_spanning_1e300_metres_has_a_grid() {
        // Found by fuzzing: the cell count overflowed to an empty grid and the index panicked.
        let pts = vec![
            Point3::new(0.0, 0.0, 1.0),
            Point3::new(1e300, 0.0, 1.0),
            Point3::new(0.0, 10.0, 1.0),
        ];
        let s = TinSurface::new("wide", pts, vec![[0, 1, 2]]).unwrap();
        assert_eq!(s.elevation(1.0, 1.0), Some(1.0));
    }

    #[test]
    fn barycentric_on_a_plane() {
        // z = 1 + 0.1 x − 0.2 y on two triangles of the unit square scaled by 10.
        let z = |x: f64, y: f64| 1.0 + 0.1 * x - 0.2 * y;
        let pts = [(0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0)]
            .map(|(x, y)| Point3::new(x, y, z(x, y)))
            .to_vec();
        let s = TinSurface::new("p", pts, vec![[0, 1, 2], [0, 2, 3]]).unwrap();
        let (e, g) = s.at(3.0, 7.0).unwrap();
        assert!((e - z(3.0, 7.0)).abs() < 1e-12);
        assert!((g[0] - 0.1).abs() < 1e-12 && (g[1] + 0.2).abs() < 1e-12);
        assert!(s.at(5.0, 5.0).is_some(), "on the shared diagonal");
        assert!(s.at(10.1, 5.0).is_none());
        assert_eq!(
            TinSurface::new("q", vec![Point3::origin()], vec![[0, 0, 3]]),
            Err(SurfaceError::BadIndex(0, 3, 1))
        );
    }
}
