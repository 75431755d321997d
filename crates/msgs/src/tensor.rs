//! Dense arrays on the wire: images, depth maps, recurrent states.
//!
//! A [`Tensor`] is a shape, an element type and the elements as one raw
//! little-endian byte string in row-major (C) order. Images are `[H, W, C]`
//! (`C` = 3 for RGB, 1 for depth and semantics).

use crate::InvalidMessage;
use serde::{Deserialize, Serialize};

/// Element type of a [`Tensor`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum DType {
    U8,
    U16,
    F32,
    /// 64-bit words, e.g. one bitset of classes per map cell.
    U64,
}

impl DType {
    /// Bytes per element.
    pub fn size(self) -> usize {
        match self {
            DType::U8 => 1,
            DType::U16 => 2,
            DType::F32 => 4,
            DType::U64 => 8,
        }
    }
}

/// A dense array.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Tensor {
    /// Dimensions, outermost first.
    pub shape: Vec<u32>,
    /// Element type.
    pub dtype: DType,
    /// Elements, little-endian, row-major.
    #[serde(with = "serde_bytes")]
    #[schemars(schema_with = "crate::byte_string_schema")]
    pub data: Vec<u8>,
}

/// A tensor access that does not match the tensor.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TensorError {
    #[error("dtype is {found:?}, expected {expected:?}")]
    DType { found: DType, expected: DType },
    #[error(
        "shape {found:?} has {elements} elements but the data holds {bytes} bytes of {dtype:?}"
    )]
    Length {
        found: Vec<u32>,
        elements: usize,
        bytes: usize,
        dtype: DType,
    },
}

impl Tensor {
    /// A `u8` tensor.
    pub fn from_u8(shape: Vec<u32>, data: Vec<u8>) -> Self {
        Tensor {
            shape,
            dtype: DType::U8,
            data,
        }
    }

    /// An `f32` tensor.
    pub fn from_f32(shape: Vec<u32>, values: &[f32]) -> Self {
        let mut data = Vec::with_capacity(values.len() * 4);
        for v in values {
            data.extend_from_slice(&v.to_le_bytes());
        }
        Tensor {
            shape,
            dtype: DType::F32,
            data,
        }
    }

    /// A `u64` tensor.
    pub fn from_u64(shape: Vec<u32>, values: &[u64]) -> Self {
        let mut data = Vec::with_capacity(values.len() * 8);
        for v in values {
            data.extend_from_slice(&v.to_le_bytes());
        }
        Tensor {
            shape,
            dtype: DType::U64,
            data,
        }
    }

    /// The elements as `u64` (copied out of the byte string).
    pub fn to_u64(&self) -> Result<Vec<u64>, TensorError> {
        self.expect(DType::U64)?;
        Ok(self
            .data
            .chunks_exact(8)
            .map(|b| u64::from_le_bytes(b.try_into().expect("chunks of 8")))
            .collect())
    }

    /// An empty 1-D `f32` tensor (e.g. "no recurrent state").
    pub fn empty_f32() -> Self {
        Tensor::from_f32(vec![0], &[])
    }

    /// Number of elements the shape promises.
    pub fn elements(&self) -> usize {
        self.shape.iter().map(|&d| d as usize).product()
    }

    /// Checks that the data length matches shape and dtype.
    pub fn check(&self) -> Result<(), TensorError> {
        let elements = self.elements();
        if elements * self.dtype.size() != self.data.len() {
            return Err(TensorError::Length {
                found: self.shape.clone(),
                elements,
                bytes: self.data.len(),
                dtype: self.dtype,
            });
        }
        Ok(())
    }

    /// The elements as `u8`.
    pub fn as_u8(&self) -> Result<&[u8], TensorError> {
        self.expect(DType::U8)?;
        Ok(&self.data)
    }

    /// The elements as `f32` (copied out of the byte string).
    pub fn to_f32(&self) -> Result<Vec<f32>, TensorError> {
        self.expect(DType::F32)?;
        Ok(self
            .data
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect())
    }

    fn expect(&self, dtype: DType) -> Result<(), TensorError> {
        if self.dtype != dtype {
            return Err(TensorError::DType {
                found: self.dtype,
                expected: dtype,
            });
        }
        self.check()
    }

    /// Checks that this is an image `[height, width, channels]` of `dtype`.
    pub fn check_image(
        &self,
        field: &'static str,
        height: u32,
        width: u32,
        channels: u32,
        dtype: DType,
    ) -> Result<(), InvalidMessage> {
        if self.shape != [height, width, channels] {
            return Err(InvalidMessage::new(
                field,
                format!(
                    "shape {:?}, expected [{height}, {width}, {channels}]",
                    self.shape
                ),
            ));
        }
        if self.dtype != dtype {
            return Err(InvalidMessage::new(
                field,
                format!("dtype {:?}, expected {dtype:?}", self.dtype),
            ));
        }
        self.check()
            .map_err(|e| InvalidMessage::new(field, e.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn f32_round_trip_is_little_endian() {
        let t = Tensor::from_f32(vec![2], &[1.0, -2.5]);
        assert_eq!(&t.data[..4], &1.0f32.to_le_bytes());
        assert_eq!(t.to_f32().unwrap(), vec![1.0, -2.5]);
        assert!(t.as_u8().is_err());
    }

    #[test]
    fn length_mismatch_is_reported() {
        let t = Tensor::from_u8(vec![2, 3, 1], vec![0; 5]);
        assert!(matches!(
            t.check(),
            Err(TensorError::Length {
                elements: 6,
                bytes: 5,
                ..
            })
        ));
        let err = t.check_image("rgb", 2, 3, 1, DType::U8).unwrap_err();
        assert_eq!(err.field, "rgb");
        let ok = Tensor::from_u8(vec![2, 3, 1], vec![0; 6]);
        assert!(ok.check_image("rgb", 2, 3, 1, DType::U8).is_ok());
        assert!(ok.check_image("rgb", 3, 2, 1, DType::U8).is_err());
        assert!(ok.check_image("rgb", 2, 3, 1, DType::F32).is_err());
    }
}
