//! Geodesic cost-to-go on the floor: the shortest-path length from every pixel to a goal through
//! passable floor, in pixels or (with an image -> floor homography) in floor units.
//!
//! Conventions are those of [`crate::edt`] and [`crate::keypoints`]: a mask is row-major
//! `height x width`, non-zero = floor; a point `(x, y)` has x = column, y = row, pixel centres at
//! integer coordinates, and the pixel of a point is `(round(y), round(x))`.
//!
//! **Passable.** A pixel is passable when it is floor and, for `clearance > 0`, at least
//! `clearance` from every obstacle: the distance from its centre to the centre of the nearest
//! non-floor pixel that borders the floor (8-adjacent to a floor pixel), in pixels or between
//! the floor points the homography maps the centres to. In pixels this is exactly the Euclidean
//! distance transform of [`crate::edt`] (a non-floor pixel away from the border always has a
//! neighbour that is strictly nearer, so the nearest one borders the floor); the space outside
//! the image is not an obstacle. It is computed by rasterising, for every border pixel, the set
//! of pixels nearer than `clearance` (a disc; with a homography the conic that is the image of
//! the floor disc, solved row by row), so no whole transform is needed.
//!
//! **Graph.** Passable pixels, joined by the moves of a stencil: the 8 neighbours and the 8
//! knight moves everywhere, plus the 16 moves (3, 2) and (4, 3) up to symmetry between pixels
//! that are both near non-passable ones (not *interior*: some pixel within max-norm 4 is not
//! passable). A move is allowed only when every pixel whose closed square the straight move meets
//! is passable (no corner cutting), and costs the distance between the two pixel centres (in
//! floor units: between their floor points; floor units add the thin pixels' moves below).
//! Reachable pixels are exactly the 4-connected component of passable pixels that holds the
//! goal; the others are infinite.
//!
//! **Error bound.** Every move is a straight segment that meets only passable pixels, so the
//! result is never below the *any-angle distance*: the shortest polyline through pixel centres
//! whose segments meet only passable pixels (the reference the tests compare with, written as a
//! visibility graph). In pixels it is at most 6.1 % above it, and 2.75 % on open floor:
//! - open floor: the largest angle between neighbouring moves is atan(1/2), so a straight
//!   segment is followed within 1 / cos(atan(1/2) / 2) - 1 = 2.75 %;
//! - a corridor that is exactly the pixels a segment meets: with all 32 moves the worst
//!   direction is (5, 4), 4.77 % (every segment up to 64 pixels is checked by a test below;
//!   a multiple of a segment is a chain of it);
//! - in general each segment of the reference is followed within 4.77 % by 32-move paths inside
//!   its pixels, and where such a path takes a long move at an interior pixel the move is
//!   replaced by knight + diagonal moves inside that pixel's free square, at most 1.29 % longer:
//!   1.0477 * 1.0129 = 1.0612.
//!
//! **Floor units.** A homography stretches image directions unevenly (the far floor is
//! foreshortened), which widens the floor angles between neighbouring moves. The stencil is
//! therefore refined (Stern-Brocot mediants of neighbouring moves, up to 8 pixels long) until
//! neighbouring moves are at most atan(1/2) apart on the floor at sampled passable pixels, and
//! every pixel takes every move: on open floor the bound stays 2.75 % up to the map's curvature
//! over one move, for anisotropy (ratio of the Jacobian's singular values) up to about 4. Where
//! the passable floor is at least 2 pixels thick (every passable pixel in a 2 x 2 passable
//! block) the tests find at most 4.5 % and check 6.1 % (anisotropy up to 3).
//!
//! **Thin floor (floor units).** In a corridor a single pixel wide only short moves fit, and
//! anisotropy makes them poor (the stencil alone: 10 %, 17 % and 34 % at anisotropy 1.5, 2
//! and 3). So a *thin* pixel (passable, in no 2 x 2 passable block) also moves straight to
//! every other thin pixel within [`THIN_RADIUS`] (40 pixels) whose segment meets only passable
//! pixels, none of them *open* (its 5 x 5 block passable: across open floor the stencil does
//! as well), at the floor distance between the centres ([`thin_moves`]; stored at both ends,
//! so the graph stays undirected; the sweeps and Dijkstra both use them). In a straight
//! corridor this is the straight segment wherever the corridor's period fits in the radius;
//! longer periods are followed by chords between pixel centres within 0.71 pixels of the line.
//! Measured over every primitive corridor direction up to 40 pixels (both axes' order, the
//! anisotropy along 8 directions): at most 1.0 %, 1.8 % and 3.9 % at anisotropy 1.5, 2 and 3
//! (the worst direction is (31, 29), whose period exceeds the radius); random masks full of
//! single-pixel corridors and necks under cameras (anisotropy up to about 3) or stretches of up
//! to 3 along an image axis: at most 5.3 % (3000 masks; the tests check 8 %). The range
//! is anisotropy <= 3. Cameras beyond it hold the bound too in what was sampled: rays down to
//! 4 degrees over the floor and roll up to 35 degrees (anisotropy up to about 7, stretched
//! along oblique image directions where rolled), random masks of 5-24 pixels, thick and thin:
//! at most 5.3 % in 3000 (a test checks 8 %). Not covered: an affine stretch up to 3 along an
//! oblique direction (no camera above the floor produced one in that sample) can make a short
//! path squeezed between obstacle corners at both of its ends (thick or thin floor: the
//! stencil's short moves are all that fit there) up to about 13 % long (1 to 4 random masks of
//! 5-16 pixels in 1000 under such a stretch, 8.8 % at most in another 1500); thin moves do not
//! change that.
//! Work: one scan of a precomputed tree of the rays within the radius ([`ray_tree`]) per thin
//! pixel, skipping a ray's rest at its first blocked or open pixel, so a corridor costs about
//! its visible length and open floor nothing; moves the graph has at the same cost (stencil
//! moves, collinear multiples) are not stored. Masks with no thin pixel (and pixel units)
//! build no extra moves and give the same result as before.
//!
//! **Solver.** The distances are the fixed point of `d(u) = min over moves (d(v) + cost)`,
//! reached by Gauss-Seidel sweeps over the rows (see [`sweeps`]), which read memory in order
//! and vectorise; a scene settles in a few sweeps. A maze that needs more than [`MAX_SWEEPS`]
//! falls back to Dijkstra on the same graph ([`dijkstra`]: a ring of unit buckets in pixels, a
//! radix heap in floor units). Both are exact on the graph and agree (a test). A sweep pulls
//! only the columns of a row that may change: each row keeps, per direction, the span of
//! columns whose moves reach a pixel that got shorter since ([`mark_sources`]; a row with thin
//! pixels' moves is marked when any row those moves reach changed), and the sweeps stop when
//! no span is left. In floor units every row has, per move, a bit mask of the columns that may
//! take it ([`MoveBits`], built once: passable and no corner cut), so every pixel, near
//! obstacles too, is pulled in vector lanes (16 with AVX-512, 8 with AVX2) with the mask as
//! the lane mask; a pull starts from the pixel's own distance and takes a move's square root
//! only where the squared cost
//! shows that the move may be shorter ([`pull_floor_avx512`], [`pull_floor_avx2`]), so settled
//! pixels cost no square roots; the along-row passes scan for the first pixel they change.
//! Every shortcut computes the same float operations as the plain loops (tests compare every
//! path bit for bit), so the result is the same on every path and machine.

use crate::edt::Mask;
use crate::error::{CoreError, Result};
use rayon::prelude::*;

/// The large per-call buffers (a few per pixel: floor points, distances, flags, move masks),
/// pooled between calls as the MMR engine's scratch is: a 1080p call in floor units needs
/// ~45 MB of them, and fresh allocations this large are returned to the system when freed, so
/// every call paid a page fault per 4 KiB again (about a quarter of a floor-units call on the
/// development VM). Buffers under [`pool::MIN_BYTES`] are not kept; at most [`pool::MAX_BYTES`]
/// are, in all. A buffer from the pool is filled like a new one: reuse changes no result.
mod pool {
    use rayon::prelude::*;
    use std::sync::Mutex;

    /// Smaller buffers come from the allocator's own free lists: not worth keeping.
    pub(super) const MIN_BYTES: usize = 1 << 20;
    /// Most bytes the pool keeps between calls (a 4K mask's buffers fit).
    pub(super) const MAX_BYTES: usize = 256 << 20;
    /// Fills of at least this many elements run on rayon's threads.
    const PAR_FILL: usize = 1 << 18;

    pub(super) struct Pool {
        f32s: Vec<Vec<f32>>,
        u8s: Vec<Vec<u8>>,
        u64s: Vec<Vec<u64>>,
        i32s: Vec<Vec<i32>>,
        bytes: usize,
    }

    static POOL: Mutex<Pool> = Mutex::new(Pool {
        f32s: Vec::new(),
        u8s: Vec::new(),
        u64s: Vec::new(),
        i32s: Vec::new(),
        bytes: 0,
    });

    /// An element type the pool keeps buffers of.
    pub(super) trait Pooled: Copy + Send + Sync + 'static {
        fn list(p: &mut Pool) -> &mut Vec<Vec<Self>>;
    }
    macro_rules! pooled {
        ($t:ty, $f:ident) => {
            impl Pooled for $t {
                fn list(p: &mut Pool) -> &mut Vec<Vec<$t>> {
                    &mut p.$f
                }
            }
        };
    }
    pooled!(f32, f32s);
    pooled!(u8, u8s);
    pooled!(u64, u64s);
    pooled!(i32, i32s);

    /// `n` copies of `fill`, in a pooled buffer where one is kept (the smallest that holds `n`,
    /// else the largest).
    pub(super) fn take<T: Pooled>(n: usize, fill: T) -> Vec<T> {
        let size = std::mem::size_of::<T>();
        let mut v = POOL
            .lock()
            .ok()
            .and_then(|mut p| {
                let list = T::list(&mut p);
                let fits = (0..list.len())
                    .filter(|&i| list[i].capacity() >= n)
                    .min_by_key(|&i| list[i].capacity());
                let i = fits.or_else(|| (0..list.len()).max_by_key(|&i| list[i].capacity()))?;
                let v = list.swap_remove(i);
                p.bytes -= v.capacity() * size;
                Some(v)
            })
            .unwrap_or_default();
        v.clear();
        if n < PAR_FILL {
            v.resize(n, fill);
        } else {
            v.par_extend(rayon::iter::repeat_n(fill, n));
        }
        v
    }

    /// Keeps `v` for a later [`take`] (or frees it: small, or the pool is full).
    pub(super) fn give<T: Pooled>(v: Vec<T>) {
        let bytes = v.capacity() * std::mem::size_of::<T>();
        if bytes < MIN_BYTES {
            return;
        }
        if let Ok(mut p) = POOL.lock() {
            if p.bytes + bytes <= MAX_BYTES {
                p.bytes += bytes;
                T::list(&mut p).push(v);
            }
        }
    }

    /// Bytes the pool holds now.
    #[cfg(test)]
    pub(super) fn held() -> usize {
        POOL.lock().map_or(0, |p| p.bytes)
    }
}

/// Moves of the pixel stencil, one per octant family: (1, 0), (1, 1), knights, (3, 2), (4, 3).
const BASE_MOVES: [(i32, i32); 5] = [(1, 0), (1, 1), (2, 1), (3, 2), (4, 3)];

/// Longest move (max-norm, pixels) the floor-units refinement may add.
const MAX_REFINED_NORM: i32 = 8;

/// Largest floor angle between neighbouring moves the refinement aims for: the pixel stencil's
/// own, atan(1/2), plus slack so that a similarity (no anisotropy) adds no move.
const MAX_GAP_RAD: f64 = 0.4637 + 1e-4;

/// Parameters of [`geodesic_distance`]; see the Python docstring for their meaning.
#[derive(Clone, Debug)]
pub struct GeodesicParams {
    /// Goal position (x = column, y = row), pixels; distance 0 at its pixel's centre.
    pub goal: [f64; 2],
    /// Minimum clearance of a passable pixel (pixels, or floor units with a homography).
    pub clearance: f64,
    /// Row-major 3x3 image pixel -> floor plane homography: measure in floor units.
    pub floor_homography: Option<[f64; 9]>,
}

/// One move of the stencil, with what it needs on the padded grid.
struct Move {
    /// Position in the graph's moves.
    k: usize,
    /// Columns right (negative: left).
    dx: i32,
    /// Rows down (negative: up).
    dy: i32,
    /// Not one of the moves an interior pixel uses.
    long: bool,
    /// Index offset of the destination.
    off: isize,
    /// Cost in pixels (unused in floor units, where it depends on the pixel).
    cost: f32,
    /// Index offsets of every pixel (origin excluded, destination included) whose closed square
    /// the move's segment meets.
    los: Vec<isize>,
}

/// The moves of `dirs` on a padded grid `wp` wide; the moves from index `short` on are `long`.
fn build_moves(dirs: &[(i32, i32)], short: usize, wp: usize) -> Vec<Move> {
    dirs.iter()
        .enumerate()
        .map(|(k, &(dx, dy))| Move {
            k,
            dx,
            dy,
            long: k >= short,
            off: dy as isize * wp as isize + dx as isize,
            cost: ((dx * dx + dy * dy) as f64).sqrt() as f32,
            los: segment_pixels(dx, dy)
                .into_iter()
                .map(|(i, j)| j as isize * wp as isize + i as isize)
                .collect(),
        })
        .collect()
}

/// The image -> floor map with the side of the horizon the goal is on.
struct FloorMap {
    h: [f64; 9],
    /// Sign of the homogeneous w of the goal: pixels with the other sign are behind the camera.
    side: f64,
}

impl FloorMap {
    /// Floor point of pixel centre (x, y), when it is in front of the camera (the goal's side
    /// of the horizon) and finite.
    #[inline]
    fn map(&self, x: f64, y: f64) -> Option<[f64; 2]> {
        let m = &self.h;
        let w = m[6] * x + m[7] * y + m[8];
        if w * self.side <= 0.0 {
            return None;
        }
        let fx = (m[0] * x + m[1] * y + m[2]) / w;
        let fy = (m[3] * x + m[4] * y + m[5]) / w;
        (fx.is_finite() && fy.is_finite()).then_some([fx, fy])
    }

    /// Jacobian (row-major 2x2: d(fx, fy) / d(x, y)) at pixel centre (x, y).
    fn jacobian(&self, x: f64, y: f64) -> [f64; 4] {
        let m = &self.h;
        let u = m[0] * x + m[1] * y + m[2];
        let v = m[3] * x + m[4] * y + m[5];
        let w = m[6] * x + m[7] * y + m[8];
        let w2 = w * w;
        [
            (m[0] * w - u * m[6]) / w2,
            (m[1] * w - u * m[7]) / w2,
            (m[3] * w - v * m[6]) / w2,
            (m[4] * w - v * m[7]) / w2,
        ]
    }
}

fn finite(arg: &'static str, v: f64) -> Result<f64> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(CoreError::invalid(arg, format!("must be finite, got {v}")))
    }
}

