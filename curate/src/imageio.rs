//! Image decoding and encoding at the tool's boundary: panoramas in, PNG/JPEG artifacts out.

use std::io::Cursor;
use std::path::{Path, PathBuf};

use image::ImageEncoder;
use projection::{Erp, Gray8, Rgb8, resize_area};

/// Why an image could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ImageError {
    /// Unreadable or corrupt file.
    #[error("decoding {path} failed: {detail}. Replace or remove the file and rerun")]
    Decode {
        /// The file.
        path: PathBuf,
        /// Decoder message.
        detail: String,
    },
    /// Not an equirectangular panorama.
    #[error(
        "{path} is {width}x{height}, not 2:1; curate needs full equirectangular panoramas \
         (width = 2 × height)"
    )]
    NotEquirectangular {
        /// The file.
        path: PathBuf,
        /// Width found.
        width: u32,
        /// Height found.
        height: u32,
    },
    /// Too small to be a panorama worth labelling (upscaling it would invent the labels).
    #[error(
        "{path} is {width}x{height}, below the minimum panorama width {min} (input.min_width); \
         use the full-resolution panorama, or lower input.min_width"
    )]
    TooSmall {
        /// The file.
        path: PathBuf,
        /// Width found.
        width: u32,
        /// Height found.
        height: u32,
        /// The minimum.
        min: u32,
    },
    /// An artifact did not have the size it must have.
    #[error("{path} is {width}x{height}, expected {expected_width}x{expected_height}")]
    WrongSize {
        /// The file.
        path: PathBuf,
        /// Width found.
        width: u32,
        /// Height found.
        height: u32,
        /// Width expected.
        expected_width: u32,
        /// Height expected.
        expected_height: u32,
    },
    /// Encoding failed (only on out-of-memory or a library bug).
    #[error("encoding {what} failed: {detail}")]
    Encode {
        /// What was being encoded.
        what: String,
        /// Encoder message.
        detail: String,
    },
}

/// A panorama at the working size, with the size it had on disk.
#[derive(Debug, Clone)]
pub struct LoadedErp {
    /// RGB at the working size.
    pub rgb: Rgb8,
    /// Width on disk.
    pub source_width: u32,
    /// Height on disk.
    pub source_height: u32,
}

/// JPEG decoders conceal truncation (they fill the missing rows with grey), so a cut-off
/// file would silently become a bad panorama. The end-of-image marker `FFD9` cannot occur
/// inside entropy-coded data, so a complete file has it at its end (ignoring zero padding).
fn check_jpeg_complete(bytes: &[u8]) -> Result<(), String> {
    let end = bytes.iter().rposition(|&b| b != 0).map_or(0, |i| i + 1);
    let tail = &bytes[end.saturating_sub(64)..end];
    if tail.windows(2).any(|w| w == [0xFF, 0xD9]) {
        Ok(())
    } else {
        Err(format!(
            "truncated JPEG: no end-of-image marker in the last bytes ({} bytes read)",
            bytes.len()
        ))
    }
}

impl ImageError {
    /// A decoding failure. The decoder's own closing full stop is dropped (inside closing
    /// quotes too: `"… cannot be zero."`), since the message goes on after it.
    fn decode(path: &Path, detail: String) -> Self {
        let text = detail.trim_end();
        let (body, quote) = match text.strip_suffix('"') {
            Some(inner) => (inner, "\""),
            None => (text, ""),
        };
        let detail = format!("{}{quote}", body.trim_end_matches('.'));
        ImageError::Decode { path: path.to_path_buf(), detail }
    }
}

/// Decodes any JPEG/PNG (8/16-bit, grey, RGB, RGBA) into 8-bit RGB, turned upright as its
/// EXIF orientation says (cameras store rotated sensor data and a tag, and viewers apply it).
pub fn decode_rgb(path: &Path) -> Result<Rgb8, ImageError> {
    use image::ImageDecoder;
    let decode = |detail: String| ImageError::decode(path, detail);
    let bytes = std::fs::read(path).map_err(|e| decode(e.to_string()))?;
    let reader = image::ImageReader::new(Cursor::new(&bytes))
        .with_guessed_format()
        .map_err(|e| decode(e.to_string()))?;
    if reader.format() == Some(image::ImageFormat::Jpeg) {
        check_jpeg_complete(&bytes).map_err(decode)?;
    }
    let mut decoder = reader.into_decoder().map_err(|e| decode(e.to_string()))?;
    let orientation = decoder.orientation().unwrap_or(image::metadata::Orientation::NoTransforms);
    let mut img = image::DynamicImage::from_decoder(decoder).map_err(|e| decode(e.to_string()))?;
    img.apply_orientation(orientation);
    let rgb = img.to_rgb8();
    let (w, h) = rgb.dimensions();
    Rgb8::from_raw(w, h, rgb.into_raw()).map_err(|e| decode(e.to_string()))
}

