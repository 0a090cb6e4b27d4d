//! The dropout keep-mask values a training pass draws from a seed, for
//! scripts/make_train_step_fixtures.py: `keep_mask_draws SEED P N` writes N little-endian f32 to
//! stdout, the first N values `TrainPass::new(.., SEED).keep_mask` gives at probability P. A pass
//! draws one value per element, site after site, so the masks of a pass with one dropout site on
//! are consecutive pieces of this stream.

use std::error::Error;
use std::io::Write;

use emoface_neural::{Regularisation, TrainPass};

fn main() -> Result<(), Box<dyn Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [seed, p, n] = args.as_slice() else {
        return Err("usage: keep_mask_draws SEED P N".into());
    };
    let seed: u64 = seed.parse().map_err(|e| format!("SEED {seed}: {e}"))?;
    let p: f64 = p.parse().map_err(|e| format!("P {p}: {e}"))?;
    let n: usize = n.parse().map_err(|e| format!("N {n}: {e}"))?;
    let settings = Regularisation::none();
    let values = TrainPass::new(&settings, seed)
        .keep_mask(&[n], p)?
        .to_vec1::<f32>()?;
    let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
    std::io::stdout().lock().write_all(&bytes)?;
    Ok(())
}
