//! One panorama's pixels found in another through depth and pose
//! ([`projection::corresponding_pixels`]), the pair operation scene consensus repeats for every
//! covisible neighbour: 1024×512, two cameras 1.5 m apart in a 5 × 3 × 6 m box room whose
//! exact depth maps are computed here.

use criterion::{Criterion, criterion_group, criterion_main};
use projection::{
    DepthView, Occlusion, PixelOrigin, RigidTransform, corresponding_pixels,
    ray_in_camera_from_erp_px,
};
use std::hint::black_box;

fn pose(yaw: f64, t: [f64; 3]) -> RigidTransform {
    let (s, c) = yaw.sin_cos();
    let rows = [[c, 0.0, s, t[0]], [0.0, 1.0, 0.0, t[1]], [-s, 0.0, c, t[2]], [0.0, 0.0, 0.0, 1.0]];
    RigidTransform::from_rows(&rows).unwrap_or_else(|e| panic!("{e}"))
}

fn box_depth(pose: &RigidTransform, w: u32, h: u32, half: [f64; 3]) -> Vec<f32> {
    let mut d = Vec::with_capacity((w * h) as usize);
    for iy in 0..h {
        for ix in 0..w {
            let r =
                pose.rotation.mul_vec(ray_in_camera_from_erp_px(ix, iy, w, h, PixelOrigin::Centre));
            let c = pose.translation;
            let t = (0..3)
                .filter(|&a| r[a].abs() > 1e-12)
                .map(|a| ((if r[a] > 0.0 { half[a] } else { -half[a] }) - c[a]) / r[a])
                .fold(f64::INFINITY, f64::min);
            d.push(t as f32);
        }
    }
    d
}

fn bench(c: &mut Criterion) {
    let (w, h) = (1024, 512);
    let half = [2.5, 1.5, 3.0];
    let (a, b) = (pose(0.3, [0.0, 0.2, -0.5]), pose(-1.2, [1.2, 0.2, 0.4]));
    let (da, db) = (box_depth(&a, w, h, half), box_depth(&b, w, h, half));
    let view = |d, p| DepthView {
        depth_m: d,
        width: w,
        height: h,
        world_from_camera: p,
        origin: PixelOrigin::Centre,
    };
    let (va, vb) = (view(&da, &a), view(&db, &b));
    let tol = Occlusion { abs_m: 0.05, rel: 0.02 };
    c.bench_function("corresponding_pixels_1024x512", |bch| {
        bch.iter(|| {
            black_box(corresponding_pixels(&va, &vb, tol).unwrap_or_else(|e| panic!("{e}")))
        })
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20);
    targets = bench
}
criterion_main!(benches);
