//! Procedural room layouts: a box room with walls, floor and ceiling, and furniture built
//! from boxes and vertical cylinders, all seeded.

/// A class the synthetic world uses, with its ScanNet++ top-100 id and base albedo.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SynthClass {
    /// Class id in ScanNet++ top-100 order.
    pub id: u8,
    /// Class name.
    pub name: &'static str,
    /// Linear albedo in [0, 1].
    pub albedo: [f64; 3],
}

/// The palette: hues are well apart so colour-based stand-in models can tell classes apart
/// under shading, while textures keep surfaces from being flat.
pub const CLASSES: &[SynthClass] = &[
    SynthClass { id: 0, name: "wall", albedo: [0.78, 0.80, 0.60] },
    SynthClass { id: 1, name: "ceiling", albedo: [0.80, 0.84, 0.95] },
    SynthClass { id: 2, name: "floor", albedo: [0.58, 0.36, 0.18] },
    SynthClass { id: 3, name: "table", albedo: [0.92, 0.58, 0.20] },
    SynthClass { id: 4, name: "door", albedo: [0.48, 0.26, 0.42] },
    SynthClass { id: 5, name: "ceiling lamp", albedo: [0.98, 0.94, 0.35] },
    SynthClass { id: 6, name: "cabinet", albedo: [0.50, 0.36, 0.80] },
    SynthClass { id: 9, name: "chair", albedo: [0.10, 0.55, 0.58] },
    SynthClass { id: 12, name: "bookshelf", albedo: [0.55, 0.52, 0.12] },
    SynthClass { id: 14, name: "window", albedo: [0.45, 0.72, 0.98] },
    SynthClass { id: 23, name: "sofa", albedo: [0.20, 0.62, 0.24] },
    SynthClass { id: 25, name: "bed", albedo: [0.95, 0.62, 0.74] },
    SynthClass { id: 27, name: "trash can", albedo: [0.30, 0.34, 0.52] },
    SynthClass { id: 39, name: "picture", albedo: [0.95, 0.42, 0.62] },
];

/// The class with this name (a programming error if absent).
fn cls(name: &str) -> SynthClass {
    CLASSES.iter().copied().find(|c| c.name == name).unwrap_or(CLASSES[0])
}

/// Surface texture.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Material {
    /// Slight noise (walls, ceiling).
    Plaster,
    /// Planks along x.
    Planks,
    /// Wood grain.
    Wood,
    /// Fine fabric noise.
    Fabric,
    /// Panel grooves.
    Panels,
    /// Book spines.
    Books,
    /// Sky with mullions.
    Glass,
    /// Emissive.
    Light,
    /// A painting: coarse blotches.
    Painting,
}

/// A primitive shape in the room frame (x right, y up, z forward, floor at y = 0).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// Axis-aligned box.
    Box {
        /// Minimum corner.
        min: [f64; 3],
        /// Maximum corner.
        max: [f64; 3],
    },
    /// Vertical cylinder.
    Cylinder {
        /// Axis position (x, z).
        centre: [f64; 2],
        /// Radius.
        radius: f64,
        /// Bottom.
        y0: f64,
        /// Top.
        y1: f64,
    },
}

/// One object part with its class and instance.
#[derive(Debug, Clone, PartialEq)]
pub struct Object {
    /// Class.
    pub class: SynthClass,
    /// Instance id (≥ 1, unique in the scene).
    pub instance: u16,
    /// Parts (all share the class and instance).
    pub parts: Vec<Shape>,
    /// Texture.
    pub material: Material,
    /// Per-instance albedo tint, multiplicative, close to 1.
    pub tint: [f64; 3],
}

/// A room with objects and camera positions.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    /// `scene_NNNN`.
    pub id: String,
    /// Room size (x, y, z), centred on x and z, floor at y = 0.
    pub room: [f64; 3],
    /// Furniture (walls, floor and ceiling are implicit instances 1..=6).
    pub objects: Vec<Object>,
    /// Camera positions, one per panorama.
    pub cameras: Vec<[f64; 3]>,
    /// Instance ids of the room surfaces: floor, ceiling, wall −x, +x, −z, +z.
    pub surfaces: [u16; 6],
}

