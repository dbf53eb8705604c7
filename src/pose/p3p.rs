//! Minimal absolute pose from three 2D–3D correspondences: Grunert's P3P (as reviewed by
//! Haralick et al. 1994). The distances along the three bearings follow from the three
//! law-of-cosines equations; eliminating them gives a quartic in `v = s3/s1`, solved here as
//! the eigenvalues of its companion matrix and polished by Newton steps. Each positive root
//! gives three camera-frame points, and the rigid transform world → camera follows from the
//! three point pairs (Kabsch/Horn).

use nalgebra::{Matrix3, Matrix4, Vector3};

use super::se3::CameraPose;

/// Roots of the quartic with an imaginary part above this (relative) are discarded.
const IMAG_EPS: f64 = 1e-6;
/// Newton polishing steps on each real root.
const NEWTON_STEPS: usize = 3;

/// Polynomial coefficients, lowest degree first.
type Poly = [f64; 5];

fn pmul2(a: [f64; 3], b: [f64; 3]) -> Poly {
    let mut r = [0.0; 5];
    for i in 0..3 {
        for j in 0..3 {
            r[i + j] += a[i] * b[j];
        }
    }
    r
}

fn peval(p: &Poly, x: f64) -> f64 {
    (((p[4] * x + p[3]) * x + p[2]) * x + p[1]) * x + p[0]
}

fn pderiv_eval(p: &Poly, x: f64) -> f64 {
    ((4.0 * p[4] * x + 3.0 * p[3]) * x + 2.0 * p[2]) * x + p[1]
}

/// Real roots of a polynomial of degree ≤ 4 (trailing zero coefficients allowed).
fn real_roots(p: &Poly, out: &mut Vec<f64>) {
    out.clear();
    let scale = p.iter().fold(0.0f64, |m, c| m.max(c.abs()));
    if scale == 0.0 || !scale.is_finite() {
        return;
    }
    let mut deg = 4;
    while deg > 0 && p[deg].abs() <= 1e-12 * scale {
        deg -= 1;
    }
    match deg {
        0 => {}
        1 => out.push(-p[0] / p[1]),
        _ => {
            // Companion matrix of the monic polynomial.
            let mut c = Matrix4::<f64>::zeros();
            let n = deg;
            for i in 1..n {
                c[(i, i - 1)] = 1.0;
            }
            for i in 0..n {
                c[(i, n - 1)] = -p[i] / p[n];
            }
            let eig = if n == 4 {
                c.complex_eigenvalues().iter().copied().collect::<Vec<_>>()
            } else {
                let sub = c.view((0, 0), (n, n)).clone_owned();
                let m = nalgebra::DMatrix::from_iterator(n, n, sub.iter().copied());
                m.complex_eigenvalues().iter().copied().collect::<Vec<_>>()
            };
            for z in eig {
                if z.im.abs() <= IMAG_EPS * (1.0 + z.re.abs()) {
                    let mut x = z.re;
                    for _ in 0..NEWTON_STEPS {
                        let d = pderiv_eval(p, x);
                        if d == 0.0 {
                            break;
                        }
                        let nx = x - peval(p, x) / d;
                        if !nx.is_finite() {
                            break;
                        }
                        x = nx;
                    }
                    out.push(x);
                }
            }
        }
    }
}

/// Rigid transform with `cam[i] ≈ R·world[i] + t` from three (or more) point pairs (Kabsch).
pub fn absolute_orientation(world: &[Vector3<f64>], cam: &[Vector3<f64>]) -> Option<CameraPose> {
    let n = world.len() as f64;
    let cw = world.iter().sum::<Vector3<f64>>() / n;
    let cc = cam.iter().sum::<Vector3<f64>>() / n;
    let mut h = Matrix3::zeros();
    for (w, c) in world.iter().zip(cam) {
        h += (c - cc) * (w - cw).transpose();
    }
    let svd = h.svd(true, true);
    let (u, vt) = (svd.u?, svd.v_t?);
    let mut d = Matrix3::identity();
    if (u * vt).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    let r = u * d * vt;
    let t = cc - r * cw;
    if !(r.iter().all(|v| v.is_finite()) && t.iter().all(|v| v.is_finite())) {
        return None;
    }
    Some(CameraPose { r, t })
}