/// An image's geometry from its header alone: width and height as stored, and the EXIF
/// orientation.
#[derive(Debug, Clone, Copy)]
pub struct HeaderGeometry {
    /// Width as stored.
    pub width: u32,
    /// Height as stored.
    pub height: u32,
    /// EXIF orientation (`NoTransforms` without one).
    pub orientation: image::metadata::Orientation,
}

impl HeaderGeometry {
    /// Reads the header of `path`.
    pub fn read(path: &Path) -> Result<Self, ImageError> {
        use image::ImageDecoder;
        let decode = |detail: String| ImageError::decode(path, detail);
        let mut decoder = image::ImageReader::open(path)
            .map_err(|e| decode(e.to_string()))?
            .with_guessed_format()
            .map_err(|e| decode(e.to_string()))?
            .into_decoder()
            .map_err(|e| decode(e.to_string()))?;
        let (width, height) = decoder.dimensions();
        let orientation =
            decoder.orientation().unwrap_or(image::metadata::Orientation::NoTransforms);
        Ok(Self { width, height, orientation })
    }

    /// Width and height as a viewer shows the image: swapped when the orientation turns it
    /// by 90°.
    pub fn oriented(&self) -> (u32, u32) {
        use image::metadata::Orientation;
        let turned = matches!(
            self.orientation,
            Orientation::Rotate90
                | Orientation::Rotate270
                | Orientation::Rotate90FlipH
                | Orientation::Rotate270FlipH
        );
        if turned { (self.height, self.width) } else { (self.width, self.height) }
    }

    /// Stored upright (no EXIF rotation or flip): bytes a reader can use as they are.
    pub fn upright(&self) -> bool {
        self.orientation == image::metadata::Orientation::NoTransforms
    }
}

/// Width and height of an image as a viewer shows it: from the header, swapped when its
/// EXIF orientation turns it by 90°.
pub fn oriented_dimensions(path: &Path) -> Result<(u32, u32), ImageError> {
    Ok(HeaderGeometry::read(path)?.oriented())
}

/// Loads a panorama, refuses anything that is not 2:1 or narrower than `min_width`, and
/// resizes it to the working size with an area filter.
pub fn load_erp(path: &Path, erp: Erp, min_width: u32) -> Result<LoadedErp, ImageError> {
    let rgb = decode_rgb(path)?;
    let (w, h) = (rgb.width(), rgb.height());
    if w != 2 * h {
        return Err(ImageError::NotEquirectangular {
            path: path.to_path_buf(),
            width: w,
            height: h,
        });
    }
    if w < min_width {
        return Err(ImageError::TooSmall {
            path: path.to_path_buf(),
            width: w,
            height: h,
            min: min_width,
        });
    }
    let rgb = resize_area(&rgb, erp.width(), erp.height());
    Ok(LoadedErp { rgb, source_width: w, source_height: h })
}

/// Decodes a single-channel 8-bit PNG (label maps), requiring a size.
pub fn decode_gray(path: &Path, width: u32, height: u32) -> Result<Gray8, ImageError> {
    let decode = |detail: String| ImageError::decode(path, detail);
    let img = image::ImageReader::open(path)
        .map_err(|e| decode(e.to_string()))?
        .with_guessed_format()
        .map_err(|e| decode(e.to_string()))?
        .decode()
        .map_err(|e| decode(e.to_string()))?;
    let g = match img {
        image::DynamicImage::ImageLuma8(g) => g,
        other => other.to_luma8(),
    };
    let (w, h) = g.dimensions();
    if (w, h) != (width, height) {
        return Err(ImageError::WrongSize {
            path: path.to_path_buf(),
            width: w,
            height: h,
            expected_width: width,
            expected_height: height,
        });
    }
    Gray8::from_raw(w, h, g.into_raw()).map_err(|e| decode(e.to_string()))
}

