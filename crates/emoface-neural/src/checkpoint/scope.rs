//! [`Scope`]: a prefixed view of [`Weights`], as the modules of the network read it.

use candle_core::Tensor;

use super::{MappedF32, Weights};
use crate::error::NeuralError;

impl Weights {
    /// A view whose names are prefixed: `w.pp("encoder").get("x", ..)` reads `encoder.x`.
    pub fn pp(&self, prefix: impl AsRef<str>) -> Scope<'_> {
        Scope {
            w: self,
            prefix: prefix.as_ref().to_string(),
        }
    }
}

/// A prefixed view of [`Weights`], as candle's `VarBuilder::pp`.
#[derive(Clone)]
pub struct Scope<'a> {
    w: &'a Weights,
    prefix: String,
}

impl Scope<'_> {
    pub fn pp(&self, name: impl std::fmt::Display) -> Self {
        Scope {
            w: self.w,
            prefix: self.join(name),
        }
    }

    pub fn get(&self, name: &str, shape: &[usize]) -> Result<Tensor, NeuralError> {
        self.w.get(&self.join(name), shape)
    }

    /// [`Weights::get_mapped`].
    pub fn get_mapped(
        &self,
        name: &str,
        shape: &[usize],
    ) -> Result<Option<MappedF32>, NeuralError> {
        self.w.get_mapped(&self.join(name), shape)
    }

    /// A tensor that may be absent; present, it must have `shape`.
    pub fn get_optional(&self, name: &str, shape: &[usize]) -> Result<Option<Tensor>, NeuralError> {
        let name = self.join(name);
        if self.w.shape(&name).is_none() {
            return Ok(None);
        }
        self.w.get(&name, shape).map(Some)
    }

    fn join(&self, name: impl std::fmt::Display) -> String {
        if self.prefix.is_empty() {
            name.to_string()
        } else {
            format!("{}.{name}", self.prefix)
        }
    }
}