/// Up to four camera poses through three correspondences: unit `bearings` (camera frame,
/// OpenCV axes) of the three `world` points (metres). Poses with a point behind the camera
/// are dropped.
pub fn p3p(bearings: &[Vector3<f64>; 3], world: &[Vector3<f64>; 3], out: &mut Vec<CameraPose>) {
    let [j1, j2, j3] = bearings;
    let [p1, p2, p3] = world;
    let a2 = (p2 - p3).norm_squared();
    let b2 = (p1 - p3).norm_squared();
    let c2 = (p1 - p2).norm_squared();
    if b2 <= 0.0 || a2 <= 0.0 || c2 <= 0.0 {
        return;
    }
    let ca = j2.dot(j3);
    let cb = j1.dot(j3);
    let cg = j1.dot(j2);
    // u = N(v) / D(v) with N = (K−1)v² − 2K·cosβ·v + (1+K), D = 2(cosγ − v·cosα),
    // K = (a² − c²)/b², from subtracting the (3)/(2) ratio from the (1)/(2) ratio.
    let k = (a2 - c2) / b2;
    let nq = [1.0 + k, -2.0 * k * cb, k - 1.0];
    let dq = [2.0 * cg, -2.0 * ca, 0.0];
    // 1 + u² − 2u·cosγ = (c²/b²)(1 + v² − 2v·cosβ), times D²:
    // D² + N² − 2cosγ·N·D − (c²/b²)(1 + v² − 2v·cosβ)·D² = 0.
    let dd = pmul2(dq, dq);
    let nn = pmul2(nq, nq);
    let nd = pmul2(nq, dq);
    let q = [1.0, -2.0 * cb, 1.0];
    let qdd = {
        // (1 + v² − 2v·cosβ)·D², degree 4.
        let mut r = [0.0; 5];
        for i in 0..3 {
            for j in 0..5 {
                if i + j < 5 {
                    r[i + j] += q[i] * dd[j];
                }
            }
        }
        r
    };
    let cb2 = c2 / b2;
    let mut poly = [0.0; 5];
    for i in 0..5 {
        poly[i] = dd[i] + nn[i] - 2.0 * cg * nd[i] - cb2 * qdd[i];
    }
    let mut roots = Vec::with_capacity(4);
    real_roots(&poly, &mut roots);
    for v in roots {
        if v <= 0.0 {
            continue;
        }
        let den = 2.0 * (cg - v * ca);
        if den.abs() < 1e-12 {
            continue;
        }
        let u = (nq[0] + nq[1] * v + nq[2] * v * v) / den;
        if u <= 0.0 {
            continue;
        }
        let s1sq = b2 / (1.0 + v * v - 2.0 * v * cb);
        if !(s1sq > 0.0 && s1sq.is_finite()) {
            continue;
        }
        let s1 = s1sq.sqrt();
        let (s2, s3) = (u * s1, v * s1);
        // Reject spurious roots through the first equation, relative to a².
        let e1 = s2 * s2 + s3 * s3 - 2.0 * s2 * s3 * ca - a2;
        if e1.abs() > 1e-4 * a2 {
            continue;
        }
        let cam = [j1 * s1, j2 * s2, j3 * s3];
        if let Some(pose) = absolute_orientation(world, &cam) {
            out.push(pose);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pose::se3::so3_exp;
    use crate::util::rng::Rng;

    #[test]
    fn p3p_recovers_random_poses() {
        let mut rng = Rng::new(42);
        for _ in 0..200 {
            let r = so3_exp(&Vector3::new(rng.uniform(-2.0, 2.0), rng.uniform(-2.0, 2.0), rng.uniform(-2.0, 2.0)));
            let t = Vector3::new(rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0), rng.uniform(4.0, 8.0));
            let truth = CameraPose { r, t };
            let mut w = [Vector3::zeros(); 3];
            let mut b = [Vector3::zeros(); 3];
            for i in 0..3 {
                let xc = Vector3::new(rng.uniform(-2.0, 2.0), rng.uniform(-2.0, 2.0), rng.uniform(3.0, 9.0));
                w[i] = r.transpose() * (xc - t);
                b[i] = xc.normalize();
            }
            let mut out = Vec::new();
            p3p(&b, &w, &mut out);
            let best = out.iter().map(|p| (p.r - truth.r).norm() + (p.t - truth.t).norm()).fold(f64::INFINITY, f64::min);
            assert!(best < 1e-6, "best pose error {best}, {} solutions", out.len());
        }
    }
}
