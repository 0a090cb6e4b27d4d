//! Engines (placeholder: being written).
