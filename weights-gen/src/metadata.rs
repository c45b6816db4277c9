//! The architecture recorded in a safetensors file's `__metadata__`, so a converted or
//! synthetic model file says what network it is.

use std::collections::BTreeMap;

use serde_json::json;
use trav_spec::config::MinkUNetConfig;

/// Metadata key of the architecture name (`MinkUNet34C`, `custom`).
pub const ARCH_KEY: &str = "trav.arch";
/// Metadata key of the configuration, JSON `{"layers", "planes", "init_dim",
/// "in_channels", "out_channels"}`.
pub const CONFIG_KEY: &str = "trav.config";

/// The configuration as JSON text.
pub fn config_json(config: &MinkUNetConfig) -> String {
    json!({
        "layers": config.layers,
        "planes": config.planes,
        "init_dim": config.init_dim,
        "in_channels": config.in_channels,
        "out_channels": config.out_channels,
    })
    .to_string()
}

/// The configuration of JSON text written by [`config_json`].
pub fn config_from_json(s: &str) -> Option<MinkUNetConfig> {
    let v: serde_json::Value = serde_json::from_str(s).ok()?;
    let arr = |k: &str| -> Option<Vec<u64>> {
        v.get(k)?
            .as_array()?
            .iter()
            .map(serde_json::Value::as_u64)
            .collect()
    };
    let u16_of = |k: &str| v.get(k)?.as_u64().and_then(|x| u16::try_from(x).ok());
    let layers: Vec<u8> = arr("layers")?
        .into_iter()
        .map(u8::try_from)
        .collect::<Result<_, _>>()
        .ok()?;
    let planes: Vec<u16> = arr("planes")?
        .into_iter()
        .map(u16::try_from)
        .collect::<Result<_, _>>()
        .ok()?;
    Some(MinkUNetConfig {
        layers: layers.try_into().ok()?,
        planes: planes.try_into().ok()?,
        init_dim: u16_of("init_dim")?,
        in_channels: u16_of("in_channels")?,
        out_channels: u16_of("out_channels")?,
        activation_bytes: 1,
        weight_bytes: 1,
    })
}

/// `__metadata__` describing this architecture (plus `format: pt`, as Hugging Face files
/// written from PyTorch carry).
pub fn arch_metadata(name: &str, config: &MinkUNetConfig) -> BTreeMap<String, String> {
    BTreeMap::from([
        ("format".to_owned(), "pt".to_owned()),
        (ARCH_KEY.to_owned(), name.to_owned()),
        (CONFIG_KEY.to_owned(), config_json(config)),
    ])
}

/// The architecture recorded by [`arch_metadata`], if any.
pub fn arch_from_metadata(md: &BTreeMap<String, String>) -> Option<(String, MinkUNetConfig)> {
    let cfg = config_from_json(md.get(CONFIG_KEY)?)?;
    let name = md
        .get(ARCH_KEY)
        .cloned()
        .unwrap_or_else(|| "custom".to_owned());
    Some((name, cfg))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips() {
        let mut c = MinkUNetConfig::MINKUNET34C;
        c.in_channels = 3;
        let md = arch_metadata("MinkUNet34C", &c);
        assert_eq!(arch_from_metadata(&md), Some(("MinkUNet34C".to_owned(), c)));
        assert_eq!(config_from_json("{\"layers\": [1]}"), None);
        assert_eq!(arch_from_metadata(&BTreeMap::new()), None);
    }
}
