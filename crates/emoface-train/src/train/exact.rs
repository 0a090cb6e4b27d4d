//! f64 as the shortest text that reads back to the same bits (serde_json's default float parser
//! may be one ulp off); numbers are accepted too.

use serde::{Deserialize, Deserializer, Serializer};

pub fn serialize<S: Serializer>(x: &f64, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(&format!("{x:?}"))
}

pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Num {
        Text(String),
        Number(f64),
    }
    match Num::deserialize(d)? {
        Num::Number(x) => Ok(x),
        Num::Text(s) => s.parse().map_err(serde::de::Error::custom),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Serialize;

    #[test]
    fn exact_floats_round_trip() {
        #[derive(Serialize, Deserialize)]
        struct X {
            #[serde(with = "crate::train::exact")]
            x: f64,
        }
        for x in [
            1e-5,
            0.995,
            0.1 + 0.2,
            f64::MIN_POSITIVE,
            12_345.678_901_234_567,
        ] {
            let s = serde_json::to_string(&X { x }).unwrap();
            let back: X = serde_json::from_str(&s).unwrap();
            assert_eq!(back.x.to_bits(), x.to_bits(), "{s}");
        }
        let plain: X = serde_json::from_str(r#"{"x": 0.5}"#).unwrap();
        assert_eq!(plain.x, 0.5);
    }
}