/// SplitMix64: small, fast, and identical on every platform.
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    /// Seeded generator.
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }

    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * ((self.next_u64() >> 11) as f64 / (1u64 << 53) as f64)
    }

    /// Uniform integer in [0, n).
    pub fn below(&mut self, n: u64) -> u64 {
        self.next_u64() % n.max(1)
    }
}

fn bx(min: [f64; 3], max: [f64; 3]) -> Shape {
    Shape::Box { min, max }
}

struct Builder {
    rng: Rng,
    objects: Vec<Object>,
    next_instance: u16,
}

impl Builder {
    fn add(&mut self, class: &str, material: Material, parts: Vec<Shape>) {
        let tint =
            [self.rng.range(0.94, 1.06), self.rng.range(0.94, 1.06), self.rng.range(0.94, 1.06)];
        self.objects.push(Object {
            class: cls(class),
            instance: self.next_instance,
            parts,
            material,
            tint,
        });
        self.next_instance += 1;
    }
}

/// Axis-aligned footprint (x0, z0, x1, z1) of an object, for placement and camera checks.
fn footprint(parts: &[Shape]) -> [f64; 4] {
    let mut f = [f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY];
    for p in parts {
        let (a, b) = match *p {
            Shape::Box { min, max } => ([min[0], min[2]], [max[0], max[2]]),
            Shape::Cylinder { centre, radius, .. } => {
                ([centre[0] - radius, centre[1] - radius], [centre[0] + radius, centre[1] + radius])
            }
        };
        f = [f[0].min(a[0]), f[1].min(a[1]), f[2].max(b[0]), f[3].max(b[1])];
    }
    f
}

fn overlaps(a: [f64; 4], b: [f64; 4], pad: f64) -> bool {
    a[0] < b[2] + pad && b[0] < a[2] + pad && a[1] < b[3] + pad && b[1] < a[3] + pad
}

/// Finds free floor for a footprint of `size` (x, z) by rejection sampling, against a
/// wall (+z or −x) or in the open, and reserves it.
fn place(
    taken: &mut Vec<[f64; 4]>,
    rng: &mut Rng,
    half: (f64, f64),
    size: [f64; 2],
    against_wall: bool,
) -> Option<[f64; 2]> {
    let (hx, hz) = half;
    for _ in 0..200 {
        let (x, z) = if against_wall {
            if rng.below(2) == 0 {
                (rng.range(-hx + 0.1, hx - size[0] - 0.1), hz - size[1])
            } else {
                (-hx, rng.range(-hz + 1.0, hz - size[1] - 0.1))
            }
        } else {
            (rng.range(-hx + 0.5, hx - size[0] - 0.5), rng.range(-hz + 1.1, hz - size[1] - 0.5))
        };
        let fp = [x, z, x + size[0], z + size[1]];
        if !taken.iter().any(|t| overlaps(*t, fp, 0.15)) {
            taken.push(fp);
            return Some([x, z]);
        }
    }
    None
}

