//! Criterion benches of the TPV geometry core: concentric keypoints on a 1080p floor mask (with
//! and without clearance), the full exact distance transform, and closed-loop tracking.
//!
//! `cargo bench --bench geometry`

use _core::{
    concentric_keypoints, distance_transform, simulate, Mask, PathTracker, RingParams, TrackerGains,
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

fn bench_tracking(c: &mut Criterion) {
    let wp = [[1.0, 0.0], [1.0, 1.0], [2.0, 1.0], [2.5, 0.2], [3.5, 0.5]];
    c.bench_function("track_zigzag_dt0.02", |b| {
        b.iter(|| {
            let mut t = PathTracker::new(&wp, TrackerGains::default()).unwrap();
            black_box(simulate(&mut t, [0.0, 0.0, 0.8], 0.02, 10_000, None).unwrap())
        })
    });
}

criterion_group!(benches, bench_keypoints, bench_tracking);
criterion_main!(benches);
