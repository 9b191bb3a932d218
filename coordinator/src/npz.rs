//! NumPy's `.npz` written forward-only (docs/api.md, `GET /v1/jobs/{id}/spectra.npz`):
//! a zip of stored (uncompressed) `.npy` entries, each with a data descriptor, so that
//! every byte is final once written and the file can be sent as it is made.
//!
//! The container is the `zip` crate's streaming writer (`ZipWriter::new_stream`: no
//! seek). The `.npy` header is written here, format version 1.0 of NumPy's NEP 1
//! ("A simple file format for NumPy arrays"): the magic `\x93NUMPY`, the version, a
//! little-endian u16 header length, and a Python dict literal of `descr`,
//! `fortran_order` and `shape`, padded with spaces and a newline so that the data
//! starts at a multiple of 64 bytes. The data follows in C order, little-endian.

use std::io::Write;
use std::sync::{Arc, Mutex};

use zip::write::{SimpleFileOptions, StreamWriter};
use zip::{CompressionMethod, ZipWriter};

/// The element types written.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Dtype {
    /// `<f8`: little-endian IEEE 754 binary64.
    F64,
    /// `<i8`: little-endian signed 64-bit.
    I64,
    /// `|u1`: one unsigned byte.
    U8,
}

impl Dtype {
    /// NumPy's `descr` of it.
    pub fn descr(self) -> &'static str {
        match self {
            Dtype::F64 => "<f8",
            Dtype::I64 => "<i8",
            Dtype::U8 => "|u1",
        }
    }

    /// Bytes per element.
    pub fn size(self) -> u64 {
        match self {
            Dtype::F64 | Dtype::I64 => 8,
            Dtype::U8 => 1,
        }
    }
}

/// The `.npy` header (format 1.0) of a C-order array of `dtype` and `shape`.
pub fn npy_header(dtype: Dtype, shape: &[u64]) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(u64::to_string).collect();
    // A 1-tuple needs its comma: (5,).
    let shape = match dims.len() {
        1 => format!("({},)", dims[0]),
        _ => format!("({})", dims.join(", ")),
    };
    let mut dict = format!(
        "{{'descr': '{}', 'fortran_order': False, 'shape': {shape}, }}",
        dtype.descr()
    );
    // magic (6) + version (2) + length (2) + dict + '\n', to a multiple of 64.
    let unpadded = 10 + dict.len() + 1;
    dict.push_str(&" ".repeat(unpadded.next_multiple_of(64) - unpadded));
    dict.push('\n');
    let mut out = Vec::with_capacity(10 + dict.len());
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(dict.len() as u16).to_le_bytes());
    out.extend_from_slice(dict.as_bytes());
    out
}

/// The bytes written and not yet taken by the sender: what the zip writer writes into.
#[derive(Clone, Debug, Default)]
pub struct Chunk(Arc<Mutex<Vec<u8>>>);

impl Chunk {
    /// How many bytes wait.
    pub fn len(&self) -> usize {
        self.0.lock().unwrap_or_else(|p| p.into_inner()).len()
    }

    /// Whether none wait.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Take the bytes that wait.
    pub fn take(&self) -> Vec<u8> {
        std::mem::take(&mut *self.0.lock().unwrap_or_else(|p| p.into_inner()))
    }
}

impl Write for Chunk {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .extend_from_slice(buf);
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

/// An `.npz` being written into a [`Chunk`]: arrays one after the other, each begun with
/// its shape and then given its elements in C order.
pub struct NpzWriter {
    zip: ZipWriter<StreamWriter<Chunk>>,
    /// The bytes the open array still expects.
    left: u64,
}

impl NpzWriter {
    /// A new file whose bytes go to `chunk`.
    pub fn new(chunk: Chunk) -> NpzWriter {
        NpzWriter {
            zip: ZipWriter::new_stream(chunk),
            left: 0,
        }
    }