/// A table with four legs on free floor, and two or three chairs around it.
fn add_table_and_chairs(
    b: &mut Builder,
    taken: &mut Vec<[f64; 4]>,
    rng: &mut Rng,
    half: (f64, f64),
) {
    let (hx, hz) = half;
    // Table with four legs.
    let tw = rng.range(1.2, 1.6);
    let td = rng.range(0.7, 0.9);
    if let Some([x, z]) = place(taken, rng, half, [tw, td], false) {
        let top = 0.74;
        let leg = 0.06;
        let mut parts = vec![bx([x, top - 0.05, z], [x + tw, top, z + td])];
        for (lx, lz) in [(x, z), (x + tw - leg, z), (x, z + td - leg), (x + tw - leg, z + td - leg)]
        {
            parts.push(bx([lx, 0.0, lz], [lx + leg, top - 0.05, lz + leg]));
        }
        b.add("table", Material::Wood, parts);
        // Chairs around it.
        let n_chairs = 2 + rng.below(2);
        let spots = [
            (x + tw * 0.3, z - 0.55),
            (x + tw * 0.6, z + td + 0.1),
            (x - 0.55, z + td * 0.3),
            (x + tw + 0.1, z + td * 0.3),
        ];
        for &(cx, cz) in spots.iter().take(n_chairs as usize) {
            let fp = [cx, cz, cx + 0.45, cz + 0.45];
            if taken.iter().skip(3).any(|t| overlaps(*t, fp, 0.02))
                || cx < -hx + 0.05
                || cx + 0.45 > hx - 0.05
                || cz < -hz + 0.05
                || cz + 0.45 > hz - 0.05
            {
                continue;
            }
            taken.push(fp);
            let s = 0.45;
            let mut parts = vec![
                bx([cx, 0.43, cz], [cx + s, 0.48, cz + s]),
                bx([cx, 0.48, cz + s - 0.05], [cx + s, 0.92, cz + s]),
            ];
            for (lx, lz) in
                [(cx, cz), (cx + s - 0.04, cz), (cx, cz + s - 0.04), (cx + s - 0.04, cz + s - 0.04)]
            {
                parts.push(bx([lx, 0.0, lz], [lx + 0.04, 0.43, lz + 0.04]));
            }
            b.add("chair", Material::Fabric, parts);
        }
    }
}

/// Camera 0 and further cameras on free floor, at least 1 m apart (stacked above camera 0
/// when the floor is full).
fn place_cameras(
    objects: &[Object],
    rng: &mut Rng,
    half: (f64, f64),
    cam0: [f64; 3],
    panos: u32,
) -> Vec<[f64; 3]> {
    let (hx, hz) = half;
    // Further cameras on free floor.
    let mut cameras = vec![cam0];
    let mut tries = 0;
    while (cameras.len() as u32) < panos && tries < 2000 {
        tries += 1;
        let c =
            [rng.range(-hx + 0.9, hx - 0.9), rng.range(1.3, 1.7), rng.range(-hz + 1.2, hz - 0.9)];
        let fp = [c[0] - 0.35, c[2] - 0.35, c[0] + 0.35, c[2] + 0.35];
        let clear = objects
            .iter()
            .all(|o| !overlaps(footprint(&o.parts), fp, 0.0) || o.class.name == "ceiling lamp");
        let apart = cameras.iter().all(|p| (p[0] - c[0]).hypot(p[2] - c[2]) > 1.0);
        if clear && apart {
            cameras.push(c);
        }
    }
    while (cameras.len() as u32) < panos {
        let k = cameras.len() as f64;
        cameras.push([cam0[0], cam0[1] + 0.05 * k, cam0[2]]);
    }
    cameras
}