/// The pixel (row, column) of a point, when it lies inside the image.
fn pixel_of(x: f64, y: f64, h: usize, w: usize) -> Option<(usize, usize)> {
    let (c, r) = ((x + 0.5).floor(), (y + 0.5).floor());
    (c >= 0.0 && r >= 0.0 && (c as usize) < w && (r as usize) < h)
        .then_some((r as usize, c as usize))
}

/// Refuses a singular homography (determinant negligible against the entries' scale).
fn check_invertible(m: &[f64; 9]) -> Result<()> {
    let det = m[0] * (m[4] * m[8] - m[5] * m[7]) - m[1] * (m[3] * m[8] - m[5] * m[6])
        + m[2] * (m[3] * m[7] - m[4] * m[6]);
    let scale = m.iter().fold(0f64, |a, &v| a.max(v.abs()));
    if !det.is_finite() || scale == 0.0 || det.abs() <= 1e-12 * scale.powi(3) {
        return Err(CoreError::invalid(
            "floor_homography",
            "is singular (not invertible)",
        ));
    }
    Ok(())
}

/// Shortest-path length from every pixel to the goal through passable floor (row-major
/// `height x width`, `f32::INFINITY` where the goal cannot be reached); see the module docs for
/// the definitions and the error bound.
pub fn geodesic_distance(mask: &Mask<'_>, params: &GeodesicParams) -> Result<Vec<f32>> {
    let (h, w) = (mask.height(), mask.width());
    let [gx, gy] = params.goal;
    finite("goal_xy", gx)?;
    finite("goal_xy", gy)?;
    let (gr, gc) = pixel_of(gx, gy, h, w).ok_or_else(|| {
        CoreError::invalid(
            "goal_xy",
            format!("({gx}, {gy}) is outside the {w} x {h} image"),
        )
    })?;
    if !mask.floor(gr, gc) {
        return Err(CoreError::invalid(
            "goal_xy",
            format!("({gx}, {gy}) is not on the floor (its pixel is non-floor in floor_mask)"),
        ));
    }
    let clearance = finite("clearance", params.clearance)?;
    if clearance < 0.0 {
        return Err(CoreError::invalid(
            "clearance",
            format!("must be >= 0, got {clearance}"),
        ));
    }
    let map = match &params.floor_homography {
        None => None,
        Some(hm) => {
            for &v in hm {
                finite("floor_homography", v)?;
            }
            check_invertible(hm)?;
            let gw = hm[6] * gc as f64 + hm[7] * gr as f64 + hm[8];
            let scale = hm.iter().fold(0f64, |a, &v| a.max(v.abs()));
            if gw.abs() <= 1e-12 * scale {
                return Err(CoreError::invalid(
                    "floor_homography",
                    "maps the goal to infinity (the goal is on the horizon)",
                ));
            }
            let fm = FloorMap {
                h: *hm,
                side: gw.signum(),
            };
            if fm.map(gc as f64, gr as f64).is_none() {
                return Err(CoreError::invalid(
                    "floor_homography",
                    "maps the goal to a non-finite floor point",
                ));
            }
            // Laid out for the longest refined move (the padding the stencil most often needs).
            let pts =
                floor_points_checked(mask, &fm, [gc as f64, gr as f64], MAX_REFINED_NORM as usize)?;
            Some((fm, pts))
        }
    };
    let (map, pts) = match map {
        Some((fm, pts)) => (Some(fm), Some(pts)),
        None => (None, None),
    };

    let blocked = blocked_by_clearance(mask, clearance, map.as_ref());
    let passable_at =
        |r: usize, c: usize| mask.floor(r, c) && blocked.as_ref().is_none_or(|b| b[r * w + c] == 0);
    if !passable_at(gr, gc) {
        return Err(CoreError::invalid(
            "goal_xy",
            format!(
                "({gx}, {gy}) is on the floor but closer than clearance {clearance} to a \
                 non-floor pixel, so it is not passable floor"
            ),
        ));
    }
    let mut dirs = match &map {
        None => pixel_stencil(),
        Some(fm) => refined_stencil(mask, fm, &passable_at),
    };
    // By length, so that the short moves come first (the ones an interior pixel uses in pixels).
    dirs.sort_by_key(|&(dx, dy)| dx * dx + dy * dy);
    let short = dirs
        .iter()
        .filter(|&&(dx, dy)| dx * dx + dy * dy <= 5)
        .count();
    // The moves decide the padding: the grid gets a border of non-passable pixels as wide as
    // the longest move, so that no move leaves the array.
    let pad = dirs
        .iter()
        .map(|&(dx, dy)| dx.abs().max(dy.abs()))
        .max()
        .unwrap_or(1) as usize;
    let (hp, wp) = (h + 2 * pad, w + 2 * pad);
    if hp.checked_mul(wp).is_none_or(|n| n >= u32::MAX as usize) {
        return Err(CoreError::invalid(
            "floor_mask",
            format!("is too large ({h} x {w}) for 32-bit pixel indices"),
        ));
    }
    let mut passable = pool::take(hp * wp, 0u8);
    passable
        .par_chunks_mut(wp)
        .enumerate()
        .skip(pad)
        .take(h)
        .for_each(|(rp, row)| {
            let r = rp - pad;
            let dst = &mut row[pad..pad + w];
            for (c, o) in dst.iter_mut().enumerate() {
                *o = u8::from(mask.floor(r, c));
            }
            if let Some(b) = &blocked {
                for (o, &x) in dst.iter_mut().zip(&b[r * w..(r + 1) * w]) {
                    *o &= u8::from(x == 0);
                }
            }
        });
    let coords = pts.map(|(xs, ys)| {
        let from = MAX_REFINED_NORM as usize;
        (repad(xs, h, w, from, pad), repad(ys, h, w, from, pad))
    });
    // In floor units every move is worth trying from an interior pixel (the refinement added
    // them for the open floor).
    let short = if map.is_some() { dirs.len() } else { short };
    let moves = build_moves(&dirs, short, wp);
    let interior = interior_flags(&passable, hp, wp, pad);
    let extra = coords
        .as_ref()
        .and_then(|(xs, ys)| thin_moves(&passable, &interior, hp, wp, pad, xs, ys, &dirs));
    let move_bits = coords
        .is_some()
        .then(|| MoveBits::build(&passable, &interior, h, w, pad, &moves));
    let graph = Graph {
        h,
        w,
        wp,
        pad,
        passable,
        interior,
        short,
        moves,
        coords,
        extra,
        move_bits,
    };
    let goal = (gr + pad) * wp + gc + pad;
    // On one of rayon's threads, so that the many small joins of the sweeps (a few per row)
    // are cheap work-stealing joins, not a sleep and wake-up of the calling thread each.
    let dist = rayon::scope(|_| sweeps(&graph, goal)).unwrap_or_else(|| dijkstra(&graph, goal));
    let mut out = vec![0f32; h * w];
    out.par_chunks_mut(w).enumerate().for_each(|(r, row)| {
        let src = (r + pad) * wp + pad;
        row.copy_from_slice(&dist[src..src + w]);
    });
    pool::give(dist);
    graph.give_back();
    if let Some(b) = blocked {
        pool::give(b);
    }
    Ok(out)
}

/// The 32 moves of the pixel stencil (every sign and axis swap of [`BASE_MOVES`]), sorted by
/// angle.
fn pixel_stencil() -> Vec<(i32, i32)> {
    let mut out: Vec<(i32, i32)> = Vec::new();
    for &(a, b) in &BASE_MOVES {
        for (x, y) in [(a, b), (b, a)] {
            for sx in [1, -1] {
                for sy in [1, -1] {
                    let m = (sx * x, sy * y);
                    if !out.contains(&m) {
                        out.push(m);
                    }
                }
            }
        }
    }
    sort_by_angle(&mut out);
    out
}

fn sort_by_angle(v: &mut [(i32, i32)]) {
    let key = |&(x, y): &(i32, i32)| (y as f64).atan2(x as f64).rem_euclid(std::f64::consts::TAU);
    v.sort_by(|a, b| key(a).total_cmp(&key(b)));
}

/// The pixel stencil refined for the floor metric: while two neighbouring moves are more than
/// [`MAX_GAP_RAD`] apart on the floor at some sampled passable pixel, their mediant (the next
/// Stern-Brocot direction between them) is inserted, up to [`MAX_REFINED_NORM`] pixels long.
fn refined_stencil(
    mask: &Mask<'_>,
    fm: &FloorMap,
    passable_at: &(dyn Fn(usize, usize) -> bool + Sync),
) -> Vec<(i32, i32)> {
    let (h, w) = (mask.height(), mask.width());
    // About 64 x 64 samples over the image, kept where passable.
    let stride = (h.max(w) / 64).max(1);
    let mut jac: Vec<[f64; 4]> = Vec::new();
    for r in (0..h).step_by(stride) {
        for c in (0..w).step_by(stride) {
            if passable_at(r, c) {
                jac.push(fm.jacobian(c as f64, r as f64));
            }
        }
    }
    let cos_max = MAX_GAP_RAD.cos();
    let too_far = |a: (i32, i32), b: (i32, i32)| {
        jac.iter().any(|j| {
            let pa = [
                j[0] * a.0 as f64 + j[1] * a.1 as f64,
                j[2] * a.0 as f64 + j[3] * a.1 as f64,
            ];
            let pb = [
                j[0] * b.0 as f64 + j[1] * b.1 as f64,
                j[2] * b.0 as f64 + j[3] * b.1 as f64,
            ];
            let dot = pa[0] * pb[0] + pa[1] * pb[1];
            let na = (pa[0] * pa[0] + pa[1] * pa[1]).sqrt();
            let nb = (pb[0] * pb[0] + pb[1] * pb[1]).sqrt();
            dot < cos_max * na * nb
        })
    };
    let mut dirs = pixel_stencil();
    // Pairs already found close enough never need another look.
    let mut settled: Vec<((i32, i32), (i32, i32))> = Vec::new();
    loop {
        let mut next = Vec::with_capacity(dirs.len() * 2);
        let mut grew = false;
        for i in 0..dirs.len() {
            let (a, b) = (dirs[i], dirs[(i + 1) % dirs.len()]);
            next.push(a);
            let m = (a.0 + b.0, a.1 + b.1);
            if m.0.abs().max(m.1.abs()) > MAX_REFINED_NORM || settled.contains(&(a, b)) {
                continue;
            }
            if too_far(a, b) {
                next.push(m);
                grew = true;
            } else {
                settled.push((a, b));
            }
        }
        dirs = next;
        if !grew {
            return dirs;
        }
    }
}

/// Offsets (i = column, j = row) of every pixel other than the origin whose closed square the
/// segment from the origin's centre to (dx, dy) meets; exact integer test (separating axes of a
/// segment and a square, in doubled coordinates).
fn segment_pixels(dx: i32, dy: i32) -> Vec<(i32, i32)> {
    let reach = dx.abs() + dy.abs();
    let mut out = Vec::new();
    for i in dx.min(0)..=dx.max(0) {
        for j in dy.min(0)..=dy.max(0) {
            if (i, j) == (0, 0) {
                continue;
            }
            // Distance of the square's centre from the line, times |(dx, dy)| * 2.
            let s = 2 * (j * dx - i * dy);
            if s.abs() <= reach {
                out.push((i, j));
            }
        }
    }
    // Destination first: the likeliest to be blocked.
    out.sort_by_key(|&p| p != (dx, dy));
    out
}

/// Per padded pixel, whether every pixel within max-norm `radius` is passable (so that every
/// move up to that length is allowed without looking at the pixels it crosses); `radius` must
/// not exceed the padding.
fn interior_flags(passable: &[u8], hp: usize, wp: usize, radius: usize) -> Vec<u8> {
    // Rows: AND of the 2 radius + 1 horizontal neighbours (vectorised over shifted slices).
    let mut row_ok = pool::take(hp * wp, 0u8);
    row_ok
        .par_chunks_mut(wp)
        .zip(passable.par_chunks(wp))
        .for_each(|(out, row)| {
            let n = wp - 2 * radius;
            let dst = &mut out[radius..radius + n];
            dst.copy_from_slice(&row[..n]);
            for k in 1..=2 * radius {
                for (d, &s) in dst.iter_mut().zip(&row[k..k + n]) {
                    *d &= s;
                }
            }
        });
    // Columns: AND of the 2 radius + 1 row-ok rows around each row.
    let mut interior = pool::take(hp * wp, 0u8);
    interior
        .par_chunks_mut(wp)
        .enumerate()
        .skip(radius)
        .take(hp - 2 * radius)
        .for_each(|(r, out)| {
            out.copy_from_slice(&row_ok[(r - radius) * wp..(r - radius + 1) * wp]);
            for rr in r - radius + 1..=r + radius {
                for (d, &s) in out.iter_mut().zip(&row_ok[rr * wp..(rr + 1) * wp]) {
                    *d &= s;
                }
            }
        });
    pool::give(row_ok);
    interior
}

/// Sets bit `c` of `out` (ORed in; `out` holds at least `bytes.len() / 64` words) where
/// `bytes[c]` is non-zero.
fn pack_nonzero(bytes: &[u8], out: &mut [u64]) {
    let mut chunks = bytes.chunks_exact(16);
    let mut c = 0;
    for ch in &mut chunks {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: SSE2 is part of x86_64; the load reads the 16 bytes of `ch`.
        let m = unsafe {
            use std::arch::x86_64::*;
            let v = _mm_loadu_si128(ch.as_ptr() as *const __m128i);
            !(_mm_movemask_epi8(_mm_cmpeq_epi8(v, _mm_setzero_si128())) as u32) & 0xffff
        } as u64;
        #[cfg(not(target_arch = "x86_64"))]
        let m = ch
            .iter()
            .enumerate()
            .fold(0u64, |a, (k, &v)| a | u64::from(v != 0) << k);
        out[c >> 6] |= m << (c & 63);
        c += 16;
    }
    for &v in chunks.remainder() {
        out[c >> 6] |= u64::from(v != 0) << (c & 63);
        c += 1;
    }
}

/// Floor units: for every row and move, the columns whose pixel may take the move (it is
/// passable and every pixel the move's segment meets is passable: [`Graph::allowed`]), as bits,
/// so that the pull treats every pixel alike and near obstacles needs no check per move. Row
/// `r`'s mask of move `k` is `bits[(r * moves + k) * words..][..words]`, with `words` = one
/// more than the row's (a zero word, for [`bits_at`]).
struct MoveBits {
    words: usize,
    moves: usize,
    bits: Vec<u64>,
}

