//! Reading a verdict out of a model's reply.

/// What a reply says.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Parsed {
    /// "Correct".
    Correct,
    /// "Incorrect".
    Incorrect,
    /// Neither word as a verdict.
    Unparsed,
}

/// Drops everything up to and including the last `</think>`.
pub fn strip_think(text: &str) -> &str {
    match text.rfind("</think>") {
        Some(i) => &text[i + "</think>".len()..],
        None => text,
    }
}

/// The verdict of a reply: after the last `</think>`, with markdown emphasis stripped, the
/// **last** whole-word `Correct` or `Incorrect` (case-insensitive). "incorrect" never counts
/// as "correct" (whole words only), and a final "correct" negated right before ("not
/// correct", "isn't correct") counts as Incorrect. `content` first; when it has no verdict,
/// the reasoning fields (`reasoning`, `reasoning_content`) are tried.
pub fn parse_verdict(content: Option<&str>, reasoning: Option<&str>) -> Parsed {
    for text in [content, reasoning].into_iter().flatten() {
        let v = verdict_in(strip_think(text));
        if v != Parsed::Unparsed {
            return v;
        }
    }
    Parsed::Unparsed
}

fn verdict_in(text: &str) -> Parsed {
    let cleaned: String =
        text.chars().map(|c| if matches!(c, '*' | '_' | '`' | '#') { ' ' } else { c }).collect();
    let lower = cleaned.to_lowercase();
    let words: Vec<&str> = lower
        .split(|c: char| !c.is_alphanumeric() && c != '\'')
        .filter(|w| !w.is_empty())
        .collect();
    for (i, w) in words.iter().enumerate().rev() {
        match *w {
            "incorrect" => return Parsed::Incorrect,
            "correct" => {
                let negated = i > 0 && matches!(words[i - 1], "not" | "isn't" | "isnt" | "never");
                return if negated { Parsed::Incorrect } else { Parsed::Correct };
            }
            _ => {}
        }
    }
    Parsed::Unparsed
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_last_whole_word_verdict_wins() {
        assert_eq!(
            parse_verdict(Some("It looks correct at first, but the answer is Incorrect."), None),
            Parsed::Incorrect
        );
        assert_eq!(parse_verdict(Some("Incorrect? No.\n3. **Correct**"), None), Parsed::Correct);
        assert_eq!(parse_verdict(Some("Answer: INCORRECT"), None), Parsed::Incorrect);
        assert_eq!(parse_verdict(Some("3. Answer \"Correct\""), None), Parsed::Correct);
    }

    #[test]
    fn incorrect_never_counts_as_correct_and_negations_are_incorrect() {
        assert_eq!(parse_verdict(Some("incorrect"), None), Parsed::Incorrect);
        assert_eq!(parse_verdict(Some("The label chair is not correct."), None), Parsed::Incorrect);
        assert_eq!(
            parse_verdict(Some("incorrectly labelled"), None),
            Parsed::Unparsed,
            "whole words only"
        );
        assert_eq!(parse_verdict(Some("correctness unclear"), None), Parsed::Unparsed);
    }

    #[test]
    fn think_blocks_reasoning_fields_and_empty_content() {
        assert_eq!(
            parse_verdict(Some("<think>Correct? maybe</think>\nIncorrect"), None),
            Parsed::Incorrect
        );
        assert_eq!(
            parse_verdict(Some("I think it is Correct</think>"), None),
            Parsed::Unparsed,
            "nothing after </think>"
        );
        assert_eq!(parse_verdict(None, Some("... so: Correct")), Parsed::Correct);
        assert_eq!(parse_verdict(Some(""), Some("Incorrect")), Parsed::Incorrect);
        assert_eq!(parse_verdict(None, None), Parsed::Unparsed);
        assert_eq!(
            parse_verdict(Some("1. The region shows a sofa. 2. The label fits."), None),
            Parsed::Unparsed
        );
    }

    #[test]
    fn markdown_emphasis_is_stripped() {
        assert_eq!(parse_verdict(Some("**Answer:** _Incorrect_"), None), Parsed::Incorrect);
        assert_eq!(parse_verdict(Some("`Correct`"), None), Parsed::Correct);
    }
}
