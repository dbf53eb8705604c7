//! One configuration for the whole pipeline. Defaults are the paper's hyperparameter table,
//! and where the paper is silent the authors' code (docs/architecture.md §7). A config file (TOML
//! or YAML, by extension) overrides the defaults, and `--set path.to.field=value` on the command
//! line overrides the file.

use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;
use serde::Serialize;
use thiserror::Error;

/// Loading or overriding the configuration failed.
#[derive(Debug, Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read config {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The file did not parse or did not fit the schema.
    #[error("config {path}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// Parser message (with the offending key where the parser gives it).
        message: String,
    },
    /// An unknown extension.
    #[error("config {path}: unknown format (use .toml, .yaml or .yml)")]
    Format {
        /// The file.
        path: PathBuf,
    },
    /// A `--set` override is malformed or names no field.
    #[error("override {spec:?}: {message}")]
    Override {
        /// The override as given.
        spec: String,
        /// What is wrong.
        message: String,
    },
}

/// Reads a config of type `T` from a TOML or YAML file; missing fields keep their defaults.
pub fn load_file<T: DeserializeOwned>(path: &Path) -> Result<T, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read { path: path.to_path_buf(), source })?;
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
    match ext.as_str() {
        "toml" => toml::from_str(&text).map_err(|e| ConfigError::Parse { path: path.to_path_buf(), message: e.to_string() }),
        "yaml" | "yml" => serde_yaml::from_str(&text).map_err(|e| ConfigError::Parse { path: path.to_path_buf(), message: e.to_string() }),
        _ => Err(ConfigError::Format { path: path.to_path_buf() }),
    }
}

/// Applies `key.path=value` overrides to `cfg`. The value is parsed as JSON where it can be
/// (numbers, booleans, arrays, quoted strings) and taken as a plain string otherwise. A path
/// that names no existing field is an error, so typos do not pass silently.
pub fn apply_overrides<T: Serialize + DeserializeOwned>(cfg: &T, overrides: &[String]) -> Result<T, ConfigError> {
    let mut v = serde_json::to_value(cfg).map_err(|e| ConfigError::Override { spec: String::new(), message: e.to_string() })?;
    for spec in overrides {
        let (path, raw) = spec
            .split_once('=')
            .ok_or_else(|| ConfigError::Override { spec: spec.clone(), message: "expected key.path=value".into() })?;
        let value: serde_json::Value = serde_json::from_str(raw).unwrap_or_else(|_| serde_json::Value::String(raw.to_string()));
        let mut node = &mut v;
        let keys: Vec<&str> = path.trim().split('.').collect();
        for (i, k) in keys.iter().enumerate() {
            let obj = node
                .as_object_mut()
                .ok_or_else(|| ConfigError::Override { spec: spec.clone(), message: format!("{} is not a section", keys[..i].join(".")) })?;
            if !obj.contains_key(*k) {
                let known: Vec<&String> = obj.keys().collect();
                return Err(ConfigError::Override { spec: spec.clone(), message: format!("no field {k:?} here; known: {known:?}") });
            }
            node = obj.get_mut(*k).expect("checked above");
        }
        *node = value;
    }
    serde_json::from_value(v).map_err(|e| ConfigError::Override { spec: overrides.join(" "), message: e.to_string() })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Serialize, serde::Deserialize, Default, Debug, PartialEq)]
    #[serde(default)]
    struct Inner {
        alpha: f64,
        on: bool,
    }
    #[derive(Serialize, serde::Deserialize, Default, Debug, PartialEq)]
    #[serde(default)]
    struct Outer {
        inner: Inner,
        name: String,
    }

    #[test]
    fn overrides_set_nested_fields_and_reject_typos() {
        let c = apply_overrides(&Outer::default(), &["inner.alpha=0.25".into(), "inner.on=true".into(), "name=abc".into()]).unwrap();
        assert_eq!(c, Outer { inner: Inner { alpha: 0.25, on: true }, name: "abc".into() });
        let e = apply_overrides(&Outer::default(), &["inner.alhpa=1".into()]).unwrap_err();
        assert!(e.to_string().contains("alhpa"), "{e}");
        let e = apply_overrides(&Outer::default(), &["inner.alpha=notanumber".into()]).unwrap_err();
        assert!(matches!(e, ConfigError::Override { .. }));
    }

    #[test]
    fn files_load_by_extension() {
        let dir = std::env::temp_dir().join(format!("sccloc-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let t = dir.join("c.toml");
        std::fs::write(&t, "name = \"x\"\n[inner]\nalpha = 2.0\n").unwrap();
        let c: Outer = load_file(&t).unwrap();
        assert_eq!(c.inner.alpha, 2.0);
        let y = dir.join("c.yaml");
        std::fs::write(&y, "inner:\n  on: true\n").unwrap();
        let c: Outer = load_file(&y).unwrap();
        assert!(c.inner.on);
        assert!(matches!(load_file::<Outer>(&dir.join("c.ini")), Err(ConfigError::Read { .. } | ConfigError::Format { .. })));
        std::fs::write(dir.join("bad.toml"), "inner = 3").unwrap();
        assert!(matches!(load_file::<Outer>(&dir.join("bad.toml")), Err(ConfigError::Parse { .. })));
    }
}
