//! One file a subcommand: its flags and what it does.

pub mod animate;
pub mod batch;
pub mod blink;
pub mod controls;
pub mod convert;
pub mod dataset;
pub mod eval;
pub mod export;
pub mod fit_acoustic;
pub mod inspect;
pub mod live;
pub mod post;
pub mod preview;
pub mod serve;
pub mod train;
