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

/// Typographic quotes and apostrophes, full-width punctuation and letters, exotic spaces →
/// ASCII; lowercase.
fn normalize(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        let m = match c {
            '\u{2018}' | '\u{2019}' | '\u{201A}' | '\u{201B}' | '\u{02BC}' | '\u{2032}'
            | '\u{FF07}' => '\'',
            '\u{201C}' | '\u{201D}' | '\u{201E}' | '\u{201F}' | '\u{00AB}' | '\u{00BB}'
            | '\u{2039}' | '\u{203A}' | '\u{300C}' | '\u{300D}' | '\u{300E}' | '\u{300F}'
            | '\u{2033}' => '"',
            '\u{3002}' | '\u{FF61}' => '.',
            '\u{3001}' => ',',
            '\u{2010}'..='\u{2015}' | '\u{2212}' => '-',
            '\u{00A0}' | '\u{2000}'..='\u{200A}' | '\u{202F}' | '\u{205F}' | '\u{3000}' => ' ',
            '\u{200B}' | '\u{200C}' | '\u{200D}' | '\u{2060}' | '\u{FEFF}' => continue,
            '\u{FF01}'..='\u{FF5E}' => char::from_u32(c as u32 - 0xFEE0).unwrap_or(c),
            _ => c,
        };
        out.extend(m.to_lowercase());
    }
    // Chinese writes no spaces: the verdict words and "whether" become words of their own.
    for (zh, en) in [
        ("是否正确", " whether correct "),
        ("是否", " whether "),
        ("不正确", " incorrect "),
        ("不对", " incorrect "),
        ("错误", " incorrect "),
        ("正确", " correct "),
    ] {
        if out.contains(zh) {
            out = out.replace(zh, en);
        }
    }
    out
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Tok<'a> {
    Word(&'a str),
    Sym(char),
    Newline,
}

#[derive(Debug, Clone, Copy)]
struct Token<'a> {
    tok: Tok<'a>,
    at: usize,
}

fn tokenize(s: &str) -> Vec<Token<'_>> {
    let mut out = Vec::new();
    let chars: Vec<(usize, char)> = s.char_indices().collect();
    let mut i = 0;
    while i < chars.len() {
        let (at, c) = chars[i];
        if c.is_alphanumeric() {
            let mut j = i + 1;
            while j < chars.len() {
                let d = chars[j].1;
                // An apostrophe inside a word ("isn't") belongs to it.
                let inner_apostrophe = d == '\''
                    && chars.get(j + 1).is_some_and(|n| n.1.is_alphabetic())
                    && chars[j - 1].1.is_alphabetic();
                if d.is_alphanumeric() || inner_apostrophe {
                    j += 1;
                } else {
                    break;
                }
            }
            let end = chars.get(j).map_or(s.len(), |c| c.0);
            out.push(Token { tok: Tok::Word(&s[at..end]), at });
            i = j;
        } else {
            let spaced = |k: Option<&(usize, char)>| k.is_none_or(|n| n.1.is_whitespace());
            if c == '\n' {
                out.push(Token { tok: Tok::Newline, at });
            } else if c == '-'
                && (spaced(i.checked_sub(1).and_then(|k| chars.get(k)))
                    || spaced(chars.get(i + 1))
                    || chars.get(i + 1).is_some_and(|n| n.1 == '-'))
            {
                // A dash between words ("not a table - the label is correct") ends a
                // clause; a hyphen inside a word ("semi-correct") does not.
                while chars.get(i + 1).is_some_and(|n| n.1 == '-') {
                    i += 1;
                }
                out.push(Token { tok: Tok::Sym(DASH), at });
            } else if !c.is_whitespace() {
                out.push(Token { tok: Tok::Sym(c), at });
            }
            i += 1;
        }
    }
    out
}

/// A dash standing between words (`-`, `--`, `—` with space around).
const DASH: char = '\u{2014}';

/// Quotes, emphasis and brackets: what wraps a word without changing what it says.
fn decoration(t: Tok<'_>) -> bool {
    matches!(
        t,
        Tok::Sym('"' | '\'' | '*' | '_' | '`' | '(' | ')' | '[' | ']' | '{' | '}' | '<' | '>')
    )
}

fn sentence_end(t: Tok<'_>) -> bool {
    matches!(t, Tok::Newline | Tok::Sym('.' | '!' | '?' | ';'))
}

fn clause_end(t: Tok<'_>) -> bool {
    sentence_end(t)
        || matches!(t, Tok::Sym(',' | ':' | '(' | ')' | DASH))
        || matches!(
            t,
            Tok::Word("but" | "however" | "although" | "though" | "whereas" | "yet" | "while")
        )
}

fn word(t: Tok<'_>) -> Option<&str> {
    match t {
        Tok::Word(w) => Some(w),
        _ => None,
    }
}

