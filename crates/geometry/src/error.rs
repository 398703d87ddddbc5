//! The crate's error type.

use std::fmt;

/// Everything that can go wrong in this crate. Geometry code itself does not
/// fail on numerical grounds (it returns `Option`s or empty results); errors
/// are about inputs that break a contract and about I/O.
#[derive(Debug)]
pub enum GeometryError {
    /// Reading or writing a file failed.
    Io(std::io::Error),
    /// A PNG could not be decoded (corrupt file, unsupported colour type/depth).
    PngDecode(String),
    /// A PNG could not be encoded.
    PngEncode(String),
    /// A 4×4 matrix is not a rigid transform (bad last row, not orthonormal, mirrored).
    InvalidPose(String),
    /// Sizes that must agree do not (image vs intrinsics, buffer vs width×height).
    SizeMismatch(String),
    /// A serialized volume or mesh is malformed or of an unknown version.
    Format(String),
    /// A parameter is out of its valid range.
    InvalidParam(String),
    /// The table plane could not be found in the reconstruction.
    NoPlane(String),
}

impl fmt::Display for GeometryError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            GeometryError::Io(e) => write!(f, "i/o error: {e}"),
            GeometryError::PngDecode(s) => write!(f, "png decode error: {s}"),
            GeometryError::PngEncode(s) => write!(f, "png encode error: {s}"),
            GeometryError::InvalidPose(s) => write!(f, "invalid pose: {s}"),
            GeometryError::SizeMismatch(s) => write!(f, "size mismatch: {s}"),
            GeometryError::Format(s) => write!(f, "format error: {s}"),
            GeometryError::InvalidParam(s) => write!(f, "invalid parameter: {s}"),
            GeometryError::NoPlane(s) => write!(f, "no table plane: {s}"),
        }
    }
}

impl std::error::Error for GeometryError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            GeometryError::Io(e) => Some(e),
            _ => None,
        }
    }
}

impl From<std::io::Error> for GeometryError {
    fn from(e: std::io::Error) -> Self {
        GeometryError::Io(e)
    }
}

/// Result alias of this crate.
pub type Result<T> = std::result::Result<T, GeometryError>;
