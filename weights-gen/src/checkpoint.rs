//! An in-memory checkpoint: named float tensors in MinkowskiEngine's state-dict order.
//!
//! This is the exchange type between the readers (`.pth`, safetensors), validation, the float
//! reference network and quantisation. It holds data only; it does no I/O.

use std::collections::BTreeMap;

/// A dense float tensor, row-major, with the shape PyTorch reports.
#[derive(Clone, Debug, PartialEq)]
pub struct Tensor {
    /// Shape, outermost first (`[K, C_in, C_out]` for a MinkowskiEngine kernel).
    pub shape: Vec<usize>,
    /// Elements, row-major, converted to `f32` whatever the stored dtype.
    pub data: Vec<f32>,
}

impl Tensor {
    /// A tensor from its shape and data.
    ///
    /// # Panics
    /// Never; a length mismatch is reported by [`Tensor::is_consistent`].
    pub fn new(shape: Vec<usize>, data: Vec<f32>) -> Self {
        Self { shape, data }
    }

    /// Number of elements the shape implies.
    pub fn numel(&self) -> usize {
        self.shape.iter().product()
    }

    /// True when the data length matches the shape.
    pub fn is_consistent(&self) -> bool {
        self.numel() == self.data.len()
    }
}

/// Named tensors (state-dict keys such as `block1.0.conv1.kernel`, `bn0.bn.running_var`),
/// kept sorted by key for deterministic iteration.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Checkpoint {
    /// Tensors by key.
    pub tensors: BTreeMap<String, Tensor>,
}

impl Checkpoint {
    /// The tensor of this key.
    pub fn get(&self, key: &str) -> Option<&Tensor> {
        self.tensors.get(key)
    }

    /// Inserts or replaces a tensor.
    pub fn insert(&mut self, key: impl Into<String>, t: Tensor) {
        self.tensors.insert(key.into(), t);
    }
}
