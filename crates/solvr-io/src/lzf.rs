//! LZF (M. Lehmann's liblzf format), the compression of PCD `binary_compressed`.
//!
//! A control byte below 32 starts a literal run of `ctrl + 1` bytes. Any other is a
//! back-reference: length `(ctrl >> 5) + 2` (plus the next byte when `ctrl >> 5` is 7), at
//! distance `((ctrl & 0x1f) << 8 | next) + 1` behind the output's end.

/// Most output one input byte can make: a 3-byte back-reference yields 7 + 255 + 2 bytes.
/// Bounds a declared uncompressed size before it is allocated.
pub(crate) const MAX_RATIO: usize = 88;

const MAX_LITERAL: usize = 32;
const MAX_DISTANCE: usize = 1 << 13;
const MAX_MATCH: usize = 7 + 255 + 2;

/// Why `input` is not LZF data decompressing to the expected size; `offset` is in `input`.
#[derive(Debug, PartialEq)]
pub(crate) struct LzfError {
    pub offset: usize,
    pub msg: String,
}

/// Decompresses `input`, which must yield exactly `out_len` bytes. The caller bounds
/// `out_len` (at most `input.len() * MAX_RATIO` is reachable), as it is allocated up front.
pub(crate) fn decompress(input: &[u8], out_len: usize) -> Result<Vec<u8>, LzfError> {
    let err = |offset: usize, msg: String| LzfError { offset, msg };
    let mut out = Vec::with_capacity(out_len);
    let mut i = 0;
    while i < input.len() {
        let at = i;
        let ctrl = input[i] as usize;
        i += 1;
        if ctrl < MAX_LITERAL {
            let n = ctrl + 1;
            let lit = input
                .get(i..i + n)
                .ok_or_else(|| err(at, format!("literal run of {n} bytes passes the end")))?;
            if out.len() + n > out_len {
                return Err(err(
                    at,
                    format!("output exceeds the declared {out_len} bytes"),
                ));
            }
            out.extend_from_slice(lit);
            i += n;
            continue;
        }
        let mut len = ctrl >> 5;
        if len == 7 {
            len += *input
                .get(i)
                .ok_or_else(|| err(at, "back-reference length passes the end".into()))?
                as usize;
            i += 1;
        }
        let lo = *input
            .get(i)
            .ok_or_else(|| err(at, "back-reference offset passes the end".into()))?
            as usize;
        i += 1;
        let dist = ((ctrl & 0x1f) << 8 | lo) + 1;
        len += 2;
        if dist > out.len() {
            return Err(err(
                at,
                format!(
                    "back-reference {dist} bytes back, only {} written",
                    out.len()
                ),
            ));
        }
        if out.len() + len > out_len {
            return Err(err(
                at,
                format!("output exceeds the declared {out_len} bytes"),
            ));
        }
        // Byte by byte: a reference may overlap the bytes it is producing.
        let from = out.len() - dist;
        for k in 0..len {
            let b = out[from + k];
            out.push(b);
        }
    }
    if out.len() != out_len {
        return Err(err(
            input.len(),
            format!(
                "data ends after {} of the declared {out_len} bytes",
                out.len()
            ),
        ));
    }
    Ok(out)
}

/// Compresses `input` greedily with a hash of the next 3 bytes. Speed and ratio are modest;
/// the output is plain LZF any reader (PCL's included) decodes.
pub(crate) fn compress(input: &[u8]) -> Vec<u8> {
    const HASH_BITS: u32 = 14;
    let mut out = Vec::with_capacity(input.len() + input.len() / MAX_LITERAL + 1);
    let mut table = vec![usize::MAX; 1 << HASH_BITS];
    let hash = |b: &[u8]| {
        let v = (b[0] as u32) << 16 | (b[1] as u32) << 8 | b[2] as u32;
        (v.wrapping_mul(2_654_435_761) >> (32 - HASH_BITS)) as usize
    };
    let (mut lit, mut i) = (0, 0);
    while i + 3 <= input.len() {
        let h = hash(&input[i..i + 3]);
        let cand = table[h];
        table[h] = i;
        let hit = cand != usize::MAX
            && i - cand <= MAX_DISTANCE
            && input[cand..cand + 3] == input[i..i + 3];
        if !hit {
            i += 1;
            continue;
        }
        let max = MAX_MATCH.min(input.len() - i);
        let mut len = 3;
        while len < max && input[cand + len] == input[i + len] {
            len += 1;
        }
        literals(&mut out, &input[lit..i]);
        let (off, l) = (i - cand - 1, len - 2);
        if l < 7 {
            out.push((l << 5 | off >> 8) as u8);
        } else {
            out.push((7 << 5 | off >> 8) as u8);
            out.push((l - 7) as u8);
        }
        out.push((off & 0xff) as u8);
        i += len;
        lit = i;
    }
    literals(&mut out, &input[lit..]);
    out
}

