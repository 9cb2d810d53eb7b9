//! Label Studio's brush RLE: the bit-packed run-length format of `@thi.ng/rle-pack` that
//! its brush regions store (`value.rle`, a list of bytes), over the region's RGBA image.
//!
//! The format, as label-studio-converter's `brush.py` decodes it (`decode_rle`, @ 2ef5400)
//! and the editor's `utils/canvas.js` uses it: bits are read most significant first; a
//! header of 32 bits (the number of values, width × height × 4), 5 bits (word size − 1) and
//! four 4-bit fields (the four run-length widths − 1); then chunks of one bit (1: a run of
//! one repeated word, 0: literal words), 2 bits choosing a run-length width, that many bits
//! of (count − 1), and the word(s). The image is RGBA, row-major; a pixel belongs to the
//! region where its alpha (every fourth value) is set. The editor writes all four channels
//! equal to the alpha.

/// Why an RLE could not be decoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RleError {
    /// The bytes end inside the header or a chunk.
    #[error("the RLE ends after {0} bits, inside a chunk (truncated?)")]
    Truncated(usize),
    /// The header's value count is not the image's.
    #[error("the RLE holds {got} values, but a {width}×{height} RGBA image has {want}")]
    Count {
        /// In the header.
        got: u64,
        /// width × height × 4.
        want: u64,
        /// Width.
        width: u32,
        /// Height.
        height: u32,
    },
    /// A word size other than 1..=8 bits.
    #[error("the RLE has {0}-bit words; Label Studio's brush writes 8-bit words")]
    WordSize(u32),
    /// A chunk runs past the end of the image.
    #[error("a chunk runs past the image's {0} values")]
    Overrun(u64),
}

/// The run-length widths curate writes (those of the editor's encoder and the converter's
/// `encode_rle`): runs of up to 8, 16, 256 and 65 536 words.
const WIDTHS: [u32; 4] = [3, 4, 8, 16];

struct BitWriter {
    bytes: Vec<u8>,
    bits: usize,
}

impl BitWriter {
    fn push(&mut self, value: u32, n: u32) {
        for k in (0..n).rev() {
            if self.bits.is_multiple_of(8) {
                self.bytes.push(0);
            }
            if (value >> k) & 1 == 1 {
                let last = self.bytes.len() - 1;
                self.bytes[last] |= 0x80 >> (self.bits % 8);
            }
            self.bits += 1;
        }
    }
}

/// Encodes a region of a `width` × `height` image given as its runs of pixels: `runs` are
/// `(first pixel, pixel count)` in row-major order, sorted and disjoint. Each pixel of the
/// region is (255, 255, 255, 255), every other pixel (0, 0, 0, 0).
pub fn encode_region(width: u32, height: u32, runs: &[(u64, u64)]) -> Vec<u8> {
    let total = u64::from(width) * u64::from(height);
    let mut w = BitWriter { bytes: Vec::new(), bits: 0 };
    // The header holds the count in 32 bits; a 32768 × 16384 panorama is the limit.
    w.push((total * 4) as u32, 32);
    w.push(8 - 1, 5);
    for width in WIDTHS {
        w.push(width - 1, 4);
    }
    let mut emit = |value: u32, mut words: u64| {
        while words > 0 {
            let n = words.min(1 << 16);
            let idx = WIDTHS.iter().position(|&b| n <= 1 << b).unwrap_or(3);
            w.push(1, 1);
            w.push(idx as u32, 2);
            w.push((n - 1) as u32, WIDTHS[idx]);
            w.push(value, 8);
            words -= n;
        }
    };
    let mut at = 0u64;
    for &(start, len) in runs {
        emit(0, (start - at) * 4);
        emit(255, len * 4);
        at = start + len;
    }
    emit(0, (total - at) * 4);
    w.bytes
}

