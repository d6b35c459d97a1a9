//! The paper's evaluation metrics (Sec. IV-A): MSD (a mean distance, despite the
//! name; the paper's formula is kept) and R^2 (the paper's correlation over 3-D
//! positions), after resampling the shorter trajectory to the longer one's length
//! with a cubic Hermite spline.

/// MSD and R^2 of `reproduced` against `reference` (positions, metres).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Similarity {
    /// `1/N sum |p_i^r - p_i|`, metres.
    pub msd: f64,
    /// `sum (p_i - p̄)·(p_i^r - p̄^r) / sqrt(sum |p_i - p̄|² · sum |p_i^r - p̄^r|²)`.
    pub r2: f64,
}

/// Compares two paths. Identical inputs give exactly `msd = 0`, `r2 = 1`.
pub fn similarity(reproduced: &[[f64; 3]], reference: &[[f64; 3]]) -> Similarity {
    let n = reproduced.len().max(reference.len());
    let a = resample_hermite(reproduced, n);
    let b = resample_hermite(reference, n);
    if a == b {
        return Similarity { msd: 0.0, r2: 1.0 };
    }
    let msd = a.iter().zip(&b).map(|(p, q)| dist(p, q)).sum::<f64>() / n.max(1) as f64;
    let mean = |v: &[[f64; 3]]| {
        let mut m = [0.0; 3];
        for p in v {
            for k in 0..3 {
                m[k] += p[k] / v.len() as f64;
            }
        }
        m
    };
    let (ma, mb) = (mean(&a), mean(&b));
    let (mut cross, mut va, mut vb) = (0.0, 0.0, 0.0);
    for (p, q) in a.iter().zip(&b) {
        for k in 0..3 {
            let (da, db) = (p[k] - ma[k], q[k] - mb[k]);
            cross += da * db;
            va += da * da;
            vb += db * db;
        }
    }
    let r2 = if va > 0.0 && vb > 0.0 {
        cross / (va * vb).sqrt()
    } else {
        0.0
    };
    Similarity { msd, r2 }
}

fn dist(p: &[f64; 3], q: &[f64; 3]) -> f64 {
    ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt()
}

/// Resamples `points` (taken as evenly spaced in a parameter) to `n` evenly spaced
/// points with a cubic Hermite spline whose tangents are central differences
/// (Catmull-Rom; one-sided at the ends). `n == len` returns the input unchanged.
pub fn resample_hermite(points: &[[f64; 3]], n: usize) -> Vec<[f64; 3]> {
    let len = points.len();
    if n == len || len == 0 {
        return points.to_vec();
    }
    if len == 1 || n == 1 {
        return vec![points[0]; n];
    }
    let tangent = |i: usize| -> [f64; 3] {
        let (lo, hi) = (i.saturating_sub(1), (i + 1).min(len - 1));
        let span = (hi - lo) as f64;
        let mut m = [0.0; 3];
        for k in 0..3 {
            m[k] = (points[hi][k] - points[lo][k]) / span;
        }
        m
    };
    (0..n)
        .map(|j| {
            let u = j as f64 * (len - 1) as f64 / (n - 1) as f64;
            let i = (u.floor() as usize).min(len - 2);
            let s = u - i as f64;
            let (h00, h10) = (
                2.0 * s.powi(3) - 3.0 * s * s + 1.0,
                s.powi(3) - 2.0 * s * s + s,
            );
            let (h01, h11) = (-2.0 * s.powi(3) + 3.0 * s * s, s.powi(3) - s * s);
            let (m0, m1) = (tangent(i), tangent(i + 1));
            let mut p = [0.0; 3];
            for k in 0..3 {
                p[k] = h00 * points[i][k] + h10 * m0[k] + h01 * points[i + 1][k] + h11 * m1[k];
            }
            p
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(n: usize, scale: f64) -> Vec<[f64; 3]> {
        (0..n)
            .map(|i| [i as f64 * scale, 0.5 * i as f64, 1.0])
            .collect()
    }

    #[test]
    fn self_similarity_is_exact() {
        let a = line(50, 0.01);
        assert_eq!(similarity(&a, &a), Similarity { msd: 0.0, r2: 1.0 });
    }

    #[test]
    fn hermite_reproduces_lines_at_any_length() {
        let a = line(10, 1.0);
        let b = resample_hermite(&a, 19);
        assert_eq!(b.len(), 19);
        for (j, p) in b.iter().enumerate() {
            let u = j as f64 * 9.0 / 18.0;
            assert!((p[0] - u).abs() < 1e-12 && (p[1] - 0.5 * u).abs() < 1e-12);
        }
        assert_eq!(b[0], a[0]);
        assert_eq!(b[18], a[9]);
    }

    #[test]
    fn offset_paths_have_msd_of_the_offset_and_full_correlation() {
        let a = line(30, 0.02);
        let b: Vec<_> = a.iter().map(|p| [p[0], p[1], p[2] + 0.1]).collect();
        let s = similarity(&b, &a);
        assert!((s.msd - 0.1).abs() < 1e-12);
        assert!((s.r2 - 1.0).abs() < 1e-12);
    }

    #[test]
    fn reversed_path_anticorrelates() {
        let a = line(30, 0.02);
        let b: Vec<_> = a.iter().rev().copied().collect();
        assert!(similarity(&b, &a).r2 < -0.99);
    }
}
