//! Loading a configuration: the defaults, then a file, then each `--set`, every key checked
//! against the known ones and every type error named by its key.

use std::path::Path;

use super::{Config, ConfigError};

/// Keys that are valid but absent from the serialized defaults (optional values).
const OPTIONAL_KEYS: &[&str] = &["projection.fov_deg"];

/// Path-valued keys, resolved relative to the config file that sets them.
const PATH_KEYS: &[&str] = &[
    "sam3.encoder",
    "sam3.decoder",
    "panst3r.model",
    "panst3r.class_embeddings",
    "runtime.onnxruntime",
    "runtime.share_dir",
    "vocabulary.classes",
];

impl Config {
    /// Loads the defaults, then `file` (if any), then each `--set key=value`, and validates.
    pub fn load(file: Option<&Path>, sets: &[String]) -> Result<Self, ConfigError> {
        Self::load_layered(None, file, sets)
    }

    /// Loads the defaults, then a saved effective configuration (`(text, origin)`), then
    /// `file`, then each `--set`: what `status`, `audit` and `eval` judge a work directory
    /// with when they are given settings on top of the run's.
    pub fn load_layered(
        saved: Option<(&str, &str)>,
        file: Option<&Path>,
        sets: &[String],
    ) -> Result<Self, ConfigError> {
        let defaults = toml::Table::try_from(Config::default()).map_err(|e| {
            ConfigError::Syntax { origin: "defaults".into(), message: e.to_string() }
        })?;
        let mut merged = defaults.clone();
        // Which file or `--set` gave each key its value (the last one), for the errors.
        let mut origins = Origins::new();
        if let Some((text, origin)) = saved {
            let cwd = std::env::current_dir().unwrap_or_default();
            apply_text(&mut merged, &mut origins, &defaults, text, origin, &cwd)?;
        }
        if let Some(path) = file {
            let text = std::fs::read_to_string(path)
                .map_err(|source| ConfigError::Read { path: path.to_path_buf(), source })?;
            // Absolute, so the effective config saved with a run means the same files
            // wherever it is read back (`status` does).
            let base =
                path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
            let base = std::fs::canonicalize(base).unwrap_or_else(|_| base.to_path_buf());
            let origin = path.display().to_string();
            apply_text(&mut merged, &mut origins, &defaults, &text, &origin, &base)?;
        }
        for arg in sets {
            let (key, value) = parse_set(arg)?;
            let mut table = toml::Table::new();
            insert_dotted(&mut table, &key, value);
            let origin = format!("--set {}", arg.trim());
            check_known(&table, &defaults, "", &origin)?;
            if let Ok(cwd) = std::env::current_dir() {
                resolve_paths(&mut table, &cwd);
            }
            record_origins(&mut origins, &table, "", &origin);
            merge(&mut merged, table);
        }
        let config: Config = deserialize_named(merged, &origins)?;
        config.validate().map_err(|e| match e {
            ConfigError::Range { key, value, message, .. } => {
                let origin = origin_of(&origins, &key);
                ConfigError::Range { key, value, origin, message }
            }
            e => e,
        })?;
        Ok(config)
    }

    /// Reads an effective configuration a run saved (`OUT/config.toml`, or the `config` of
    /// a run record); its paths are absolute, or relative to the directory it ran in.
    pub fn from_saved(text: &str, origin: &str) -> Result<Self, ConfigError> {
        Self::load_layered(Some((text, origin)), None, &[])
    }

    /// The effective configuration as TOML text (saved with each run).
    pub fn to_toml(&self) -> Result<String, ConfigError> {
        toml::to_string(self).map_err(|e| ConfigError::Syntax {
            origin: "the effective configuration".into(),
            message: e.to_string(),
        })
    }
}

/// Dotted key (tables too) → the file or `--set` that gave it its value last.
type Origins = std::collections::BTreeMap<String, String>;

fn record_origins(origins: &mut Origins, table: &toml::Table, prefix: &str, origin: &str) {
    for (k, v) in table {
        let dotted = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
        if let toml::Value::Table(sub) = v {
            record_origins(origins, sub, &dotted, origin);
        }
        origins.insert(dotted, origin.to_string());
    }
}

/// Where `key`'s value came from: the file or `--set` that set it, else the defaults.
fn origin_of(origins: &Origins, key: &str) -> String {
    origins.get(key).cloned().unwrap_or_else(|| "the default".into())
}

/// Parses `text`, checks its keys, resolves its relative paths against `base` and merges it.
fn apply_text(
    merged: &mut toml::Table,
    origins: &mut Origins,
    defaults: &toml::Table,
    text: &str,
    origin: &str,
    base: &Path,
) -> Result<(), ConfigError> {
    let mut table: toml::Table = text.parse().map_err(|e: toml::de::Error| {
        ConfigError::Syntax { origin: origin.to_string(), message: e.to_string() }
    })?;
    check_known(&table, defaults, "", origin)?;
    resolve_paths(&mut table, base);
    record_origins(origins, &table, "", origin);
    merge(merged, table);
    Ok(())
}