impl MoveBits {
    fn build(
        g_passable: &[u8],
        interior: &[u8],
        h: usize,
        w: usize,
        pad: usize,
        moves: &[Move],
    ) -> MoveBits {
        let wp = w + 2 * pad;
        // The passable pixels of every padded row as bits of its padded columns.
        let pw = wp.div_ceil(64) + 1;
        let mut pbits = vec![0u64; (h + 2 * pad) * pw];
        pbits
            .par_chunks_mut(pw)
            .zip(g_passable.par_chunks(wp))
            .for_each(|(out, row)| pack_nonzero(row, out));
        let words = w.div_ceil(64) + 1;
        let segs: Vec<Vec<(i32, i32)>> = moves.iter().map(|m| segment_pixels(m.dx, m.dy)).collect();
        let nm = moves.len();
        let mut bits = pool::take(h * nm * words, 0u64);
        bits.par_chunks_mut(nm * words)
            .enumerate()
            .for_each(|(r, out)| {
                let rp = r + pad;
                let prow = |j: i32| &pbits[(rp as isize + j as isize) as usize * pw..][..pw];
                let mut ibits = vec![0u64; words];
                pack_nonzero(&interior[rp * wp + pad..rp * wp + pad + w], &mut ibits);
                let own = prow(0);
                for wi in 0..w.div_ceil(64) {
                    let c0 = wi * 64;
                    let valid = if c0 + 64 <= w {
                        !0u64
                    } else {
                        (1u64 << (w - c0)) - 1
                    };
                    // Interior pixels take every move (all pixels within the padding are passable).
                    let int_bits = ibits[wi];
                    let p0 = bits_at(own, c0 + pad) & valid;
                    if int_bits == p0 {
                        for k in 0..nm {
                            out[k * words + wi] = p0;
                        }
                        continue;
                    }
                    for (k, seg) in segs.iter().enumerate() {
                        let mut ok = p0;
                        for &(i, j) in seg {
                            ok &= bits_at(prow(j), (c0 + pad).wrapping_add_signed(i as isize));
                            if ok & !int_bits == 0 {
                                break;
                            }
                        }
                        out[k * words + wi] = ok | int_bits;
                    }
                }
            });
        MoveBits {
            words,
            moves: nm,
            bits,
        }
    }

    /// Row `r`'s column mask of move `k`.
    fn of(&self, r: usize, k: usize) -> &[u64] {
        &self.bits[(r * self.moves + k) * self.words..][..self.words]
    }
}

/// Floor points of every floor pixel's centre on a grid padded by `pad` pixels (row-major
/// `(height + 2 pad) x (width + 2 pad)`), as float32 x and y arrays relative to the goal's floor
/// point (small numbers: float32 keeps about 1e-7 of them), 0 at non-floor pixels and in the
/// padding; refuses a floor pixel that maps behind the camera (across the horizon from the
/// goal) or to infinity, naming the first in row-major order. The same arithmetic as
/// [`FloorMap::map`], written branch-free so that a row vectorises.
fn floor_points_checked(
    mask: &Mask<'_>,
    fm: &FloorMap,
    goal: [f64; 2],
    pad: usize,
) -> Result<(Vec<f32>, Vec<f32>)> {
    let (h, w) = (mask.height(), mask.width());
    let (hp, wp) = (h + 2 * pad, w + 2 * pad);
    let origin = fm.map(goal[0], goal[1]).unwrap_or([0.0, 0.0]);
    let mut xs = pool::take(hp * wp, 0f32);
    let mut ys = pool::take(hp * wp, 0f32);
    let bad = xs
        .par_chunks_mut(wp)
        .zip(ys.par_chunks_mut(wp))
        .enumerate()
        .skip(pad)
        .take(h)
        .map(|(rp, (rx, ry))| {
            let r = rp - pad;
            let row = mask.row(r);
            let (rx, ry) = (&mut rx[pad..pad + w], &mut ry[pad..pad + w]);
            let any_bad = floor_points_row(&fm.h, fm.side, origin, r as f64, row, rx, ry);
            // The first bad pixel, by the map itself (rare: an error follows).
            any_bad
                .then(|| (0..w).find(|&c| row[c] != 0 && fm.map(c as f64, r as f64).is_none()))
                .flatten()
                .map(|c| (r, c))
        })
        .find_first(Option::is_some)
        .flatten();
    match bad {
        None => Ok((xs, ys)),
        Some((r, c)) => Err(CoreError::invalid(
            "floor_homography",
            format!(
                "maps floor pixel ({c}, {r}) behind the camera (across the horizon from the \
                 goal, or to infinity)"
            ),
        )),
    }
}

/// One row `y` of [`floor_points_checked`]: the floor points of its floor pixels (`mask` the
/// row), 0 elsewhere; whether some floor pixel maps behind the camera or to infinity.
fn floor_points_row(
    m: &[f64; 9],
    side: f64,
    origin: [f64; 2],
    y: f64,
    mask: &[u8],
    rx: &mut [f32],
    ry: &mut [f32],
) -> bool {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: AVX2 is present (checked above).
        return unsafe { floor_points_row_avx2(m, side, origin, y, mask, rx, ry) };
    }
    floor_points_row_body(m, side, origin, y, mask, rx, ry)
}

/// [`floor_points_row`] compiled for AVX2 (the same operations, four lanes of f64).
///
/// # Safety
/// AVX2 must be available.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn floor_points_row_avx2(
    m: &[f64; 9],
    side: f64,
    origin: [f64; 2],
    y: f64,
    mask: &[u8],
    rx: &mut [f32],
    ry: &mut [f32],
) -> bool {
    floor_points_row_body(m, side, origin, y, mask, rx, ry)
}

/// The arithmetic of [`FloorMap::map`], branch-free so that it vectorises.
#[inline(always)]
fn floor_points_row_body(
    m: &[f64; 9],
    side: f64,
    origin: [f64; 2],
    y: f64,
    mask: &[u8],
    rx: &mut [f32],
    ry: &mut [f32],
) -> bool {
    let n = mask.len().min(rx.len()).min(ry.len());
    let (mask, rx, ry) = (&mask[..n], &mut rx[..n], &mut ry[..n]);
    let mut bad = false;
    for (c, ((ox, oy), &f)) in rx.iter_mut().zip(ry.iter_mut()).zip(mask).enumerate() {
        // Columns fit an i32 (the grid has fewer than 2^32 pixels); i32 -> f64 vectorises.
        let x = c as i32 as f64;
        let wv = m[6] * x + m[7] * y + m[8];
        let fx = (m[0] * x + m[1] * y + m[2]) / wv;
        let fy = (m[3] * x + m[4] * y + m[5]) / wv;
        let floor = f != 0;
        let ok = (wv * side > 0.0) & fx.is_finite() & fy.is_finite();
        *ox = if floor { (fx - origin[0]) as f32 } else { 0.0 };
        *oy = if floor { (fy - origin[1]) as f32 } else { 0.0 };
        bad |= floor & !ok;
    }
    bad
}

/// Arrays of a `height x width` image padded by `from` pixels, re-laid with padding `to`
/// (zeros in the padding); unchanged when the paddings agree.
fn repad(a: Vec<f32>, h: usize, w: usize, from: usize, to: usize) -> Vec<f32> {
    if from == to {
        return a;
    }
    let (wf, wt) = (w + 2 * from, w + 2 * to);
    let mut out = pool::take((h + 2 * to) * wt, 0f32);
    out.par_chunks_mut(wt)
        .skip(to)
        .take(h)
        .enumerate()
        .for_each(|(r, d)| {
            let s = (r + from) * wf + from;
            d[to..to + w].copy_from_slice(&a[s..s + w]);
        });
    pool::give(a);
    out
}

/// Longest (Euclidean, pixels) of the extra moves between thin pixels in floor units.
const THIN_RADIUS: i32 = 40;

/// One step of the precomputed ray tree of [`ray_tree`]: a pixel a segment from the origin meets
/// (it must be passable and not open), or a pixel centre the segment reaches (a target).
#[derive(Clone, Copy, Debug)]
struct RayStep {
    dx: i32,
    dy: i32,
    target: bool,
    /// A target of a primitive direction (the first along its ray).
    first: bool,
    /// One past the last step of this one's subtree (preorder).
    end: u32,
}

/// Every segment from the origin's centre to a pixel centre within [`THIN_RADIUS`], as a tree
/// in preorder: for each primitive direction (a, b) the pixels the ray to the farthest multiple
/// K (a, b) meets, in the order it enters their closed squares, with a target step for k (a, b)
/// after every pixel entered before that centre (so the steps above a target are exactly the
/// pixels its segment meets, [`segment_pixels`]); rays that enter the same pixels in the same
/// order share the path. A scan that skips a step's subtree when its pixel is blocked visits
/// only the segments that are clear up to there.
fn ray_tree() -> &'static [RayStep] {
    static TREE: std::sync::OnceLock<Vec<RayStep>> = std::sync::OnceLock::new();
    TREE.get_or_init(|| {
        // Children by (dx, dy, target), built as a trie, then flattened.
        struct Node {
            step: (i32, i32, bool),
            kids: Vec<usize>,
        }
        let mut nodes = vec![Node {
            step: (0, 0, false),
            kids: Vec::new(),
        }];
        let r2 = THIN_RADIUS * THIN_RADIUS;
        for a in -THIN_RADIUS..=THIN_RADIUS {
            for b in -THIN_RADIUS..=THIN_RADIUS {
                if (a, b) == (0, 0) || a * a + b * b > r2 || gcd_i(a.abs(), b.abs()) != 1 {
                    continue;
                }
                // The farthest multiple within the radius.
                let mut big = 1;
                while (big + 1) * (big + 1) * (a * a + b * b) <= r2 {
                    big += 1;
                }
                // Pixels met by the whole ray, with the parameter (in units of (a, b)) at which
                // the ray enters each closed square.
                let mut seq: Vec<(f64, (i32, i32, bool))> = segment_pixels(big * a, big * b)
                    .into_iter()
                    .map(|(i, j)| (enter_param(a, b, i, j), (i, j, false)))
                    .collect();
                for k in 1..=big {
                    seq.push((k as f64, (k * a, k * b, true)));
                }
                // Ties between checks do not matter; a target comes after every pixel entered
                // before it (none is entered exactly at a centre).
                seq.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1 .2.cmp(&y.1 .2)));
                let mut at = 0usize;
                for (_, step) in seq {
                    let found = nodes[at]
                        .kids
                        .iter()
                        .copied()
                        .find(|&k| nodes[k].step == step);
                    at = match found {
                        Some(k) => k,
                        None => {
                            nodes.push(Node {
                                step,
                                kids: Vec::new(),
                            });
                            let k = nodes.len() - 1;
                            nodes[at].kids.push(k);
                            k
                        }
                    };
                }
            }
        }
        let mut out: Vec<RayStep> = Vec::with_capacity(nodes.len());
        // Iterative preorder: (node, whether its subtree is done).
        let mut stack: Vec<(usize, Option<usize>)> =
            nodes[0].kids.iter().rev().map(|&k| (k, None)).collect();
        while let Some((k, slot)) = stack.pop() {
            match slot {
                Some(i) => out[i].end = out.len() as u32,
                None => {
                    let (dx, dy, target) = nodes[k].step;
                    out.push(RayStep {
                        dx,
                        dy,
                        target,
                        first: target && gcd_i(dx.abs(), dy.abs()) == 1,
                        end: 0,
                    });
                    stack.push((k, Some(out.len() - 1)));
                    stack.extend(nodes[k].kids.iter().rev().map(|&c| (c, None)));
                }
            }
        }
        out
    })
}

fn gcd_i(a: i32, b: i32) -> i32 {
    if b == 0 {
        a
    } else {
        gcd_i(b, a % b)
    }
}

/// The parameter t (the ray is t (a, b), t >= 0) at which the ray enters the closed square of
/// pixel (i, j) (slab method; the ray is known to meet it).
fn enter_param(a: i32, b: i32, i: i32, j: i32) -> f64 {
    let slab = |d: i32, c: i32| -> f64 {
        if d == 0 {
            0.0
        } else {
            let (t0, t1) = ((c as f64 - 0.5) / d as f64, (c as f64 + 0.5) / d as f64);
            t0.min(t1)
        }
    };
    slab(a, i).max(slab(b, j)).max(0.0)
}

/// The extra moves of thin pixels (floor units): for every passable pixel that lies in no 2 x 2
/// block of passable pixels, a move to every other such pixel within [`THIN_RADIUS`] whose
/// segment meets only passable pixels none of which is *open* (its 5 x 5 block passable),
/// costing the floor distance between the two floor points; stored at both ends (CSR over the
/// thin pixels that have any), so the graph stays undirected.
struct Extra {
    /// Padded indices of the pixels with extra moves, increasing.
    nodes: Vec<u32>,
    /// Node k's moves are `adj[start[k]..start[k + 1]]`: (destination, cost).
    start: Vec<u32>,
    adj: Vec<(u32, f32)>,
    /// Nodes of (unpadded) row r: `row_nodes[r]..row_nodes[r + 1]`.
    row_nodes: Vec<u32>,
    /// Per (unpadded) row, the first and last row its extra moves reach (itself when none).
    reach: Vec<(u32, u32)>,
}

impl Extra {
    /// The extra moves of padded pixel `u` (none for most pixels).
    fn of(&self, u: usize) -> &[(u32, f32)] {
        match self.nodes.binary_search(&(u as u32)) {
            Ok(k) => &self.adj[self.start[k] as usize..self.start[k + 1] as usize],
            Err(_) => &[],
        }
    }
}

