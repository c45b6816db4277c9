//! Normals of the down-sampled cells: neighbourhood covariance and Open3D's closed-form
//! symmetric 3x3 eigen-solver, oriented towards +z.
//!
//! Ported from Open3D 0.20 (`geometry/EstimateNormals.cpp`, `utility/Eigen.cpp`,
//! `PointCloud::EstimatePerPointCovariances`), operation for operation in `f64`, because the
//! features the authors trained on are Open3D's output, rounding included:
//!
//! - fewer than 3 neighbours: Open3D stores the identity as the covariance, whose solution
//!   is `(0, 0, 1)`; such cells are counted as degenerate;
//! - covariance in cumulant form: the 9 sums `x, y, z, xx, xy, xz, yy, yz, zz` over the
//!   neighbours (in the order the search found them, see [`super::grid_hash`]), divided by the
//!   count, `E[ab] - E[a] E[b]`;
//! - `FastEigen3x3` (Geometric Tools' robust symmetric solver): scale by the largest
//!   coefficient, closed-form eigenvalues by `acos`/`cos`, the eigenvector of the smallest
//!   through cross products, and its special cases (a zero matrix gives the zero vector, a
//!   diagonal matrix gives the axis of the smallest diagonal entry, `(0, 0, 1)` when that is not
//!   unique: so a neighbourhood collinear along an axis gets `n_z = 1` exactly);
//! - a zero normal becomes `(0, 0, 1)`; `orient_normals_to_align_with_direction()` flips a
//!   normal whose dot product with `+z` is negative.
//!
//! One deviation: Open3D can return NaN (division by a zero norm in `ComputeEigenvector0` on
//! some exactly degenerate inputs); here a non-finite normal is replaced by `(0, 0, 1)` and
//! counted in [`NormalStats::non_finite`].

use super::grid_hash::Neighbour;

type Vec3 = [f64; 3];
type Mat3 = [[f64; 3]; 3];

/// Counts of the normal estimation.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[cfg_attr(trav_defmt, derive(defmt::Format))]
pub struct NormalStats {
    /// Cells whose neighbourhood held fewer than 3 cells (normal `(0, 0, 1)`).
    pub degenerate: u32,
    /// Cells whose solver output was not finite (normal `(0, 0, 1)`).
    pub non_finite: u32,
}

/// Open3D's `ComputeCovariance` over the neighbours (in the order given) at `pos[slot]`.
#[inline]
pub fn covariance(neighbours: &[Neighbour], pos: &[[f64; 3]]) -> Mat3 {
    let mut c = [0.0f64; 9];
    let mut n = 0u32;
    for nb in neighbours {
        let Some(p) = pos.get(nb.slot as usize) else {
            continue;
        };
        c[0] += p[0];
        c[1] += p[1];
        c[2] += p[2];
        c[3] += p[0] * p[0];
        c[4] += p[0] * p[1];
        c[5] += p[0] * p[2];
        c[6] += p[1] * p[1];
        c[7] += p[1] * p[2];
        c[8] += p[2] * p[2];
        n += 1;
    }
    if n == 0 {
        return identity();
    }
    let k = f64::from(n);
    for v in c.iter_mut() {
        *v /= k;
    }
    let xx = c[3] - c[0] * c[0];
    let yy = c[6] - c[1] * c[1];
    let zz = c[8] - c[2] * c[2];
    let xy = c[4] - c[0] * c[1];
    let xz = c[5] - c[0] * c[2];
    let yz = c[7] - c[1] * c[2];
    [[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]]
}