/// Splits `key=value`; the value is read as TOML, and text that is not valid TOML is a string.
fn parse_set(arg: &str) -> Result<(String, toml::Value), ConfigError> {
    let (key, raw) =
        arg.split_once('=').ok_or_else(|| ConfigError::SetSyntax { arg: arg.into() })?;
    let key = key.trim().to_string();
    if key.is_empty() {
        return Err(ConfigError::SetSyntax { arg: arg.into() });
    }
    let raw = raw.trim();
    let value = format!("v = {raw}")
        .parse::<toml::Table>()
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(raw.to_string()));
    Ok((key, value))
}

fn insert_dotted(table: &mut toml::Table, key: &str, value: toml::Value) {
    let mut parts: Vec<&str> = key.split('.').collect();
    let last = parts.pop().unwrap_or_default();
    let mut cur = table;
    for part in parts {
        let entry =
            cur.entry(part.to_string()).or_insert_with(|| toml::Value::Table(toml::Table::new()));
        if !entry.is_table() {
            *entry = toml::Value::Table(toml::Table::new());
        }
        match entry {
            toml::Value::Table(t) => cur = t,
            _ => return,
        }
    }
    cur.insert(last.to_string(), value);
}

fn check_known(
    table: &toml::Table,
    known: &toml::Table,
    prefix: &str,
    origin: &str,
) -> Result<(), ConfigError> {
    for (k, v) in table {
        let dotted = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
        match known.get(k) {
            Some(toml::Value::Table(sub_known)) => {
                if let toml::Value::Table(sub) = v {
                    check_known(sub, sub_known, &dotted, origin)?;
                } else {
                    return Err(ConfigError::Type {
                        key: dotted,
                        origin: origin.into(),
                        message: "is a table; set its keys, e.g. `[table]` then `key = value`"
                            .into(),
                    });
                }
            }
            Some(_) => {}
            None if OPTIONAL_KEYS.contains(&dotted.as_str()) => {}
            None => {
                let mut names: Vec<String> = known.keys().cloned().collect();
                names.extend(
                    OPTIONAL_KEYS
                        .iter()
                        .filter_map(|o| o.strip_prefix(&format!("{prefix}.")).map(str::to_string)),
                );
                names.sort();
                return Err(ConfigError::UnknownKey {
                    key: first_leaf(dotted, v),
                    origin: origin.into(),
                    table: if prefix.is_empty() { "top level".into() } else { prefix.into() },
                    known: names.join(", "),
                });
            }
        }
    }
    Ok(())
}

/// `a.b` of an unknown table `a` holding `b = …`: the key as the user wrote it.
fn first_leaf(mut dotted: String, mut v: &toml::Value) -> String {
    while let toml::Value::Table(t) = v {
        match t.iter().next() {
            Some((k, inner)) => {
                dotted = format!("{dotted}.{k}");
                v = inner;
            }
            None => break,
        }
    }
    dotted
}

fn resolve_paths(table: &mut toml::Table, base: &Path) {
    for key in PATH_KEYS {
        let (section, name) = key.split_once('.').unwrap_or(("", key));
        if let Some(toml::Value::Table(t)) = table.get_mut(section)
            && let Some(toml::Value::String(s)) = t.get_mut(name)
            && !s.is_empty()
            && Path::new(s.as_str()).is_relative()
        {
            *s = base.join(s.as_str()).display().to_string();
        }
    }
}

fn merge(into: &mut toml::Table, from: toml::Table) {
    for (k, v) in from {
        match (into.get_mut(&k), v) {
            (Some(toml::Value::Table(a)), toml::Value::Table(b)) => merge(a, b),
            (_, v) => {
                into.insert(k, v);
            }
        }
    }
}

/// Deserializes section by section so that a type error names its key.
fn deserialize_named(merged: toml::Table, origins: &Origins) -> Result<Config, ConfigError> {
    for (section, value) in &merged {
        if let toml::Value::Table(t) = value {
            for (key, v) in t {
                // One key at a time, so the error can name it.
                let mut sub = toml::Table::new();
                sub.insert(key.clone(), v.clone());
                let mut one = toml::Table::new();
                one.insert(section.clone(), toml::Value::Table(sub));
                if let Err(e) = one.try_into::<Config>() {
                    let dotted = format!("{section}.{key}");
                    return Err(ConfigError::Type {
                        origin: origin_of(origins, &dotted),
                        key: dotted,
                        message: format!("{}: got {}", first_line(&e.to_string()), describe(v)),
                    });
                }
            }
        }
    }
    // Every key deserialized on its own above: what fails here is a combination of them.
    merged.try_into::<Config>().map_err(|e| {
        let sources: std::collections::BTreeSet<&str> =
            origins.values().map(String::as_str).collect();
        let sources: Vec<&str> = sources.into_iter().collect();
        ConfigError::Combination {
            origin: if sources.is_empty() { "the defaults".into() } else { sources.join(", ") },
            message: first_line(&e.to_string()).into(),
        }
    })
}

fn first_line(s: &str) -> &str {
    s.lines().find(|l| !l.trim().is_empty()).unwrap_or(s)
}

fn describe(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => format!("string {s:?}"),
        toml::Value::Integer(i) => format!("integer {i}"),
        toml::Value::Float(f) => format!("float {f}"),
        toml::Value::Boolean(b) => format!("boolean {b}"),
        toml::Value::Datetime(d) => format!("datetime {d}"),
        toml::Value::Array(_) => "an array".into(),
        toml::Value::Table(_) => "a table".into(),
    }
}
