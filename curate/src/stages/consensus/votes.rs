//! What the other panoramas of a scene say about one mask, and what follows from it: the
//! votes counted, the decision taken (docs/consensus.md, "Deciding a mask").

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// The votes one mask got: of its sampled pixels, how many another panorama saw with a label,
/// and per panorama how many of them it gave each class.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Tally {
    /// Pixels of the mask that were sampled.
    pub sampled: u64,
    /// Of those, pixels at least one other panorama saw with a label there.
    pub seen: u64,
    /// Class id → votes over all panoramas (one per pixel and panorama that saw it labelled).
    pub votes: BTreeMap<u32, u64>,
    /// Per other panorama (its index in `neighbours`): class id → votes.
    pub by_view: BTreeMap<u32, BTreeMap<u32, u64>>,
}

impl Tally {
    /// Counts one sampled pixel with the labels the other panoramas give it, `(panorama,
    /// label)` (255: seen unlabelled, which is not a vote; panoramas that do not see the
    /// pixel are not passed).
    pub fn add_pixel(&mut self, labels: impl Iterator<Item = (u32, u8)>) {
        self.sampled += 1;
        let mut seen = false;
        for (view, l) in labels.filter(|&(_, l)| l != 255) {
            *self.votes.entry(l as u32).or_default() += 1;
            *self.by_view.entry(view).or_default().entry(l as u32).or_default() += 1;
            seen = true;
        }
        self.seen += u64::from(seen);
    }

    /// All votes.
    pub fn total(&self) -> u64 {
        self.votes.values().sum()
    }

    /// The class with the most votes (the lowest id on a tie) and its share of all votes.
    pub fn top(&self) -> Option<(u32, f64)> {
        let total = self.total();
        let (class, n) = top_of(&self.votes)?;
        (total > 0).then(|| (class, n as f64 / total as f64))
    }

    /// The share of the votes that name `class`.
    pub fn share(&self, class: u32) -> f64 {
        let total = self.total();
        if total == 0 {
            0.0
        } else {
            self.votes.get(&class).copied().unwrap_or(0) as f64 / total as f64
        }
    }

    /// Each other panorama's own majority class over the pixels it saw labelled.
    pub fn view_majorities(&self) -> impl Iterator<Item = u32> + '_ {
        self.by_view.values().filter_map(|v| top_of(v).map(|(c, _)| c))
    }
}

fn top_of(votes: &BTreeMap<u32, u64>) -> Option<(u32, u64)> {
    votes.iter().max_by(|a, b| a.1.cmp(b.1).then(b.0.cmp(a.0))).map(|(c, n)| (*c, *n))
}

/// The thresholds of a decision (`consensus.min_seen`, `confirm`, `relabel`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Thresholds {
    /// Share of the sampled pixels that must be seen for any decision.
    pub min_seen: f64,
    /// Share of the votes that confirms the mask's label.
    pub confirm: f64,
    /// Share of the votes that gives the mask another class (or a class, if it had none).
    pub relabel: f64,
    /// Other panoramas that must each see the other class as their majority before a
    /// labelled mask takes it.
    pub relabel_views: u32,
    /// Whether a labelled mask may take another class at all (`on_disagreement = "relabel"`).
    pub relabel_labelled: bool,
    /// Whether unlabelled masks may take a class.
    pub fill: bool,
}

/// What consensus did with one mask.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Decision {
    /// The other views agree with its label.
    Confirmed,
    /// The other views agree on another class: it takes that class.
    Relabelled,
    /// It had no label; the other views agree on one: it takes it.
    Filled,
    /// The other views disagree with its label but agree on nothing else: it keeps its label,
    /// flagged for the audit.
    Flagged,
    /// Too little of it is seen by the other views: unchanged.
    Unseen,
    /// No label, and the views agree on none: unchanged.
    Undecided,
    /// A curator decided it (`curate review`): consensus leaves it alone.
    Curated,
}