/// Builds [`Extra`] on the padded grid (`pad` at least 2); `None` when no pixel is thin. Moves
/// the graph already has at the same cost are left out: `stencil`'s, and k (a, b) for k >= 2
/// when the thin pixel at (k - 1) (a, b) makes a chain along the same segment.
#[allow(clippy::too_many_arguments)]
fn thin_moves(
    passable: &[u8],
    interior: &[u8],
    hp: usize,
    wp: usize,
    pad: usize,
    xs: &[f32],
    ys: &[f32],
    stencil: &[(i32, i32)],
) -> Option<Extra> {
    let (h, w) = (hp - 2 * pad, wp - 2 * pad);
    debug_assert!(pad >= 2);
    let span = 2 * MAX_REFINED_NORM + 1;
    let mut moves = vec![false; (span * span) as usize];
    for &(dx, dy) in stencil {
        moves[((dy + MAX_REFINED_NORM) * span + dx + MAX_REFINED_NORM) as usize] = true;
    }
    let in_stencil = |dx: i32, dy: i32| {
        dx.abs().max(dy.abs()) <= MAX_REFINED_NORM
            && moves[((dy + MAX_REFINED_NORM) * span + dx + MAX_REFINED_NORM) as usize]
    };
    let p = |i: usize| passable[i] != 0;
    // Thin: passable, in no passable 2 x 2 block (the padding is not passable); an interior
    // pixel never is.
    let thin_at = |i: usize| {
        interior[i] == 0
            && p(i)
            && !(p(i - 1) && p(i - wp) && p(i - wp - 1)
                || p(i + 1) && p(i - wp) && p(i - wp + 1)
                || p(i - 1) && p(i + wp) && p(i + wp - 1)
                || p(i + 1) && p(i + wp) && p(i + wp + 1))
    };
    let thin_rows: Vec<Vec<u32>> = (0..h)
        .into_par_iter()
        .map(|r| {
            let base = (r + pad) * wp + pad;
            (base..base + w)
                .filter(|&i| thin_at(i))
                .map(|i| i as u32)
                .collect()
        })
        .collect();
    if thin_rows.iter().all(Vec::is_empty) {
        return None;
    }
    let mut thin = pool::take(hp * wp, 0u8);
    for &i in thin_rows.iter().flatten() {
        thin[i as usize] = 1;
    }
    // Pixels a segment may cross: passable and not open (every pixel within max-norm 2
    // passable: open floor is left to the stencil); looked at only where a scan gets to.
    let narrow = |v: usize| {
        p(v) && interior[v] == 0
            && !(v - 2 * wp..=v + 2 * wp)
                .step_by(wp)
                .all(|c| passable[c - 2..=c + 2].iter().all(|&x| x != 0))
    };
    let tree = ray_tree();
    let offs: Vec<isize> = tree
        .iter()
        .map(|s| s.dy as isize * wp as isize + s.dx as isize)
        .collect();
    // Pairs (u, v) with u < v, found from u; per row in row order.
    let pairs: Vec<Vec<(u32, u32, f32)>> = thin_rows
        .par_iter()
        .enumerate()
        .map(|(r, row)| {
            let mut out = Vec::new();
            for &u in row {
                let u = u as usize;
                let c = u % wp;
                let mut i = 0usize;
                // Whether the last target on the current ray was thin (after its first target a
                // ray's steps are its own: no other ray shares them).
                let mut prev_thin = false;
                while i < tree.len() {
                    let s = &tree[i];
                    // Steps outside the image (the padding is narrower than the radius).
                    let (rr, cc) = (r as i64 + s.dy as i64, (c - pad) as i64 + s.dx as i64);
                    if rr < 0 || cc < 0 || rr >= h as i64 || cc >= w as i64 {
                        i = s.end as usize;
                        continue;
                    }
                    let v = u.wrapping_add_signed(offs[i]);
                    if s.target {
                        let thin_v = thin[v] != 0;
                        // Not needed: a stencil move, or k (a, b) (k >= 2) when (k - 1) (a, b) is
                        // thin (the chain through it is the same straight segment: its floor
                        // lengths add up, as a homography keeps lines straight).
                        let needless = if s.first {
                            in_stencil(s.dx, s.dy)
                        } else {
                            prev_thin
                        };
                        if thin_v && v > u && !needless {
                            let (ex, ey) = (xs[v] - xs[u], ys[v] - ys[u]);
                            out.push((u as u32, v as u32, (ex * ex + ey * ey).sqrt()));
                        }
                        prev_thin = thin_v;
                        i += 1;
                    } else if narrow(v) {
                        i += 1;
                    } else {
                        i = s.end as usize;
                    }
                }
            }
            out
        })
        .collect();
    pool::give(thin);
    let nodes: Vec<u32> = thin_rows.into_iter().flatten().collect();
    let node_of = |i: u32| nodes.binary_search(&i).expect("thin pixel");
    let mut deg = vec![0u32; nodes.len() + 1];
    for &(u, v, _) in pairs.iter().flatten() {
        deg[node_of(u) + 1] += 1;
        deg[node_of(v) + 1] += 1;
    }
    for k in 1..deg.len() {
        deg[k] += deg[k - 1];
    }
    let start = deg;
    let mut fill = start.clone();
    let mut adj = vec![(0u32, 0f32); start[nodes.len()] as usize];
    for &(u, v, cost) in pairs.iter().flatten() {
        let (a, b) = (node_of(u), node_of(v));
        adj[fill[a] as usize] = (v, cost);
        fill[a] += 1;
        adj[fill[b] as usize] = (u, cost);
        fill[b] += 1;
    }
    // Keep the nodes that have moves.
    let mut keep_nodes = Vec::new();
    let mut keep_start = vec![0u32];
    let mut keep_adj = Vec::with_capacity(adj.len());
    for (k, &u) in nodes.iter().enumerate() {
        let e = &adj[start[k] as usize..start[k + 1] as usize];
        if !e.is_empty() {
            keep_nodes.push(u);
            keep_adj.extend_from_slice(e);
            keep_start.push(keep_adj.len() as u32);
        }
    }
    if keep_nodes.is_empty() {
        return None;
    }
    let mut row_nodes = vec![0u32; h + 1];
    let mut reach_rows: Vec<(u32, u32)> = (0..h as u32).map(|r| (r, r)).collect();
    for (k, &u) in keep_nodes.iter().enumerate() {
        let r = u as usize / wp - pad;
        row_nodes[r + 1] += 1;
        for &(v, _) in &keep_adj[keep_start[k] as usize..keep_start[k + 1] as usize] {
            let rv = (v as usize / wp - pad) as u32;
            let e = &mut reach_rows[r];
            *e = (e.0.min(rv), e.1.max(rv));
        }
    }
    for r in 1..=h {
        row_nodes[r] += row_nodes[r - 1];
    }
    Some(Extra {
        nodes: keep_nodes,
        start: keep_start,
        adj: keep_adj,
        row_nodes,
        reach: reach_rows,
    })
}

/// The graph on the padded grid: passable pixels, the stencil and the costs.
struct Graph {
    h: usize,
    w: usize,
    /// Padded width; the padding (`pad` pixels of non-passable border) is the longest move.
    wp: usize,
    pad: usize,
    passable: Vec<u8>,
    /// Every pixel within max-norm `pad` is passable: moves need no look at crossed pixels.
    interior: Vec<u8>,
    /// Moves sorted by length; an interior pixel uses the first `short` ones only.
    moves: Vec<Move>,
    short: usize,
    /// Floor units: the floor point (x, y arrays) of every passable pixel.
    coords: Option<(Vec<f32>, Vec<f32>)>,
    /// Floor units: the extra moves of thin pixels.
    extra: Option<Extra>,
    /// Floor units: which pixels may take which move.
    move_bits: Option<MoveBits>,
}

impl Graph {
    /// Returns the graph's large buffers to the [`pool`].
    fn give_back(self) {
        pool::give(self.passable);
        pool::give(self.interior);
        if let Some((xs, ys)) = self.coords {
            pool::give(xs);
            pool::give(ys);
        }
        if let Some(mb) = self.move_bits {
            pool::give(mb.bits);
        }
    }

    /// The cost of the move from `u` to `v`.
    #[inline]
    fn cost(&self, u: usize, v: usize, mv: &Move) -> f32 {
        match &self.coords {
            None => mv.cost,
            Some((xs, ys)) => {
                let (ex, ey) = (xs[v] - xs[u], ys[v] - ys[u]);
                (ex * ex + ey * ey).sqrt()
            }
        }
    }

    /// The moves pixel `u` may take (the graph is symmetric: the same moves arrive at it).
    #[inline]
    fn moves_of(&self, u: usize) -> (bool, &[Move]) {
        if self.interior[u] != 0 {
            (true, &self.moves[..self.short])
        } else {
            (false, &self.moves)
        }
    }

    /// Whether the move from `u` to `v` is allowed: every pixel its segment meets is passable
    /// (all of them are around an interior pixel), and a long move joins two pixels that are
    /// both not interior (so that the rule is symmetric and the graph undirected).
    #[inline]
    fn allowed(&self, u: usize, v: usize, interior: bool, mv: &Move) -> bool {
        interior
            || (!(mv.long && self.interior[v] != 0)
                && mv
                    .los
                    .iter()
                    .all(|&o| self.passable[u.wrapping_add_signed(o)] != 0))
    }
}

/// Sweeps (both directions) after which the solver gives up on sweeping and runs Dijkstra.
const MAX_SWEEPS: u32 = 48;

/// Half-open column interval `lo..hi` of a row (empty when `lo >= hi`).
#[derive(Clone, Copy, Debug, PartialEq)]
struct Span {
    lo: usize,
    hi: usize,
}

impl Span {
    const EMPTY: Span = Span {
        lo: usize::MAX,
        hi: 0,
    };

    fn is_empty(self) -> bool {
        self.lo >= self.hi
    }

    /// The smallest interval holding both.
    fn union(self, o: Span) -> Span {
        Span {
            lo: self.lo.min(o.lo),
            hi: self.hi.max(o.hi),
        }
    }

    /// Widened by `by` columns on each side, clipped to `0..w`.
    fn widen(self, by: usize, w: usize) -> Span {
        Span {
            lo: self.lo.saturating_sub(by),
            hi: self.hi.saturating_add(by).min(w),
        }
    }

    /// Columns `a..=b` added.
    fn with(self, a: usize, b: usize) -> Span {
        self.union(Span { lo: a, hi: b + 1 })
    }
}

/// Rows whose pixels may have a move (or a thin pixel's extra move) to a pixel of row `s`
/// whose distance fell, in the columns `changed`: their pending columns (`dirty`, one vector
/// per sweep direction) gain every column such a move can start from. A stencil move spans at
/// most `pad` columns and rows; a thin pixel's at most [`THIN_RADIUS`].
fn mark_sources(g: &Graph, dirty: &mut [Vec<Span>; 2], s: usize, changed: Span) {
    let (rows, pad, w) = (g.h, g.pad, g.w);
    let near = changed.widen(pad, w);
    // Rows below pull from row s in the down sweeps (their moves go up), rows above in the
    // up sweeps.
    for span in &mut dirty[0][s + 1..(s + pad + 1).min(rows)] {
        *span = span.union(near);
    }
    for span in &mut dirty[1][s.saturating_sub(pad)..s] {
        *span = span.union(near);
    }
    if let Some(x) = &g.extra {
        let far = changed.widen(THIN_RADIUS as usize, w);
        let t = THIN_RADIUS as usize;
        let (down, up) = dirty.split_at_mut(1);
        let rs = s.saturating_sub(t)..(s + t + 1).min(rows);
        for (r, (d0, d1)) in rs
            .clone()
            .zip(down[0][rs.clone()].iter_mut().zip(&mut up[0][rs]))
        {
            let (a, b) = x.reach[r];
            if x.row_nodes[r] < x.row_nodes[r + 1] && a as usize <= s && s <= b as usize {
                *d0 = d0.union(far);
                *d1 = d1.union(far);
            }
        }
    }
}

/// The shortest-path distances as the fixed point of `d(u) = min over moves (d(v) + cost)`,
/// reached by Gauss-Seidel sweeps: rows top to bottom pulling from the rows above, then bottom
/// to top pulling from the rows below, each row also relaxed along itself both ways. Any path
/// whose direction turns from down to up k times is exact after k + 1 sweeps, so a scene settles
/// in a few. Only what may change is recomputed: each row keeps, per direction, the columns
/// whose moves reach a pixel that got shorter since they were last pulled ([`mark_sources`]),
/// and a sweep pulls those columns only (the along-row passes follow a change as far as it
/// goes). The sweeps stop when no row has such columns left: then every move's inequality
/// holds, and the result is the exact shortest path, as Dijkstra's. It does not depend on the
/// order of the updates (the greatest fixed point below the start, float addition being
/// monotone), so it is the same, bit for bit, as recomputing every row. Interior pixels pull
/// row-vectorised. `None` when [`MAX_SWEEPS`] were not enough (a maze).
fn sweeps(g: &Graph, goal: usize) -> Option<Vec<f32>> {
    let (w, pad) = (g.w, g.pad);
    let mut d = pool::take(g.passable.len(), f32::INFINITY);
    d[goal] = 0.0;
    let rows = g.h;
    let mut dirty = [vec![Span::EMPTY; rows], vec![Span::EMPTY; rows]];
    let (gr, gc) = (goal / g.wp - pad, goal % g.wp - pad);
    // The goal's row runs its along-row passes; the rows around pull from the goal.
    let at_goal = Span::EMPTY.with(gc, gc);
    dirty[0][gr] = at_goal;
    mark_sources(g, &mut dirty, gr, at_goal);
    let split = |up: bool| -> (Vec<&Move>, Vec<&Move>) {
        let pick = |m: &&Move| if up { m.dy > 0 } else { m.dy < 0 };
        (
            g.moves[..g.short].iter().filter(pick).collect(),
            g.moves.iter().filter(pick).collect(),
        )
    };
    let (inner_down, all_down) = split(false);
    let (inner_up, all_up) = split(true);
    let mut best = vec![0f32; w];
    let mut hcost = vec![1f32; w + 1];
    for epoch in 0..MAX_SWEEPS {
        let up = epoch % 2 == 1;
        let (inner, all) = if up {
            (&inner_up, &all_up)
        } else {
            (&inner_down, &all_down)
        };
        let dir = usize::from(up);
        let order: Box<dyn Iterator<Item = usize>> = if up {
            Box::new((0..rows).rev())
        } else {
            Box::new(0..rows)
        };
        for r in order {
            let span = std::mem::replace(&mut dirty[dir][r], Span::EMPTY);
            if span.is_empty() {
                continue;
            }
            let changed = relax_row(g, &mut d, r, span, inner, all, &mut best, &mut hcost);
            if !changed.is_empty() {
                mark_sources(g, &mut dirty, r, changed);
            }
        }
        if dirty.iter().all(|v| v.iter().all(|s| s.is_empty())) {
            return Some(d);
        }
    }
    None
}

/// Relative margin of the test that skips a square root: `s + sqrt(q) < best` needs
/// `q <= (best - s)^2 * SLACK` (see [`pull_floor_avx2`]).
const SLACK: f32 = 1.0 + 1.0 / 262_144.0;

/// Columns below which [`pull_floor_par`] does not split a row.
const PAR_COLUMNS: usize = 512;

/// The 64 bits of a row's column mask from column `c` on (bit i: column c + i); `m` holds one
/// word past the row's last column.
#[inline(always)]
fn bits_at(m: &[u64], c: usize) -> u64 {
    let (k, sh) = (c >> 6, c & 63);
    if sh == 0 {
        m[k]
    } else {
        (m[k] >> sh) | (m[k + 1] << (64 - sh))
    }
}

/// One move of a pull: the index offset of its destination and the columns of the row that
/// may take it (bits, see [`bits_at`]).
#[derive(Clone, Copy)]
struct Pull<'a> {
    off: isize,
    allowed: &'a [u64],
}

/// [`pull_floor`] with the row split in halves (multiples of 16 columns) run on rayon's
/// threads: the pull reads other rows only, so the halves are independent.
#[allow(clippy::too_many_arguments)]
fn pull_floor_par(
    best: &mut [f32],
    d: &[f32],
    xs: &[f32],
    ys: &[f32],
    base: usize,
    col: usize,
    pulls: &[Pull<'_>],
) {
    let n = best.len();
    if n < PAR_COLUMNS || rayon::current_num_threads() < 2 {
        return pull_floor(best, d, xs, ys, base, col, pulls);
    }
    let mid = n / 32 * 16;
    let (b0, b1) = best.split_at_mut(mid);
    rayon::join(
        || pull_floor_par(b0, d, xs, ys, base, col, pulls),
        || pull_floor_par(b1, d, xs, ys, base + mid, col + mid, pulls),
    );
}

/// For every move of `pulls` and column `i` where the move is allowed (bit `col + i` of its
/// mask): `best[i] = min(best[i], d[v] + |p(v) - p(u)|)` with `u = base + i`, `v = u + off`
/// and `p` the floor point (`xs`, `ys`), exactly: the same float operations in every path, so
/// the result does not depend on the path taken. With AVX-512 or AVX2 the square roots (the
/// bottleneck) are skipped in blocks where no lane can improve (see [`pull_floor_avx2`]).
#[allow(clippy::too_many_arguments)]
fn pull_floor(
    best: &mut [f32],
    d: &[f32],
    xs: &[f32],
    ys: &[f32],
    base: usize,
    col: usize,
    pulls: &[Pull<'_>],
) {
    let n = best.len();
    let len = d.len().min(xs.len()).min(ys.len());
    assert!(base + n <= len);
    for p in pulls {
        let src = base.wrapping_add_signed(p.off);
        assert!(
            src <= len && src + n <= len,
            "move offset {} leaves the grid",
            p.off
        );
        assert!(
            p.allowed.len() * 64 >= col + n + 64,
            "a move's column mask is too short"
        );
    }
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: AVX-512F is present (checked above); every row read is inside the
            // arrays and every mask word inside its mask (asserted above).
            unsafe { pull_floor_avx512(best, d, xs, ys, base, col, pulls, len) };
            return;
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: as above, with AVX2.
            unsafe { pull_floor_avx2(best, d, xs, ys, base, col, pulls, len) };
            return;
        }
    }
    for i in 0..n {
        pull_floor_lane(best, d, xs, ys, base + i, i, col + i, pulls);
    }
}

