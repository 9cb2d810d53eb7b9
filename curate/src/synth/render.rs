//! A small ray tracer: ERP rays from a camera position, nearest hit over the room and its
//! objects, textured Lambertian shading, 2×2 supersampled colour and exact centre-ray labels.

use rayon::prelude::*;

use super::scene::{CLASSES, Material, Scene, Shape, SynthClass};
use projection::{Erp, Gray8, Rgb8};

/// One rendered panorama.
#[derive(Debug, Clone)]
pub struct Rendered {
    /// Colour.
    pub rgb: Rgb8,
    /// Class id per pixel (ScanNet++ top-100), from the pixel-centre ray.
    pub semantic: Gray8,
    /// Instance id per pixel, from the pixel-centre ray.
    pub instance: Vec<u16>,
}

struct Hit {
    t: f64,
    normal: [f64; 3],
    class: SynthClass,
    instance: u16,
    material: Material,
    tint: [f64; 3],
}

fn cls(name: &str) -> SynthClass {
    CLASSES.iter().copied().find(|c| c.name == name).unwrap_or(CLASSES[0])
}

fn hash3(x: i64, y: i64, z: i64) -> f64 {
    let mut h = (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ (z as u64).wrapping_mul(0x1656_67B1_9E37_79F9);
    h ^= h >> 29;
    h = h.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    h ^= h >> 32;
    (h >> 11) as f64 / (1u64 << 53) as f64
}

/// Smooth value noise in [0, 1].
fn noise(p: [f64; 3]) -> f64 {
    let f = [p[0].floor(), p[1].floor(), p[2].floor()];
    let t = [p[0] - f[0], p[1] - f[1], p[2] - f[2]];
    let s = t.map(|v| v * v * (3.0 - 2.0 * v));
    let (x, y, z) = (f[0] as i64, f[1] as i64, f[2] as i64);
    let mut acc = 0.0;
    for dz in 0..2 {
        for dy in 0..2 {
            for dx in 0..2 {
                let w = (if dx == 1 { s[0] } else { 1.0 - s[0] })
                    * (if dy == 1 { s[1] } else { 1.0 - s[1] })
                    * (if dz == 1 { s[2] } else { 1.0 - s[2] });
                acc += w * hash3(x + dx, y + dy, z + dz);
            }
        }
    }
    acc
}

fn scale(p: [f64; 3], k: f64) -> [f64; 3] {
    [p[0] * k, p[1] * k, p[2] * k]
}

/// Brightness factor of a material at a point (hue is left alone).
fn texture(m: Material, p: [f64; 3], n: [f64; 3]) -> f64 {
    let fract = |v: f64| v - v.floor();
    match m {
        Material::Plaster => 1.0 + 0.08 * (noise(scale(p, 6.0)) - 0.5),
        Material::Planks => {
            let k = (p[2] / 0.18).floor();
            let gap = if fract(p[2] / 0.18) < 0.04 { 0.78 } else { 1.0 };
            let plank = 1.0 + 0.14 * (hash3(k as i64, 3, 11) - 0.5);
            let grain = 1.0 + 0.05 * ((p[0] * 30.0 + 6.0 * noise(scale(p, 2.0))).sin());
            gap * plank * grain
        }
        Material::Wood => 1.0 + 0.07 * (((p[0] + p[2]) * 22.0 + 5.0 * noise(scale(p, 3.0))).sin()),
        Material::Fabric => 1.0 + 0.10 * (noise(scale(p, 45.0)) - 0.5),
        Material::Panels => {
            let u = if n[0].abs() > 0.5 { p[2] } else { p[0] };
            let groove = fract(u * 2.2) < 0.035 || fract(p[1] * 1.6) < 0.035;
            if groove { 0.8 } else { 1.0 + 0.04 * (noise(scale(p, 9.0)) - 0.5) }
        }
        Material::Books => {
            let u = if n[0].abs() > 0.5 { p[2] } else { p[0] };
            if fract(p[1] / 0.38) < 0.06 {
                0.72
            } else {
                0.86 + 0.28 * hash3((u * 26.0).floor() as i64, (p[1] / 0.38).floor() as i64, 5)
            }
        }
        Material::Glass => {
            let u = if n[0].abs() > 0.5 { p[2] } else { p[0] };
            if fract(u / 0.45) < 0.05 || fract(p[1] / 0.55) < 0.05 {
                1.12
            } else {
                0.92 + 0.1 * noise(scale(p, 1.5))
            }
        }
        Material::Light => 1.0,
        Material::Painting => 0.8 + 0.4 * noise(scale(p, 5.0)),
    }
}

fn hit_box(o: [f64; 3], d: [f64; 3], min: [f64; 3], max: [f64; 3]) -> Option<(f64, [f64; 3])> {
    let mut tmin = f64::NEG_INFINITY;
    let mut tmax = f64::INFINITY;
    let mut axis = 0;
    let mut sign = 0.0;
    for a in 0..3 {
        if d[a].abs() < 1e-12 {
            if o[a] < min[a] || o[a] > max[a] {
                return None;
            }
            continue;
        }
        let inv = 1.0 / d[a];
        let (mut t0, mut t1) = ((min[a] - o[a]) * inv, (max[a] - o[a]) * inv);
        let mut s = -1.0;
        if t0 > t1 {
            std::mem::swap(&mut t0, &mut t1);
            s = 1.0;
        }
        if t0 > tmin {
            tmin = t0;
            axis = a;
            sign = s;
        }
        tmax = tmax.min(t1);
    }
    if tmax < tmin.max(1e-6) || tmin < 1e-6 {
        return None;
    }
    let mut n = [0.0; 3];
    n[axis] = sign;
    Some((tmin, n))
}

fn hit_cylinder(
    o: [f64; 3],
    d: [f64; 3],
    c: [f64; 2],
    r: f64,
    y0: f64,
    y1: f64,
) -> Option<(f64, [f64; 3])> {
    let mut best: Option<(f64, [f64; 3])> = None;
    let (ox, oz) = (o[0] - c[0], o[2] - c[1]);
    let a = d[0] * d[0] + d[2] * d[2];
    if a > 1e-12 {
        let b = 2.0 * (ox * d[0] + oz * d[2]);
        let cc = ox * ox + oz * oz - r * r;
        let disc = b * b - 4.0 * a * cc;
        if disc >= 0.0 {
            let t = (-b - disc.sqrt()) / (2.0 * a);
            let y = o[1] + t * d[1];
            if t > 1e-6 && y >= y0 && y <= y1 {
                let n = [(ox + t * d[0]) / r, 0.0, (oz + t * d[2]) / r];
                best = Some((t, n));
            }
        }
    }
    if d[1].abs() > 1e-12 {
        for (y, ny) in [(y0, -1.0), (y1, 1.0)] {
            let t = (y - o[1]) / d[1];
            if t > 1e-6 && (ox + t * d[0]).hypot(oz + t * d[2]) <= r && best.is_none_or(|b| t < b.0)
            {
                best = Some((t, [0.0, ny, 0.0]));
            }
        }
    }
    best
}

fn trace(scene: &Scene, o: [f64; 3], d: [f64; 3]) -> Hit {
    let [w, h, dep] = scene.room;
    let (hx, hz) = (w / 2.0, dep / 2.0);
    // Exit point of the room box: which wall, floor or ceiling the ray reaches.
    let mut t_room = f64::INFINITY;
    let mut face = 0;
    let bounds = [(-hx, hx), (0.0, h), (-hz, hz)];
    for a in 0..3 {
        if d[a].abs() > 1e-12 {
            let (lo, hi) = bounds[a];
            let t = if d[a] > 0.0 { (hi - o[a]) / d[a] } else { (lo - o[a]) / d[a] };
            if t < t_room {
                t_room = t;
                face = a * 2 + usize::from(d[a] > 0.0);
            }
        }
    }
    let (class, instance, normal, material) = match face {
        0 => (cls("wall"), scene.surfaces[2], [1.0, 0.0, 0.0], Material::Plaster),
        1 => (cls("wall"), scene.surfaces[3], [-1.0, 0.0, 0.0], Material::Plaster),
        2 => (cls("floor"), scene.surfaces[0], [0.0, 1.0, 0.0], Material::Planks),
        3 => (cls("ceiling"), scene.surfaces[1], [0.0, -1.0, 0.0], Material::Plaster),
        4 => (cls("wall"), scene.surfaces[4], [0.0, 0.0, 1.0], Material::Plaster),
        _ => (cls("wall"), scene.surfaces[5], [0.0, 0.0, -1.0], Material::Plaster),
    };
    let mut best = Hit { t: t_room, normal, class, instance, material, tint: [1.0; 3] };
    for obj in &scene.objects {
        for part in &obj.parts {
            let hit = match *part {
                Shape::Box { min, max } => hit_box(o, d, min, max),
                Shape::Cylinder { centre, radius, y0, y1 } => {
                    hit_cylinder(o, d, centre, radius, y0, y1)
                }
            };
            if let Some((t, n)) = hit
                && t < best.t
            {
                best = Hit {
                    t,
                    normal: n,
                    class: obj.class,
                    instance: obj.instance,
                    material: obj.material,
                    tint: obj.tint,
                };
            }
        }
    }
    best
}

/// The light of one view: a point light (room frame) and a white balance. Real cameras see
/// a room under other light from other places; a colour-based model errs differently.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lighting {
    /// Point light position, room frame.
    pub light: [f64; 3],
    /// Per-channel gain of the camera's white balance (1 = neutral).
    pub white: [f64; 3],
}