/// Generates scene `index` of a dataset seeded with `seed`, with `panos` camera positions.
pub fn generate_scene(seed: u64, index: u32, panos: u32) -> Scene {
    let mut rng = Rng::new(seed.wrapping_mul(0x1000_0001).wrapping_add(index as u64 * 7919 + 1));
    let w = rng.range(4.5, 7.0);
    let d = rng.range(4.5, 7.0);
    let h = rng.range(2.6, 3.1);
    let (hx, hz) = (w / 2.0, d / 2.0);
    let mut b = Builder { rng: rng.clone(), objects: Vec::new(), next_instance: 7 };
    b.rng = Rng::new(rng.next_u64());

    // The first camera is placed first so that a sofa can straddle the seam behind it and a
    // lamp can hang almost overhead (high latitude).
    let cam0 =
        [rng.range(-hx + 1.6, hx - 1.6), rng.range(1.35, 1.65), rng.range(-hz + 2.0, hz - 1.6)];

    // Door on the +x wall, window on the −x wall.
    let dz = rng.range(-hz + 0.8, hz - 1.8);
    b.add("door", Material::Wood, vec![bx([hx - 0.03, 0.0, dz], [hx, 2.05, dz + 0.92])]);
    let wz = rng.range(-hz + 0.6, hz - 1.9);
    let wy = rng.range(0.85, 1.05);
    b.add("window", Material::Glass, vec![bx([-hx, wy, wz], [-hx + 0.03, wy + 1.1, wz + 1.3])]);
    // A picture on the +z wall.
    let px = rng.range(-hx + 0.5, hx - 1.5);
    b.add("picture", Material::Painting, vec![bx([px, 1.3, hz - 0.03], [px + 0.9, 1.9, hz])]);

    let mut taken: Vec<[f64; 4]> = Vec::new();
    let cam_keepout = |c: [f64; 3]| [c[0] - 0.5, c[2] - 0.5, c[0] + 0.5, c[2] + 0.5];
    taken.push(cam_keepout(cam0));
    // Door swing area stays free.
    taken.push([hx - 1.0, dz, hx, dz + 0.92]);

    // Sofa against the −z wall, centred behind camera 0: it crosses the ERP seam there.
    let sofa_w = rng.range(1.8, 2.3);
    let sx = (cam0[0] - sofa_w / 2.0).clamp(-hx + 0.05, hx - sofa_w - 0.05);
    let sz = -hz;
    let sofa = vec![
        bx([sx, 0.0, sz], [sx + sofa_w, 0.42, sz + 0.9]),
        bx([sx, 0.42, sz], [sx + sofa_w, 0.85, sz + 0.22]),
        bx([sx, 0.42, sz + 0.22], [sx + 0.2, 0.62, sz + 0.9]),
        bx([sx + sofa_w - 0.2, 0.42, sz + 0.22], [sx + sofa_w, 0.62, sz + 0.9]),
    ];
    taken.push(footprint(&sofa));
    b.add("sofa", Material::Fabric, sofa);

    // Ceiling lamps: one almost above camera 0, one elsewhere.
    let lamp_r = 0.28;
    let lx = cam0[0] + rng.range(0.25, 0.45);
    let lz = cam0[2] + rng.range(-0.35, 0.35);
    b.add(
        "ceiling lamp",
        Material::Light,
        vec![Shape::Cylinder { centre: [lx, lz], radius: lamp_r, y0: h - 0.14, y1: h }],
    );
    let l2 = [rng.range(-hx + 0.8, hx - 0.8), rng.range(-hz + 0.8, hz - 0.8)];
    b.add(
        "ceiling lamp",
        Material::Light,
        vec![Shape::Cylinder { centre: l2, radius: 0.22, y0: h - 0.12, y1: h }],
    );

    add_table_and_chairs(&mut b, &mut taken, &mut rng, (hx, hz));
    // Cabinet and bookshelf against walls.
    let cab = [rng.range(0.8, 1.2), rng.range(0.45, 0.55)];
    let cab_h = rng.range(0.9, 1.6);
    if let Some([x, z]) = place(&mut taken, &mut rng, (hx, hz), cab, true) {
        b.add("cabinet", Material::Panels, vec![bx([x, 0.0, z], [x + cab[0], cab_h, z + cab[1]])]);
    }
    let shelf = [0.9, 0.32];
    if let Some([x, z]) = place(&mut taken, &mut rng, (hx, hz), shelf, true) {
        let sh = rng.range(1.8, 2.1).min(h - 0.3);
        b.add(
            "bookshelf",
            Material::Books,
            vec![bx([x, 0.0, z], [x + shelf[0], sh, z + shelf[1]])],
        );
    }
    // A bed in some scenes.
    if index % 2 == 1 {
        let bed = [1.5, 2.0];
        if let Some([x, z]) = place(&mut taken, &mut rng, (hx, hz), bed, false) {
            b.add("bed", Material::Fabric, vec![bx([x, 0.0, z], [x + bed[0], 0.55, z + bed[1]])]);
        }
    }
    // Trash can.
    if let Some([x, z]) = place(&mut taken, &mut rng, (hx, hz), [0.32, 0.32], false) {
        b.add(
            "trash can",
            Material::Plaster,
            vec![Shape::Cylinder { centre: [x + 0.16, z + 0.16], radius: 0.16, y0: 0.0, y1: 0.42 }],
        );
    }

    let cameras = place_cameras(&b.objects, &mut rng, (hx, hz), cam0, panos);
    Scene {
        id: format!("scene_{index:04}"),
        room: [w, h, d],
        objects: b.objects,
        cameras,
        surfaces: [1, 2, 3, 4, 5, 6],
    }
}
