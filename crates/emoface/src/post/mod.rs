//! Post-processing (placeholder: being written).
use thiserror::Error;
#[derive(Debug, Error)]
pub enum PostError {}