fn literals(out: &mut Vec<u8>, bytes: &[u8]) {
    for run in bytes.chunks(MAX_LITERAL) {
        out.push((run.len() - 1) as u8);
        out.extend_from_slice(run);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig {
            cases: 300,
            failure_persistence: None,
            ..ProptestConfig::default()
        })]

        #[test]
        fn any_input_is_an_error_or_exact(
            data in prop::collection::vec(any::<u8>(), 0..300),
            n in 0usize..4000,
        ) {
            if let Ok(out) = decompress(&data, n) {
                prop_assert_eq!(out.len(), n);
            }
        }

        #[test]
        fn compress_round_trips_and_flips_are_safe(
            data in prop::collection::vec(0u8..4, 0..3000),
            flip in any::<prop::sample::Index>(),
            bit in 0u8..8,
        ) {
            let mut z = compress(&data);
            prop_assert_eq!(&decompress(&z, data.len()).unwrap(), &data);
            if !z.is_empty() {
                let k = flip.index(z.len());
                z[k] ^= 1 << bit;
                if let Ok(out) = decompress(&z, data.len()) {
                    prop_assert_eq!(out.len(), data.len());
                }
            }
        }
    }

    #[test]
    fn round_trips() {
        let mut rng = 0x9e37_79b9u32;
        let mut noise = || {
            rng ^= rng << 13;
            rng ^= rng >> 17;
            rng ^= rng << 5;
            (rng >> 24) as u8
        };
        let cases: Vec<Vec<u8>> = vec![
            vec![],
            vec![7],
            vec![1, 2],
            vec![0; 10_000],
            (0..5000).map(|k| (k % 251) as u8).collect(),
            (0..5000).map(|_| noise()).collect(),
            (0..20_000)
                .map(|k| if k % 97 < 50 { 3 } else { noise() })
                .collect(),
        ];
        for c in &cases {
            let z = compress(c);
            assert_eq!(decompress(&z, c.len()).unwrap(), *c, "len {}", c.len());
            assert!(c.len() <= z.len() * MAX_RATIO || c.is_empty());
        }
        assert!(compress(&vec![0; 10_000]).len() < 200);
    }

    #[test]
    fn hand_made_and_bad_input() {
        // "abc" literal, then 6 bytes from 3 back ("abcabc"), then literal "x".
        let z = [2, b'a', b'b', b'c', 4 << 5, 2, 0, b'x'];
        assert_eq!(decompress(&z, 10).unwrap(), b"abcabcabcx");
        // Long form: length 7 + 1 + 2 = 10 from 1 back.
        let z = [0, b'z', 7 << 5, 1, 0];
        assert_eq!(decompress(&z, 11).unwrap(), vec![b'z'; 11]);

        let bad = |z: &[u8], n: usize| decompress(z, n).unwrap_err();
        assert_eq!(bad(&[5, 1, 2], 6).offset, 0);
        assert!(bad(&[0, 1, 1 << 5, 5], 9).msg.contains("6 bytes back"));
        assert!(bad(&[0, 1, 7 << 5], 9).msg.contains("length"));
        assert!(bad(&[0, 1, 1 << 5], 9).msg.contains("offset"));
        assert!(bad(&[2, 1, 2, 3], 2).msg.contains("exceeds"));
        assert!(bad(&[2, 1, 2, 3, 1 << 5, 0], 4).msg.contains("exceeds"));
        let e = bad(&[2, 1, 2, 3], 5);
        assert_eq!(e.offset, 4);
        assert!(e.msg.contains("3 of the declared 5"));
    }
}
