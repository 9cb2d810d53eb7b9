//! The reader: each verdict word of the answer with its polarity and how strongly it is
//! stated, judged from the words around it.
use super::lexicon::*;
use super::tokens::*;

#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Polarity {
    Correct,
    Incorrect,
    Ambiguous,
}

/// One verdict word a reader would take as a verdict, with how strongly it is stated.
#[derive(Debug, Clone, Copy)]
pub(super) struct Mention {
    pub(super) tier: u8,
    pub(super) polarity: Polarity,
}

pub(super) struct Reader<'a> {
    pub(super) toks: Vec<Token<'a>>,
}

impl<'a> Reader<'a> {
    pub(super) fn tok(&self, i: usize) -> Tok<'a> {
        self.toks[i].tok
    }

    /// The next index after `i` that is not decoration.
    pub(super) fn next_sig(&self, i: usize) -> Option<usize> {
        (i + 1..self.toks.len()).find(|&j| !decoration(self.tok(j)))
    }

    pub(super) fn prev_sig(&self, i: usize) -> Option<usize> {
        (0..i).rev().find(|&j| !decoration(self.tok(j)))
    }

    /// `X or Y`, `X/Y`, `X vs Y`, `X and Y`, `neither X nor Y` starting at mention `i`.
    pub(super) fn pair_after(&self, i: usize) -> Option<usize> {
        let j = self.next_sig(i)?;
        let joins = matches!(
            self.tok(j),
            Tok::Word("or" | "nor" | "vs" | "versus" | "and") | Tok::Sym('/' | '|' | '\\')
        );
        if !joins {
            return None;
        }
        let k = self.next_sig(j)?;
        verdict_word(self.tok(k)).map(|_| k)
    }

    /// `X rather than Y`, `X instead of Y`, `X, not Y`, `X (not Y)`, `X and not Y`: X is chosen.
    pub(super) fn choice_over(&self, i: usize) -> Option<usize> {
        let mut j = self.next_sig(i)?;
        if matches!(self.tok(j), Tok::Sym(',' | '-' | ';')) {
            j = self.next_sig(j)?;
        }
        let k = match (word(self.tok(j)), self.next_sig(j).map(|n| word(self.tok(n)))) {
            (Some("rather"), Some(Some("than"))) | (Some("instead"), Some(Some("of"))) => {
                self.next_sig(self.next_sig(j)?)?
            }
            (Some("and"), Some(Some("not"))) => self.next_sig(self.next_sig(j)?)?,
            (Some("not" | "over"), _) => self.next_sig(j)?,
            _ => return None,
        };
        let chosen = verdict_word(self.tok(i))?;
        match verdict_word(self.tok(k)) {
            Some(other) if other != chosen => Some(k),
            _ => None,
        }
    }

    pub(super) fn sentence_bounds(&self, i: usize) -> (usize, usize) {
        let start = (0..i).rev().find(|&j| sentence_end(self.tok(j))).map_or(0, |j| j + 1);
        let end = (i + 1..self.toks.len())
            .find(|&j| sentence_end(self.tok(j)))
            .unwrap_or(self.toks.len());
        (start, end)
    }

    /// Where the clause holding `i` starts: after a clause end, except the `but` of
    /// `anything but`; `and` before a new subject (`and the label is…`) also starts one.
    pub(super) fn clause_start(&self, i: usize) -> usize {
        (0..i)
            .rev()
            .find(|&j| {
                let t = self.tok(j);
                let prev = j.checked_sub(1).map(|p| self.tok(p));
                let next = self.toks.get(j + 1).map(|n| n.tok);
                let anything_but = t == Tok::Word("but") && prev == Some(Tok::Word("anything"));
                let and_new_subject = t == Tok::Word("and")
                    && matches!(
                        next,
                        Some(Tok::Word("the" | "it" | "this" | "that" | "so" | "thus" | "hence"))
                    );
                clause_end(t) && !anything_but || and_new_subject
            })
            .map_or(0, |j| j + 1)
    }

    /// The mention at `i` is a question: `is it correct?`.
    pub(super) fn question(&self, i: usize) -> bool {
        let (_, end) = self.sentence_bounds(i);
        end < self.toks.len() && self.tok(end) == Tok::Sym('?')
    }

    /// Negation and hedging in the clause before the mention.
    pub(super) fn modifiers(&self, i: usize) -> (bool, bool) {
        let start = self.clause_start(i);
        let words: Vec<&str> = (start..i).filter_map(|j| word(self.tok(j))).collect::<Vec<_>>();
        let recent = &words[words.len().saturating_sub(6)..];
        let mut negated = false;
        let mut hedged = recent.iter().rev().take(3).any(|w| hedge(w));
        // Further back in the clause, only a negation that scopes over all of it counts.
        let far = words.len() - recent.len();
        for (k, w) in words[..far].iter().enumerate() {
            let next = words.get(k + 1).copied();
            if raises_negation(w, next) && !negates_other(w, next) {
                negated = !negated;
            }
        }
        for (k, w) in recent.iter().enumerate() {
            let next = recent.get(k + 1).copied();
            // A determiner `no` negates what follows it (`no sofa`), not the verdict, unless
            // it stands right before it (`no es correcta`) or scopes over the clause.
            let determiner = matches!(*w, "no" | "kein" | "keine")
                && k + 2 < recent.len()
                && !raises_negation(w, next);
            if negator(w) && !negates_other(w, next) && !determiner {
                negated = !negated;
                if next.is_some_and(softener) {
                    hedged = true;
                }
            }
            let anything_but = *w == "anything" && next == Some("but");
            if anything_but || *w == "far" && next == Some("from") {
                negated = !negated;
            }
        }
        (negated, hedged)
    }

    /// A marker ("answer", "verdict", "final answer") just before the mention: its tier.
    pub(super) fn marker_tier(&self, i: usize) -> Option<u8> {
        let mut j = i;
        let mut steps = 0;
        let mut lines = 0;
        while steps < 8 {
            j = j.checked_sub(1)?;
            match self.tok(j) {
                t if decoration(t) => continue,
                Tok::Sym(':' | '-' | '=' | '→' | '⇒' | '#' | '\\') => {}
                // A heading above the verdict ("## Final answer", blank line, "Incorrect").
                Tok::Newline if lines == 0 || self.tok(j + 1) == Tok::Newline => lines += 1,
                Tok::Word(w) if marker(w) => {
                    let finalish = w == "final"
                        || w == "boxed"
                        || w == "最终答案"
                        || self.prev_sig(j).and_then(|p| word(self.tok(p))) == Some("final");
                    return Some(if finalish { 3 } else { 2 });
                }
                Tok::Word(w) if marker_filler(w) => {}
                _ => return None,
            }
            steps += 1;
        }
        None
    }

    /// The mention is the only word of its sentence or line (numbering and symbols aside),
    /// or wrapped in emphasis on its own: `3. **Correct**`, `Incorrect.`, `**not correct**`.
    pub(super) fn stands_alone(&self, i: usize) -> bool {
        let (start, end) = self.sentence_bounds(i);
        let alone = (start..end).all(|j| {
            j == i
                || match self.tok(j) {
                    Tok::Word(w) => w.chars().all(|c| c.is_ascii_digit()) || w == "not",
                    _ => true,
                }
        });
        if alone {
            return true;
        }
        // An emphasis span that is only the verdict (with "not").
        let mut before = i;
        if let Some(p) = self.prev_sig(i)
            && word(self.tok(p)) == Some("not")
        {
            before = p;
        }
        let emph = |t: Tok<'_>| matches!(t, Tok::Sym('*' | '_' | '`'));
        let opens = before > 0 && emph(self.tok(before - 1));
        let mut after = i + 1;
        while after < self.toks.len() && matches!(self.tok(after), Tok::Sym('.' | '!')) {
            after += 1;
        }
        let closes = after < self.toks.len() && emph(self.tok(after));
        opens && closes
    }

    /// `the correct label`, `the **correct** one`, `a more _correct_ name`: the word names
    /// something else (emphasis and quotes around it change nothing).
    pub(super) fn attributive(&self, i: usize) -> bool {
        let next_is_noun =
            self.next_sig(i).and_then(|j| word(self.tok(j))).is_some_and(attributive_noun);
        let prev = self.prev_sig(i).map(|j| self.tok(j));
        let after_article = matches!(prev, Some(Tok::Word("the" | "a" | "an" | "more" | "most")));
        next_is_noun || after_article
    }

    /// `correct: no`, `Is the label correct? -> Yes`, `correct = yes`: a key answered with
    /// yes or no, the answer ending its sentence or clause. `Some(true)` when the key holds.
    pub(super) fn keyed_yes_no(&self, i: usize) -> Option<bool> {
        let mut j = i + 1;
        let mut joins = 0;
        while j < self.toks.len() {
            match self.tok(j) {
                t if decoration(t) => {}
                Tok::Sym(':' | '?' | '=' | '-' | '>' | '→' | '⇒' | DASH) => joins += 1,
                _ => break,
            }
            j += 1;
        }
        if joins == 0 || j >= self.toks.len() {
            return None;
        }
        let yes = yes_no(self.tok(j))?;
        let ends = self.next_sig(j).is_none_or(|k| {
            let t = self.tok(k);
            sentence_end(t) || matches!(t, Tok::Sym(',' | ')'))
        });
        ends.then_some(yes)
    }

    /// A bare `yes` or `no` opening the reply or following a marker (`Answer: No`), alone in
    /// its clause: `Some(true)` for yes.
    pub(super) fn bare_yes_no(&self, i: usize) -> Option<(bool, u8)> {
        let yes = yes_no(self.tok(i))?;
        let opens = self.prev_sig(i).is_none();
        let marker = self.marker_tier(i);
        if !opens && marker.is_none() {
            return None;
        }
        let ends = self.next_sig(i).is_none_or(|k| {
            let t = self.tok(k);
            sentence_end(t) || matches!(t, Tok::Sym(','))
        });
        ends.then_some((yes, marker.unwrap_or(2)))
    }

    /// `…, so correct.`: a conclusion closing its sentence.
    pub(super) fn so_conclusion(&self, i: usize) -> bool {
        let before = self.prev_sig(i).and_then(|j| word(self.tok(j)));
        let concludes = matches!(before, Some("so" | "hence" | "thus" | "therefore"));
        let ends = self.next_sig(i).is_none_or(|k| sentence_end(self.tok(k)));
        concludes && ends
    }

    pub(super) fn hypothetical_context(&self, i: usize) -> bool {
        let (start, end) = self.sentence_bounds(i);
        let cs = self.clause_start(i);
        (start..i).filter_map(|j| word(self.tok(j))).any(hypothetical)
            || (cs..i).filter_map(|j| word(self.tok(j))).any(asking)
            || self.counterfactual(i)
            || self.condition_after(i, end)
    }

    /// `would be correct`, `would have been incorrect`, `would only be Incorrect`: a modal
    /// right before the word, with no marker naming it the answer (`the answer would be
    /// Correct` is a verdict).
    pub(super) fn counterfactual(&self, i: usize) -> bool {
        let cs = self.clause_start(i);
        let words: Vec<&str> = (cs..i).filter_map(|j| word(self.tok(j))).collect();
        let tail = &words[words.len().saturating_sub(4)..];
        let Some(m) = tail.iter().position(|w| matches!(*w, "would" | "could" | "might")) else {
            return false;
        };
        let rest_is_be = tail[m + 1..]
            .iter()
            .all(|w| matches!(*w, "be" | "have" | "been" | "only" | "also" | "then" | "still"));
        rest_is_be && !tail[m + 1..].is_empty() && self.marker_tier(i).is_none()
    }

    /// A condition after the word in its clause: `it would be correct if …`, `correct
    /// had it been …`, `correct were the outline …`.
    pub(super) fn condition_after(&self, i: usize, end: usize) -> bool {
        let mut j = i + 1;
        while j < end {
            match self.tok(j) {
                Tok::Word(w) if hypothetical(w) => return true,
                Tok::Word("had" | "were") => {
                    return self.prev_sig(j) == Some(i)
                        || j > i + 1 && j == self.next_sig(i).unwrap_or(0);
                }
                t if clause_end(t) => return false,
                _ => {}
            }
            j += 1;
        }
        false
    }
}