/// Decodes an RLE of a `width` × `height` RGBA image into its alpha channel, one value
/// per pixel, row-major.
pub fn decode_alpha(rle: &[u8], width: u32, height: u32) -> Result<Vec<u8>, RleError> {
    let mut pos = 0usize;
    let mut read = |n: u32| -> Result<u32, RleError> {
        let mut v = 0u32;
        for _ in 0..n {
            let byte = *rle.get(pos / 8).ok_or(RleError::Truncated(pos))?;
            v = (v << 1) | u32::from((byte >> (7 - pos % 8)) & 1);
            pos += 1;
        }
        Ok(v)
    };
    let num = u64::from(read(32)?);
    let want = u64::from(width) * u64::from(height) * 4;
    if num != want {
        return Err(RleError::Count { got: num, want, width, height });
    }
    let word = read(5)? + 1;
    if word > 8 {
        return Err(RleError::WordSize(word));
    }
    let mut widths = [0u32; 4];
    for b in &mut widths {
        *b = read(4)? + 1;
    }
    let mut values = vec![0u8; num as usize];
    let mut i = 0u64;
    while i < num {
        let repeat = read(1)? == 1;
        let idx = read(2)? as usize;
        let j = i + 1 + u64::from(read(widths[idx])?);
        if j > num {
            return Err(RleError::Overrun(num));
        }
        if repeat {
            let v = read(word)? as u8;
            values[i as usize..j as usize].fill(v);
        } else {
            for k in i..j {
                values[k as usize] = read(word)? as u8;
            }
        }
        i = j;
    }
    Ok(values.into_iter().skip(3).step_by(4).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn runs_of(mask: &[bool]) -> Vec<(u64, u64)> {
        let mut runs = Vec::new();
        let mut i = 0;
        while i < mask.len() {
            if mask[i] {
                let s = i;
                while i < mask.len() && mask[i] {
                    i += 1;
                }
                runs.push((s as u64, (i - s) as u64));
            } else {
                i += 1;
            }
        }
        runs
    }

    /// The stream header of a 1×1 image: 4 values, 7 bits of word width, the four widths.
    fn header_1x1() -> BitWriter {
        let mut w = BitWriter { bytes: Vec::new(), bits: 0 };
        w.push(4, 32);
        w.push(7, 5);
        for b in WIDTHS {
            w.push(b - 1, 4);
        }
        w
    }

    #[test]
    fn a_hand_built_stream_decodes() {
        // 1×1 image: 4 values; one repeat chunk of 4 words of 255 (width 3: count − 1 = 3).
        let mut w = header_1x1();
        w.push(1, 1);
        w.push(0, 2);
        w.push(3, 3);
        w.push(255, 8);
        assert_eq!(decode_alpha(&w.bytes, 1, 1), Ok(vec![255]));
        assert_eq!(encode_region(1, 1, &[(0, 1)]), w.bytes);
        // Literal words: the alpha is every fourth.
        let mut w = header_1x1();
        w.push(0, 1);
        w.push(0, 2);
        w.push(3, 3);
        for v in [1, 2, 3, 200] {
            w.push(v, 8);
        }
        assert_eq!(decode_alpha(&w.bytes, 1, 1), Ok(vec![200]));
    }

    #[test]
    fn damaged_streams_are_errors_not_panics() {
        let rle = encode_region(4, 2, &[(1, 3)]);
        assert!(matches!(decode_alpha(&rle, 4, 3), Err(RleError::Count { .. })));
        assert!(matches!(decode_alpha(&rle[..rle.len() - 2], 4, 2), Err(RleError::Truncated(_))));
        assert!(matches!(decode_alpha(&[], 4, 2), Err(RleError::Truncated(0))));
    }

    #[test]
    fn runs_longer_than_a_chunk_are_split() {
        let (w, h) = (300, 300); // 360 000 values: more than 65 536 per chunk
        let rle = encode_region(w, h, &[(10, 70_000)]);
        let alpha = decode_alpha(&rle, w, h).unwrap();
        assert!(alpha.iter().enumerate().all(|(i, &a)| (a == 255) == (10..70_010).contains(&i)));
    }

    proptest! {
        #[test]
        fn encode_then_decode_is_the_mask(
            (w, h, mask) in (1u32..40, 1u32..20).prop_flat_map(|(w, h)| {
                (Just(w), Just(h), proptest::collection::vec(any::<bool>(), (w * h) as usize))
            })
        ) {
            let rle = encode_region(w, h, &runs_of(&mask));
            let alpha = decode_alpha(&rle, w, h).unwrap();
            let back: Vec<bool> = alpha.iter().map(|&a| a == 255).collect();
            prop_assert_eq!(back, mask);
        }
    }
}
