//! 64-bit FNV-1a: stable across runs and platforms, for keying disk caches by content.

pub const FNV_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;

/// Continues the hash `h` over `bytes` (start from [`FNV_OFFSET`]).
pub fn fnv1a(bytes: &[u8], mut h: u64) -> u64 {
    for b in bytes {
        h ^= *b as u64;
        h = h.wrapping_mul(0x100_0000_01b3);
    }
    h
}

#[cfg(test)]
mod tests {
    #[test]
    fn known_values() {
        // The reference FNV-1a 64 test vectors.
        assert_eq!(super::fnv1a(b"", super::FNV_OFFSET), 0xcbf2_9ce4_8422_2325);
        assert_eq!(super::fnv1a(b"a", super::FNV_OFFSET), 0xaf63_dc4c_8601_ec8c);
    }
}