/// Decides one mask with label `label` (`None`: unlabelled) from its votes: its decision and
/// its label after. A label is confirmed when the pooled votes agree with it at `confirm`, or
/// when any other panorama's own majority is that label (one independent view that agrees
/// outweighs views that see the spot as part of a larger surface: a picture on a wall is
/// "wall" to a panorama whose segmentation did not separate it). It is replaced only when
/// `relabel_views` other panoramas each see one other class as their majority and that class
/// has `relabel` of the pooled votes, and only with `relabel_labelled`; otherwise it is
/// flagged and kept.
pub fn decide(label: Option<u32>, tally: &Tally, t: &Thresholds) -> (Decision, Option<u32>) {
    let seen_share =
        if tally.sampled == 0 { 0.0 } else { tally.seen as f64 / tally.sampled as f64 };
    let top = tally.top();
    match label {
        Some(c) => {
            if seen_share < t.min_seen || top.is_none() {
                (Decision::Unseen, Some(c))
            } else if tally.share(c) >= t.confirm || tally.view_majorities().any(|m| m == c) {
                (Decision::Confirmed, Some(c))
            } else {
                match top {
                    Some((d, share))
                        if t.relabel_labelled
                            && d != c
                            && share >= t.relabel
                            && tally.view_majorities().filter(|&m| m == d).count()
                                >= t.relabel_views as usize =>
                    {
                        (Decision::Relabelled, Some(d))
                    }
                    _ => (Decision::Flagged, Some(c)),
                }
            }
        }
        None => match top {
            Some((d, share)) if t.fill && seen_share >= t.min_seen && share >= t.relabel => {
                (Decision::Filled, Some(d))
            }
            _ => (Decision::Undecided, None),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const T: Thresholds = Thresholds {
        min_seen: 0.2,
        confirm: 0.5,
        relabel: 0.6,
        relabel_views: 2,
        relabel_labelled: true,
        fill: true,
    };

    /// A tally of `sampled` pixels, `seen` of them seen, with per-view votes.
    fn tally(sampled: u64, seen: u64, by_view: &[&[(u32, u64)]]) -> Tally {
        let mut t = Tally { sampled, seen, ..Tally::default() };
        for (v, votes) in by_view.iter().enumerate() {
            for &(c, n) in *votes {
                *t.votes.entry(c).or_default() += n;
                *t.by_view.entry(v as u32).or_default().entry(c).or_default() += n;
            }
        }
        t
    }

    #[test]
    fn a_pixel_votes_once_per_panorama_that_saw_it_labelled() {
        let mut t = Tally::default();
        t.add_pixel([(0, 3u8), (1, 3), (2, 255)].into_iter());
        t.add_pixel([(0, 255u8)].into_iter());
        t.add_pixel(std::iter::empty());
        assert_eq!(t, tally(3, 1, &[&[(3, 1)], &[(3, 1)]]));
    }

    #[test]
    fn each_decision_follows_its_threshold() {
        // Pooled agreement at the confirm share confirms.
        let half = tally(10, 5, &[&[(1, 5)], &[(2, 5)]]);
        assert_eq!(decide(Some(1), &half, &T), (Decision::Confirmed, Some(1)));
        // Two panoramas that each see another class replace the label.
        let two = tally(10, 5, &[&[(2, 5)], &[(2, 4), (1, 1)], &[(1, 3)]]);
        assert_eq!(decide(Some(1), &two, &T).0, Decision::Confirmed, "one view agrees");
        let two = tally(10, 5, &[&[(2, 5)], &[(2, 4), (1, 1)], &[(3, 2), (1, 1)]]);
        assert_eq!(decide(Some(1), &two, &T), (Decision::Relabelled, Some(2)));
        // One panorama alone does not, however clear it is: flagged, kept.
        let one = tally(10, 8, &[&[(2, 8)]]);
        assert_eq!(decide(Some(1), &one, &T), (Decision::Flagged, Some(1)));
        let one = Thresholds { relabel_views: 1, ..T };
        assert_eq!(decide(Some(1), &tally(10, 8, &[&[(2, 8)]]), &one).0, Decision::Relabelled);
        // Flag mode never relabels.
        let flag = Thresholds { relabel_labelled: false, ..T };
        let two = tally(10, 5, &[&[(2, 5)], &[(2, 4), (1, 1)], &[(3, 2), (1, 1)]]);
        assert_eq!(decide(Some(1), &two, &flag), (Decision::Flagged, Some(1)));
        // Disagreement without a winner keeps the label, flagged.
        let split = tally(10, 5, &[&[(2, 5)], &[(3, 5)], &[(4, 3), (1, 1)]]);
        assert_eq!(decide(Some(1), &split, &T), (Decision::Flagged, Some(1)));
        // Too little seen: nothing is decided, however clear the votes.
        assert_eq!(decide(Some(1), &tally(10, 1, &[&[(2, 9)]]), &T), (Decision::Unseen, Some(1)));
        // Unlabelled masks are filled only on a clear majority.
        let clear = tally(10, 5, &[&[(2, 6)], &[(3, 4)]]);
        assert_eq!(decide(None, &clear, &T), (Decision::Filled, Some(2)));
        let even = tally(10, 5, &[&[(2, 5)], &[(3, 5)]]);
        assert_eq!(decide(None, &even, &T), (Decision::Undecided, None));
        let no_fill = Thresholds { fill: false, ..T };
        assert_eq!(
            decide(None, &tally(10, 5, &[&[(2, 9)]]), &no_fill),
            (Decision::Undecided, None)
        );
    }

    #[test]
    fn a_panorama_that_agrees_outweighs_two_that_see_a_surface_around_the_mask() {
        // A picture: one other view has it as a picture, two see the wall around it.
        let picture = tally(100, 100, &[&[(5, 100)], &[(0, 100)], &[(0, 100)]]);
        assert_eq!(decide(Some(5), &picture, &T), (Decision::Confirmed, Some(5)));
    }

    #[test]
    fn a_tie_goes_to_the_lower_class_id() {
        assert_eq!(tally(4, 4, &[&[(7, 2), (3, 2)]]).top(), Some((3, 0.5)));
    }
}
