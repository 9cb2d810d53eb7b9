//! The class vocabulary: ScanNet++ top-100 in benchmark order by default.

use std::path::Path;

/// The built-in ScanNet++ top-100 semantic classes (0-based line index = class id).
pub const SCANNETPP_TOP100: &str = include_str!("../../configs/vocab/scannetpp_top100.txt");

/// Class names in id order.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Vocabulary {
    names: Vec<String>,
}

impl Vocabulary {
    /// The vocabulary of a config: a file with one name per line, or the built-in list.
    pub fn load(path: &Path) -> Result<Self, String> {
        if path.as_os_str().is_empty() {
            return Ok(Self::parse(SCANNETPP_TOP100));
        }
        let text = std::fs::read_to_string(path)
            .map_err(|e| format!("vocabulary.classes: reading {}: {e}", path.display()))?;
        let v = Self::parse(&text);
        if v.names.is_empty() || v.names.len() > 255 {
            return Err(format!(
                "vocabulary.classes: {} has {} classes; label maps hold 0..254 (255 = ignore)",
                path.display(),
                v.names.len()
            ));
        }
        Ok(v)
    }

    fn parse(text: &str) -> Self {
        Self {
            names: text
                .lines()
                .map(str::trim)
                .filter(|l| !l.is_empty())
                .map(str::to_string)
                .collect(),
        }
    }

    /// The built-in list.
    pub fn builtin() -> Self {
        Self::parse(SCANNETPP_TOP100)
    }

    /// Number of classes.
    pub fn len(&self) -> usize {
        self.names.len()
    }

    /// Whether there are no classes (never for a loaded vocabulary).
    pub fn is_empty(&self) -> bool {
        self.names.is_empty()
    }

    /// Name of class `id`.
    pub fn name(&self, id: usize) -> &str {
        self.names.get(id).map(String::as_str).unwrap_or("?")
    }

    /// Id of a class name.
    pub fn id(&self, name: &str) -> Option<usize> {
        self.names.iter().position(|n| n == name)
    }

    /// All names.
    pub fn names(&self) -> &[String] {
        &self.names
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtin_is_scannetpp_top100_in_benchmark_order() {
        let v = Vocabulary::builtin();
        assert_eq!(v.len(), 100);
        assert_eq!(
            (v.name(0), v.name(1), v.name(2), v.name(99)),
            ("wall", "ceiling", "floor", "marker")
        );
        assert_eq!(v.id("refrigerator"), Some(34));
    }
}