const fn identity() -> Mat3 {
    [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
}

#[inline]
fn cross(a: &Vec3, b: &Vec3) -> Vec3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

#[inline]
fn dot(a: &Vec3, b: &Vec3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

#[inline]
fn div(a: &Vec3, s: f64) -> Vec3 {
    [a[0] / s, a[1] / s, a[2] / s]
}

fn eigenvector0(a: &Mat3, eval0: f64) -> Vec3 {
    let row0 = [a[0][0] - eval0, a[0][1], a[0][2]];
    let row1 = [a[0][1], a[1][1] - eval0, a[1][2]];
    let row2 = [a[0][2], a[1][2], a[2][2] - eval0];
    let r0xr1 = cross(&row0, &row1);
    let r0xr2 = cross(&row0, &row2);
    let r1xr2 = cross(&row1, &row2);
    let d0 = dot(&r0xr1, &r0xr1);
    let d1 = dot(&r0xr2, &r0xr2);
    let d2 = dot(&r1xr2, &r1xr2);
    let mut dmax = d0;
    let mut imax = 0;
    if d1 > dmax {
        dmax = d1;
        imax = 1;
    }
    if d2 > dmax {
        imax = 2;
    }
    match imax {
        0 => div(&r0xr1, libm::sqrt(d0)),
        1 => div(&r0xr2, libm::sqrt(d1)),
        _ => div(&r1xr2, libm::sqrt(d2)),
    }
}

fn eigenvector1(a: &Mat3, evec0: &Vec3, eval1: f64) -> Vec3 {
    let u: Vec3 = if libm::fabs(evec0[0]) > libm::fabs(evec0[1]) {
        let inv_length = 1.0 / libm::sqrt(evec0[0] * evec0[0] + evec0[2] * evec0[2]);
        [-evec0[2] * inv_length, 0.0, evec0[0] * inv_length]
    } else {
        let inv_length = 1.0 / libm::sqrt(evec0[1] * evec0[1] + evec0[2] * evec0[2]);
        [0.0, evec0[2] * inv_length, -evec0[1] * inv_length]
    };
    let v = cross(evec0, &u);
    let au = [
        a[0][0] * u[0] + a[0][1] * u[1] + a[0][2] * u[2],
        a[0][1] * u[0] + a[1][1] * u[1] + a[1][2] * u[2],
        a[0][2] * u[0] + a[1][2] * u[1] + a[2][2] * u[2],
    ];
    let av = [
        a[0][0] * v[0] + a[0][1] * v[1] + a[0][2] * v[2],
        a[0][1] * v[0] + a[1][1] * v[1] + a[1][2] * v[2],
        a[0][2] * v[0] + a[1][2] * v[1] + a[2][2] * v[2],
    ];
    let mut m00 = u[0] * au[0] + u[1] * au[1] + u[2] * au[2] - eval1;
    let mut m01 = u[0] * av[0] + u[1] * av[1] + u[2] * av[2];
    let mut m11 = v[0] * av[0] + v[1] * av[1] + v[2] * av[2] - eval1;
    let abs_m00 = libm::fabs(m00);
    let abs_m01 = libm::fabs(m01);
    let abs_m11 = libm::fabs(m11);
    let comb = |s: f64, t: f64| -> Vec3 {
        // s * U - t * V
        [
            s * u[0] - t * v[0],
            s * u[1] - t * v[1],
            s * u[2] - t * v[2],
        ]
    };
    if abs_m00 >= abs_m11 {
        let max_abs_comp = abs_m00.max(abs_m01);
        if max_abs_comp > 0.0 {
            if abs_m00 >= abs_m01 {
                m01 /= m00;
                m00 = 1.0 / libm::sqrt(1.0 + m01 * m01);
                m01 *= m00;
            } else {
                m00 /= m01;
                m01 = 1.0 / libm::sqrt(1.0 + m00 * m00);
                m00 *= m01;
            }
            comb(m01, m00)
        } else {
            u
        }
    } else {
        let max_abs_comp = abs_m11.max(abs_m01);
        if max_abs_comp > 0.0 {
            if abs_m11 >= abs_m01 {
                m01 /= m11;
                m11 = 1.0 / libm::sqrt(1.0 + m01 * m01);
                m01 *= m11;
            } else {
                m11 /= m01;
                m01 = 1.0 / libm::sqrt(1.0 + m11 * m11);
                m11 *= m01;
            }
            comb(m11, m01)
        } else {
            u
        }
    }
}

/// Open3D's `FastEigen3x3`: the eigenvector of the smallest eigenvalue of a symmetric matrix
/// (not normalised in the special cases; the zero vector for the zero matrix).
pub fn fast_eigen3x3(covariance: &Mat3) -> Vec3 {
    // Eigen's maxCoeff: the largest of the 9 coefficients (signed).
    let mut max_coeff = covariance[0][0];
    for row in covariance {
        for &v in row {
            if v > max_coeff {
                max_coeff = v;
            }
        }
    }
    if max_coeff == 0.0 {
        return [0.0; 3];
    }
    let mut a = *covariance;
    for row in a.iter_mut() {
        for v in row.iter_mut() {
            *v /= max_coeff;
        }
    }
    let norm = a[0][1] * a[0][1] + a[0][2] * a[0][2] + a[1][2] * a[1][2];
    if norm > 0.0 {
        let q = (a[0][0] + a[1][1] + a[2][2]) / 3.0;
        let b00 = a[0][0] - q;
        let b11 = a[1][1] - q;
        let b22 = a[2][2] - q;
        let p = libm::sqrt((b00 * b00 + b11 * b11 + b22 * b22 + norm * 2.0) / 6.0);
        let c00 = b11 * b22 - a[1][2] * a[1][2];
        let c01 = a[0][1] * b22 - a[1][2] * a[0][2];
        let c02 = a[0][1] * a[1][2] - b11 * a[0][2];
        let det = (b00 * c00 - a[0][1] * c01 + a[0][2] * c02) / (p * p * p);
        // std::min(std::max(h, -1), 1) keeps a NaN, as `clamp` does.
        let half_det = (det * 0.5).clamp(-1.0, 1.0);
        let angle = libm::acos(half_det) / 3.0;
        const TWO_THIRDS_PI: f64 = 2.094_395_102_393_195_5;
        let beta2 = libm::cos(angle) * 2.0;
        let beta0 = libm::cos(angle + TWO_THIRDS_PI) * 2.0;
        let beta1 = -(beta0 + beta2);
        let eval = [q + p * beta0, q + p * beta1, q + p * beta2];
        if half_det >= 0.0 {
            let evec2 = eigenvector0(&a, eval[2]);
            if eval[2] < eval[0] && eval[2] < eval[1] {
                return evec2;
            }
            let evec1 = eigenvector1(&a, &evec2, eval[1]);
            if eval[1] < eval[0] && eval[1] < eval[2] {
                return evec1;
            }
            cross(&evec1, &evec2)
        } else {
            let evec0 = eigenvector0(&a, eval[0]);
            if eval[0] < eval[1] && eval[0] < eval[2] {
                return evec0;
            }
            let evec1 = eigenvector1(&a, &evec0, eval[1]);
            if eval[1] < eval[0] && eval[1] < eval[2] {
                return evec1;
            }
            cross(&evec0, &evec1)
        }
    } else {
        // Open3D compares the rescaled matrix (A / max * max), not the input.
        let d = [
            a[0][0] * max_coeff,
            a[1][1] * max_coeff,
            a[2][2] * max_coeff,
        ];
        if d[0] < d[1] && d[0] < d[2] {
            [1.0, 0.0, 0.0]
        } else if d[1] < d[0] && d[1] < d[2] {
            [0.0, 1.0, 0.0]
        } else {
            [0.0, 0.0, 1.0]
        }
    }
}

/// What one cell's normal came out as.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NormalKind {
    /// Solved from its neighbourhood.
    Solved,
    /// Fewer than 3 neighbours: `(0, 0, 1)`.
    Degenerate,
    /// The solver's output was not finite: `(0, 0, 1)`.
    NonFinite,
}

/// The +z-oriented normal of a cell from its neighbourhood (positions `pos[slot]`),
/// as Open3D's `estimate_normals` + `orient_normals_to_align_with_direction()` give it.
pub fn cell_normal(neighbours: &[Neighbour], pos: &[[f64; 3]]) -> (Vec3, NormalKind) {
    if neighbours.len() < 3 {
        // Open3D: identity covariance -> FastEigen3x3 -> (0, 0, 1).
        return ([0.0, 0.0, 1.0], NormalKind::Degenerate);
    }
    let mut n = fast_eigen3x3(&covariance(neighbours, pos));
    if !(n[0].is_finite() && n[1].is_finite() && n[2].is_finite()) {
        return ([0.0, 0.0, 1.0], NormalKind::NonFinite);
    }
    // EstimateNormals: a zero normal becomes +z (it has no previous normals).
    if libm::sqrt(dot(&n, &n)) == 0.0 {
        n = [0.0, 0.0, 1.0];
    }
    // OrientNormalsToAlignWithDirection((0, 0, 1)): n . ref = n0*0 + n1*0 + n2*1, which for a
    // finite n is negative exactly when n2 is.
    if n[2] < 0.0 {
        n = [-n[0], -n[1], -n[2]];
    }
    (n, NormalKind::Solved)
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use std::vec::Vec;

    fn nbrs(n: usize) -> Vec<Neighbour> {
        (0..n)
            .map(|i| Neighbour {
                d2: 0.0,
                cell: i as u32,
                slot: i as u32,
            })
            .collect()
    }

    fn normal_of(pos: &[[f64; 3]]) -> (Vec3, NormalKind) {
        cell_normal(&nbrs(pos.len()), pos)
    }

    #[test]
    fn identity_and_zero_special_cases() {
        assert_eq!(fast_eigen3x3(&identity()), [0.0, 0.0, 1.0]);
        assert_eq!(fast_eigen3x3(&[[0.0; 3]; 3]), [0.0; 3]);
        assert_eq!(
            fast_eigen3x3(&[[1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 3.0]]),
            [1.0, 0.0, 0.0]
        );
        assert_eq!(
            fast_eigen3x3(&[[3.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 3.0]]),
            [0.0, 1.0, 0.0]
        );
    }

    #[test]
    fn horizontal_plane_gives_nz_one() {
        let pos: Vec<[f64; 3]> = (0..25)
            .map(|i| [(i % 5) as f64 * 0.03, (i / 5) as f64 * 0.03, -1.7])
            .collect();
        let (n, k) = normal_of(&pos);
        assert_eq!(k, NormalKind::Solved);
        assert!((n[2] - 1.0).abs() < 1e-12, "{n:?}");
    }

    #[test]
    fn tilted_plane_gives_its_normal_oriented_up() {
        // Plane z = 0.5 x (normal (-0.5, 0, 1) / |.|), points at negative coordinates.
        let pos: Vec<[f64; 3]> = (0..36)
            .map(|i| {
                let x = -3.0 + (i % 6) as f64 * 0.03;
                let y = -2.0 + (i / 6) as f64 * 0.025;
                [x, y, 0.5 * x]
            })
            .collect();
        let (n, _) = normal_of(&pos);
        let want = 1.0 / (1.25f64).sqrt();
        assert!((n[2] - want).abs() < 1e-9, "{n:?}");
        assert!((n[0] + 0.5 * want).abs() < 1e-9, "{n:?}");
        assert!(n[2] > 0.0);
    }

    #[test]
    fn collinear_along_an_axis_gives_nz_one() {
        let pos = [
            [0.0, 1.0, 2.0],
            [0.03, 1.0, 2.0],
            [0.06, 1.0, 2.0],
            [0.09, 1.0, 2.0],
        ];
        let (n, _) = normal_of(&pos);
        assert_eq!(n, [0.0, 0.0, 1.0]);
    }

    #[test]
    fn collinear_off_axis_is_finite_and_unit_or_up() {
        let pos = [
            [0.0, 0.0, 0.0],
            [0.03, 0.03, 0.01],
            [0.06, 0.06, 0.02],
            [0.09, 0.09, 0.03],
        ];
        let (n, k) = normal_of(&pos);
        assert!(n.iter().all(|v| v.is_finite()));
        assert!(n[2] >= 0.0);
        assert_ne!(k, NormalKind::Degenerate);
    }

    #[test]
    fn two_point_neighbourhood_is_degenerate() {
        let pos = [[0.0, 0.0, 0.0], [0.03, 0.0, 0.05]];
        assert_eq!(normal_of(&pos), ([0.0, 0.0, 1.0], NormalKind::Degenerate));
        assert_eq!(normal_of(&pos[..1]).1, NormalKind::Degenerate);
    }

    #[test]
    fn vertical_wall_gives_nz_near_zero() {
        let pos: Vec<[f64; 3]> = (0..30)
            .map(|i| [5.0, (i % 6) as f64 * 0.03, (i / 6) as f64 * 0.03])
            .collect();
        let (n, _) = normal_of(&pos);
        assert!(
            n[2].abs() < 1e-9 && (n[0].abs() - 1.0).abs() < 1e-9,
            "{n:?}"
        );
    }

    #[test]
    fn covariance_is_cumulant_form() {
        let pos = [[1.0, 2.0, 3.0], [2.0, 2.0, 5.0], [3.0, 2.0, 4.0]];
        let c = covariance(&nbrs(3), &pos);
        assert!((c[0][0] - 2.0 / 3.0).abs() < 1e-12);
        assert_eq!(c[1][1], 0.0);
        assert!((c[0][2] - 1.0 / 3.0).abs() < 1e-12);
        assert_eq!(c[0][2], c[2][0]);
    }
}