impl Lighting {
    /// The light of the curate-layout panoramas: under the ceiling's centre, neutral.
    pub fn standard(scene: &Scene) -> Self {
        Self { light: [0.0, scene.room[1] - 0.3, 0.0], white: [1.0; 3] }
    }
}

fn shade(scene: &Scene, o: [f64; 3], d: [f64; 3], hit: &Hit) -> [f64; 3] {
    shade_lit(o, d, hit, &Lighting::standard(scene))
}

fn shade_lit(o: [f64; 3], d: [f64; 3], hit: &Hit, lighting: &Lighting) -> [f64; 3] {
    let p = [o[0] + hit.t * d[0], o[1] + hit.t * d[1], o[2] + hit.t * d[2]];
    let f = texture(hit.material, p, hit.normal);
    if hit.material == Material::Light {
        return hit.class.albedo.map(|c| (c * f).min(1.0));
    }
    let light = lighting.light;
    let l = [light[0] - p[0], light[1] - p[1], light[2] - p[2]];
    let ln = (l[0] * l[0] + l[1] * l[1] + l[2] * l[2]).sqrt().max(1e-9);
    let cos = ((hit.normal[0] * l[0] + hit.normal[1] * l[1] + hit.normal[2] * l[2]) / ln).max(0.0);
    let k = 0.66 + 0.34 * cos;
    // × 1.0 for the neutral white balance: the curate layout's colours are unchanged.
    std::array::from_fn(|i| {
        (hit.class.albedo[i] * hit.tint[i] * f * k * lighting.white[i]).clamp(0.0, 1.0)
    })
}

