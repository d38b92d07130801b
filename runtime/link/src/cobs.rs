//! Consistent Overhead Byte Stuffing (Cheshire and Baker, 1999): a byte
//! string without zeros, at most `n / 254 + 1` bytes longer, so that 0x00
//! delimits frames and a receiver resynchronises at the next zero after
//! any corruption.

/// Why a COBS block does not decode.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CobsError {
    /// A zero byte inside the block.
    Zero,
    /// A code byte points past the end.
    Overrun,
    /// The output buffer is too small.
    Output,
}

/// Largest encoded length of `n` bytes.
pub const fn max_encoded_len(n: usize) -> usize {
    n + n / 254 + 1
}

/// Encodes `src` into `dst` (no delimiter); returns the length, or `None`
/// when `dst` is shorter than [`max_encoded_len`]`(src.len())` needs.
pub fn encode(src: &[u8], dst: &mut [u8]) -> Option<usize> {
    if dst.len() < max_encoded_len(src.len()) {
        return None;
    }
    let mut code_at = 0;
    let mut out = 1;
    let mut code = 1u8;
    for &b in src {
        if b == 0 {
            dst[code_at] = code;
            code_at = out;
            out += 1;
            code = 1;
        } else {
            dst[out] = b;
            out += 1;
            code += 1;
            if code == 0xFF {
                dst[code_at] = code;
                code_at = out;
                out += 1;
                code = 1;
            }
        }
    }
    dst[code_at] = code;
    Some(out)
}

/// Decodes the block `src` (no delimiter) into `dst`; returns the length.
pub fn decode(src: &[u8], dst: &mut [u8]) -> Result<usize, CobsError> {
    let mut i = 0;
    let mut out = 0;
    while i < src.len() {
        let code = src[i] as usize;
        if code == 0 {
            return Err(CobsError::Zero);
        }
        i += 1;
        let end = i + code - 1;
        if end > src.len() {
            return Err(CobsError::Overrun);
        }
        for &b in &src[i..end] {
            if b == 0 {
                return Err(CobsError::Zero);
            }
            *dst.get_mut(out).ok_or(CobsError::Output)? = b;
            out += 1;
        }
        i = end;
        if code < 0xFF && i < src.len() {
            *dst.get_mut(out).ok_or(CobsError::Output)? = 0;
            out += 1;
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn known_vectors() {
        // From the COBS paper / Wikipedia's examples.
        let cases: [(&[u8], &[u8]); 5] = [
            (&[0x00], &[0x01, 0x01]),
            (&[0x00, 0x00], &[0x01, 0x01, 0x01]),
            (&[0x11, 0x22, 0x00, 0x33], &[0x03, 0x11, 0x22, 0x02, 0x33]),
            (&[0x11, 0x00, 0x00, 0x00], &[0x02, 0x11, 0x01, 0x01, 0x01]),
            (&[], &[0x01]),
        ];
        for (raw, enc) in cases {
            let mut buf = [0u8; 16];
            let n = encode(raw, &mut buf).unwrap();
            assert_eq!(&buf[..n], enc);
            let mut back = [0u8; 16];
            let m = decode(enc, &mut back).unwrap();
            assert_eq!(&back[..m], raw);
        }
    }

    proptest! {
        #[test]
        fn round_trip_without_zeros(raw in proptest::collection::vec(any::<u8>(), 0..700)) {
            let mut enc = std::vec![0u8; max_encoded_len(raw.len())];
            let n = encode(&raw, &mut enc).unwrap();
            prop_assert!(enc[..n].iter().all(|&b| b != 0));
            let mut back = std::vec![0u8; raw.len()];
            let m = decode(&enc[..n], &mut back).unwrap();
            prop_assert_eq!(&back[..m], &raw[..]);
        }

        #[test]
        fn decode_never_panics(src in proptest::collection::vec(any::<u8>(), 0..600)) {
            let mut out = [0u8; 300];
            let _ = decode(&src, &mut out);
        }
    }
}
