//! Milliseconds per panorama of the `match` stage's computation at 1024×512 with the paper's
//! 15 crops and about 100 SAM masks: splatting the crop regions, merging them across crops,
//! the IoU of every mask against every merged region, the τ test, composition, and the raw
//! map. `benches/match_numpy.py` does the same computation on the same inputs with numpy
//! (written to `target/bench-match/` by this bench); `benches/compare_match.sh` runs both.
//!
//! Inputs: the ground truth of `fixtures/synth/scene_0000/pano_00` sampled (nearest) into the
//! 15 crops as crop label maps, and 100 masks: every ground-truth instance plus rectangles.

use std::io::Write;
use std::path::{Path, PathBuf};

use criterion::{Criterion, criterion_group, criterion_main};
use curate::api::BitMask;
use curate::api::Config;
use curate::api::MatchStage;
use curate::api::Vocabulary;
use projection::{CropGrid, Erp, Gray8, SplatMap};
use std::hint::black_box;

fn fixture(rel: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../fixtures/synth/scene_0000/pano_00"))
        .join(rel)
}

fn write_npy(path: &Path, descr: &str, shape: &[usize], bytes: &[u8]) {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let mut h = format!(
        "{{'descr': '{descr}', 'fortran_order': False, 'shape': ({},), }}",
        dims.join(", ")
    );
    while (10 + h.len() + 1) % 64 != 0 {
        h.push(' ');
    }
    h.push('\n');
    let mut f = std::fs::File::create(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut head = b"\x93NUMPY\x01\x00".to_vec();
    head.extend((h.len() as u16).to_le_bytes());
    head.extend(h.as_bytes());
    f.write_all(&head).and_then(|_| f.write_all(bytes)).unwrap_or_else(|e| panic!("{e}"));
}

fn inputs() -> (Vec<Gray8>, Vec<BitMask>) {
    let (w, h) = (1024u32, 512u32);
    let erp = Erp::new(w).unwrap_or_else(|e| panic!("{e}"));
    let sem = image::open(fixture("semantic.png")).unwrap_or_else(|e| panic!("{e}")).into_luma8();
    let inst = image::open(fixture("instance.png")).unwrap_or_else(|e| panic!("{e}")).into_luma16();
    let grid =
        CropGrid::new(Config::default().projection.grid_spec()).unwrap_or_else(|e| panic!("{e}"));
    let crops: Vec<Gray8> = grid
        .crops()
        .iter()
        .map(|c| {
            let mut g = Gray8::filled(c.width, c.height, [255]);
            for y in 0..c.height {
                for x in 0..c.width {
                    let (ex, ey) = erp.px_from_ray_in_world(c.ray_in_world_from_pixel(x, y));
                    let (u, v) = (
                        (ex.floor() as i64).rem_euclid(w as i64) as u32,
                        (ey.floor() as i64).clamp(0, h as i64 - 1) as u32,
                    );
                    g.set_pixel(x, y, [sem.get_pixel(u, v)[0]]);
                }
            }
            g
        })
        .collect();
    let mut ids: Vec<u16> = inst.as_raw().clone();
    ids.sort_unstable();
    ids.dedup();
    let mut masks: Vec<BitMask> = ids
        .iter()
        .map(|&id| {
            let mut m = BitMask::new(w, h);
            for (i, &v) in inst.as_raw().iter().enumerate() {
                if v == id {
                    m.set(i as u32 % w, i as u32 / w);
                }
            }
            m
        })
        .collect();
    let mut k = 0u32;
    while masks.len() < 100 {
        let (x0, y0) = ((k * 97) % 900, 60 + (k * 53) % 380);
        let (rw, rh) = (20 + (k * 31) % 110, 10 + (k * 17) % 60);
        let mut m = BitMask::new(w, h);
        for y in y0..(y0 + rh).min(h) {
            m.set_run(y, x0, x0 + rw);
        }
        masks.push(m);
        k += 1;
    }
    (crops, masks)
}

fn dump(dir: &Path, crops: &[Gray8], masks: &[BitMask], splat: &SplatMap) {
    std::fs::create_dir_all(dir).unwrap_or_else(|e| panic!("{e}"));
    let crop_bytes: Vec<u8> = crops.iter().flat_map(|c| c.as_raw().iter().copied()).collect();
    write_npy(&dir.join("crops.npy"), "|u1", &[crops.len(), 192, 256], &crop_bytes);
    let mask_bytes: Vec<u8> = masks.iter().flat_map(|m| m.to_u8()).collect();
    write_npy(&dir.join("masks.npy"), "|u1", &[masks.len(), 512, 1024], &mask_bytes);
    let mut pairs = Vec::new();
    let mut offsets = vec![0i64];
    for k in 0..splat.len() {
        let fp = splat.footprint(k);
        for (&e, &c) in fp.erp_pixels.iter().zip(&fp.crop_pixels) {
            pairs.extend((e as i64).to_le_bytes());
            pairs.extend((c as i64).to_le_bytes());
        }
        offsets.push(offsets[k] + fp.len() as i64);
    }
    write_npy(&dir.join("footprints.npy"), "<i8", &[pairs.len() / 16, 2], &pairs);
    let off: Vec<u8> = offsets.iter().flat_map(|o| o.to_le_bytes()).collect();
    write_npy(&dir.join("offsets.npy"), "<i8", &[offsets.len()], &off);
    let nearest: Vec<u8> = splat.nearest_crop().to_vec();
    write_npy(&dir.join("nearest.npy"), "|u1", &[512, 1024], &nearest);
}

fn bench(c: &mut Criterion) {
    let config = Config::default();
    let stage = MatchStage::new(&config, Vocabulary::builtin()).unwrap_or_else(|e| panic!("{e}"));
    let (crops, masks) = inputs();
    let grid = CropGrid::new(config.projection.grid_spec()).unwrap_or_else(|e| panic!("{e}"));
    let splat = SplatMap::new(&grid, Erp::new(1024).unwrap_or_else(|e| panic!("{e}")));
    dump(
        &PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../target/bench-match")),
        &crops,
        &masks,
        &splat,
    );
    let splats = stage.splat_regions(&crops, None);
    let (_, matched) = stage.match_masks(&splats, &masks);
    eprintln!("labelled masks {}", matched.iter().filter(|m| m.label.is_some()).count());
    let mut g = c.benchmark_group("match_1024x512");
    g.sample_size(20);
    g.bench_function(format!("{}_masks_15_crops", masks.len()), |b| {
        b.iter(|| {
            let raw = stage.raw_map(&crops);
            let splats = stage.splat_regions(&crops, None);
            let (regions, matched) = stage.match_masks(&splats, &masks);
            let labels: Vec<Option<u32>> = matched.iter().map(|m| m.label).collect();
            let refs: Vec<&BitMask> = masks.iter().collect();
            let composed = curate::api::compose(&refs, &labels, 1024, 512);
            black_box((raw.map(|r| r.as_raw().len()), regions.len(), composed.0.len()))
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