/// One view rendered in the Realsee3D pixel convention, with its exact range per pixel.
#[derive(Debug, Clone)]
pub struct RenderedView {
    /// Colour, semantic and instance maps.
    pub maps: Rendered,
    /// Range along each pixel's ray (metres), row-major.
    pub range_m: Vec<f64>,
}

/// Renders the view whose camera-frame rays (x right, y down, z forward) map to room-frame
/// directions by `room_from_camera`, from `camera` (room frame), with the Realsee3D pixel
/// convention: pixel `(ix, iy)`'s label and range are those of the ray at `(ix, iy)` itself,
/// no half-pixel offset; its colour averages four rays around it.
pub fn render_view(
    scene: &Scene,
    camera: [f64; 3],
    room_from_camera: &projection::Mat3,
    lighting: &Lighting,
    width: u32,
) -> RenderedView {
    let (w, h) = (width.max(4), width.max(4) / 2);
    let ray =
        |x: f64, y: f64| room_from_camera.mul_vec(projection::ray_in_camera_at_erp_pos(x, y, w, h));
    type Row = (Vec<u8>, Vec<u8>, Vec<u16>, Vec<f64>);
    let rows: Vec<Row> = (0..h)
        .into_par_iter()
        .map(|v| {
            let mut row: Row = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
            for u in 0..w {
                let mut acc = [0.0; 3];
                for (sx, sy) in [(-0.25, -0.25), (0.25, -0.25), (-0.25, 0.25), (0.25, 0.25)] {
                    let d = ray(u as f64 + sx, v as f64 + sy);
                    let hit = trace(scene, camera, d);
                    let c = shade_lit(camera, d, &hit, lighting);
                    for i in 0..3 {
                        acc[i] += c[i] / 4.0;
                    }
                }
                row.0.extend(acc.map(|c| (c * 255.0).round().clamp(0.0, 255.0) as u8));
                let hit = trace(scene, camera, ray(u as f64, v as f64));
                row.1.push(hit.class.id);
                row.2.push(hit.instance);
                row.3.push(hit.t);
            }
            row
        })
        .collect();
    let (mut rgb, mut sem, mut inst, mut range_m) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for (r, s, i, d) in rows {
        rgb.extend(r);
        sem.extend(s);
        inst.extend(i);
        range_m.extend(d);
    }
    RenderedView {
        maps: Rendered {
            rgb: Rgb8::from_raw(w, h, rgb).unwrap_or_else(|_| Rgb8::filled(w, h, [0; 3])),
            semantic: Gray8::from_raw(w, h, sem).unwrap_or_else(|_| Gray8::filled(w, h, [255])),
            instance: inst,
        },
        range_m,
    }
}

