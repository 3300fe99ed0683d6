//! The exact Euclidean distance transform of a floor mask, and the exact per-pixel clearance
//! tests that the TPV keypoints use instead of the whole transform when that is cheaper.
//!
//! Conventions: a mask is row-major `height x width`, non-zero = floor. Distances are between
//! pixel centres (as `scipy.ndimage.distance_transform_edt` and OpenCV's `DIST_L2` +
//! `DIST_MASK_PRECISE`); the space outside the image is not an obstacle (the floor goes on
//! beyond the camera's view).

use crate::error::{CoreError, Result};
use rayon::prelude::*;

/// Vertical distance marker for "no non-floor pixel in this column".
const NONE: u32 = u32::MAX;

/// A borrowed floor mask (non-zero = floor).
#[derive(Clone, Copy, Debug)]
pub struct Mask<'a> {
    data: &'a [u8],
    height: usize,
    width: usize,
}

impl<'a> Mask<'a> {
    /// Checks the shape; refuses an empty image or a mask with no floor pixel.
    pub fn new(data: &'a [u8], height: usize, width: usize) -> Result<Self> {
        if height == 0 || width == 0 {
            return Err(CoreError::invalid(
                "floor_mask",
                format!("is empty (shape {height} x {width})"),
            ));
        }
        if data.len() != height * width {
            return Err(CoreError::invalid(
                "floor_mask",
                format!("has {} values, expected {height} x {width}", data.len()),
            ));
        }
        if !data.iter().any(|&v| v != 0) {
            return Err(CoreError::invalid(
                "floor_mask",
                "has no floor pixel (all zero)",
            ));
        }
        Ok(Mask {
            data,
            height,
            width,
        })
    }

    /// Rows.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Columns.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Row `r` of the mask (non-zero = floor).
    #[inline]
    pub(crate) fn row(&self, r: usize) -> &'a [u8] {
        &self.data[r * self.width..(r + 1) * self.width]
    }

    /// Whether pixel (row `r`, column `c`) is floor.
    #[inline]
    pub(crate) fn floor(&self, r: usize, c: usize) -> bool {
        self.data[r * self.width + c] != 0
    }

    /// Whether every pixel at squared distance below `min_sq` from (r, c) is floor, i.e. the
    /// exact EDT at (r, c) is at least `sqrt(min_sq)`; reads one row segment per disc row.
    pub(crate) fn clear_disc(&self, r: usize, c: usize, min_sq: u64) -> bool {
        let reach = isqrt(min_sq.saturating_sub(1));
        let r0 = r.saturating_sub(reach as usize);
        let r1 = (r + reach as usize).min(self.height - 1);
        for rr in r0..=r1 {
            let dr = rr.abs_diff(r) as u64;
            let half = isqrt(min_sq - 1 - dr * dr) as usize;
            let c0 = c.saturating_sub(half);
            let c1 = (c + half).min(self.width - 1);
            let row = &self.data[rr * self.width + c0..=rr * self.width + c1];
            if row.contains(&0) {
                return false;
            }
        }
        true
    }
}

/// Floor of the square root of `v`, exact for every u64.
fn isqrt(v: u64) -> u64 {
    let mut s = (v as f64).sqrt() as u64;
    while s * s > v {
        s -= 1;
    }
    while (s + 1) * (s + 1) <= v {
        s += 1;
    }
    s
}

/// Per pixel, the distance in rows to the nearest non-floor pixel of the same column
/// ([`NONE`] when the column has none): the first, separable half of the exact EDT.
pub(crate) struct ColumnDistances {
    g: Vec<u32>,
    width: usize,
}

