//! `emoface controls`: the 174 controls in column order.

use std::io::Write as _;

use anyhow::Result;
use emoface::Rig;

pub fn run() -> Result<()> {
    let mut out = std::io::stdout().lock();
    for c in Rig::metahuman().controls() {
        writeln!(
            out,
            "{:3}  {:<48} {:<5} {:>4}..{}",
            c.index,
            c.name,
            c.region.name(),
            c.min,
            c.max
        )?;
    }
    Ok(())
}