/// The verdict words, also in Spanish and German (Chinese is rewritten by [`normalize`]).
fn verdict_word(t: Tok<'_>) -> Option<bool> {
    match t {
        Tok::Word("correct" | "correcto" | "correcta" | "korrekt" | "richtig") => Some(true),
        Tok::Word(
            "incorrect" | "incorrecto" | "incorrecta" | "inkorrekt" | "unrichtig" | "falsch",
        ) => Some(false),
        _ => None,
    }
}

/// `yes`/`no` (also Spanish and German): `Some(true)` for yes.
fn yes_no(t: Tok<'_>) -> Option<bool> {
    match t {
        Tok::Word("yes" | "sí" | "si" | "ja") => Some(true),
        Tok::Word("no" | "nein") => Some(false),
        _ => None,
    }
}

fn negator(w: &str) -> bool {
    matches!(
        w,
        "not"
            | "never"
            | "neither"
            | "hardly"
            | "barely"
            | "cannot"
            | "fail"
            | "fails"
            | "failed"
            | "isnt"
            | "arent"
            | "wasnt"
            | "werent"
            | "doesnt"
            | "dont"
            | "didnt"
            | "cant"
            | "wont"
            | "wouldnt"
            | "shouldnt"
            | "couldnt"
            | "aint"
            | "no"
            | "nothing"
            | "none"
            | "nobody"
            | "nowhere"
            | "nicht"
            | "kein"
            | "keine"
            | "nie"
            | "nunca"
    ) || w.ends_with("n't")
}

/// Negators that put the whole clause under them: a negative subject (`nothing suggests
/// …`, `no part of it makes … correct`, `none of …`), or a negated opinion (`I do not
/// think … is correct`, `it is not true that …`).
fn raises_negation(w: &str, next: Option<&str>) -> bool {
    let opinion = matches!(
        next,
        Some(
            "think"
                | "believe"
                | "consider"
                | "say"
                | "agree"
                | "feel"
                | "find"
                | "see"
                | "deem"
                | "regard"
                | "true"
                | "accept"
                | "call"
                | "claim"
        )
    );
    let evidence = matches!(
        next,
        Some(
            "reason"
                | "part"
                | "sign"
                | "evidence"
                | "way"
                | "aspect"
                | "feature"
                | "indication"
                | "cue"
                | "cues"
                | "basis"
                | "grounds"
                | "means"
                | "element"
        )
    );
    matches!(w, "nothing" | "none" | "nobody")
        || matches!(w, "no" | "kein" | "keine") && evidence
        || negator(w) && opinion
}

/// `no doubt`, `nothing wrong`, `not only`: a negator that negates something else.
fn negates_other(w: &str, next: Option<&str>) -> bool {
    let Some(n) = next else { return false };
    let other = matches!(
        n,
        "doubt"
            | "question"
            | "questions"
            | "wonder"
            | "problem"
            | "problems"
            | "issue"
            | "issues"
            | "mistake"
            | "wrong"
            | "amiss"
            | "off"
            | "objection"
            | "concern"
            | "concerns"
    );
    let only = matches!(w, "not" | "nicht") && matches!(n, "only" | "just" | "merely" | "nur");
    only || other && matches!(w, "no" | "nothing" | "not" | "none" | "isn't" | "isnt")
}

fn hedge(w: &str) -> bool {
    matches!(
        w,
        "partially"
            | "partly"
            | "somewhat"
            | "mostly"
            | "largely"
            | "half"
            | "semi"
            | "arguably"
            | "possibly"
            | "potentially"
            | "probably"
            | "likely"
            | "maybe"
            | "perhaps"
            | "almost"
            | "nearly"
            | "roughly"
            | "mainly"
            | "kind"
            | "sort"
            | "borderline"
            | "debatably"
            | "could"
            | "might"
            | "quizás"
            | "quizá"
            | "quizas"
            | "probablemente"
            | "vielleicht"
            | "wahrscheinlich"
    )
}

/// After a negator these turn "not X" into "not entirely X": a hedge, not a verdict.
fn softener(w: &str) -> bool {
    matches!(
        w,
        "entirely"
            | "fully"
            | "completely"
            | "quite"
            | "exactly"
            | "totally"
            | "necessarily"
            | "always"
            | "wholly"
            | "100"
    )
}

/// "correct label", "incorrect answer": the adjective names something else.
fn attributive_noun(w: &str) -> bool {
    matches!(
        w,
        "label"
            | "labels"
            | "labeling"
            | "labelling"
            | "answer"
            | "answers"
            | "class"
            | "classes"
            | "category"
            | "categories"
            | "name"
            | "names"
            | "term"
            | "terms"
            | "object"
            | "objects"
            | "identification"
            | "classification"
            | "one"
            | "ones"
            | "choice"
            | "option"
            | "options"
            | "semantic"
            | "description"
            | "word"
            | "tag"
            | "type"
            | "interpretation"
            | "region"
            | "segmentation"
            | "mask"
            | "reading"
            | "match"
            | "assignment"
            | "annotation"
            | "prediction"
            | "response"
            | "way"
            | "verdict"
    )
}