/// The range from `camera` to the first surface along the unit direction `d` (room frame).
pub fn range_along(scene: &Scene, camera: [f64; 3], d: [f64; 3]) -> f64 {
    trace(scene, camera, d).t
}

/// Renders the panorama seen from `camera` at ERP width `width`.
pub fn render(scene: &Scene, camera: [f64; 3], width: u32) -> Rendered {
    let erp = match Erp::new(width) {
        Ok(e) => e,
        Err(_) => return render(scene, camera, 64),
    };
    let (w, h) = (erp.width(), erp.height());
    let rows: Vec<(Vec<u8>, Vec<u8>, Vec<u16>)> = (0..h)
        .into_par_iter()
        .map(|v| {
            let mut rgb = Vec::with_capacity(w as usize * 3);
            let mut sem = Vec::with_capacity(w as usize);
            let mut inst = Vec::with_capacity(w as usize);
            for u in 0..w {
                let mut acc = [0.0; 3];
                for (sx, sy) in [(0.25, 0.25), (0.75, 0.25), (0.25, 0.75), (0.75, 0.75)] {
                    let (lon, lat) = erp.lonlat_from_px(u as f64 + sx, v as f64 + sy);
                    let d = [lat.cos() * lon.sin(), lat.sin(), lat.cos() * lon.cos()];
                    let hit = trace(scene, camera, d);
                    let c = shade(scene, camera, d, &hit);
                    for i in 0..3 {
                        acc[i] += c[i] / 4.0;
                    }
                }
                rgb.extend(acc.map(|c| (c * 255.0).round().clamp(0.0, 255.0) as u8));
                let d = erp.ray_in_world_from_pixel(u, v);
                let hit = trace(scene, camera, d);
                sem.push(hit.class.id);
                inst.push(hit.instance);
            }
            (rgb, sem, inst)
        })
        .collect();
    let mut rgb = Vec::with_capacity(erp.len() * 3);
    let mut sem = Vec::with_capacity(erp.len());
    let mut inst = Vec::with_capacity(erp.len());
    for (r, s, i) in rows {
        rgb.extend(r);
        sem.extend(s);
        inst.extend(i);
    }
    Rendered {
        rgb: Rgb8::from_raw(w, h, rgb).unwrap_or_else(|_| Rgb8::filled(w, h, [0; 3])),
        semantic: Gray8::from_raw(w, h, sem).unwrap_or_else(|_| Gray8::filled(w, h, [255])),
        instance: inst,
    }
}

#[cfg(test)]
mod tests {
    use super::super::scene::generate_scene;
    use super::*;

    #[test]
    fn rendering_is_deterministic_and_labels_are_exact_classes() {
        let scene = generate_scene(7, 0, 2);
        let a = render(&scene, scene.cameras[0], 128);
        let b = render(&scene, scene.cameras[0], 128);
        assert_eq!(a.rgb.as_raw(), b.rgb.as_raw());
        assert_eq!(a.semantic.as_raw(), b.semantic.as_raw());
        let ids: std::collections::BTreeSet<u8> = a.semantic.as_raw().iter().copied().collect();
        for id in &ids {
            assert!(CLASSES.iter().any(|c| c.id == *id));
        }
        assert!(ids.len() >= 8, "at least 8 classes visible, got {ids:?}");
        // Top row is ceiling (or a lamp), bottom row is floor.
        assert!(a.semantic.as_raw()[..128].iter().all(|&c| c == 1 || c == 5));
        assert!(a.semantic.as_raw()[128 * 63..].iter().all(|&c| c == 2));
    }

    #[test]
    fn the_sofa_crosses_the_seam_of_the_first_panorama() {
        let scene = generate_scene(7, 0, 1);
        let r = render(&scene, scene.cameras[0], 256);
        let sofa = CLASSES.iter().find(|c| c.name == "sofa").unwrap().id;
        let (w, h) = (256usize, 128usize);
        let sem = r.semantic.as_raw();
        let left = (0..h).any(|v| sem[v * w] == sofa);
        let right = (0..h).any(|v| sem[v * w + w - 1] == sofa);
        assert!(left && right, "sofa on both sides of the seam");
    }
}
