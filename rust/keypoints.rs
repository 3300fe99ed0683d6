//! Concentric TPV keypoints (paper, "Adaptations to the TPV Setting") and the exact Euclidean
//! distance transform that enforces their clearance from non-floor pixels.
//!
//! Conventions: a mask is row-major `height x width`, non-zero = floor. A point `(x, y)` has
//! x = column and y = row, pixel centres at integer coordinates; the pixel of a point is
//! `(round(y), round(x))`. Distances are between pixel centres (as `scipy.ndimage.
//! distance_transform_edt` and OpenCV's `DIST_L2` + `DIST_MASK_PRECISE`); the space outside the
//! image is not an obstacle (the floor goes on beyond the camera's view).

use crate::error::{CoreError, Result};
use rayon::prelude::*;
use std::f64::consts::PI;

/// Vertical distance marker for "no non-floor pixel in this column".
const NONE: u32 = u32::MAX;
/// Refuse parameters that would generate more candidate points than this (a typo guard).
const MAX_CANDIDATES: f64 = 5.0e7;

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

    #[inline]
    fn floor(&self, r: usize, c: usize) -> bool {
        self.data[r * self.width + c] != 0
    }

    /// Whether every pixel at squared distance below `min_sq` from (r, c) is floor, i.e. the
    /// exact EDT at (r, c) is at least `sqrt(min_sq)`; reads one row segment per disc row.
    fn clear_disc(&self, r: usize, c: usize, min_sq: u64) -> bool {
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
struct ColumnDistances {
    g: Vec<u32>,
    width: usize,
}

impl ColumnDistances {
    fn new(mask: &Mask<'_>) -> Self {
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
    fn clear(&self, r: usize, c: usize, min_sq: u64) -> bool {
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

/// Parameters of [`concentric_keypoints`]; see the Python docstring for their meaning.
#[derive(Clone, Debug)]
pub struct RingParams {
    /// Robot position (x = column, y = row) in pixels; label 0.
    pub center: [f64; 2],
    /// Radius step between rings (pixels, or floor units with a homography).
    pub ring_spacing: f64,
    /// Wanted spacing between neighbours on a ring (default `ring_spacing`).
    pub point_spacing: Option<f64>,
    /// Largest ring radius (default: the whole image / the whole visible floor).
    pub max_radius: Option<f64>,
    /// Minimum distance in pixels from any non-floor pixel.
    pub clearance: f64,
    /// Angle of the first point of every ring, radians.
    pub start_angle: f64,
    /// Row-major 3x3 image pixel -> floor plane homography: lay the rings on the floor.
    pub floor_homography: Option<[f64; 9]>,
}

/// Kept keypoints in label order (label of entry i is i + 1).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Keypoints {
    /// Image position (x, y) of each point.
    pub xy: Vec<[f32; 2]>,
    /// 1-based ring of each point.
    pub ring: Vec<i32>,
    /// Angle of each point (image frame, or floor frame with a homography).
    pub angle: Vec<f32>,
    /// Floor coordinates of each point, with a homography.
    pub floor_xy: Option<Vec<[f32; 2]>>,
}

fn finite(arg: &'static str, v: f64) -> Result<f64> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(CoreError::invalid(arg, format!("must be finite, got {v}")))
    }
}

fn positive(arg: &'static str, v: f64) -> Result<f64> {
    let v = finite(arg, v)?;
    if v > 0.0 {
        Ok(v)
    } else {
        Err(CoreError::invalid(arg, format!("must be > 0, got {v}")))
    }
}

/// The pixel of a point, when it lies inside the image.
#[inline]
fn pixel_of(x: f64, y: f64, h: usize, w: usize) -> Option<(usize, usize)> {
    let (c, r) = ((x + 0.5).floor(), (y + 0.5).floor());
    if c >= 0.0 && r >= 0.0 && (c as usize) < w && (r as usize) < h {
        Some((r as usize, c as usize))
    } else {
        None
    }
}

/// Number of equally spaced points on a ring of radius `r` whose arc spacing is closest to
/// `spacing`, reduced when needed so that neighbours (straight-line, as seen in the image) are
/// never closer than `0.9 * spacing`.
pub fn points_on_ring(r: f64, spacing: f64) -> usize {
    let x = 2.0 * PI * r / spacing;
    let n0 = (x.floor() as usize).max(1);
    let n1 = n0 + 1;
    let arc = |n: usize| 2.0 * PI * r / n as f64;
    let mut n = if (arc(n1) - spacing).abs() < (arc(n0) - spacing).abs() {
        n1
    } else {
        n0
    };
    while n >= 2 && 2.0 * r * (PI / n as f64).sin() < 0.9 * spacing {
        n -= 1;
    }
    n
}

/// Projective map of a point by a row-major 3x3 matrix: (x', y', w').
#[inline]
fn project(m: &[f64; 9], x: f64, y: f64) -> (f64, f64, f64) {
    let w = m[6] * x + m[7] * y + m[8];
    (
        (m[0] * x + m[1] * y + m[2]),
        (m[3] * x + m[4] * y + m[5]),
        w,
    )
}

fn invert3(m: &[f64; 9]) -> Option<[f64; 9]> {
    let det = m[0] * (m[4] * m[8] - m[5] * m[7]) - m[1] * (m[3] * m[8] - m[5] * m[6])
        + m[2] * (m[3] * m[7] - m[4] * m[6]);
    let scale = m.iter().fold(0f64, |a, &v| a.max(v.abs()));
    if !det.is_finite() || scale == 0.0 || det.abs() <= 1e-12 * scale.powi(3) {
        return None;
    }
    let inv = [
        (m[4] * m[8] - m[5] * m[7]) / det,
        (m[2] * m[7] - m[1] * m[8]) / det,
        (m[1] * m[5] - m[2] * m[4]) / det,
        (m[5] * m[6] - m[3] * m[8]) / det,
        (m[0] * m[8] - m[2] * m[6]) / det,
        (m[2] * m[3] - m[0] * m[5]) / det,
        (m[3] * m[7] - m[4] * m[6]) / det,
        (m[1] * m[6] - m[0] * m[7]) / det,
        (m[0] * m[4] - m[1] * m[3]) / det,
    ];
    Some(inv)
}

/// Concentric rings of keypoints around `params.center`, filtered by the floor mask and the
/// clearance; see the module docs for the pixel conventions.
pub fn concentric_keypoints(mask: &Mask<'_>, params: &RingParams) -> Result<Keypoints> {
    let (h, w) = (mask.height, mask.width);
    let [cx, cy] = params.center;
    finite("center", cx)?;
    finite("center", cy)?;
    if pixel_of(cx, cy, h, w).is_none() {
        return Err(CoreError::invalid(
            "center",
            format!("({cx}, {cy}) is outside the {w} x {h} image"),
        ));
    }
    let ring_spacing = positive("ring_spacing", params.ring_spacing)?;
    let point_spacing = match params.point_spacing {
        Some(v) => positive("point_spacing", v)?,
        None => ring_spacing,
    };
    let clearance = finite("clearance", params.clearance)?;
    if clearance < 0.0 {
        return Err(CoreError::invalid(
            "clearance",
            format!("must be >= 0, got {clearance}"),
        ));
    }
    // Reduced first, so that a huge start angle cannot make neighbours coincide in f64.
    let start_angle = finite("start_angle", params.start_angle)?.rem_euclid(2.0 * PI);
    let max_radius = params
        .max_radius
        .map(|v| positive("max_radius", v))
        .transpose()?;

    // Image mode: the identity; floor mode: image -> floor and back.
    let floor = match &params.floor_homography {
        None => None,
        Some(hm) => {
            for &v in hm {
                finite("floor_homography", v)?;
            }
            let inv = invert3(hm).ok_or_else(|| {
                CoreError::invalid("floor_homography", "is singular (not invertible)")
            })?;
            let (fx, fy, fw) = project(hm, cx, cy);
            if fw.abs() < 1e-12 {
                return Err(CoreError::invalid(
                    "floor_homography",
                    "maps the center to infinity (center on the horizon)",
                ));
            }
            let (fx, fy) = (fx / fw, fy / fw);
            // Points in front of the camera map back with the sign of the center's w.
            let (_, _, back_w) = project(&inv, fx, fy);
            Some((*hm, inv, [fx, fy], back_w.signum()))
        }
    };

    let radius = match (max_radius, &floor) {
        (Some(r), _) => r,
        (None, None) => {
            let corners = [(0.0, 0.0), (w as f64 - 1.0, 0.0), (0.0, h as f64 - 1.0)];
            corners
                .iter()
                .chain(std::iter::once(&(w as f64 - 1.0, h as f64 - 1.0)))
                .map(|&(x, y)| ((x - cx).powi(2) + (y - cy).powi(2)).sqrt())
                .fold(0.0, f64::max)
        }
        (None, Some((hm, _, c, _))) => farthest_floor_point(mask, hm, *c),
    };
    let rings = (radius / ring_spacing + 1e-9).floor() as usize;
    let estimate = PI * radius * radius / (ring_spacing * point_spacing) + rings as f64;
    if estimate > MAX_CANDIDATES {
        return Err(CoreError::invalid(
            "ring_spacing",
            format!(
                "with point_spacing {point_spacing} and radius {radius:.1} gives about \
                 {estimate:.0} candidate points (more than {MAX_CANDIDATES:.0}); use larger \
                 spacings or a max_radius"
            ),
        ));
    }

    let min_sq = (clearance * clearance).ceil() as u64;
    // The clearance test of a point is the exact EDT thresholded at that point. Scanning the
    // disc around each candidate (one vectorised row segment per disc row) is much cheaper
    // than the whole transform unless the discs are huge; both are exact.
    let reach = (min_sq as f64).sqrt();
    let disc_cost = estimate * (2.0 * reach + 1.0) * (1.0 + reach / 16.0);
    let cols = (min_sq > 0 && disc_cost > 4.0 * (h * w) as f64).then(|| ColumnDistances::new(mask));
    let mut out = Keypoints {
        floor_xy: floor.as_ref().map(|_| Vec::new()),
        ..Keypoints::default()
    };
    for j in 1..=rings {
        let r = j as f64 * ring_spacing;
        let n = points_on_ring(r, point_spacing);
        for k in 0..n {
            let a = start_angle + 2.0 * PI * k as f64 / n as f64;
            let (px, py, fxy) = match &floor {
                None => (cx + r * a.cos(), cy + r * a.sin(), None),
                Some((_, inv, c, sign)) => {
                    let (fx, fy) = (c[0] + r * a.cos(), c[1] + r * a.sin());
                    let (x, y, wv) = project(inv, fx, fy);
                    if wv.signum() != *sign || wv.abs() < 1e-12 {
                        continue; // behind the camera
                    }
                    (x / wv, y / wv, Some([fx as f32, fy as f32]))
                }
            };
            let Some((row, col)) = pixel_of(px, py, h, w) else {
                continue;
            };
            if !mask.floor(row, col) {
                continue;
            }
            let clear = match &cols {
                _ if min_sq == 0 => true,
                Some(cd) => cd.clear(row, col, min_sq),
                None => mask.clear_disc(row, col, min_sq),
            };
            if !clear {
                continue;
            }
            out.xy.push([px as f32, py as f32]);
            out.ring.push(j as i32);
            out.angle.push(a as f32);
            if let (Some(v), Some(f)) = (out.floor_xy.as_mut(), fxy) {
                v.push(f);
            }
        }
    }
    Ok(out)
}

/// Largest floor distance from `c` to a floor pixel in front of the camera; the maximum of a
/// distance over a region is on its boundary, so only boundary pixels are mapped.
fn farthest_floor_point(mask: &Mask<'_>, hm: &[f64; 9], c: [f64; 2]) -> f64 {
    let (h, w) = (mask.height, mask.width);
    // Image points in front of the camera map to the floor with the sign of the center's w.
    let inv = invert3(hm).expect("checked invertible");
    let (cx, cy, cw) = project(&inv, c[0], c[1]);
    let sign = project(hm, cx / cw, cy / cw).2.signum();
    (0..h)
        .into_par_iter()
        .map(|r| {
            let mut best = 0f64;
            for col in 0..w {
                if !mask.floor(r, col) {
                    continue;
                }
                let edge = r == 0
                    || col == 0
                    || r + 1 == h
                    || col + 1 == w
                    || !mask.floor(r - 1, col)
                    || !mask.floor(r + 1, col)
                    || !mask.floor(r, col - 1)
                    || !mask.floor(r, col + 1);
                if !edge {
                    continue;
                }
                let (x, y, wv) = project(hm, col as f64, r as f64);
                if wv.abs() < 1e-12 || wv.signum() != sign {
                    continue;
                }
                let d = ((x / wv - c[0]).powi(2) + (y / wv - c[1]).powi(2)).sqrt();
                if d.is_finite() {
                    best = best.max(d);
                }
            }
            best
        })
        .reduce(|| 0.0, f64::max)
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

    #[test]
    fn ring_counts_respect_spacing() {
        for r10 in 1..2000 {
            let r = r10 as f64 * 0.37;
            for &sp in &[1.0, 3.0, 10.0, 45.0] {
                let n = points_on_ring(r, sp);
                assert!(n >= 1);
                if n >= 2 {
                    assert!(2.0 * r * (PI / n as f64).sin() >= 0.9 * sp - 1e-9);
                }
            }
        }
    }

    #[test]
    fn full_floor_rings_are_exact() {
        let (h, w) = (200usize, 300usize);
        let m = vec![1u8; h * w];
        let mask = Mask::new(&m, h, w).unwrap();
        let p = RingParams {
            center: [150.0, 100.0],
            ring_spacing: 20.0,
            point_spacing: None,
            max_radius: Some(60.0),
            clearance: 0.0,
            start_angle: 0.0,
            floor_homography: None,
        };
        let k = concentric_keypoints(&mask, &p).unwrap();
        let per_ring: Vec<usize> = (1..=3)
            .map(|j| k.ring.iter().filter(|&&r| r == j).count())
            .collect();
        assert_eq!(
            per_ring,
            vec![
                points_on_ring(20.0, 20.0),
                points_on_ring(40.0, 20.0),
                points_on_ring(60.0, 20.0)
            ]
        );
        for (xy, &ring) in k.xy.iter().zip(&k.ring) {
            let rad = ((xy[0] as f64 - 150.0).powi(2) + (xy[1] as f64 - 100.0).powi(2)).sqrt();
            assert!((rad - 20.0 * ring as f64).abs() < 1e-3);
        }
    }

    #[test]
    fn bad_arguments_name_themselves() {
        let m = vec![1u8; 100];
        let mask = Mask::new(&m, 10, 10).unwrap();
        let base = RingParams {
            center: [5.0, 5.0],
            ring_spacing: 2.0,
            point_spacing: None,
            max_radius: None,
            clearance: 0.0,
            start_angle: 0.0,
            floor_homography: None,
        };
        let cases: Vec<(RingParams, &str)> = vec![
            (
                RingParams {
                    center: [f64::NAN, 1.0],
                    ..base.clone()
                },
                "center",
            ),
            (
                RingParams {
                    center: [10.0, 1.0],
                    ..base.clone()
                },
                "center",
            ),
            (
                RingParams {
                    ring_spacing: -1.0,
                    ..base.clone()
                },
                "ring_spacing",
            ),
            (
                RingParams {
                    point_spacing: Some(0.0),
                    ..base.clone()
                },
                "point_spacing",
            ),
            (
                RingParams {
                    clearance: -1.0,
                    ..base.clone()
                },
                "clearance",
            ),
            (
                RingParams {
                    max_radius: Some(f64::INFINITY),
                    ..base.clone()
                },
                "max_radius",
            ),
            (
                RingParams {
                    floor_homography: Some([0.0; 9]),
                    ..base.clone()
                },
                "floor_homography",
            ),
            (
                RingParams {
                    ring_spacing: 1e-4,
                    ..base.clone()
                },
                "ring_spacing",
            ),
        ];
        for (p, arg) in cases {
            let e = concentric_keypoints(&mask, &p).unwrap_err();
            assert_eq!(e.arg(), arg, "{e}");
        }
        assert_eq!(Mask::new(&[0u8; 4], 2, 2).unwrap_err().arg(), "floor_mask");
        assert_eq!(Mask::new(&[], 0, 2).unwrap_err().arg(), "floor_mask");
    }
}