    /// Start the array `name` (its entry is `NAME.npy`) of `dtype` and `shape`.
    pub fn begin(&mut self, name: &str, dtype: Dtype, shape: &[u64]) -> std::io::Result<()> {
        self.check_complete()?;
        let header = npy_header(dtype, shape);
        let data = shape.iter().product::<u64>() * dtype.size();
        let size = header.len() as u64 + data;
        let options = SimpleFileOptions::default()
            .compression_method(CompressionMethod::Stored)
            // ZIP64 sizes for an entry that does not fit 32 bits.
            .large_file(size >= u64::from(u32::MAX));
        self.zip
            .start_file(format!("{name}.npy"), options)
            .map_err(std::io::Error::other)?;
        self.zip.write_all(&header)?;
        self.left = data;
        Ok(())
    }

    /// Elements of the open array, as their little-endian bytes.
    pub fn write(&mut self, bytes: &[u8]) -> std::io::Result<()> {
        let n = bytes.len() as u64;
        if n > self.left {
            return Err(std::io::Error::other(format!(
                "{n} bytes for an array that expects {} more",
                self.left
            )));
        }
        self.left -= n;
        self.zip.write_all(bytes)
    }

    /// f64 elements of the open array.
    pub fn f64s(&mut self, values: &[f64]) -> std::io::Result<()> {
        let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.write(&bytes)
    }

    /// i64 elements of the open array.
    pub fn i64s(&mut self, values: &[i64]) -> std::io::Result<()> {
        let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.write(&bytes)
    }

    /// A whole array: begun and filled.
    pub fn array_f64(&mut self, name: &str, values: &[f64]) -> std::io::Result<()> {
        self.begin(name, Dtype::F64, &[values.len() as u64])?;
        self.f64s(values)
    }

    /// A whole array: begun and filled.
    pub fn array_i64(&mut self, name: &str, values: &[i64]) -> std::io::Result<()> {
        self.begin(name, Dtype::I64, &[values.len() as u64])?;
        self.i64s(values)
    }

    fn check_complete(&self) -> std::io::Result<()> {
        if self.left > 0 {
            return Err(std::io::Error::other(format!(
                "an array ended {} bytes short of its shape",
                self.left
            )));
        }
        Ok(())
    }

    /// End the file: its central directory.
    pub fn finish(self) -> std::io::Result<()> {
        self.check_complete()?;
        self.zip.finish().map_err(std::io::Error::other)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn headers_end_on_64_bytes_and_spell_the_shape_as_python_does() {
        for (dtype, shape, dict) in [
            (
                Dtype::F64,
                vec![3u64, 8],
                "{'descr': '<f8', 'fortran_order': False, 'shape': (3, 8), }",
            ),
            (
                Dtype::U8,
                vec![5],
                "{'descr': '|u1', 'fortran_order': False, 'shape': (5,), }",
            ),
            (
                Dtype::I64,
                vec![0],
                "{'descr': '<i8', 'fortran_order': False, 'shape': (0,), }",
            ),
        ] {
            let h = npy_header(dtype, &shape);
            assert_eq!(h.len() % 64, 0);
            assert_eq!(&h[..8], b"\x93NUMPY\x01\x00");
            assert_eq!(u16::from_le_bytes([h[8], h[9]]) as usize, h.len() - 10);
            let text = std::str::from_utf8(&h[10..]).unwrap();
            assert!(text.starts_with(dict) && text.ends_with('\n'), "{text:?}");
            assert!(text[dict.len()..text.len() - 1].bytes().all(|b| b == b' '));
        }
    }

    #[test]
    fn an_array_must_get_the_bytes_of_its_shape() {
        let mut w = NpzWriter::new(Chunk::default());
        w.begin("a", Dtype::F64, &[2]).unwrap();
        w.f64s(&[1.0]).unwrap();
        assert!(w.begin("b", Dtype::U8, &[1]).is_err(), "a short array");
        let mut w = NpzWriter::new(Chunk::default());
        w.begin("a", Dtype::U8, &[1]).unwrap();
        assert!(w.write(&[1, 2]).is_err(), "a long array");
    }
}
