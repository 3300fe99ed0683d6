//! Criterion benches of the TPV geometry core: concentric keypoints on a 1080p floor mask (with
//! and without clearance), the full exact distance transform, the geodesic cost-to-go (pixels
//! and floor metres, with and without clearance), and closed-loop tracking.
//!
//! `cargo bench --bench geometry`

use _core::{
    concentric_keypoints, distance_transform, geodesic_distance, simulate, GeodesicParams, Mask,
    PathTracker, RingParams, TrackerGains,
};
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use std::hint::black_box;

/// A 1920 x 1080 floor: a wall band at the top, eight boxes and four round obstacles.
fn floor_1080p() -> (Vec<u8>, usize, usize) {
    let (h, w) = (1080usize, 1920usize);
    let mut m = vec![1u8; h * w];
    for r in 0..200 {
        m[r * w..(r + 1) * w].fill(0);
    }
    let boxes = [
        (300, 400, 120, 80),
        (900, 300, 200, 100),
        (1500, 500, 90, 160),
        (600, 800, 150, 60),
        (1200, 750, 80, 80),
        (200, 900, 60, 120),
        (1700, 900, 100, 100),
        (1000, 500, 40, 200),
    ];
    for (c0, r0, bw, bh) in boxes {
        for r in r0..(r0 + bh).min(h) {
            m[r * w + c0..r * w + (c0 + bw).min(w)].fill(0);
        }
    }
    for (cx, cy, rad) in [
        (500i64, 600i64, 50i64),
        (1400, 350, 70),
        (800, 1000, 40),
        (1800, 300, 60),
    ] {
        for r in 0..h as i64 {
            for c in 0..w as i64 {
                if (r - cy).pow(2) + (c - cx).pow(2) <= rad * rad {
                    m[r as usize * w + c as usize] = 0;
                }
            }
        }
    }
    (m, h, w)
}

fn bench_keypoints(c: &mut Criterion) {
    let (m, h, w) = floor_1080p();
    let mask = Mask::new(&m, h, w).unwrap();
    let mut g = c.benchmark_group("keypoints_1080p");
    g.throughput(Throughput::Elements((h * w) as u64));
    for clearance in [0.0, 20.0, 60.0] {
        let p = RingParams {
            center: [960.0, 700.0],
            ring_spacing: 60.0,
            point_spacing: None,
            max_radius: None,
            clearance,
            start_angle: 0.0,
            floor_homography: None,
        };
        g.bench_with_input(
            BenchmarkId::new("clearance", clearance as u32),
            &p,
            |b, p| b.iter(|| black_box(concentric_keypoints(&mask, p).unwrap())),
        );
    }
    g.bench_function("distance_transform", |b| {
        b.iter(|| black_box(distance_transform(&mask)))
    });
    g.finish();
}

/// Image -> floor (metres) of a 90-degree camera 3 m up looking at a floor point 4 m ahead
/// (`PinholeCamera.look_at([0, 0, 3], [0, 4, 0], hfov_deg=90, width=1920, height=1080)`): the
/// floor rows of the mask span about 1.3 to 9.6 m.
const FLOOR_H_1080P: [f64; 9] = [
    2.077_562_326_869_807e-2,
    0.0,
    -1.993_421_052_631_579e1,
    0.0,
    -1.246_537_396_121_883_4e-2,
    2.268_074_792_243_768e1,
    0.0,
    5.540_166_204_986_151e-3,
    1.0,
];

fn bench_geodesic(c: &mut Criterion) {
    let (m, h, w) = floor_1080p();
    let mask = Mask::new(&m, h, w).unwrap();
    let mut g = c.benchmark_group("geodesic_1080p");
    g.throughput(Throughput::Elements((h * w) as u64));
    g.sample_size(20);
    let cases: [(&str, f64, Option<[f64; 9]>); 4] = [
        ("pixels_clearance_0", 0.0, None),
        ("pixels_clearance_20px", 20.0, None),
        ("floor_clearance_0", 0.0, Some(FLOOR_H_1080P)),
        ("floor_clearance_0.05m", 0.05, Some(FLOOR_H_1080P)),
    ];
    for (name, clearance, floor_homography) in cases {
        let p = GeodesicParams {
            goal: [960.0, 700.0],
            clearance,
            floor_homography,
        };
        g.bench_function(name, |b| {
            b.iter(|| black_box(geodesic_distance(&mask, &p).unwrap()))
        });
    }
    g.finish();
}

fn bench_tracking(c: &mut Criterion) {
    let wp = [[1.0, 0.0], [1.0, 1.0], [2.0, 1.0], [2.5, 0.2], [3.5, 0.5]];
    c.bench_function("track_zigzag_dt0.02", |b| {
        b.iter(|| {
            let mut t = PathTracker::new(&wp, TrackerGains::default()).unwrap();
            black_box(simulate(&mut t, [0.0, 0.0, 0.8], 0.02, 10_000, None).unwrap())
        })
    });
}

criterion_group!(benches, bench_keypoints, bench_geodesic, bench_tracking);
criterion_main!(benches);