impl ColumnDistances {
    pub(crate) fn new(mask: &Mask<'_>) -> Self {
        let (h, w) = (mask.height, mask.width);
        let mut g = vec![0u32; h * w];
        // Column strips in parallel; inside a strip the sweeps run row by row, so the inner
        // loop is contiguous and vectorises.
        let strip = (w / rayon::current_num_threads().max(1)).clamp(64, w.max(64));
        let strips: Vec<(usize, usize)> = (0..w)
            .step_by(strip)
            .map(|c0| (c0, (c0 + strip).min(w)))
            .collect();
        let gp = SyncPtr(g.as_mut_ptr());
        strips.par_iter().for_each(|&(c0, c1)| {
            let gp = &gp;
            // SAFETY: strips cover disjoint column ranges of `g`, so no two threads write the
            // same element, and `g` outlives the parallel loop.
            let at = |r: usize, c: usize| unsafe { gp.0.add(r * w + c) };
            for c in c0..c1 {
                unsafe { *at(0, c) = if mask.floor(0, c) { NONE } else { 0 } };
            }
            for r in 1..h {
                for c in c0..c1 {
                    let up = unsafe { *at(r - 1, c) };
                    let v = match (mask.floor(r, c), up) {
                        (false, _) => 0,
                        (true, NONE) => NONE,
                        (true, u) => u + 1,
                    };
                    unsafe { *at(r, c) = v };
                }
            }
            for r in (0..h.saturating_sub(1)).rev() {
                for c in c0..c1 {
                    let down = unsafe { *at(r + 1, c) };
                    let here = unsafe { *at(r, c) };
                    let cand = if down == NONE { NONE } else { down + 1 };
                    unsafe { *at(r, c) = here.min(cand) };
                }
            }
        });
        ColumnDistances { g, width: w }
    }

    #[inline]
    fn get(&self, r: usize, c: usize) -> u32 {
        self.g[r * self.width + c]
    }

    /// Whether pixel (r, c) is at least `sqrt(min_sq)` from every non-floor pixel; scans only
    /// the columns that could be closer (exact: the EDT restricted to one pixel).
    pub(crate) fn clear(&self, r: usize, c: usize, min_sq: u64) -> bool {
        let sq = |v: u32| {
            if v == NONE {
                u64::MAX
            } else {
                (v as u64) * (v as u64)
            }
        };
        if sq(self.get(r, c)) < min_sq {
            return false;
        }
        let mut d: usize = 1;
        while ((d * d) as u64) < min_sq {
            let dd = (d * d) as u64;
            if c >= d && sq(self.get(r, c - d)).saturating_add(dd) < min_sq {
                return false;
            }
            if c + d < self.width && sq(self.get(r, c + d)).saturating_add(dd) < min_sq {
                return false;
            }
            if c < d && c + d >= self.width {
                break;
            }
            d += 1;
        }
        true
    }
}

struct SyncPtr<T>(*mut T);
// SAFETY: used only to hand disjoint sub-ranges of one buffer to rayon workers.
unsafe impl<T> Sync for SyncPtr<T> {}
unsafe impl<T> Send for SyncPtr<T> {}

/// Exact Euclidean distance transform: for each pixel, the distance to the nearest non-floor
/// pixel (0 on non-floor pixels, `f32::INFINITY` everywhere when there is none). Row-major,
/// `height x width`. Felzenszwalb & Huttenlocher, "Distance Transforms of Sampled Functions",
/// Theory of Computing 8 (2012): column distances, then a lower envelope of parabolas per row.
pub fn distance_transform(mask: &Mask<'_>) -> Vec<f32> {
    let cols = ColumnDistances::new(mask);
    let (h, w) = (mask.height, mask.width);
    let mut out = vec![0f32; h * w];
    out.par_chunks_mut(w).enumerate().for_each_init(
        || (vec![0usize; w], vec![0f64; w + 1], vec![0f64; w]),
        |(v, z, f), (r, row)| {
            for (c, fc) in f.iter_mut().enumerate() {
                let g = cols.get(r, c);
                *fc = if g == NONE {
                    f64::INFINITY
                } else {
                    (g as f64) * (g as f64)
                };
            }
            envelope_row(f, v, z, row);
        },
    );
    out
}

