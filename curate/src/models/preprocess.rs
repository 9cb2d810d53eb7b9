//! Model input preparation: bilinear resizing to a model's input size and normalisation
//! to planar `f32`.

use projection::Rgb8;

/// Resizes `img` to `out_w × out_h` (bilinear, half-pixel centres, no antialiasing, as
/// torchvision's `Resize` on tensors) and normalises `(x/255 − mean)/std` into CHW planes.
pub fn resize_normalize_chw(
    img: &Rgb8,
    out_w: usize,
    out_h: usize,
    mean: f32,
    std: f32,
) -> Vec<f32> {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let src = img.as_raw();
    let taps = |dst: usize, n_dst: usize, n_src: usize| -> (usize, usize, f32) {
        let s = ((dst as f64 + 0.5) * n_src as f64 / n_dst as f64 - 0.5).max(0.0);
        let i0 = (s.floor() as usize).min(n_src - 1);
        (i0, (i0 + 1).min(n_src - 1), (s - i0 as f64) as f32)
    };
    let xs: Vec<(usize, usize, f32)> = (0..out_w).map(|x| taps(x, out_w, w)).collect();
    let plane = out_w * out_h;
    let mut out = vec![0f32; 3 * plane];
    let scale = 1.0 / (255.0 * std);
    let bias = mean / std;
    for y in 0..out_h {
        let (y0, y1, fy) = taps(y, out_h, h);
        let (r0, r1) = (&src[y0 * w * 3..(y0 + 1) * w * 3], &src[y1 * w * 3..(y1 + 1) * w * 3]);
        for (x, &(x0, x1, fx)) in xs.iter().enumerate() {
            for c in 0..3 {
                let top = r0[x0 * 3 + c] as f32 * (1.0 - fx) + r0[x1 * 3 + c] as f32 * fx;
                let bottom = r1[x0 * 3 + c] as f32 * (1.0 - fx) + r1[x1 * 3 + c] as f32 * fx;
                out[c * plane + y * out_w + x] = (top * (1.0 - fy) + bottom * fy) * scale - bias;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constant_images_normalise_to_constants() {
        let img = Rgb8::filled(10, 5, [255, 0, 128]);
        let out = resize_normalize_chw(&img, 7, 7, 0.5, 0.5);
        assert!(out[..49].iter().all(|&v| (v - 1.0).abs() < 1e-6));
        assert!(out[49..98].iter().all(|&v| (v + 1.0).abs() < 1e-6));
        assert!(out[98..].iter().all(|&v| (v - (128.0 / 127.5 - 1.0)).abs() < 1e-5));
    }
}