/// [`pull_floor`] at one column `i` (pixel `u`, column `c`), every allowed move computed.
#[allow(clippy::too_many_arguments)]
#[inline]
fn pull_floor_lane(
    best: &mut [f32],
    d: &[f32],
    xs: &[f32],
    ys: &[f32],
    u: usize,
    i: usize,
    c: usize,
    pulls: &[Pull<'_>],
) {
    let mut b = best[i];
    for p in pulls {
        if p.allowed[c >> 6] >> (c & 63) & 1 == 0 {
            continue;
        }
        let v = u.wrapping_add_signed(p.off);
        let (ex, ey) = (xs[v] - xs[u], ys[v] - ys[u]);
        let cand = d[v] + (ex * ex + ey * ey).sqrt();
        b = if cand < b { cand } else { b };
    }
    best[i] = b;
}

/// [`pull_floor`] in blocks of 8 columns kept in registers over the moves, the square root
/// taken only where some lane may improve: `s + sqrt(q) < best` needs `t = best - s > 0` and
/// `q <= t^2`; the test keeps a relative margin of 2^-18 ([`SLACK`]) over the rounding of
/// `sqrt`, `t` and `t^2` (a few 2^-24), so it never rejects an improvement, and a lane that
/// takes the move computes it as in [`pull_floor_lane`]. A settled row rejects nearly every
/// block; a move no lane of a block may take is not read.
///
/// # Safety
/// AVX2 must be available; `base + best.len()` and every `base + off + best.len()` must lie in
/// `0..=len`, with `len` at most the length of `d`, `xs` and `ys`, and every mask must hold
/// the bits of columns `col..col + best.len() + 64`.
#[allow(clippy::too_many_arguments)]
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn pull_floor_avx2(
    best: &mut [f32],
    d: &[f32],
    xs: &[f32],
    ys: &[f32],
    base: usize,
    col: usize,
    pulls: &[Pull<'_>],
    len: usize,
) {
    use std::arch::x86_64::*;
    let n = best.len();
    debug_assert!(base + n <= len && len <= d.len().min(xs.len()).min(ys.len()));
    let slack = _mm256_set1_ps(SLACK);
    let zero = _mm256_setzero_ps();
    let lane_bit = _mm256_setr_epi32(1, 2, 4, 8, 16, 32, 64, 128);
    let (dp, xp, yp) = (d.as_ptr(), xs.as_ptr(), ys.as_ptr());
    let mut i = 0;
    while i + 8 <= n {
        // SAFETY: i + 8 <= n, so every load below reads inside the rows the caller vouched for.
        unsafe {
            let u = base + i;
            let mut b = _mm256_loadu_ps(best.as_ptr().add(i));
            let ux = _mm256_loadu_ps(xp.add(u));
            let uy = _mm256_loadu_ps(yp.add(u));
            for p in pulls {
                let bits = (bits_at(p.allowed, col + i) & 0xff) as i32;
                if bits == 0 {
                    continue;
                }
                let ok = _mm256_castsi256_ps(_mm256_cmpeq_epi32(
                    _mm256_and_si256(_mm256_set1_epi32(bits), lane_bit),
                    lane_bit,
                ));
                let v = u.wrapping_add_signed(p.off);
                let ex = _mm256_sub_ps(_mm256_loadu_ps(xp.add(v)), ux);
                let ey = _mm256_sub_ps(_mm256_loadu_ps(yp.add(v)), uy);
                let q = _mm256_add_ps(_mm256_mul_ps(ex, ex), _mm256_mul_ps(ey, ey));
                let sv = _mm256_loadu_ps(dp.add(v));
                let t = _mm256_sub_ps(b, sv);
                let tt = _mm256_mul_ps(_mm256_mul_ps(t, t), slack);
                let may = _mm256_and_ps(
                    ok,
                    _mm256_and_ps(
                        _mm256_cmp_ps::<_CMP_GT_OQ>(t, zero),
                        _mm256_cmp_ps::<_CMP_LE_OQ>(q, tt),
                    ),
                );
                if _mm256_movemask_ps(may) != 0 {
                    let cand = _mm256_add_ps(sv, _mm256_sqrt_ps(q));
                    let lt = _mm256_and_ps(ok, _mm256_cmp_ps::<_CMP_LT_OQ>(cand, b));
                    b = _mm256_blendv_ps(b, cand, lt);
                }
            }
            _mm256_storeu_ps(best.as_mut_ptr().add(i), b);
        }
        i += 8;
    }
    while i < n {
        pull_floor_lane(best, d, xs, ys, base + i, i, col + i, pulls);
        i += 1;
    }
}

/// [`pull_floor_avx2`] with 16 lanes and the move's column bits as the lane mask.
///
/// # Safety
/// AVX-512F must be available; otherwise as [`pull_floor_avx2`].
#[allow(clippy::too_many_arguments)]
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn pull_floor_avx512(
    best: &mut [f32],
    d: &[f32],
    xs: &[f32],
    ys: &[f32],
    base: usize,
    col: usize,
    pulls: &[Pull<'_>],
    len: usize,
) {
    use std::arch::x86_64::*;
    let n = best.len();
    debug_assert!(base + n <= len && len <= d.len().min(xs.len()).min(ys.len()));
    let slack = _mm512_set1_ps(SLACK);
    let zero = _mm512_setzero_ps();
    let (dp, xp, yp) = (d.as_ptr(), xs.as_ptr(), ys.as_ptr());
    let mut i = 0;
    while i + 16 <= n {
        // SAFETY: i + 16 <= n, so every load below reads inside the rows the caller vouched
        // for.
        unsafe {
            let u = base + i;
            let mut b = _mm512_loadu_ps(best.as_ptr().add(i));
            let ux = _mm512_loadu_ps(xp.add(u));
            let uy = _mm512_loadu_ps(yp.add(u));
            for p in pulls {
                let ok = bits_at(p.allowed, col + i) as __mmask16;
                if ok == 0 {
                    continue;
                }
                let v = u.wrapping_add_signed(p.off);
                let sv = _mm512_loadu_ps(dp.add(v));
                let t = _mm512_sub_ps(b, sv);
                // Lanes the move may shorten at all (t > 0): where none, the floor points are
                // not read.
                let pos = _mm512_mask_cmp_ps_mask::<_CMP_GT_OQ>(ok, t, zero);
                if pos == 0 {
                    continue;
                }
                let ex = _mm512_sub_ps(_mm512_loadu_ps(xp.add(v)), ux);
                let ey = _mm512_sub_ps(_mm512_loadu_ps(yp.add(v)), uy);
                let q = _mm512_add_ps(_mm512_mul_ps(ex, ex), _mm512_mul_ps(ey, ey));
                let tt = _mm512_mul_ps(_mm512_mul_ps(t, t), slack);
                let may = _mm512_mask_cmp_ps_mask::<_CMP_LE_OQ>(pos, q, tt);
                if may != 0 {
                    let cand = _mm512_add_ps(sv, _mm512_sqrt_ps(q));
                    let lt = _mm512_mask_cmp_ps_mask::<_CMP_LT_OQ>(ok, cand, b);
                    b = _mm512_mask_blend_ps(lt, b, cand);
                }
            }
            _mm512_storeu_ps(best.as_mut_ptr().add(i), b);
        }
        i += 16;
    }
    while i < n {
        pull_floor_lane(best, d, xs, ys, base + i, i, col + i, pulls);
        i += 1;
    }
}

/// One row of a sweep, on the columns `span`: pulls from the rows the sweep has done
/// (vectorised: in pixels for interior pixels, the others checked move by move; in floor units
/// for every pixel, with the move masks), then along the row
/// both ways (as far as a change goes, whatever `span`). The columns that got shorter.
#[allow(clippy::too_many_arguments)]
fn relax_row(
    g: &Graph,
    d: &mut [f32],
    r: usize,
    span: Span,
    inner: &[&Move],
    all: &[&Move],
    best: &mut [f32],
    hcost: &mut [f32],
) -> Span {
    let (w, wp, pad) = (g.w, g.wp, g.pad);
    let (lo, hi) = (span.lo, span.hi.min(w));
    let base = (r + pad) * wp + pad;
    let pass = &g.passable[base..base + w];
    let int = &g.interior[base..base + w];
    let mut changed = Span::EMPTY;
    // Interior pixels: the best pull so far starts at the pixel's own distance (a pull that is
    // not shorter changes nothing), so that most moves of a settled row are rejected before
    // their square root is taken (see [`pull_floor`]).
    let best = &mut best[lo..hi];
    best.copy_from_slice(&d[base + lo..base + hi]);
    match &g.coords {
        None => {
            for mv in inner {
                let src = (base + lo).wrapping_add_signed(mv.off);
                let c = mv.cost;
                for (b, &x) in best.iter_mut().zip(&d[src..src + (hi - lo)]) {
                    let cand = x + c;
                    *b = if cand < *b { cand } else { *b };
                }
            }
        }
        Some((xs, ys)) => {
            // Every pixel alike: the masks say which moves each may take (in floor units an
            // interior pixel takes every move, so `inner` is `all`).
            let mb = g.move_bits.as_ref().expect("floor units have move masks");
            let pulls: Vec<Pull<'_>> = all
                .iter()
                .map(|mv| Pull {
                    off: mv.off,
                    allowed: mb.of(r, mv.k),
                })
                .collect();
            pull_floor_par(best, d, xs, ys, base + lo, lo, &pulls);
        }
    }
    let floor_units = g.coords.is_some();
    {
        let row = &mut d[base + lo..base + hi];
        for (k, ((x, &b), &i)) in row
            .iter_mut()
            .zip(best.iter())
            .zip(&int[lo..hi])
            .enumerate()
        {
            if (floor_units || i != 0) && b < *x {
                *x = b;
                changed = changed.with(lo + k, lo + k);
            }
        }
    }
    // Pixels near non-passable ones (pixel units): every move, checked.
    for c in lo..hi {
        if floor_units || pass[c] == 0 || int[c] != 0 {
            continue;
        }
        let u = base + c;
        let mut du = d[u];
        for mv in all {
            let v = u.wrapping_add_signed(mv.off);
            // A move costs >= 0: from no shorter pixel can it be shorter.
            let dv = d[v];
            if dv >= du {
                continue;
            }
            let cand = match &g.coords {
                None => dv + mv.cost,
                Some((xs, ys)) => {
                    // As in `Graph::cost`, with the square root skipped where the test of
                    // `pull_floor_avx2` shows the move cannot be shorter.
                    let (ex, ey) = (xs[v] - xs[u], ys[v] - ys[u]);
                    let q = ex * ex + ey * ey;
                    let t = du - dv;
                    if q > t * t * SLACK {
                        continue;
                    }
                    dv + q.sqrt()
                }
            };
            if cand < du && g.allowed(u, v, false, mv) {
                du = cand;
            }
        }
        if du < d[u] {
            d[u] = du;
            changed = changed.with(c, c);
        }
    }
    // Thin pixels in the span: their extra moves.
    if let Some(x) = &g.extra {
        for k in x.row_nodes[r] as usize..x.row_nodes[r + 1] as usize {
            let u = x.nodes[k] as usize;
            let c = u - base;
            if c < lo || c >= hi {
                continue;
            }
            let mut du = d[u];
            for &(v, cost) in &x.adj[x.start[k] as usize..x.start[k + 1] as usize] {
                let cand = d[v as usize] + cost;
                du = if cand < du { cand } else { du };
            }
            if du < d[u] {
                d[u] = du;
                changed = changed.with(c, c);
            }
        }
    }
    // Along the row: hcost[c] is the cost between columns c - 1 and c.
    if let Some((xs, ys)) = &g.coords {
        let (ux, uy) = (&xs[base..base + w], &ys[base..base + w]);
        for c in 1..w {
            let (ex, ey) = (ux[c] - ux[c - 1], uy[c] - uy[c - 1]);
            hcost[c] = (ex * ex + ey * ey).sqrt();
        }
    }
    let row = &mut d[base..base + w];
    changed = changed.union(along_row_forward(row, &hcost[..w], pass));
    changed.union(along_row_backward(row, &hcost[..w], pass))
}

/// Block of the scans of [`along_row_forward`] and [`along_row_backward`].
const SCAN: usize = 16;

/// `row[c] = min(row[c], row[c - 1] + hcost[c])` for c = 1, 2, ... in order, where both pixels
/// are passable: the columns that got shorter. The same updates as the plain loop: a
/// vectorised scan finds the next pixel the old values improve (until a pixel changes, the
/// loop compares old values), then the change is followed pixel by pixel while it goes on.
fn along_row_forward(row: &mut [f32], hcost: &[f32], pass: &[u8]) -> Span {
    let w = row.len();
    let may = |row: &[f32], c: usize| pass[c] & pass[c - 1] != 0 && row[c - 1] + hcost[c] < row[c];
    let mut improved = Span::EMPTY;
    let mut c = 1;
    while c < w {
        // The next c the old values improve.
        while c + SCAN <= w {
            let prev: &[f32; SCAN] = row[c - 1..c - 1 + SCAN].try_into().unwrap();
            let cur: &[f32; SCAN] = row[c..c + SCAN].try_into().unwrap();
            let h: &[f32; SCAN] = hcost[c..c + SCAN].try_into().unwrap();
            let p0: &[u8; SCAN] = pass[c - 1..c - 1 + SCAN].try_into().unwrap();
            let p1: &[u8; SCAN] = pass[c..c + SCAN].try_into().unwrap();
            let mut any = false;
            for k in 0..SCAN {
                any |= (p0[k] & p1[k] != 0) & (prev[k] + h[k] < cur[k]);
            }
            if any {
                break;
            }
            c += SCAN;
        }
        while c < w && !may(row, c) {
            c += 1;
        }
        // Follow the change while it improves the next pixel; the pixel where it stops keeps
        // its old value, so the scan resumes after it.
        while c < w && may(row, c) {
            row[c] = row[c - 1] + hcost[c];
            improved = improved.with(c, c);
            c += 1;
        }
        c += 1;
    }
    improved
}

/// `row[c] = min(row[c], row[c + 1] + hcost[c + 1])` for c = w - 2, w - 3, ... in order, where
/// both pixels are passable: the mirror of [`along_row_forward`].
fn along_row_backward(row: &mut [f32], hcost: &[f32], pass: &[u8]) -> Span {
    let w = row.len();
    let may =
        |row: &[f32], c: usize| pass[c] & pass[c + 1] != 0 && row[c + 1] + hcost[c + 1] < row[c];
    let mut improved = Span::EMPTY;
    // Pixels not yet looked at: 0..end.
    let mut end = w - 1;
    while end > 0 {
        while end >= SCAN {
            let lo = end - SCAN;
            let cur: &[f32; SCAN] = row[lo..lo + SCAN].try_into().unwrap();
            let next: &[f32; SCAN] = row[lo + 1..lo + 1 + SCAN].try_into().unwrap();
            let h: &[f32; SCAN] = hcost[lo + 1..lo + 1 + SCAN].try_into().unwrap();
            let p0: &[u8; SCAN] = pass[lo..lo + SCAN].try_into().unwrap();
            let p1: &[u8; SCAN] = pass[lo + 1..lo + 1 + SCAN].try_into().unwrap();
            let mut any = false;
            for k in 0..SCAN {
                any |= (p0[k] & p1[k] != 0) & (next[k] + h[k] < cur[k]);
            }
            if any {
                break;
            }
            end = lo;
        }
        while end > 0 && !may(row, end - 1) {
            end -= 1;
        }
        while end > 0 && may(row, end - 1) {
            row[end - 1] = row[end] + hcost[end];
            improved = improved.with(end - 1, end - 1);
            end -= 1;
        }
        end = end.saturating_sub(1);
    }
    improved
}

/// Exact Dijkstra on the same graph (the fallback of [`sweeps`], and its check in the tests):
/// in pixels a ring of 8 unit buckets (every move costs at least 1, so a bucket's entries are
/// final in any order), in floor units a radix heap.
fn dijkstra(g: &Graph, goal: usize) -> Vec<f32> {
    let mut d = pool::take(g.passable.len(), f32::INFINITY);
    d[goal] = 0.0;
    let relax = |u: usize, du: f32, d: &mut Vec<f32>, push: &mut dyn FnMut(u32, f32)| {
        let (inner, moves) = g.moves_of(u);
        for mv in moves {
            let v = u.wrapping_add_signed(mv.off);
            if g.passable[v] == 0 {
                continue;
            }
            let nd = du + g.cost(u, v, mv);
            if nd < d[v] && g.allowed(u, v, inner, mv) {
                d[v] = nd;
                push(v as u32, nd);
            }
        }
        if let (false, Some(x)) = (inner, &g.extra) {
            for &(v, cost) in x.of(u) {
                let nd = du + cost;
                if nd < d[v as usize] {
                    d[v as usize] = nd;
                    push(v, nd);
                }
            }
        }
    };
    if g.coords.is_none() {
        const RING: usize = 8; // > longest move (5) + 1
        let mut ring: Vec<Vec<(u32, f32)>> = (0..RING).map(|_| Vec::new()).collect();
        ring[0].push((goal as u32, 0.0));
        let mut pending = 1usize;
        let mut bucket = 0usize;
        let mut fresh: Vec<(u32, f32)> = Vec::new();
        while pending > 0 {
            let slot = bucket % RING;
            while let Some((u, du)) = ring[slot].pop() {
                pending -= 1;
                if du != d[u as usize] {
                    continue; // superseded by a shorter path
                }
                relax(u as usize, du, &mut d, &mut |v, nd| fresh.push((v, nd)));
                pending += fresh.len();
                for e in fresh.drain(..) {
                    ring[(e.1 as usize) % RING].push(e);
                }
            }
            bucket += 1;
        }
    } else {
        let mut heap = RadixHeap::new();
        heap.push(0f32.to_bits(), goal as u32);
        let mut fresh: Vec<(u32, f32)> = Vec::new();
        while let Some((key, u)) = heap.pop() {
            let du = f32::from_bits(key);
            if du != d[u as usize] {
                continue;
            }
            relax(u as usize, du, &mut d, &mut |v, nd| fresh.push((v, nd)));
            for (v, nd) in fresh.drain(..) {
                heap.push(nd.to_bits(), v);
            }
        }
    }
    d
}

/// A monotone priority queue on u32 keys (Ahuja, Mehlhorn, Orlin & Tarjan 1990): bucket i holds
/// keys whose highest bit differing from the last popped key is bit i - 1. Non-negative f32
/// distances order like their bits, so Dijkstra runs on them exactly.
struct RadixHeap {
    last: u32,
    buckets: Vec<Vec<(u32, u32)>>,
    len: usize,
}

impl RadixHeap {
    fn new() -> Self {
        RadixHeap {
            last: 0,
            buckets: (0..33).map(|_| Vec::new()).collect(),
            len: 0,
        }
    }

    #[inline]
    fn bucket(key: u32, last: u32) -> usize {
        (32 - (key ^ last).leading_zeros()) as usize
    }

    /// Adds `val` with `key` (never below the last popped key).
    fn push(&mut self, key: u32, val: u32) {
        debug_assert!(key >= self.last);
        self.buckets[Self::bucket(key, self.last)].push((key, val));
        self.len += 1;
    }

    /// Removes an entry of the smallest key.
    fn pop(&mut self) -> Option<(u32, u32)> {
        if self.len == 0 {
            return None;
        }
        if self.buckets[0].is_empty() {
            let i = self.buckets.iter().position(|b| !b.is_empty())?;
            let moved = std::mem::take(&mut self.buckets[i]);
            self.last = moved.iter().map(|e| e.0).min()?;
            for &(k, v) in &moved {
                self.buckets[Self::bucket(k, self.last)].push((k, v));
            }
            let mut moved = moved;
            moved.clear();
            if self.buckets[i].is_empty() {
                self.buckets[i] = moved;
            }
        }
        self.len -= 1;
        self.buckets[0].pop()
    }
}

/// Floor pixels closer than `clearance` to a non-floor pixel bordering the floor (row-major
/// `height x width`), or `None` when no pixel can be (clearance too small to matter).
fn blocked_by_clearance(
    mask: &Mask<'_>,
    clearance: f64,
    map: Option<&FloorMap>,
) -> Option<Vec<u8>> {
    let (h, w) = (mask.height(), mask.width());
    // In pixels the nearest obstacle is at least 1 away: clearance <= 1 changes nothing.
    let min_sq = (clearance * clearance).ceil() as u64;
    if clearance == 0.0 || (map.is_none() && min_sq <= 1) {
        return None;
    }
    // Non-floor pixels with a floor pixel among their 8 neighbours, in row order.
    let border: Vec<(usize, usize)> = (0..h)
        .into_par_iter()
        .map(|r| border_of_row(mask, r).into_iter().map(move |c| (r, c)))
        .flatten_iter()
        .collect();
    let shapes: Vec<Shape> = match map {
        None => {
            let reach = isqrt(min_sq - 1) as usize;
            border
                .iter()
                .map(|&(r, c)| Shape::Disc {
                    r,
                    c,
                    rows: (r.saturating_sub(reach), (r + reach).min(h - 1)),
                    min_sq,
                })
                .collect()
        }
        Some(fm) => border
            .par_iter()
            .filter_map(|&(r, c)| Conic::around(fm, r, c, clearance, h))
            .map(Shape::Conic)
            .collect(),
    };
    // Rows in bands, one difference array per band: +1 where a shape's interval starts, -1 after
    // it ends; a pixel is blocked where the running sum is positive.
    let band = (h / (4 * rayon::current_num_threads().max(1))).max(16);
    let mut blocked = pool::take(h * w, 0u8);
    let mut diffs = pool::take(h * (w + 1), 0i32);
    blocked
        .par_chunks_mut(band * w)
        .zip(diffs.par_chunks_mut(band * (w + 1)))
        .enumerate()
        .for_each(|(b, (out, diff))| {
            let r0 = b * band;
            let r1 = (r0 + band).min(h);
            for s in &shapes {
                let (lo, hi) = s.rows();
                for r in lo.max(r0)..=hi.min(r1 - 1) {
                    let base = (r - r0) * (w + 1);
                    s.spans(r, w, &mut |x0, x1| {
                        diff[base + x0] += 1;
                        diff[base + x1 + 1] -= 1;
                    });
                }
            }
            for (r, row) in out.chunks_mut(w).enumerate() {
                let mut acc = 0i32;
                let d = &diff[r * (w + 1)..(r + 1) * (w + 1)];
                for (o, &v) in row.iter_mut().zip(d) {
                    acc += v;
                    *o = u8::from(acc > 0);
                }
            }
        });
    pool::give(diffs);
    Some(blocked)
}

/// The columns of row `r`'s non-floor pixels with a floor pixel among their 8 neighbours, in
/// order (whole-row byte operations: the rows above, at and below ORed, then each column with
/// its two neighbours).
fn border_of_row(mask: &Mask<'_>, r: usize) -> Vec<usize> {
    let (h, w) = (mask.height(), mask.width());
    let own = mask.row(r);
    let (up, down) = (mask.row(r.saturating_sub(1)), mask.row((r + 1).min(h - 1)));
    let col: Vec<u8> = own
        .iter()
        .zip(up)
        .zip(down)
        .map(|((&a, &b), &c)| u8::from(a != 0) | u8::from(b != 0) | u8::from(c != 0))
        .collect();
    let mut near = col.clone();
    for (n, &v) in near[1..].iter_mut().zip(&col[..w - 1]) {
        *n |= v;
    }
    for (n, &v) in near[..w - 1].iter_mut().zip(&col[1..]) {
        *n |= v;
    }
    (0..w).filter(|&c| own[c] == 0 && near[c] != 0).collect()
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

/// The pixels nearer than the clearance to one border pixel.
enum Shape {
    /// Pixels: squared distance below `min_sq` (an integer, so the test is exact).
    Disc {
        r: usize,
        c: usize,
        rows: (usize, usize),
        min_sq: u64,
    },
    /// Floor units: the image of the floor disc, row by row.
    Conic(Conic),
}

impl Shape {
    /// First and last image row the shape may cover.
    fn rows(&self) -> (usize, usize) {
        match self {
            Shape::Disc { rows, .. } => *rows,
            Shape::Conic(k) => k.rows,
        }
    }

    /// Calls `f(x0, x1)` for each run of columns (inclusive, inside the image) of row `r`
    /// covered by the shape.
    fn spans(&self, r: usize, w: usize, f: &mut dyn FnMut(usize, usize)) {
        match self {
            Shape::Disc {
                r: rq, c, min_sq, ..
            } => {
                let dr = r.abs_diff(*rq) as u64;
                if dr * dr >= *min_sq {
                    return;
                }
                let half = isqrt(min_sq - 1 - dr * dr) as usize;
                f(c.saturating_sub(half), (c + half).min(w - 1));
            }
            Shape::Conic(k) => k.spans(r, w, f),
        }
    }
}

/// `{p : |H(p) - H(q)| < clearance}` for a border pixel q, as `a^2 + b^2 - e^2 < 0` with
/// `(a, b, e) = M (x - qx, y - qy, 1)` (multiplied through by w^2, w of the goal's sign).
struct Conic {
    m: [[f64; 3]; 3],
    /// Symmetric quadratic form `M0^T M0 + M1^T M1 - M2^T M2` in coordinates relative to q.
    q: [[f64; 3]; 3],
    qx: f64,
    qy: f64,
    rows: (usize, usize),
}

impl Conic {
    /// The conic of border pixel (r, c); `None` when q maps behind the camera (not an obstacle
    /// on the visible floor).
    fn around(fm: &FloorMap, r: usize, c: usize, clearance: f64, h: usize) -> Option<Self> {
        let (qx, qy) = (c as f64, r as f64);
        let [fx, fy] = fm.map(qx, qy)?;
        let hm = &fm.h;
        // Rows of M in absolute pixel coordinates, then shifted to coordinates relative to q.
        let abs = [
            [hm[0] - fx * hm[6], hm[1] - fx * hm[7], hm[2] - fx * hm[8]],
            [hm[3] - fy * hm[6], hm[4] - fy * hm[7], hm[5] - fy * hm[8]],
            [clearance * hm[6], clearance * hm[7], clearance * hm[8]],
        ];
        let m = abs.map(|row| [row[0], row[1], row[0] * qx + row[1] * qy + row[2]]);
        let mut q = [[0f64; 3]; 3];
        for (i, qi) in q.iter_mut().enumerate() {
            for (j, qij) in qi.iter_mut().enumerate() {
                *qij = m[0][i] * m[0][j] + m[1][i] * m[1][j] - m[2][i] * m[2][j];
            }
        }
        // Rows with solutions: where the row quadratic's discriminant is positive. Bounded when
        // the x^2 coefficient is positive and the discriminant opens downwards in y.
        let a = q[0][0];
        let lead = q[0][1] * q[0][1] - a * q[1][1];
        let all = (0usize, h - 1);
        let rows = if a > 0.0 && lead < 0.0 {
            let b = 2.0 * (q[0][1] * q[0][2] - a * q[1][2]);
            let cc = q[0][2] * q[0][2] - a * q[2][2];
            let disc = b * b - 4.0 * lead * cc;
            if disc <= 0.0 {
                return None;
            }
            let s = disc.sqrt();
            let (y1, y2) = ((-b + s) / (2.0 * lead), (-b - s) / (2.0 * lead));
            let (lo, hi) = (y1.min(y2) + qy - 1.0, y1.max(y2) + qy + 1.0);
            if hi < 0.0 || lo > (h - 1) as f64 {
                return None;
            }
            (
                lo.max(0.0).floor() as usize,
                hi.min((h - 1) as f64).ceil() as usize,
            )
        } else {
            all
        };
        Some(Conic { m, q, qx, qy, rows })
    }

    /// Whether pixel centre (x, y) is strictly inside, evaluated directly.
    #[inline]
    fn inside(&self, x: f64, y: f64) -> bool {
        let (dx, dy) = (x - self.qx, y - self.qy);
        let [a, b, e] = self.m.map(|row| row[0] * dx + row[1] * dy + row[2]);
        a * a + b * b < e * e
    }

    fn spans(&self, r: usize, w: usize, f: &mut dyn FnMut(usize, usize)) {
        let y = r as f64;
        let dy = y - self.qy;
        let q = &self.q;
        // a x'^2 + 2 b x' + c < 0 in x' = x - qx.
        let a = q[0][0];
        let b = q[0][1] * dy + q[0][2];
        let c = q[1][1] * dy * dy + 2.0 * q[1][2] * dy + q[2][2];
        let wmax = (w - 1) as f64;
        let mut emit = |lo: f64, hi: f64| {
            // Integer columns strictly inside (lo, hi) in absolute coordinates, clipped.
            let lo = lo + self.qx;
            let hi = hi + self.qx;
            if hi < 0.0 || lo > wmax || lo >= hi {
                return;
            }
            let mut x0 = if lo < 0.0 { 0 } else { lo.floor() as i64 + 1 };
            let mut x1 = if hi > wmax {
                w as i64 - 1
            } else {
                hi.ceil() as i64 - 1
            };
            // Settle the ends by the direct test (the roots carry rounding).
            while x0 <= x1 && !self.inside(x0 as f64, y) {
                x0 += 1;
            }
            while x0 > 0 && self.inside((x0 - 1) as f64, y) {
                x0 -= 1;
            }
            while x1 >= x0 && !self.inside(x1 as f64, y) {
                x1 -= 1;
            }
            while x1 + 1 < w as i64 && x1 >= x0 && self.inside((x1 + 1) as f64, y) {
                x1 += 1;
            }
            if x0 <= x1 {
                f(x0 as usize, x1 as usize);
            }
        };
        if a.abs() <= f64::EPSILON * (b.abs() + c.abs()) {
            // Linear: 2 b x' + c < 0.
            if b > 0.0 {
                emit(f64::NEG_INFINITY, -c / (2.0 * b));
            } else if b < 0.0 {
                emit(-c / (2.0 * b), f64::INFINITY);
            } else if c < 0.0 {
                emit(f64::NEG_INFINITY, f64::INFINITY);
            }
            return;
        }
        let disc = b * b - a * c;
        if disc <= 0.0 {
            if a < 0.0 {
                emit(f64::NEG_INFINITY, f64::INFINITY);
            }
            return;
        }
        let s = disc.sqrt();
        let (r1, r2) = {
            let (u, v) = ((-b - s) / a, (-b + s) / a);
            (u.min(v), u.max(v))
        };
        if a > 0.0 {
            emit(r1, r2);
        } else {
            emit(f64::NEG_INFINITY, r1);
            emit(r2, f64::INFINITY);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::edt::distance_transform;

    fn run(m: &[u8], h: usize, w: usize, goal: [f64; 2], clearance: f64) -> Vec<f32> {
        let mask = Mask::new(m, h, w).unwrap();
        geodesic_distance(
            &mask,
            &GeodesicParams {
                goal,
                clearance,
                floor_homography: None,
            },
        )
        .unwrap()
    }

    /// Shortest path on a grid restricted to `cells`, with the pixel stencil and its rules.
    fn stencil_path(cells: &std::collections::HashSet<(i32, i32)>, to: (i32, i32)) -> f64 {
        let moves = pixel_stencil();
        let mut dist = std::collections::HashMap::new();
        dist.insert((0, 0), 0f64);
        let mut heap = std::collections::BinaryHeap::new();
        heap.push((std::cmp::Reverse(0u64), (0, 0)));
        while let Some((std::cmp::Reverse(k), u)) = heap.pop() {
            let d = f64::from_bits(k);
            if d > dist[&u] {
                continue;
            }
            for &(dx, dy) in &moves {
                let ok = segment_pixels(dx, dy)
                    .iter()
                    .all(|&(i, j)| cells.contains(&(u.0 + i, u.1 + j)));
                if !ok {
                    continue;
                }
                let v = (u.0 + dx, u.1 + dy);
                let nd = d + ((dx * dx + dy * dy) as f64).sqrt();
                if nd < *dist.get(&v).unwrap_or(&f64::INFINITY) {
                    dist.insert(v, nd);
                    heap.push((std::cmp::Reverse(nd.to_bits()), v));
                }
            }
        }
        dist[&to]
    }

    #[test]
    fn corridor_bound_holds_for_every_segment_up_to_64_pixels() {
        // Inside a corridor that is exactly the pixels a straight segment meets, the stencil's
        // path is at most 4.77 % longer than the segment (the bound the docs state).
        let mut worst = (0f64, (0, 0));
        for a in 1..=64i32 {
            for b in 0..=a {
                if gcd(a, b) != 1 {
                    continue; // a multiple is a chain of its primitive segment
                }
                let mut cells: std::collections::HashSet<(i32, i32)> =
                    segment_pixels(a, b).into_iter().collect();
                cells.insert((0, 0));
                let ratio = stencil_path(&cells, (a, b)) / ((a * a + b * b) as f64).sqrt();
                if ratio > worst.0 {
                    worst = (ratio, (a, b));
                }
            }
        }
        assert!(worst.0 <= 1.0477, "worst corridor {worst:?}");
        assert_eq!(worst.1, (5, 4));
    }

    fn gcd(a: i32, b: i32) -> i32 {
        if b == 0 {
            a
        } else {
            gcd(b, a % b)
        }
    }

    #[test]
    fn empty_corridor_is_straight() {
        let (h, w) = (5usize, 40usize);
        let m = vec![1u8; h * w];
        let d = run(&m, h, w, [0.0, 2.0], 0.0);
        for c in 0..w {
            assert_eq!(d[2 * w + c], c as f32, "column {c}");
        }
        // Open floor: within 2.75 % of the straight line, never below it.
        for r in 0..h {
            for c in 0..w {
                let e = ((c * c + (r as i64 - 2).pow(2) as usize) as f64).sqrt();
                let g = d[r * w + c] as f64;
                assert!(
                    g >= e - 1e-4 && g <= e * 1.0275 + 1e-4,
                    "({r}, {c}): {g} vs {e}"
                );
            }
        }
    }

    #[test]
    fn l_bend_goes_around_the_corner() {
        // An L: a vertical arm (columns 0..3) and a horizontal arm (rows 17..20).
        let (h, w) = (20usize, 20usize);
        let mut m = vec![0u8; h * w];
        for r in 0..h {
            for c in 0..w {
                if c < 3 || r >= 17 {
                    m[r * w + c] = 1;
                }
            }
        }
        let d = run(&m, h, w, [1.0, 0.0], 0.0);
        // From the top of the vertical arm to the end of the horizontal one: the any-angle path
        // bends at the inner corner, pixel (2, 17) (x, y).
        let ref_len = (1f64 + 17.0 * 17.0).sqrt() + (17f64 * 17.0 + 1.0).sqrt();
        let g = d[18 * w + 19] as f64;
        assert!(
            g >= ref_len - 1e-3 && g <= ref_len * 1.0477,
            "{g} vs {ref_len}"
        );
        // Far longer than the straight line through the wall.
        assert!(g > 1.3 * (18f64 * 18.0 + 18.0 * 18.0).sqrt());
        assert!(d[5 * w + 10].is_infinite());
    }

    #[test]
    fn unreachable_pocket_is_infinite() {
        let (h, w) = (12usize, 12usize);
        let mut m = vec![1u8; h * w];
        // A closed ring of wall around (8, 8); only touching diagonally at one corner, which
        // must not be crossed.
        for r in 5..12 {
            for c in 5..12 {
                if r == 5 || c == 5 {
                    m[r * w + c] = 0;
                }
            }
        }
        m[5 * w + 5] = 1; // a diagonal gap (4, 4) -> (6, 6) through the corner: blocked
        m[5 * w + 6] = 0;
        let d = run(&m, h, w, [0.0, 0.0], 0.0);
        for r in 6..12 {
            for c in 6..12 {
                assert!(d[r * w + c].is_infinite(), "({r}, {c}) reached");
            }
        }
        assert!(d[5 * w + 5].is_finite());
        assert!(d[11 * w + 4].is_finite());
        assert!(d[5 * w + 4].is_finite());
    }

    #[test]
    fn clearance_closes_a_gap() {
        // Two rooms joined by a 5-pixel doorway: open at clearance 2, shut at clearance 3.5.
        let (h, w) = (30usize, 41usize);
        let mut m = vec![1u8; h * w];
        for r in 0..h {
            if !(12..17).contains(&r) {
                m[r * w + 20] = 0;
            }
        }
        let open = run(&m, h, w, [5.0, 14.0], 2.0);
        assert!(open[14 * w + 35].is_finite());
        let shut = run(&m, h, w, [5.0, 14.0], 3.5);
        assert!(shut[14 * w + 35].is_infinite());
        assert!(shut[14 * w + 10].is_finite());
        // Passable exactly where the exact EDT is at least the clearance (same room).
        let mask = Mask::new(&m, h, w).unwrap();
        let edt = distance_transform(&mask);
        for r in 0..h {
            for c in 0..20 {
                let i = r * w + c;
                assert_eq!(shut[i].is_finite(), edt[i] >= 3.5, "({r}, {c})");
            }
        }
    }

    #[test]
    fn pooled_buffers_change_no_result() {
        // Large enough that every per-pixel buffer is pooled; obstacles, thin floor and a
        // clearance so that every pooled buffer is used. A second scene with other sizes runs
        // in between, so the first one's rerun gets buffers full of another call's values.
        let scene = |h: usize, w: usize, seed: u64| {
            let mut s = seed;
            let mut m = vec![1u8; h * w];
            for _ in 0..40 {
                let (r0, c0) = (
                    (lcg(&mut s) % h as u64) as usize,
                    (lcg(&mut s) % w as u64) as usize,
                );
                for r in r0..(r0 + 25).min(h) {
                    for c in c0..(c0 + 3 + (lcg(&mut s) % 30) as usize).min(w) {
                        m[r * w + c] = 0;
                    }
                }
            }
            for c in 0..w {
                m[(h / 3) * w + c] = u8::from(c % 97 == 0); // a wall with 1-px necks
            }
            let g = [(w / 2) as f64, (2 * h / 3) as f64];
            m[2 * h / 3 * w + w / 2] = 1;
            (m, g)
        };
        let persp = [0.01, 0.0005, -3.0, 0.0002, -0.006, 4.0, 0.0001, 0.002, 1.0];
        let call = |m: &[u8], h: usize, w: usize, goal: [f64; 2], cl: f64, hm| {
            let mask = Mask::new(m, h, w).unwrap();
            let params = GeodesicParams {
                goal,
                clearance: cl,
                floor_homography: hm,
            };
            geodesic_distance(&mask, &params).unwrap()
        };
        let (a, ga) = scene(700, 900, 3);
        let (b, gb) = scene(500, 1100, 8);
        for (cl, hm) in [
            (0.0, None),
            (3.0, None),
            (0.0, Some(persp)),
            (0.02, Some(persp)),
        ] {
            let first = call(&a, 700, 900, ga, cl, hm);
            let other = call(&b, 500, 1100, gb, cl, hm);
            let again = call(&a, 700, 900, ga, cl, hm);
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(
                bits(&first),
                bits(&again),
                "clearance {cl}, homography {hm:?}"
            );
            assert_eq!(bits(&other), bits(&call(&b, 500, 1100, gb, cl, hm)));
            assert!(first.iter().any(|x| x.is_finite() && *x > 0.0));
            assert!(pool::held() <= pool::MAX_BYTES);
        }
    }

    #[test]
    fn similarity_homography_scales_the_pixel_result() {
        let (h, w) = (30usize, 41usize);
        let mut m = vec![1u8; h * w];
        for r in 3..25 {
            m[r * w + 20] = 0;
        }
        let px = run(&m, h, w, [5.0, 14.0], 0.0);
        let (s, th) = (0.01f64, 0.3f64);
        let hm = [
            s * th.cos(),
            -s * th.sin(),
            1.0,
            s * th.sin(),
            s * th.cos(),
            -2.0,
            0.0,
            0.0,
            1.0,
        ];
        let mask = Mask::new(&m, h, w).unwrap();
        let fl = geodesic_distance(
            &mask,
            &GeodesicParams {
                goal: [5.0, 14.0],
                clearance: 0.0,
                floor_homography: Some(hm),
            },
        )
        .unwrap();
        // The same graph scaled by s, except that in floor units interior pixels also take the
        // long moves: never longer, and both above the any-angle distance.
        for (a, b) in px.iter().zip(&fl) {
            assert_eq!(a.is_finite(), b.is_finite());
            if a.is_finite() {
                let (a, b) = (*a as f64 * s, *b as f64);
                assert!(
                    b <= a * (1.0 + 1e-5) + 1e-7 && b >= a / 1.0612 - 1e-7,
                    "{a} vs {b}"
                );
            }
        }
    }

    /// The graph of a mask, as `geodesic_distance` builds it, with the goal's padded index.
    fn graph_of(
        m: &[u8],
        h: usize,
        w: usize,
        goal: [f64; 2],
        hm: Option<[f64; 9]>,
    ) -> (Graph, usize) {
        let mask = Mask::new(m, h, w).unwrap();
        let map = hm.map(|h| {
            let gw = h[6] * goal[0] + h[7] * goal[1] + h[8];
            FloorMap {
                h,
                side: gw.signum(),
            }
        });
        let mut dirs = match &map {
            None => pixel_stencil(),
            Some(fm) => refined_stencil(&mask, fm, &|r, c| mask.floor(r, c)),
        };
        dirs.sort_by_key(|&(dx, dy)| dx * dx + dy * dy);
        let short = if map.is_some() {
            dirs.len()
        } else {
            dirs.iter()
                .filter(|&&(dx, dy)| dx * dx + dy * dy <= 5)
                .count()
        };
        let pad = dirs
            .iter()
            .map(|&(dx, dy)| dx.abs().max(dy.abs()))
            .max()
            .unwrap() as usize;
        let (hp, wp) = (h + 2 * pad, w + 2 * pad);
        let mut passable = vec![0u8; hp * wp];
        for r in 0..h {
            for c in 0..w {
                passable[(r + pad) * wp + c + pad] = m[r * w + c];
            }
        }
        let moves = build_moves(&dirs, short, wp);
        let interior = interior_flags(&passable, hp, wp, pad);
        let coords = map.as_ref().map(|fm| {
            let (xs, ys) = floor_points_checked(&mask, fm, goal, 3).unwrap();
            (repad(xs, h, w, 3, pad), repad(ys, h, w, 3, pad))
        });
        let extra = coords
            .as_ref()
            .and_then(|(xs, ys)| thin_moves(&passable, &interior, hp, wp, pad, xs, ys, &dirs));
        let move_bits = coords
            .is_some()
            .then(|| MoveBits::build(&passable, &interior, h, w, pad, &moves));
        let g = Graph {
            h,
            w,
            wp,
            pad,
            passable,
            interior,
            moves,
            short,
            coords,
            extra,
            move_bits,
        };
        let goal = (goal[1] as usize + pad) * wp + goal[0] as usize + pad;
        (g, goal)
    }

    #[test]
    fn sweeps_equal_dijkstra() {
        let mut s = 11u64;
        let persp = [0.02, 0.001, -3.0, 0.0005, -0.012, 4.0, 0.0002, 0.004, 1.0];
        let mut with_thin_moves = 0;
        for trial in 0..60 {
            let h = 8 + (lcg(&mut s) % 40) as usize;
            let w = 8 + (lcg(&mut s) % 50) as usize;
            let density = 2 + (trial % 4) as u64;
            let mut m: Vec<u8> = (0..h * w)
                .map(|_| u8::from(lcg(&mut s) % 10 >= density))
                .collect();
            let goal = [(w / 2) as f64, (h / 2) as f64];
            m[h / 2 * w + w / 2] = 1;
            let hm = (trial % 2 == 1).then_some(persp);
            let (g, gi) = graph_of(&m, h, w, goal, hm);
            with_thin_moves += usize::from(g.extra.is_some());
            let a = sweeps(&g, gi).expect("converges");
            let b = dijkstra(&g, gi);
            for (i, (x, y)) in a.iter().zip(&b).enumerate() {
                assert_eq!(x.is_finite(), y.is_finite(), "trial {trial} pixel {i}");
                if x.is_finite() {
                    assert!(
                        (x - y).abs() <= 1e-5 * (1.0 + y.abs()),
                        "trial {trial} pixel {i}: {x} vs {y}"
                    );
                }
            }
        }
        // Most floor-units trials have thin pixels' moves (both solvers use them).
        assert!(with_thin_moves >= 20, "{with_thin_moves}");
    }

    #[test]
    fn a_maze_falls_back_to_dijkstra() {
        // Vertical walls with gaps alternately at the bottom and the top: the path turns between
        // down and up at every wall, more often than the sweeps allow.
        let (h, w) = (12usize, 3 * 60 + 1);
        let mut m = vec![1u8; h * w];
        for k in 1..=60 {
            let c = 3 * k - 1;
            for r in 0..h {
                let gap = if k % 2 == 1 { r == h - 1 } else { r == 0 };
                if !gap {
                    m[r * w + c] = 0;
                }
            }
        }
        let (g, gi) = graph_of(&m, h, w, [0.0, 0.0], None);
        assert!(sweeps(&g, gi).is_none());
        let want = dijkstra(&g, gi);
        let got = run(&m, h, w, [0.0, 0.0], 0.0);
        for r in 0..h {
            for c in 0..w {
                let v = want[(r + g.pad) * g.wp + c + g.pad];
                assert_eq!(got[r * w + c].to_bits(), v.to_bits(), "({r}, {c})");
            }
        }
        // Down and up 60 times: at least 60 * (h - 1) pixels long.
        assert!(got[w - 1] > 60.0 * (h - 1) as f32);
    }

    /// The plain pull of [`pull_floor`]: every move and column, in order.
    fn plain_pull(
        best: &mut [f32],
        d: &[f32],
        xs: &[f32],
        ys: &[f32],
        base: usize,
        col: usize,
        pulls: &[Pull<'_>],
    ) {
        for p in pulls {
            for (i, b) in best.iter_mut().enumerate() {
                let c = col + i;
                if p.allowed[c >> 6] >> (c & 63) & 1 == 0 {
                    continue;
                }
                let (u, v) = (base + i, (base + i).wrapping_add_signed(p.off));
                let (ex, ey) = (xs[v] - xs[u], ys[v] - ys[u]);
                *b = b.min(d[v] + (ex * ex + ey * ey).sqrt());
            }
        }
    }

    #[test]
    fn pull_floor_equals_the_plain_pull_bit_for_bit() {
        // Rows of a 3-row grid; the middle one pulls from the others. Some distances are
        // infinite, and some start one ulp above a candidate or equal to it (the square-root
        // skip must keep those).
        let mut s = 5u64;
        let rnd = |s: &mut u64| (lcg(s) % 1_000_000) as f32 / 1_000_000.0;
        for trial in 0..200 {
            // Mostly short rows; every tenth one long enough for pull_floor_par to split it.
            let w = if trial % 10 == 9 {
                PAR_COLUMNS + (lcg(&mut s) % 600) as usize
            } else {
                1 + (lcg(&mut s) % 70) as usize
            };
            let wp = w + 4;
            let scale = [1e-3f32, 1.0, 300.0][trial % 3];
            let n = 3 * wp;
            let xs: Vec<f32> = (0..n).map(|_| rnd(&mut s) * scale).collect();
            let ys: Vec<f32> = (0..n).map(|_| rnd(&mut s) * scale).collect();
            let d: Vec<f32> = (0..n)
                .map(|_| {
                    if lcg(&mut s).is_multiple_of(5) {
                        f32::INFINITY
                    } else {
                        rnd(&mut s) * scale * 10.0
                    }
                })
                .collect();
            let base = wp + 2;
            let offs: Vec<isize> = [
                -(wp as isize) - 1,
                -(wp as isize) + 2,
                wp as isize,
                wp as isize - 2,
            ]
            .into_iter()
            .take(1 + trial % 4)
            .collect();
            let mut best: Vec<f32> = (0..w)
                .map(|i| {
                    let (u, v) = (base + i, (base + i).wrapping_add_signed(offs[0]));
                    let (ex, ey) = (xs[v] - xs[u], ys[v] - ys[u]);
                    let c = d[v] + (ex * ex + ey * ey).sqrt();
                    match lcg(&mut s) % 4 {
                        0 => f32::INFINITY,
                        1 => c,
                        2 if c.is_finite() => f32::from_bits(c.to_bits() + 1),
                        _ => d[base + i],
                    }
                })
                .collect();
            // Column masks starting at a random column (all set, none set, or random bits).
            let col = (lcg(&mut s) % 130) as usize;
            let words = (col + w).div_ceil(64) + 2;
            let masks: Vec<Vec<u64>> = offs
                .iter()
                .map(|_| {
                    (0..words)
                        .map(|_| match trial % 5 {
                            0 => !0u64,
                            1 => 0,
                            _ => lcg(&mut s) ^ (lcg(&mut s) << 32),
                        })
                        .collect()
                })
                .collect();
            let pulls: Vec<Pull<'_>> = offs
                .iter()
                .zip(&masks)
                .map(|(&off, m)| Pull { off, allowed: m })
                .collect();
            let start = best.clone();
            let mut want = best.clone();
            plain_pull(&mut want, &d, &xs, &ys, base, col, &pulls);
            pull_floor(&mut best, &d, &xs, &ys, base, col, &pulls);
            let same = |got: &[f32], path: &str| {
                for (i, (a, b)) in got.iter().zip(&want).enumerate() {
                    assert_eq!(
                        a.to_bits(),
                        b.to_bits(),
                        "trial {trial} column {i} ({path}): {a} vs {b}"
                    );
                }
            };
            same(&best, "dispatched");
            // Every path, not only the one this machine dispatches to.
            let mut lane = start.clone();
            for i in 0..w {
                pull_floor_lane(&mut lane, &d, &xs, &ys, base + i, i, col + i, &pulls);
            }
            same(&lane, "scalar");
            #[cfg(target_arch = "x86_64")]
            {
                if std::arch::is_x86_feature_detected!("avx2") {
                    let mut b = start.clone();
                    // SAFETY: AVX2 is present; the rows and masks are those pull_floor checked.
                    unsafe { pull_floor_avx2(&mut b, &d, &xs, &ys, base, col, &pulls, n) };
                    same(&b, "avx2");
                }
                if std::arch::is_x86_feature_detected!("avx512f") {
                    let mut b = start.clone();
                    // SAFETY: as above, with AVX-512F.
                    unsafe { pull_floor_avx512(&mut b, &d, &xs, &ys, base, col, &pulls, n) };
                    same(&b, "avx512");
                }
            }
            let mut par = want.clone();
            par.fill(f32::INFINITY);
            let mut want_inf = par.clone();
            plain_pull(&mut want_inf, &d, &xs, &ys, base, col, &pulls);
            pull_floor_par(&mut par, &d, &xs, &ys, base, col, &pulls);
            assert_eq!(par, want_inf, "trial {trial}");
        }
    }

    #[test]
    fn along_row_scans_equal_the_plain_loops() {
        let mut s = 9u64;
        for trial in 0..300 {
            let w = 1 + (lcg(&mut s) % 90) as usize;
            let pass: Vec<u8> = (0..w)
                .map(|_| u8::from(!lcg(&mut s).is_multiple_of(6)))
                .collect();
            let hcost: Vec<f32> = (0..w)
                .map(|_| 0.5 + (lcg(&mut s) % 100) as f32 / 50.0)
                .collect();
            let row: Vec<f32> = (0..w)
                .map(|c| {
                    if pass[c] == 0 || lcg(&mut s).is_multiple_of(3) {
                        f32::INFINITY
                    } else {
                        (lcg(&mut s) % 400) as f32 / 4.0
                    }
                })
                .collect();
            let mut want = row.clone();
            let mut want_fwd = Span::EMPTY;
            for c in 1..w {
                if pass[c] != 0 && pass[c - 1] != 0 && want[c - 1] + hcost[c] < want[c] {
                    want[c] = want[c - 1] + hcost[c];
                    want_fwd = want_fwd.with(c, c);
                }
            }
            let mut got = row.clone();
            assert_eq!(
                along_row_forward(&mut got, &hcost, &pass),
                want_fwd,
                "trial {trial}"
            );
            assert_eq!(got, want, "trial {trial} forward");
            // Backward from the forward result, and from the original row.
            for start in [want.clone(), row.clone()] {
                let mut want_b = start.clone();
                let mut want_bwd = Span::EMPTY;
                for c in (0..w.saturating_sub(1)).rev() {
                    if pass[c] != 0 && pass[c + 1] != 0 && want_b[c + 1] + hcost[c + 1] < want_b[c]
                    {
                        want_b[c] = want_b[c + 1] + hcost[c + 1];
                        want_bwd = want_bwd.with(c, c);
                    }
                }
                let mut got_b = start.clone();
                assert_eq!(
                    along_row_backward(&mut got_b, &hcost, &pass),
                    want_bwd,
                    "trial {trial}"
                );
                assert_eq!(got_b, want_b, "trial {trial} backward");
            }
        }
    }

    #[test]
    fn ray_tree_targets_follow_exactly_their_segment_pixels() {
        // Every pixel centre within the radius is one target, and the checks on the way to it
        // are exactly the pixels its segment meets (the line-of-sight rule of the moves).
        let tree = ray_tree();
        let mut seen = std::collections::HashSet::new();
        let mut path: Vec<(usize, (i32, i32))> = Vec::new();
        for (i, s) in tree.iter().enumerate() {
            while path.last().is_some_and(|&(k, _)| tree[k].end as usize <= i) {
                path.pop();
            }
            if s.target {
                let mut want = segment_pixels(s.dx, s.dy);
                want.sort();
                let mut got: Vec<(i32, i32)> = path
                    .iter()
                    .filter(|&&(k, _)| !tree[k].target)
                    .map(|&(_, p)| p)
                    .collect();
                got.sort();
                assert_eq!(got, want, "target ({}, {})", s.dx, s.dy);
                assert!(seen.insert((s.dx, s.dy)), "({}, {}) twice", s.dx, s.dy);
            }
            assert!(s.end as usize > i);
            path.push((i, (s.dx, s.dy)));
        }
        let r = THIN_RADIUS;
        let all = (-r..=r)
            .flat_map(|a| (-r..=r).map(move |b| (a, b)))
            .filter(|&(a, b)| (a, b) != (0, 0) && a * a + b * b <= r * r)
            .count();
        assert_eq!(seen.len(), all);
    }

    /// Floor-units distance along a single-pixel corridor (the pixels the segment (0, 0) ->
    /// (a, b) meets) under the linear map `m`, over the straight floor length.
    fn corridor_ratio(a: i32, b: i32, m: [f64; 4]) -> f64 {
        let (w, h) = (a.unsigned_abs() as usize + 3, b.unsigned_abs() as usize + 3);
        let (ox, oy) = (if a < 0 { w - 2 } else { 1 }, if b < 0 { h - 2 } else { 1 });
        let mut mask = vec![0u8; h * w];
        mask[oy * w + ox] = 1;
        for (i, j) in segment_pixels(a, b) {
            mask[(oy as i32 + j) as usize * w + (ox as i32 + i) as usize] = 1;
        }
        let hm = [m[0], m[1], 0.5, m[2], m[3], -0.25, 0.0, 0.0, 1.0];
        let d = geodesic_distance(
            &Mask::new(&mask, h, w).unwrap(),
            &GeodesicParams {
                goal: [ox as f64, oy as f64],
                clearance: 0.0,
                floor_homography: Some(hm),
            },
        )
        .unwrap();
        let end = (oy as i32 + b) as usize * w + (ox as i32 + a) as usize;
        let (fx, fy) = (
            m[0] * a as f64 + m[1] * b as f64,
            m[2] * a as f64 + m[3] * b as f64,
        );
        d[end] as f64 / (fx * fx + fy * fy).sqrt()
    }

    #[test]
    fn single_pixel_corridors_under_anisotropy_are_within_8_percent() {
        // Anisotropy 3 (singular values 0.01 and 0.03) stretched along 8 directions; every
        // primitive corridor direction up to 24 pixels in every quadrant. Without the thin
        // pixels' extra moves the direction (5, 4) alone is 34 % long.
        let mut worst = (0f64, (0, 0), 0);
        for k in 0..8 {
            let t = k as f64 * std::f64::consts::PI / 8.0;
            let (c, s) = (t.cos(), t.sin());
            // R diag(1, 3) R^T / 100.
            let m = [
                (c * c + 3.0 * s * s) / 100.0,
                (1.0 - 3.0) * c * s / 100.0,
                (1.0 - 3.0) * c * s / 100.0,
                (s * s + 3.0 * c * c) / 100.0,
            ];
            for a in 1..=24i32 {
                for b in 0..=24i32 {
                    if gcd(a, b) != 1 {
                        continue;
                    }
                    for (x, y) in [(a, b), (-b, a)] {
                        let r = corridor_ratio(x, y, m);
                        if r > worst.0 {
                            worst = (r, (x, y), k);
                        }
                    }
                }
            }
        }
        assert!(worst.0 >= 1.0 - 1e-5 && worst.0 <= 1.08, "worst {worst:?}");
    }

    fn lcg(seed: &mut u64) -> u64 {
        *seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        *seed >> 33
    }

    #[test]
    fn bad_arguments_name_themselves() {
        let m = vec![1u8, 1, 0, 1, 1, 1, 1, 1, 1];
        let mask = Mask::new(&m, 3, 3).unwrap();
        let p = |goal, clearance, floor_homography| GeodesicParams {
            goal,
            clearance,
            floor_homography,
        };
        let id = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
        let cases = [
            (p([f64::NAN, 0.0], 0.0, None), "goal_xy"),
            (p([3.0, 0.0], 0.0, None), "goal_xy"),
            (p([2.0, 0.0], 0.0, None), "goal_xy"),
            (p([0.0, 0.0], 2.5, None), "goal_xy"),
            (p([0.0, 0.0], -1.0, None), "clearance"),
            (p([0.0, 0.0], f64::INFINITY, None), "clearance"),
            (p([0.0, 0.0], 0.0, Some([0.0; 9])), "floor_homography"),
            (p([0.0, 0.0], 0.0, Some([f64::NAN; 9])), "floor_homography"),
            // The horizon (w = 0) is the line y = 1: the goal on it, or floor across it.
            (
                p(
                    [0.0, 1.0],
                    0.0,
                    Some([1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0, -1.0]),
                ),
                "floor_homography",
            ),
            (
                p(
                    [0.0, 0.0],
                    0.0,
                    Some([1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0, -1.0]),
                ),
                "floor_homography",
            ),
        ];
        for (params, arg) in cases {
            let e = geodesic_distance(&mask, &params).unwrap_err();
            assert_eq!(e.arg(), arg, "{params:?}: {e}");
        }
        assert!(geodesic_distance(&mask, &p([0.0, 0.0], 0.0, Some(id))).is_ok());
    }
}
