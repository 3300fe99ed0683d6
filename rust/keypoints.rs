//! Concentric TPV keypoints (paper, "Adaptations to the TPV Setting"), kept on the floor and at a
//! clearance from non-floor pixels decided exactly (see [`crate::edt`]).
//!
//! Conventions: a mask is row-major `height x width`, non-zero = floor. A point `(x, y)` has
//! x = column and y = row, pixel centres at integer coordinates; the pixel of a point is
//! `(round(y), round(x))`. Clearance is the distance between pixel centres ([`crate::edt`]).

use crate::edt::{ColumnDistances, Mask};
use crate::error::{CoreError, Result};
use rayon::prelude::*;
use std::f64::consts::PI;

/// Refuse parameters that would generate more candidate points than this (a typo guard).
const MAX_CANDIDATES: f64 = 5.0e7;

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
    let (h, w) = (mask.height(), mask.width());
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
    let (h, w) = (mask.height(), mask.width());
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
