//! Class statistics of a pack (`stats.json`): per class its pixels, the images it appears
//! in and its share of the labelled pixels; the unlabelled share; per split and in total.

use serde::Serialize;

use crate::stages::round6;
use crate::vocab::Vocabulary;

/// Pixel counts of one label map, indexed by label value (255 = unlabelled).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Counts(pub Vec<u64>);

impl Counts {
    /// Counts the values of a label map.
    pub fn of(labels: &[u8]) -> Self {
        let mut c = vec![0u64; 256];
        for &v in labels {
            c[v as usize] += 1;
        }
        Self(c)
    }

    /// The first value that is neither a class of `classes` nor 255.
    pub fn foreign_value(&self, classes: usize) -> Option<u8> {
        (classes..255).find(|&v| self.0[v] > 0).map(|v| v as u8)
    }
}

/// Sums of many label maps.
#[derive(Debug, Clone)]
pub struct Tally {
    pixels: Vec<u64>,
    images: Vec<u64>,
    items: usize,
    scenes: std::collections::BTreeSet<(String, String)>,
}

impl Default for Tally {
    fn default() -> Self {
        Self { pixels: vec![0; 256], images: vec![0; 256], items: 0, scenes: Default::default() }
    }
}

impl Tally {
    /// Adds one map of scene (`dataset`, `scene`).
    pub fn add(&mut self, counts: &Counts, dataset: &str, scene: &str) {
        for (v, &n) in counts.0.iter().enumerate() {
            self.pixels[v] += n;
            self.images[v] += u64::from(n > 0);
        }
        self.items += 1;
        self.scenes.insert((dataset.to_string(), scene.to_string()));
    }

    /// The summary `stats.json` holds.
    pub fn summary(&self, vocab: &Vocabulary) -> SplitStats {
        let unlabelled = self.pixels[255];
        let total: u64 = self.pixels.iter().sum();
        let labelled = total - unlabelled;
        let share = |n: u64, of: u64| if of == 0 { 0.0 } else { round6(n as f64 / of as f64) };
        SplitStats {
            items: self.items,
            scenes: self.scenes.len(),
            pixels: total,
            labelled_pixels: labelled,
            unlabelled_pixels: unlabelled,
            unlabelled_share: share(unlabelled, total),
            classes: vocab
                .names()
                .iter()
                .enumerate()
                .map(|(id, name)| ClassStats {
                    id,
                    name: name.clone(),
                    pixels: self.pixels[id],
                    images: self.images[id],
                    share: share(self.pixels[id], labelled),
                })
                .collect(),
        }
    }
}

/// One class in `stats.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ClassStats {
    /// Class id (the label value).
    pub id: usize,
    /// Class name.
    pub name: String,
    /// Pixels of the class.
    pub pixels: u64,
    /// Images in which it appears.
    pub images: u64,
    /// Its share of the labelled pixels.
    pub share: f64,
}

/// The statistics of a split (or of the whole pack).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SplitStats {
    /// Panoramas.
    pub items: usize,
    /// Scenes.
    pub scenes: usize,
    /// All label pixels.
    pub pixels: u64,
    /// Pixels with a class.
    pub labelled_pixels: u64,
    /// Pixels labelled 255 (ignore).
    pub unlabelled_pixels: u64,
    /// `unlabelled_pixels / pixels`.
    pub unlabelled_share: f64,
    /// Every class of the vocabulary, in id order.
    pub classes: Vec<ClassStats>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sums_add_up_to_the_pixels_of_the_maps() {
        let v = Vocabulary::builtin();
        let mut t = Tally::default();
        t.add(&Counts::of(&[0, 0, 2, 255]), "d", "s1");
        t.add(&Counts::of(&[2, 255, 255, 255]), "d", "s1");
        let s = t.summary(&v);
        assert_eq!((s.items, s.scenes, s.pixels, s.labelled_pixels), (2, 1, 8, 4));
        assert_eq!((s.classes[0].pixels, s.classes[0].images, s.classes[0].share), (2, 1, 0.5));
        assert_eq!((s.classes[2].pixels, s.classes[2].images), (2, 2));
        let sum: u64 = s.classes.iter().map(|c| c.pixels).sum::<u64>() + s.unlabelled_pixels;
        assert_eq!(sum, s.pixels);
        assert_eq!(Counts::of(&[0, 100, 255]).foreign_value(100), Some(100));
        assert_eq!(Counts::of(&[0, 99, 255]).foreign_value(100), None);
    }
}
