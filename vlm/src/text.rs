//! Bounded text: replies are stored with their head and tail, the cut marked.

/// `text` if it is at most `max_bytes` long; else its first and last `max_bytes / 2`
/// bytes (on character boundaries) around a marker saying how many bytes were cut.
pub fn bound_text(text: &str, max_bytes: usize) -> String {
    if text.len() <= max_bytes {
        return text.to_string();
    }
    let half = max_bytes / 2;
    let mut head = half.min(text.len());
    while !text.is_char_boundary(head) {
        head -= 1;
    }
    let mut tail = text.len().saturating_sub(half).max(head);
    while !text.is_char_boundary(tail) {
        tail += 1;
    }
    format!("{}\n[… {} bytes cut …]\n{}", &text[..head], tail - head, &text[tail..])
}

/// The last part of `text`, at most `max_bytes` long with its marker (on a character
/// boundary): `…` and the tail when it had to be cut. The follow-up resends this much of a
/// reply, so that it never needs more room than the first request had.
pub fn tail_text(text: &str, max_bytes: usize) -> String {
    if text.len() <= max_bytes {
        return text.to_string();
    }
    const MARK: &str = "… ";
    let mut start = text.len() - max_bytes.saturating_sub(MARK.len()).min(text.len());
    while !text.is_char_boundary(start) {
        start += 1;
    }
    if max_bytes < MARK.len() {
        return String::new();
    }
    format!("{MARK}{}", &text[start..])
}

#[cfg(test)]
mod tests {
    use super::{bound_text, tail_text};

    #[test]
    fn the_tail_keeps_the_end_within_the_bound() {
        assert_eq!(tail_text("So it is Correct.", 64), "So it is Correct.");
        let long = format!("{}So the answer is Incorrect.", "x".repeat(1000));
        let t = tail_text(&long, 40);
        assert!(t.len() <= 40 && t.ends_with("So the answer is Incorrect."), "{t}");
        assert!(t.starts_with('…'), "{t}");
        let t = tail_text(&"é".repeat(100), 21);
        assert!(t.len() <= 21 && t.ends_with('é'), "{t}");
        assert_eq!(tail_text("abcdef", 2), "");
    }

    #[test]
    fn short_text_is_kept_and_long_text_keeps_head_and_tail() {
        assert_eq!(bound_text("Correct", 16), "Correct");
        let long = format!("{}{}{}", "h".repeat(100), "x".repeat(10_000), "Incorrect");
        let b = bound_text(&long, 64);
        assert!(b.starts_with(&"h".repeat(32)), "{b}");
        assert!(b.ends_with("xxxxxxxxxxxxxxxxxxxxxxxIncorrect"), "{b}");
        assert!(b.contains(&format!("[… {} bytes cut …]", long.len() - 64)), "{b}");
        assert!(b.len() < 64 + 40);
    }

    #[test]
    fn cuts_fall_on_character_boundaries() {
        let s = "é".repeat(1000);
        let b = bound_text(&s, 33);
        assert!(b.starts_with('é') && b.ends_with('é'));
    }
}
