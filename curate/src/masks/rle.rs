//! COCO run-length encoding, as `pycocotools` writes it: column-major runs starting with a
//! run of zeros, compressed to the LEB128-like string of cocoapi's `maskApi.c`.

use super::BitMask;

/// Column-major runs of `mask`, starting with a (possibly empty) run of zeros.
pub fn encode_counts(mask: &BitMask) -> Vec<u32> {
    let (w, h) = (mask.width(), mask.height());
    let mut counts = Vec::new();
    let mut current = false;
    let mut run = 0u32;
    for x in 0..w {
        for y in 0..h {
            let v = mask.get(x, y);
            if v != current {
                counts.push(run);
                run = 0;
                current = v;
            }
            run += 1;
        }
    }
    counts.push(run);
    counts
}

/// The mask described by column-major `counts`; fails if they do not add up to `h · w`.
pub fn decode_counts(counts: &[u32], height: u32, width: u32) -> Result<BitMask, String> {
    let total: u64 = counts.iter().map(|&c| c as u64).sum();
    if total != height as u64 * width as u64 {
        return Err(format!(
            "RLE counts sum to {total}, expected {}",
            height as u64 * width as u64
        ));
    }
    let mut mask = BitMask::new(width, height);
    let mut pos = 0u64;
    for (i, &c) in counts.iter().enumerate() {
        if i % 2 == 1 {
            for p in pos..pos + c as u64 {
                mask.set((p / height as u64) as u32, (p % height as u64) as u32);
            }
        }
        pos += c as u64;
    }
    Ok(mask)
}

/// cocoapi `rleToString`: each count (delta-coded against the one two back after the
/// third) as 5-bit groups, low first, with a continuation bit, offset by 48.
pub fn counts_to_string(counts: &[u32]) -> String {
    let mut out = String::new();
    for (i, &c) in counts.iter().enumerate() {
        let mut x = c as i64;
        if i > 2 {
            x -= counts[i - 2] as i64;
        }
        loop {
            let mut ch = (x & 0x1f) as u8;
            x >>= 5;
            let more = if ch & 0x10 != 0 { x != -1 } else { x != 0 };
            if more {
                ch |= 0x20;
            }
            out.push((ch + 48) as char);
            if !more {
                break;
            }
        }
    }
    out
}

/// cocoapi `rleFrString`: the inverse of [`counts_to_string`].
pub fn string_to_counts(s: &str) -> Result<Vec<u32>, String> {
    let bytes = s.as_bytes();
    let mut counts: Vec<i64> = Vec::new();
    let mut p = 0;
    while p < bytes.len() {
        let mut x: i64 = 0;
        let mut k = 0;
        let mut more = true;
        while more {
            let c = *bytes.get(p).ok_or("truncated RLE string")? as i64 - 48;
            if !(0..64).contains(&c) {
                return Err(format!("invalid RLE character {:?}", bytes[p] as char));
            }
            x |= (c & 0x1f) << (5 * k);
            more = c & 0x20 != 0;
            p += 1;
            k += 1;
            if !more && (c & 0x10) != 0 {
                x |= -1i64 << (5 * k);
            }
            if k > 12 {
                return Err("RLE count too long".into());
            }
        }
        let m = counts.len();
        if m > 2 {
            x += counts[m - 2];
        }
        if x < 0 {
            return Err("negative RLE count".into());
        }
        counts.push(x);
    }
    Ok(counts.into_iter().map(|c| c as u32).collect())
}

/// `{"size": [h, w], "counts": "<string>"}` of a mask.
pub fn encode(mask: &BitMask) -> String {
    counts_to_string(&encode_counts(mask))
}

/// Decodes a COCO RLE string of an `h × w` mask.
pub fn decode(s: &str, height: u32, width: u32) -> Result<BitMask, String> {
    decode_counts(&string_to_counts(s)?, height, width)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn known_cocoapi_strings() {
        // pycocotools.mask.encode of a 3x3 Fortran array with the centre set: counts [4,1,4].
        let mut m = BitMask::new(3, 3);
        m.set(1, 1);
        assert_eq!(encode_counts(&m), vec![4, 1, 4]);
        assert_eq!(encode(&m), "414");
        // All ones 2x2: [0, 4] → "04".
        let mut all = BitMask::new(2, 2);
        for (x, y) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
            all.set(x, y);
        }
        assert_eq!(encode(&all), "04");
        // Large counts use continuation bits; deltas against two back can be negative.
        assert_eq!(counts_to_string(&[100]), "T3");
        assert_eq!(string_to_counts("T3").unwrap(), vec![100]);
        let c = vec![5, 300, 2, 290, 7, 1];
        assert_eq!(string_to_counts(&counts_to_string(&c)).unwrap(), c);
    }

    #[test]
    fn bad_strings_are_errors() {
        assert!(string_to_counts("\x7f").is_err());
        assert!(decode("414", 2, 2).is_err());
    }

    proptest! {
        #[test]
        fn encode_decode_round_trip(w in 1u32..40, h in 1u32..40, seed in any::<u64>()) {
            let mut m = BitMask::new(w, h);
            let mut s = seed;
            for y in 0..h {
                for x in 0..w {
                    s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                    if (s >> 60) < 5 {
                        m.set(x, y);
                    }
                }
            }
            let text = encode(&m);
            let back = decode(&text, h, w).unwrap();
            prop_assert_eq!(back, m);
        }
    }
}
