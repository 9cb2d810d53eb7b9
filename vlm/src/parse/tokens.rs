//! Normalising a reply and cutting it into words and punctuation the reader walks.

/// Typographic quotes and apostrophes, full-width punctuation and letters, exotic spaces →
/// ASCII; lowercase.
pub(super) fn normalize(s: &str) -> String {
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
pub(super) enum Tok<'a> {
    Word(&'a str),
    Sym(char),
    Newline,
}

#[derive(Debug, Clone, Copy)]
pub(super) struct Token<'a> {
    pub(super) tok: Tok<'a>,
    pub(super) at: usize,
}

pub(super) fn tokenize(s: &str) -> Vec<Token<'_>> {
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
pub(super) const DASH: char = '\u{2014}';

/// Quotes, emphasis and brackets: what wraps a word without changing what it says.
pub(super) fn decoration(t: Tok<'_>) -> bool {
    matches!(
        t,
        Tok::Sym('"' | '\'' | '*' | '_' | '`' | '(' | ')' | '[' | ']' | '{' | '}' | '<' | '>')
    )
}

pub(super) fn sentence_end(t: Tok<'_>) -> bool {
    matches!(t, Tok::Newline | Tok::Sym('.' | '!' | '?' | ';'))
}

pub(super) fn clause_end(t: Tok<'_>) -> bool {
    sentence_end(t)
        || matches!(t, Tok::Sym(',' | ':' | '(' | ')' | DASH))
        || matches!(
            t,
            Tok::Word("but" | "however" | "although" | "though" | "whereas" | "yet" | "while")
        )
}

pub(super) fn word(t: Tok<'_>) -> Option<&str> {
    match t {
        Tok::Word(w) => Some(w),
        _ => None,
    }
}

/// The verdict words, also in Spanish and German (Chinese is rewritten by [`normalize`]).
pub(super) fn verdict_word(t: Tok<'_>) -> Option<bool> {
    match t {
        Tok::Word("correct" | "correcto" | "correcta" | "korrekt" | "richtig") => Some(true),
        Tok::Word(
            "incorrect" | "incorrecto" | "incorrecta" | "inkorrekt" | "unrichtig" | "falsch",
        ) => Some(false),
        _ => None,
    }
}

/// `yes`/`no` (also Spanish and German): `Some(true)` for yes.
pub(super) fn yes_no(t: Tok<'_>) -> Option<bool> {
    match t {
        Tok::Word("yes" | "sí" | "si" | "ja") => Some(true),
        Tok::Word("no" | "nein") => Some(false),
        _ => None,
    }
}
