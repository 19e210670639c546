//! The kept target: a restarted perception goes on servoing to the same target.
//!
//! Layout: `width u32 LE, height u32 LE, pixels (Mono8, tight)`, then the wrench at the capture
//! (arm A then B, `[fx, fy, fz, tx, ty, tz]`, 12 f64 LE). A file written before the wrench was
//! kept ends after the pixels. [`decode`] is the parser of untrusted bytes; [`save`] writes
//! through a temporary file and a rename, so a crash never leaves half a target.

use std::path::Path;

use ipc_types::MAX_ARMS;

/// The wrench after the pixels.
const FORCES_BYTES: usize = MAX_ARMS * 6 * 8;

/// A target read back by [`decode`].
#[derive(Debug, Clone, PartialEq)]
pub struct CachedTarget {
    pub width: usize,
    pub height: usize,
    pub pixels: Vec<u8>,
    /// Absent in a file written before the wrench was kept.
    pub forces: Option<[[f64; 6]; MAX_ARMS]>,
}

/// Why a target file was refused.
#[derive(Debug, thiserror::Error)]
pub enum CacheError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {len} bytes, expected an 8-byte size header")]
    Short { path: String, len: usize },
    #[error(
        "{path}: {len} bytes after the header for a {width}x{height} target, expected {pixels} (pixels) or {with_forces} (pixels and the wrench)"
    )]
    Size {
        path: String,
        len: usize,
        width: usize,
        height: usize,
        pixels: usize,
        with_forces: usize,
    },
}

/// The file's bytes.
pub fn encode(
    width: usize,
    height: usize,
    pixels: &[u8],
    forces: &[[f64; 6]; MAX_ARMS],
) -> Vec<u8> {
    let mut bytes = Vec::with_capacity(8 + pixels.len() + FORCES_BYTES);
    bytes.extend_from_slice(&(width as u32).to_le_bytes());
    bytes.extend_from_slice(&(height as u32).to_le_bytes());
    bytes.extend_from_slice(pixels);
    for v in forces.iter().flatten() {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    bytes
}

/// Parses a target file's bytes; `path` only names it in errors.
///
/// # Errors
/// [`CacheError::Short`] or [`CacheError::Size`] when the bytes do not hold what the header says.
pub fn decode(path: &str, bytes: &[u8]) -> Result<CachedTarget, CacheError> {
    let Some((header, rest)) = bytes.split_first_chunk::<8>() else {
        return Err(CacheError::Short {
            path: path.to_owned(),
            len: bytes.len(),
        });
    };
    let w = u32::from_le_bytes([header[0], header[1], header[2], header[3]]) as usize;
    let h = u32::from_le_bytes([header[4], header[5], header[6], header[7]]) as usize;
    let n = w.checked_mul(h);
    let size_error = || CacheError::Size {
        path: path.to_owned(),
        len: rest.len(),
        width: w,
        height: h,
        pixels: n.unwrap_or(usize::MAX),
        with_forces: n.map_or(usize::MAX, |n| n.saturating_add(FORCES_BYTES)),
    };
    let n = n.ok_or_else(size_error)?;
    let forces = if rest.len() == n {
        None
    } else if rest.len() == n.saturating_add(FORCES_BYTES) {
        let mut f = [[0.0; 6]; MAX_ARMS];
        for (i, c) in rest[n..].chunks_exact(8).enumerate() {
            let mut b = [0u8; 8];
            b.copy_from_slice(c);
            f[i / 6][i % 6] = f64::from_le_bytes(b);
        }
        Some(f)
    } else {
        return Err(size_error());
    };
    Ok(CachedTarget {
        width: w,
        height: h,
        pixels: rest[..n].to_vec(),
        forces,
    })
}

/// Writes the target to `path` (through `path.tmp` and a rename).
///
/// # Errors
/// [`CacheError::Io`].
pub fn save(
    path: &Path,
    width: usize,
    height: usize,
    pixels: &[u8],
    forces: &[[f64; 6]; MAX_ARMS],
) -> Result<(), CacheError> {
    let io = |source| CacheError::Io {
        path: path.display().to_string(),
        source,
    };
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, encode(width, height, pixels, forces)).map_err(io)?;
    std::fs::rename(tmp, path).map_err(io)
}

/// Reads the target at `path`.
///
/// # Errors
/// [`CacheError`].
pub fn load(path: &Path) -> Result<CachedTarget, CacheError> {
    let name = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|source| CacheError::Io {
        path: name.clone(),
        source,
    })?;
    decode(&name, &bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_with_and_without_the_wrench() {
        let px: Vec<u8> = (0..12).collect();
        let f = [[1.0, 2.0, 3.0, 4.0, 5.0, 6.0], [-1.0; 6]];
        let t = decode("t", &encode(4, 3, &px, &f)).expect("round trip");
        assert_eq!(
            (t.width, t.height, t.pixels.as_slice()),
            (4, 3, px.as_slice())
        );
        assert_eq!(t.forces, Some(f));
        let old = &encode(4, 3, &px, &f)[..8 + 12];
        assert_eq!(decode("t", old).expect("pixels only").forces, None);
    }

    #[test]
    fn garbage_is_refused_with_what_was_expected() {
        assert!(matches!(
            decode("t", &[1, 2]),
            Err(CacheError::Short { len: 2, .. })
        ));
        let mut b = encode(4, 3, &[0; 12], &[[0.0; 6]; 2]);
        b.pop();
        let e = decode("cache.bin", &b).unwrap_err().to_string();
        assert!(
            e.contains("cache.bin") && e.contains("4x3") && e.contains("expected 12"),
            "{e}"
        );
        // A header whose size overflows never allocates or panics.
        let huge = [0xff; 8];
        assert!(matches!(decode("t", &huge), Err(CacheError::Size { .. })));
    }
}
