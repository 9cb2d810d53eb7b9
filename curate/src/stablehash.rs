//! Stable hashes of item identities: the shard of an item and the split of a scene come
//! from the same rule, never from a position in a directory listing.

/// The first 8 bytes, little-endian, of blake3 over `parts` joined by NUL bytes
/// (`blake3("realsee3d\0scene_00008\0vp_3")`). A user can recompute it in any language.
pub fn stable_hash64(parts: &[&str]) -> u64 {
    let h = blake3::hash(parts.join("\0").as_bytes());
    let mut b = [0u8; 8];
    b.copy_from_slice(&h.as_bytes()[..8]);
    u64::from_le_bytes(b)
}

/// [`stable_hash64`] as a fraction in [0, 1): its top 53 bits divided by 2⁵³ (`h / 2⁶⁴`
/// exactly representable, so never rounded up to 1).
pub fn stable_fraction(parts: &[&str]) -> f64 {
    (stable_hash64(parts) >> 11) as f64 / (1u64 << 53) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_hash_is_blake3_of_the_nul_joined_parts() {
        let h = blake3::hash(b"synth\0scene_0000\0pano_00");
        let mut b = [0u8; 8];
        b.copy_from_slice(&h.as_bytes()[..8]);
        assert_eq!(stable_hash64(&["synth", "scene_0000", "pano_00"]), u64::from_le_bytes(b));
        // Joining matters: ("ab", "c") and ("a", "bc") differ.
        assert_ne!(stable_hash64(&["ab", "c"]), stable_hash64(&["a", "bc"]));
        let f = stable_fraction(&["synth", "scene_0000"]);
        assert!((0.0..1.0).contains(&f));
    }
}
