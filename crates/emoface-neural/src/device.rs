//! Where the network runs: the CPU (this crate's kernels) or, in a build with the `cuda` feature, a
//! CUDA device (candle's ops).

use candle_core::Device;

use crate::error::NeuralError;

/// `cpu`, `cuda` (device 0) or `cuda:N`, as the command line names them.
pub fn parse_device(name: &str) -> Result<Device, NeuralError> {
    let bad = |detail: String| NeuralError::Device {
        name: name.to_string(),
        detail,
    };
    let ordinal = match name.trim().to_ascii_lowercase().as_str() {
        "cpu" => return Ok(Device::Cpu),
        "cuda" => 0,
        other => match other.strip_prefix("cuda:").map(str::parse::<usize>) {
            Some(Ok(n)) => n,
            _ => {
                return Err(bad(
                    "expected cpu, cuda or cuda:N (N the device's number)".into()
                ));
            }
        },
    };
    if !cfg!(feature = "cuda") {
        return Err(bad(
            "this build has no CUDA support; build it with `--features cuda` (needs the CUDA \
             toolkit's nvcc)"
                .into(),
        ));
    }
    Device::new_cuda(ordinal).map_err(|e| {
        // candle's error carries a backtrace after its first line.
        let e = e.to_string();
        let first = e.lines().next().unwrap_or_default();
        bad(format!("cannot open CUDA device {ordinal}: {first}"))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_parse_or_fail_naming_the_choices() {
        assert!(parse_device("cpu").unwrap().is_cpu());
        assert!(parse_device(" CPU ").unwrap().is_cpu());
        for name in ["gpu", "cuda:", "cuda:-1", "cuda:x", ""] {
            let e = parse_device(name).unwrap_err().to_string();
            assert!(e.contains("expected cpu, cuda or cuda:N"), "{name}: {e}");
        }
    }

    #[cfg(not(feature = "cuda"))]
    #[test]
    fn cuda_without_the_feature_says_how_to_build_it() {
        for name in ["cuda", "cuda:1"] {
            let e = parse_device(name).unwrap_err().to_string();
            assert!(e.contains("--features cuda"), "{name}: {e}");
        }
    }
}
