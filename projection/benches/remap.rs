//! Milliseconds per panorama: 15 crops sampled from a 1024×512 ERP (paper grid), and the
//! labels splatted back. `benches/opencv_remap.py` times OpenCV doing the same work; run
//! both with `make bench` (see `benches/README.md`).

use criterion::{Criterion, criterion_group, criterion_main};
use projection::{CropGrid, CropSampler, Erp, Gray8, GridSpec, Rgb8, SplatMap};
use std::hint::black_box;

fn panorama() -> Rgb8 {
    let path =
        concat!(env!("CARGO_MANIFEST_DIR"), "/../fixtures/images/real_indoor_pano_1024x512.png");
    match image::open(path) {
        Ok(img) => {
            let rgb = img.to_rgb8();
            Rgb8::from_raw(rgb.width(), rgb.height(), rgb.into_raw())
                .unwrap_or_else(|_| Rgb8::filled(1024, 512, [90; 3]))
        }
        Err(_) => Rgb8::filled(1024, 512, [90; 3]),
    }
}

fn bench(c: &mut Criterion) {
    let grid = CropGrid::new(GridSpec::paper()).unwrap_or_else(|e| panic!("{e}"));
    let erp = Erp::new(1024).unwrap_or_else(|e| panic!("{e}"));
    let pano = panorama();
    let mut g = c.benchmark_group("paper_grid_1024x512");
    g.bench_function("build_sample_maps", |b| b.iter(|| black_box(CropSampler::new(&grid, erp))));
    let sampler = CropSampler::new(&grid, erp);
    g.bench_function("sample_15_crops", |b| b.iter(|| black_box(sampler.sample(black_box(&pano)))));
    g.bench_function("build_splat_maps", |b| b.iter(|| black_box(SplatMap::new(&grid, erp))));
    let splat = SplatMap::new(&grid, erp);
    let labels: Vec<Gray8> = (0..15).map(|i| Gray8::filled(256, 192, [i as u8])).collect();
    g.bench_function("splat_15_crops_nearest", |b| {
        b.iter(|| black_box(splat.splat_nearest(black_box(&labels), 255)))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
