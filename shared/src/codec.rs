//! Vectors of f64 as bytes: each value's 8 little-endian bytes, in order. It is the one
//! encoding of spectra and decimated ω_bit, both on the wire (base64 of these bytes,
//! [`crate::protocol::F64s`]) and in the coordinator's database (blobs): every bit is
//! kept, so what is read back is exactly what was computed (docs/api.md, worker
//! protocol).

/// Bytes that are not a whole number of f64.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{len} bytes is not a whole number of f64")]
pub struct NotWholeF64s {
    /// The number of bytes given.
    pub len: usize,
}

/// The little-endian bytes of `values`.
pub fn f64s_to_bytes(values: &[f64]) -> Vec<u8> {
    let mut out = Vec::with_capacity(values.len() * 8);
    for v in values {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

/// The values of bytes made by [`f64s_to_bytes`].
pub fn bytes_to_f64s(bytes: &[u8]) -> Result<Vec<f64>, NotWholeF64s> {
    check_whole(bytes)?;
    Ok(values(bytes).collect())
}

/// Refuse bytes that are not a whole number of f64.
pub fn check_whole(bytes: &[u8]) -> Result<(), NotWholeF64s> {
    if bytes.len().is_multiple_of(8) {
        Ok(())
    } else {
        Err(NotWholeF64s { len: bytes.len() })
    }
}

/// The values of the whole f64s in `bytes` (a trailing partial value is ignored: check
/// with [`check_whole`] first).
pub fn values(bytes: &[u8]) -> impl Iterator<Item = f64> + '_ {
    bytes
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().expect("chunks of 8")))
}

/// Whether every value in `bytes` is finite.
pub fn all_finite(bytes: &[u8]) -> bool {
    values(bytes).all(f64::is_finite)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_bit_is_kept() {
        let v = vec![
            0.1,
            -0.0,
            f64::MIN_POSITIVE,
            1e300,
            -7.25,
            f64::EPSILON,
            f64::NAN,
        ];
        let bytes = f64s_to_bytes(&v);
        assert_eq!(bytes.len(), 8 * v.len());
        assert_eq!(&bytes[8..16], &(-0.0f64).to_le_bytes());
        let back = bytes_to_f64s(&bytes).unwrap();
        assert_eq!(
            v.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
            back.iter().map(|x| x.to_bits()).collect::<Vec<_>>()
        );
        assert!(!all_finite(&bytes));
        assert!(all_finite(&f64s_to_bytes(&[1.0, -2.0])));
        assert_eq!(bytes_to_f64s(&[0u8; 7]), Err(NotWholeF64s { len: 7 }));
        assert_eq!(bytes_to_f64s(&[]).unwrap(), Vec::<f64>::new());
    }
}
