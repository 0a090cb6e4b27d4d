//! Formats (placeholder: being written).
use thiserror::Error;
#[derive(Debug, Error)]
pub enum FormatError {}
