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

/// Reads a config of type `T` from a TOML or YAML file (by extension) over `T`'s defaults: every
/// field is optional (a missing one keeps its default, also inside a section), and a key that
/// names no field is an error that lists the keys valid there, as [`apply_overrides`] does.
pub fn load_file<T: Serialize + DeserializeOwned + Default>(path: &Path) -> Result<T, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read { path: path.to_path_buf(), source })?;
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
    let parse = |message: String| ConfigError::Parse { path: path.to_path_buf(), message };
    let file: serde_json::Value = match ext.as_str() {
        "toml" => {
            toml::from_str::<toml::Value>(&text).map_err(|e| parse(e.to_string())).and_then(|v| serde_json::to_value(v).map_err(|e| parse(e.to_string())))?
        }
        "yaml" | "yml" => serde_yaml::from_str::<serde_json::Value>(&text).map_err(|e| parse(e.to_string()))?,
        _ => return Err(ConfigError::Format { path: path.to_path_buf() }),
    };
    let mut v = serde_json::to_value(T::default()).map_err(|e| parse(e.to_string()))?;
    // An empty YAML document is null: the defaults.
    if !file.is_null() {
        merge(&mut v, file, &mut Vec::new()).map_err(parse)?;
    }
    serde_json::from_value(v).map_err(|e| parse(e.to_string()))
}

/// Writes `from` into `into` key by key; `at` is the path so far (for messages). A key absent from
/// `into` is an error listing the known keys; a section given as a non-table is an error.
fn merge(into: &mut serde_json::Value, from: serde_json::Value, at: &mut Vec<String>) -> Result<(), String> {
    match (into.as_object_mut(), from) {
        (Some(obj), serde_json::Value::Object(map)) => {
            for (k, val) in map {
                let Some(slot) = obj.get_mut(&k) else {
                    let known: Vec<&String> = obj.keys().collect();
                    let here = if at.is_empty() { "the top level".to_string() } else { at.join(".") };
                    return Err(format!("unknown key {:?} in {here}; valid keys: {known:?}", k));
                };
                at.push(k);
                merge(slot, val, at)?;
                at.pop();
            }
            Ok(())
        }
        (Some(_), other) if !other.is_object() => Err(format!("{} must be a table of settings, got {other}", at.join("."))),
        (_, other) => {
            *into = other;
            Ok(())
        }
    }
}

/// Applies `key.path=value` overrides to `cfg`. The value is parsed as JSON where it can be
/// (numbers, booleans, arrays, quoted strings) and taken as a plain string otherwise. A path
/// that names no existing field is an error, so typos do not pass silently.
pub fn apply_overrides<T: Serialize + DeserializeOwned>(cfg: &T, overrides: &[String]) -> Result<T, ConfigError> {
    let mut v = serde_json::to_value(cfg).map_err(|e| ConfigError::Override { spec: String::new(), message: e.to_string() })?;
    for spec in overrides {
        let (path, raw) = spec.split_once('=').ok_or_else(|| ConfigError::Override { spec: spec.clone(), message: "expected key.path=value".into() })?;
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

    #[test]
    fn file_fields_are_optional_and_unknown_keys_are_errors() {
        let dir = std::env::temp_dir().join(format!("sccloc-config-keys-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // A section with one of its fields only: the others keep their defaults, even where the
        // struct itself has no serde default.
        #[derive(Serialize, serde::Deserialize, Debug, PartialEq)]
        struct Strict {
            a: f64,
            b: bool,
        }
        impl Default for Strict {
            fn default() -> Self {
                Self { a: 1.5, b: true }
            }
        }
        #[derive(Serialize, serde::Deserialize, Default, Debug, PartialEq)]
        struct Top {
            strict: Strict,
            name: String,
        }
        let t = dir.join("one.toml");
        std::fs::write(&t, "[strict]\na = 2.0\n").unwrap();
        assert_eq!(load_file::<Top>(&t).unwrap(), Top { strict: Strict { a: 2.0, b: true }, name: String::new() });
        let y = dir.join("empty.yaml");
        std::fs::write(&y, "").unwrap();
        assert_eq!(load_file::<Top>(&y).unwrap(), Top::default());
        // A typo names the key, where it is, and the valid keys there.
        std::fs::write(&t, "[strict]\nalpah = 2.0\n").unwrap();
        let e = load_file::<Top>(&t).unwrap_err().to_string();
        assert!(e.contains("\"alpah\"") && e.contains("strict") && e.contains("\"a\"") && e.contains("\"b\""), "{e}");
        std::fs::write(&t, "nmae = \"x\"\n").unwrap();
        let e = load_file::<Top>(&t).unwrap_err().to_string();
        assert!(e.contains("nmae") && e.contains("top level"), "{e}");
        // A scalar where a section belongs.
        std::fs::write(&y, "strict: 3\n").unwrap();
        let e = load_file::<Top>(&y).unwrap_err().to_string();
        assert!(e.contains("strict must be a table"), "{e}");
    }
}