fn encode_png_raw(
    what: &str,
    w: u32,
    h: u32,
    data: &[u8],
    color: image::ExtendedColorType,
) -> Result<Vec<u8>, ImageError> {
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new_with_quality(
        &mut out,
        image::codecs::png::CompressionType::Fast,
        image::codecs::png::FilterType::Adaptive,
    )
    .write_image(data, w, h, color)
    .map_err(|e| ImageError::Encode { what: what.into(), detail: e.to_string() })?;
    Ok(out)
}

/// Encodes RGB as PNG (deterministic).
pub fn png_rgb(what: &str, img: &Rgb8) -> Result<Vec<u8>, ImageError> {
    encode_png_raw(what, img.width(), img.height(), img.as_raw(), image::ExtendedColorType::Rgb8)
}

/// Encodes a single channel as PNG (deterministic).
pub fn png_gray(what: &str, img: &Gray8) -> Result<Vec<u8>, ImageError> {
    encode_png_raw(what, img.width(), img.height(), img.as_raw(), image::ExtendedColorType::L8)
}

/// Encodes 16-bit grey as PNG (the encoder takes native-endian samples).
pub fn png_gray16(
    what: &str,
    width: u32,
    height: u32,
    values: &[u16],
) -> Result<Vec<u8>, ImageError> {
    let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_ne_bytes()).collect();
    encode_png_raw(what, width, height, &bytes, image::ExtendedColorType::L16)
}

/// Encodes RGB as JPEG at `quality` (deterministic for a given encoder version).
pub fn jpeg_rgb(what: &str, img: &Rgb8, quality: u8) -> Result<Vec<u8>, ImageError> {
    let mut out = Cursor::new(Vec::new());
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, quality)
        .write_image(img.as_raw(), img.width(), img.height(), image::ExtendedColorType::Rgb8)
        .map_err(|e| ImageError::Encode { what: what.into(), detail: e.to_string() })?;
    Ok(out.into_inner())
}

/// Decodes an RGB PNG artifact of a known size.
pub fn decode_rgb_sized(path: &Path, width: u32, height: u32) -> Result<Rgb8, ImageError> {
    let img = decode_rgb(path)?;
    if (img.width(), img.height()) != (width, height) {
        return Err(ImageError::WrongSize {
            path: path.to_path_buf(),
            width: img.width(),
            height: img.height(),
            expected_width: width,
            expected_height: height,
        });
    }
    Ok(img)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sixteen_bit_pngs_round_trip_their_values() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("ids.png");
        std::fs::write(&p, png_gray16("t", 3, 1, &[1, 256, 65535]).unwrap()).unwrap();
        let img = image::open(&p).unwrap().into_luma16();
        assert_eq!(img.as_raw(), &vec![1u16, 256, 65535]);
    }

    #[test]
    fn sixteen_bit_grey_panoramas_load_as_rgb() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("g16.png");
        let img = image::ImageBuffer::<image::Luma<u16>, _>::from_fn(128, 64, |x, _| {
            image::Luma([(x * 512) as u16])
        });
        img.save(&p).unwrap();
        let loaded = load_erp(&p, Erp::new(64).unwrap(), 64).unwrap();
        assert_eq!((loaded.rgb.width(), loaded.rgb.height()), (64, 32));
        assert_eq!((loaded.source_width, loaded.source_height), (128, 64));
        let px = loaded.rgb.pixel(63, 0);
        assert_eq!(px[0], px[1]);
        assert!(px[0] > 200);
    }

    #[test]
    fn non_panoramas_and_corrupt_files_are_refused_by_name() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("photo.png");
        image::RgbImage::new(40, 30).save(&p).unwrap();
        let err = load_erp(&p, Erp::new(64).unwrap(), 0).unwrap_err().to_string();
        assert!(err.contains("photo.png") && err.contains("not 2:1"), "{err}");
        let bad = d.path().join("bad.jpg");
        let mut bytes = jpeg_rgb("t", &Rgb8::filled(64, 32, [9, 9, 9]), 90).unwrap();
        bytes.truncate(bytes.len() / 3);
        std::fs::write(&bad, bytes).unwrap();
        let err = load_erp(&bad, Erp::new(64).unwrap(), 0).unwrap_err().to_string();
        assert!(err.contains("bad.jpg") && err.contains("decoding"), "{err}");
    }
}
