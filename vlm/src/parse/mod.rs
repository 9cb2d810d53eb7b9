//! Reading a verdict out of a model's final answer, the way a reader would.
//!
//! Only the answer decides: whatever a server returns as reasoning (`reasoning`,
//! `reasoning_content`, text before `</think>`) is never read here. The rules, in order of
//! strength (docs/verify.md, step 4 of "Stage `verify`"):
//!
//! 1. A final verdict: `Final answer: X`, `\boxed{X}`, or a JSON object `{"verdict": X}`.
//! 2. An explicit verdict: `Answer: X` (also `Verdict`, `Conclusion`, …), a sentence or line
//!    that is only X, an emphasis span that is only X (`**Incorrect**`), or `X rather than Y`.
//! 3. A plain statement: `the label is correct`, `"chair" is not correct`.
//!
//! The strongest kind present decides; among explicit verdicts the last one wins (a reader
//! takes the conclusion), plain statements must all agree. Words that only quote the two
//! options (`"Correct" or "Incorrect"`), questions (`is it correct?`), hypotheticals (`if it
//! were a sofa, …`, `whether … is correct`) and attributive uses (`the correct label`) are not
//! verdicts. Negation is read like a reader does (`not correct`, `cannot be considered
//! correct`, `isn’t correct`); hedges (`partially correct`) and double negations (`not
//! incorrect`) are ambiguous. Anything ambiguous is [`Parsed::Unparsed`]: the caller asks the
//! constrained follow-up, it never guesses.

/// What a reply says.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Parsed {
    /// "Correct".
    Correct,
    /// "Incorrect".
    Incorrect,
    /// No verdict a reader would accept.
    Unparsed,
}

/// Drops everything up to and including the last `</think>`.
pub fn strip_think(text: &str) -> &str {
    match text.rfind("</think>") {
        Some(i) => &text[i + "</think>".len()..],
        None => text,
    }
}

/// The final answer of a reply's `content`: the text after the last `</think>`; `None` when
/// a `<think>` block was opened and never closed (the whole content is reasoning).
pub fn answer_text(content: &str) -> Option<&str> {
    if let Some(i) = content.rfind("</think>") {
        return Some(&content[i + "</think>".len()..]);
    }
    if content.contains("<think>") { None } else { Some(content) }
}

/// The verdict of a reply's `content` (reasoning fields are never passed here). `None`,
/// empty, or an unclosed `<think>` is [`Parsed::Unparsed`].
pub fn parse_verdict(content: Option<&str>) -> Parsed {
    let Some(answer) = content.and_then(answer_text) else { return Parsed::Unparsed };
    let text = normalize(answer);
    if text.trim().is_empty() {
        return Parsed::Unparsed;
    }
    decide(&text)
}

mod json;
mod lexicon;
mod reader;
mod tokens;

use json::*;
use reader::*;
use tokens::*;

fn decide(text: &str) -> Parsed {
    let json = json_verdicts(text);
    let toks: Vec<Token<'_>> = tokenize(text)
        .into_iter()
        .filter(|t| !json.iter().any(|&(s, e, _)| t.at >= s && t.at < e))
        .collect();
    let r = Reader { toks };
    let mut found: Vec<(usize, Mention)> = json
        .iter()
        .filter_map(|&(s, _, v)| {
            let polarity = if v? { Polarity::Correct } else { Polarity::Incorrect };
            Some((s, Mention { tier: 3, polarity }))
        })
        .collect();
    let mut skip = vec![false; r.toks.len()];
    for i in 0..r.toks.len() {
        if let Some((yes, tier)) = r.bare_yes_no(i) {
            let polarity = if yes { Polarity::Correct } else { Polarity::Incorrect };
            found.push((r.toks[i].at, Mention { tier, polarity }));
            continue;
        }
        let Some(correct) = verdict_word(r.tok(i)) else { continue };
        if skip[i] {
            continue;
        }
        if let Some(yes) = r.keyed_yes_no(i) {
            let (negated, hedged) = r.modifiers(i);
            let polarity = match (hedged, correct == yes, negated) {
                (true, _, _) => Polarity::Ambiguous,
                (false, holds, neg) if holds != neg => Polarity::Correct,
                _ => Polarity::Incorrect,
            };
            found.push((r.toks[i].at, Mention { tier: 2, polarity }));
            continue;
        }
        if let Some(k) = r.pair_after(i) {
            // Only quotes the two options.
            skip[k] = true;
            continue;
        }
        let chosen_over = r.choice_over(i);
        if let Some(k) = chosen_over {
            skip[k] = true;
        }
        if r.question(i) || r.attributive(i) && chosen_over.is_none() {
            continue;
        }
        let marker = r.marker_tier(i);
        if r.hypothetical_context(i) && marker != Some(3) {
            continue;
        }
        let (negated, hedged) = r.modifiers(i);
        let polarity = match (correct, negated, hedged) {
            (_, _, true) | (false, true, _) => Polarity::Ambiguous,
            (true, false, false) => Polarity::Correct,
            (true, true, false) | (false, false, false) => Polarity::Incorrect,
        };
        let explicit = r.stands_alone(i) || chosen_over.is_some() || r.so_conclusion(i);
        let tier = marker.unwrap_or(if explicit { 2 } else { 1 });
        found.push((r.toks[i].at, Mention { tier, polarity }));
    }
    let Some(top) = found.iter().map(|(_, m)| m.tier).max() else { return Parsed::Unparsed };
    found.sort_by_key(|(at, _)| *at);
    let in_top: Vec<Polarity> =
        found.iter().filter(|(_, m)| m.tier == top).map(|(_, m)| m.polarity).collect();
    let polarity = if top >= 2 {
        in_top.last().copied()
    } else if in_top.windows(2).all(|w| w[0] == w[1]) {
        in_top.first().copied()
    } else {
        None
    };
    match polarity {
        Some(Polarity::Correct) => Parsed::Correct,
        Some(Polarity::Incorrect) => Parsed::Incorrect,
        _ => Parsed::Unparsed,
    }
}

#[cfg(test)]
mod tests;