/// 1-D squared distance transform of `f` (infinite entries are no parabola), written as
/// distances (square roots) into `out`.
fn envelope_row(f: &[f64], v: &mut [usize], z: &mut [f64], out: &mut [f32]) {
    let n = f.len();
    let mut k: isize = -1;
    for q in 0..n {
        if !f[q].is_finite() {
            continue;
        }
        let qf = q as f64;
        loop {
            if k < 0 {
                k = 0;
                v[0] = q;
                z[0] = f64::NEG_INFINITY;
                z[1] = f64::INFINITY;
                break;
            }
            let p = v[k as usize];
            let pf = p as f64;
            let s = ((f[q] + qf * qf) - (f[p] + pf * pf)) / (2.0 * (qf - pf));
            if s <= z[k as usize] {
                k -= 1;
                continue;
            }
            k += 1;
            v[k as usize] = q;
            z[k as usize] = s;
            z[k as usize + 1] = f64::INFINITY;
            break;
        }
    }
    if k < 0 {
        out.fill(f32::INFINITY);
        return;
    }
    let mut j = 0usize;
    for (q, o) in out.iter_mut().enumerate() {
        let qf = q as f64;
        while z[j + 1] < qf {
            j += 1;
        }
        let p = v[j] as f64;
        *o = ((qf - p) * (qf - p) + f[v[j]]).sqrt() as f32;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn brute_edt(m: &[u8], h: usize, w: usize) -> Vec<f32> {
        let obstacles: Vec<(i64, i64)> = (0..h * w)
            .filter(|&i| m[i] == 0)
            .map(|i| ((i / w) as i64, (i % w) as i64))
            .collect();
        (0..h * w)
            .map(|i| {
                let (r, c) = ((i / w) as i64, (i % w) as i64);
                obstacles
                    .iter()
                    .map(|&(a, b)| (((r - a).pow(2) + (c - b).pow(2)) as f64).sqrt())
                    .fold(f64::INFINITY, f64::min) as f32
            })
            .collect()
    }

    fn lcg(seed: &mut u64) -> u64 {
        *seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        *seed >> 33
    }

    #[test]
    fn edt_matches_brute_force() {
        let mut s = 7u64;
        for trial in 0..40 {
            let h = 1 + (lcg(&mut s) % 23) as usize;
            let w = 1 + (lcg(&mut s) % 31) as usize;
            let density = 1 + (trial % 5) as u64;
            let m: Vec<u8> = (0..h * w)
                .map(|_| u8::from(lcg(&mut s) % 40 >= density))
                .collect();
            if !m.iter().any(|&v| v != 0) {
                continue;
            }
            let mask = Mask::new(&m, h, w).unwrap();
            let got = distance_transform(&mask);
            let want = brute_edt(&m, h, w);
            for i in 0..h * w {
                assert!(
                    (got[i] == want[i]) || (got[i] - want[i]).abs() < 1e-4,
                    "trial {trial} pixel {i}: {} vs {}",
                    got[i],
                    want[i]
                );
            }
            let cols = ColumnDistances::new(&mask);
            for (i, &d) in want.iter().enumerate() {
                for c2 in [0.0f64, 1.0, 2.0, 2.5, 4.0, 7.3] {
                    let sq = (c2 * c2).ceil() as u64;
                    let want_clear = (d as f64) * (d as f64) >= sq as f64 - 1e-6;
                    assert_eq!(
                        cols.clear(i / w, i % w, sq),
                        want_clear,
                        "trial {trial} pixel {i} clearance {c2}"
                    );
                    if sq > 0 {
                        assert_eq!(
                            mask.clear_disc(i / w, i % w, sq),
                            want_clear,
                            "disc: trial {trial} pixel {i} clearance {c2}"
                        );
                    }
                }
            }
        }
    }
}