fn hypothetical(w: &str) -> bool {
    matches!(
        w,
        "if" | "whether"
            | "unless"
            | "suppose"
            | "supposing"
            | "assuming"
            | "assume"
            | "hypothetically"
            | "imagine"
            | "otherwise"
    )
}

/// Verbs that introduce the question rather than answer it ("determine whether…", "asked to
/// answer…").
fn asking(w: &str) -> bool {
    matches!(
        w,
        "determine"
            | "decide"
            | "check"
            | "verify"
            | "evaluate"
            | "assess"
            | "asked"
            | "asks"
            | "ask"
            | "asking"
            | "options"
            | "either"
    )
}

fn marker(w: &str) -> bool {
    matches!(
        w,
        "answer"
            | "verdict"
            | "judgement"
            | "judgment"
            | "conclusion"
            | "decision"
            | "assessment"
            | "result"
            | "response"
            | "output"
            | "rating"
            | "evaluation"
            | "reply"
            | "final"
            | "boxed"
            | "答案"
            | "最终答案"
            | "结论"
            | "回答"
            | "判断"
            | "réponse"
            | "antwort"
            | "respuesta"
            | "risposta"
            | "resposta"
    )
}

/// Words allowed between a marker and the verdict: "the answer is therefore clearly …".
fn marker_filler(w: &str) -> bool {
    matches!(
        w,
        "is" | "would"
            | "will"
            | "should"
            | "must"
            | "be"
            | "was"
            | "been"
            | "therefore"
            | "thus"
            | "hence"
            | "so"
            | "then"
            | "clearly"
            | "definitely"
            | "simply"
            | "obviously"
            | "here"
            | "it's"
            | "its"
            | "it"
            | "this"
            | "that"
            | "not"
            | "my"
            | "our"
            | "the"
            | "i"
            | "i'd"
            | "i'll"
            | "say"
            | "with"
            | "as"
            | "choose"
            | "select"
            | "pick"
            | "give"
            | "label"
            | "given"
            | "proposed"
            | "semantic"
    )
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Polarity {
    Correct,
    Incorrect,
    Ambiguous,
}

/// One verdict word a reader would take as a verdict, with how strongly it is stated.
#[derive(Debug, Clone, Copy)]
struct Mention {
    tier: u8,
    polarity: Polarity,
}

struct Reader<'a> {
    toks: Vec<Token<'a>>,
}

