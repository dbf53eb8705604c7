//! CPU reference of `shaders/texture.wgsl`: local mean and standard deviation in a k×k box
//! window with OpenCV `cv2.blur` semantics (anchor k/2, BORDER_REFLECT_101), computed directly
//! (k² taps per pixel, f64), so it is an independent oracle for the GPU's running sums.

/// OpenCV `borderInterpolate(i, n, BORDER_REFLECT_101)`: `gfedcb|abcdefgh|gfedcba`, repeated
/// when the window is wider than the line.
pub fn reflect101(mut i: i64, n: usize) -> usize {
    let n = n as i64;
    if n == 1 {
        return 0;
    }
    loop {
        if i < 0 {
            i = -i;
        } else if i >= n {
            i = 2 * n - 2 - i;
        } else {
            return i as usize;
        }
    }
}

/// `(mean, std)` of every `k×k` window of each `[h, w]` plane of `img` (`planes` planes):
/// window rows/columns `[y - k/2, y - k/2 + k - 1]`, std = `sqrt(|E[x²] − E[x]²|)` (the authors'
/// `np.sqrt(np.abs(sqr_mean - mean**2))`).
pub fn local_mean_std(img: &[f32], planes: usize, h: usize, w: usize, k: usize) -> (Vec<f32>, Vec<f32>) {
    let lo = -((k / 2) as i64);
    let area = (k * k) as f64;
    let mut mean = vec![0f32; planes * h * w];
    let mut std = vec![0f32; planes * h * w];
    for p in 0..planes {
        let src = &img[p * h * w..(p + 1) * h * w];
        for y in 0..h {
            for x in 0..w {
                let (mut s, mut s2) = (0f64, 0f64);
                for dy in 0..k as i64 {
                    let r = reflect101(y as i64 + lo + dy, h);
                    for dx in 0..k as i64 {
                        let v = src[r * w + reflect101(x as i64 + lo + dx, w)] as f64;
                        s += v;
                        s2 += v * v;
                    }
                }
                let m = s / area;
                let o = (p * h + y) * w + x;
                mean[o] = m as f32;
                std[o] = (s2 / area - m * m).abs().sqrt() as f32;
            }
        }
    }
    (mean, std)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reflect101_matches_opencv_examples() {
        // gfedcb|abcdefgh|gfedcba with n = 8.
        let got: Vec<usize> = (-6..14).map(|i| reflect101(i, 8)).collect();
        assert_eq!(got, vec![6, 5, 4, 3, 2, 1, 0, 1, 2, 3, 4, 5, 6, 7, 6, 5, 4, 3, 2, 1]);
        assert_eq!(reflect101(-5, 1), 0);
        // Wider than the line: 0 1 2 1 0 1 2 ...
        assert_eq!(reflect101(-4, 3), 0);
        assert_eq!(reflect101(6, 3), 2);
    }

    #[test]
    fn k1_is_identity_with_zero_std() {
        let img = [0.1f32, 0.5, 0.9, 0.3, 0.7, 0.2];
        let (m, s) = local_mean_std(&img, 1, 2, 3, 1);
        assert_eq!(m, img.to_vec());
        assert!(s.iter().all(|&v| v == 0.0));
    }

    #[test]
    fn k3_corner_uses_reflected_neighbours() {
        // The 3x3 window at (0,0) of [[0,1],[2,3]] reads rows {1,0,1} and columns {1,0,1}:
        // 3 four times, 2 twice, 1 twice, 0 once: 18 / 9.
        let img = [0.0f32, 1.0, 2.0, 3.0];
        let (m, _) = local_mean_std(&img, 1, 2, 2, 3);
        assert!((m[0] - 2.0).abs() < 1e-7, "{}", m[0]);
    }
}
