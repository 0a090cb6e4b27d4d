//! Test support shared by this crate's tests and, through `#[path]`, by the other crates'.
#![allow(dead_code)] // each test file uses its own subset

pub mod flac;
pub mod fuzz;