impl<'a> Reader<'a> {
    fn tok(&self, i: usize) -> Tok<'a> {
        self.toks[i].tok
    }

    /// The next index after `i` that is not decoration.
    fn next_sig(&self, i: usize) -> Option<usize> {
        (i + 1..self.toks.len()).find(|&j| !decoration(self.tok(j)))
    }

    fn prev_sig(&self, i: usize) -> Option<usize> {
        (0..i).rev().find(|&j| !decoration(self.tok(j)))
    }

    /// `X or Y`, `X/Y`, `X vs Y`, `X and Y`, `neither X nor Y` starting at mention `i`.
    fn pair_after(&self, i: usize) -> Option<usize> {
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
    fn choice_over(&self, i: usize) -> Option<usize> {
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

    fn sentence_bounds(&self, i: usize) -> (usize, usize) {
        let start = (0..i).rev().find(|&j| sentence_end(self.tok(j))).map_or(0, |j| j + 1);
        let end = (i + 1..self.toks.len())
            .find(|&j| sentence_end(self.tok(j)))
            .unwrap_or(self.toks.len());
        (start, end)
    }

    /// Where the clause holding `i` starts: after a clause end, except the `but` of
    /// `anything but`; `and` before a new subject (`and the label is…`) also starts one.
    fn clause_start(&self, i: usize) -> usize {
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
    fn question(&self, i: usize) -> bool {
        let (_, end) = self.sentence_bounds(i);
        end < self.toks.len() && self.tok(end) == Tok::Sym('?')
    }

    /// Negation and hedging in the clause before the mention.
    fn modifiers(&self, i: usize) -> (bool, bool) {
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
    fn marker_tier(&self, i: usize) -> Option<u8> {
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
    fn stands_alone(&self, i: usize) -> bool {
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
    fn attributive(&self, i: usize) -> bool {
        let next_is_noun =
            self.next_sig(i).and_then(|j| word(self.tok(j))).is_some_and(attributive_noun);
        let prev = self.prev_sig(i).map(|j| self.tok(j));
        let after_article = matches!(prev, Some(Tok::Word("the" | "a" | "an" | "more" | "most")));
        next_is_noun || after_article
    }

    /// `correct: no`, `Is the label correct? -> Yes`, `correct = yes`: a key answered with
    /// yes or no, the answer ending its sentence or clause. `Some(true)` when the key holds.
    fn keyed_yes_no(&self, i: usize) -> Option<bool> {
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
    fn bare_yes_no(&self, i: usize) -> Option<(bool, u8)> {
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
    fn so_conclusion(&self, i: usize) -> bool {
        let before = self.prev_sig(i).and_then(|j| word(self.tok(j)));
        let concludes = matches!(before, Some("so" | "hence" | "thus" | "therefore"));
        let ends = self.next_sig(i).is_none_or(|k| sentence_end(self.tok(k)));
        concludes && ends
    }

    fn hypothetical_context(&self, i: usize) -> bool {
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
    fn counterfactual(&self, i: usize) -> bool {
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
    fn condition_after(&self, i: usize, end: usize) -> bool {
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

/// JSON objects in the text: their byte spans and the verdict they carry, if any.
fn json_verdicts(text: &str) -> Vec<(usize, usize, Option<bool>)> {
    let bytes = text.as_bytes();
    let mut out = Vec::new();
    let mut i = 0;
    while i < bytes.len() {
        if bytes[i] != b'{' {
            i += 1;
            continue;
        }
        // The matching brace, ignoring braces inside strings.
        let (mut depth, mut in_str, mut esc, mut end) = (0i32, false, false, None);
        for (k, &b) in bytes.iter().enumerate().skip(i) {
            if in_str {
                match (esc, b) {
                    (true, _) => esc = false,
                    (false, b'\\') => esc = true,
                    (false, b'"') => in_str = false,
                    _ => {}
                }
                continue;
            }
            match b {
                b'"' => in_str = true,
                b'{' => depth += 1,
                b'}' => {
                    depth -= 1;
                    if depth == 0 {
                        end = Some(k + 1);
                        break;
                    }
                }
                _ => {}
            }
        }
        let Some(end) = end else { break };
        match serde_json::from_str::<serde_json::Value>(&text[i..end]) {
            Ok(serde_json::Value::Object(map)) => {
                out.push((i, end, json_verdict(&map)));
                i = end;
            }
            _ => i += 1,
        }
    }
    out
}

/// Keys whose value is free text about the image, never the verdict.
fn free_text_key(k: &str) -> bool {
    matches!(
        k,
        "reasoning"
            | "reason"
            | "explanation"
            | "why"
            | "analysis"
            | "thought"
            | "thoughts"
            | "thinking"
            | "object"
            | "label"
            | "description"
            | "notes"
            | "note"
            | "comment"
            | "region"
            | "step1"
            | "step2"
    )
}

/// The verdict of one JSON object: `{"verdict": "Correct"}` and the forms a model writes
/// instead: any key but free text whose value is only a verdict word (`{"status":
/// "Incorrect"}`), a yes/no or boolean under a key that names the label's fitness
/// (`{"label_is_correct": true}`, `{"reasonable": "no"}`). Keys that disagree decide
/// nothing.
fn json_verdict(map: &serde_json::Map<String, serde_json::Value>) -> Option<bool> {
    let mut seen: Option<bool> = None;
    let mut conflict = false;
    for (key, value) in map {
        let k = key.to_lowercase();
        if free_text_key(&k) {
            continue;
        }
        // `incorrect` holds `correct`: the negative names first.
        let negative_key =
            ["incorrect", "wrong", "mismatch", "invalid"].iter().any(|n| k.contains(n));
        let fitness_key = negative_key
            || ["correct", "reasonable", "valid", "match", "fits", "accurate", "appropriate", "ok"]
                .iter()
                .any(|n| k.contains(n));
        let v = match value {
            serde_json::Value::String(s) => {
                let s: String = s.chars().filter(|c| c.is_alphanumeric() || *c == ' ').collect();
                let s = normalize(s.trim());
                let toks = tokenize(&s);
                match toks.as_slice() {
                    [t] if verdict_word(t.tok).is_some() => verdict_word(t.tok),
                    [n, t] if n.tok == Tok::Word("not") => verdict_word(t.tok).map(|c| !c),
                    [t] if fitness_key => yes_no(t.tok)
                        .or(match t.tok {
                            Tok::Word("true") => Some(true),
                            Tok::Word("false") => Some(false),
                            _ => None,
                        })
                        .map(|y| y != negative_key),
                    _ => None,
                }
            }
            serde_json::Value::Bool(b) if fitness_key => Some(*b != negative_key),
            _ => None,
        };
        if let Some(v) = v {
            conflict |= seen.is_some_and(|s| s != v);
            seen = Some(v);
        }
    }
    if conflict { None } else { seen }
}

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
