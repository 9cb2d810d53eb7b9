//! The verdict parser against a corpus of realistic replies: how Qwen3-VL Instruct and
//! Thinking builds phrase answers to the paper's prompt, in plain text, markdown and JSON,
//! with negations, quoted options, typographic quotes, other languages' punctuation and
//! truncated traces. `U` is what must go to the follow-up.

use super::{Parsed, parse_verdict, strip_think};

mod heldout;

const C: Parsed = Parsed::Correct;
const I: Parsed = Parsed::Incorrect;
const U: Parsed = Parsed::Unparsed;

/// (category, reply, verdict)
const CORPUS: &[(&str, &str, Parsed)] = &[
    // --- Instruct, the paper's three steps ---
    (
        "steps",
        "1. The outlined region primarily encloses a wooden chair with four legs.\n\n2. \"chair\" is a reasonable semantic label for that object.\n\n3. Correct",
        C,
    ),
    (
        "steps",
        "1. The region outlined in red contains a large white refrigerator standing against the wall.\n2. However, the label \"sofa\" does not describe a refrigerator.\n3. Incorrect",
        I,
    ),
    (
        "steps",
        "1. Identify the object: the red outline encloses part of the ceiling.\n2. The label \"ceiling\" matches.\n3. Answer: Correct",
        C,
    ),
    (
        "steps",
        "1. The outlined object is a door with a handle.\n2. \"window\" is not a reasonable label for it.\n3. Answer: Incorrect.",
        I,
    ),
    (
        "steps",
        "Step 1: The region shows a table top.\nStep 2: \"table\" fits the appearance and context.\nStep 3: Correct.",
        C,
    ),
    ("steps", "1. Object: cabinet.\n2. Label \"cabinet\" — reasonable.\n3. **Correct**", C),
    (
        "steps",
        "1. The outlined region mostly encloses a floor (1032 contour pixels).\n2. \"wall\" is not a reasonable semantic label for it.\n3. Incorrect",
        I,
    ),
    (
        "steps",
        "1. The region outlined in red is a window frame with glass.\n2. Determine whether \"window\" is a reasonable label: yes, it is.\n3. Answer \"Correct\"",
        C,
    ),
    ("steps", "1. It is a sofa.\n2. The label \"bed\" is incorrect for a sofa.\n3. Incorrect", I),
    ("steps", "The outlined region is a chair. The label \"chair\" is correct.", C),
    (
        "steps",
        "The red outline encloses a lamp on a side table. The label \"table\" is incorrect because the outline follows the lamp, not the table.",
        I,
    ),
    ("steps", "Correct. The region outlined in red is clearly a door.", C),
    ("steps", "Incorrect — the outlined object is a cabinet, not a refrigerator.", I),
    // --- Markdown ---
    (
        "markdown",
        "**Step 1:** The outlined object is a bookshelf.\n\n**Step 2:** \"cabinet\" is a close but not accurate label.\n\n**Step 3:** **Incorrect**",
        I,
    ),
    (
        "markdown",
        "### Analysis\n- Object: wall section\n- Label: \"wall\"\n\n### Verdict\n**Correct**",
        C,
    ),
    ("markdown", "**Answer:** _Incorrect_", I),
    ("markdown", "`Correct`", C),
    ("markdown", "## Final Answer\n\nIncorrect", I),
    ("markdown", "Final answer: **Correct**", C),
    (
        "markdown",
        "> The outline encloses a chair.\n\n**Verdict: Incorrect** — the label says \"table\".",
        I,
    ),
    ("markdown", "Therefore the label is **not correct**.", I),
    (
        "markdown",
        "| Step | Finding |\n|---|---|\n| 1 | A sofa |\n| 2 | \"sofa\" fits |\n| 3 | Correct |",
        C,
    ),
    ("markdown", "The answer is $\\boxed{Incorrect}$.", I),
    // --- JSON ---
    ("json", "{\"verdict\": \"Correct\"}", C),
    ("json", "{\"verdict\":\"Incorrect\"}", I),
    (
        "json",
        "```json\n{\"object\": \"refrigerator\", \"label\": \"cabinet\", \"verdict\": \"Incorrect\"}\n```",
        I,
    ),
    (
        "json",
        "{\"reasoning\": \"The outline is a chair, so 'chair' is correct; 'Incorrect' would be wrong.\", \"verdict\": \"Correct\"}",
        C,
    ),
    ("json", "Here is my answer:\n{\"answer\": \"incorrect\", \"reason\": \"it is a door\"}", I),
    ("json", "{\"is_correct\": false}", I),
    ("json", "{\"object\": \"chair\"}", U),
    // --- Negations ---
    ("negation", "The label \"chair\" is not correct.", I),
    ("negation", "The region is a sofa, so \"bed\" cannot be considered correct.", I),
    ("negation", "The label isn't correct for this object.", I),
    ("negation", "The label isn’t correct: it is a window.", I),
    ("negation", "This is not a door, and calling it a door would never be correct.", I),
    (
        "negation",
        "It is not a chair, so the label is correct? No — the label \"table\" is correct.",
        C,
    ),
    ("negation", "The object is a sofa and the label \"sofa\" is by no means incorrect.", U),
    ("negation", "The label is not incorrect.", U),
    ("negation", "I don't think \"window\" is correct here; it is a mirror.", I),
    ("negation", "The label is far from correct.", I),
    ("negation", "The answer is not Correct.", I),
    // --- Options quoted before the verdict ---
    ("options", "Answer \"Correct\" or \"Incorrect\".\n\nCorrect", C),
    ("options", "Correct or Incorrect? Correct.", C),
    (
        "options",
        "I am asked to answer Correct or Incorrect. The object is a cabinet and the label is \"cabinet\", so: Correct",
        C,
    ),
    ("options", "The two options are Correct/Incorrect. Verdict: Incorrect", I),
    (
        "options",
        "Between \"Correct\" and \"Incorrect\", the label \"door\" fits the object: Answer: Correct.",
        C,
    ),
    // --- Options quoted after the verdict ---
    ("options", "**Answer: Correct** (I was asked to answer \"Correct\" or \"Incorrect\".)", C),
    ("options", "I would answer \"Correct\" rather than \"Incorrect\".", C),
    ("options", "Incorrect (the choices were Correct or Incorrect).", I),
    (
        "options",
        "Answer: Incorrect\n\nNote: the task asked me to reply with either \"Correct\" or \"Incorrect\".",
        I,
    ),
    ("options", "The label is incorrect, not correct.", I),
    ("options", "Correct, not Incorrect: the outline is a chair.", C),
    ("options", "Answer \"Correct\" or \"Incorrect\".", U),
    ("options", "Should the answer be Correct or Incorrect?", U),
    ("options", "The label is neither correct nor incorrect; the region covers two objects.", U),
    // --- Typographic quotes ---
    (
        "quotes",
        "1. The outline encloses a refrigerator.\n2. “sofa” is not a reasonable label.\n3. “Incorrect”",
        I,
    ),
    ("quotes", "The label ‘window’ is correct.", C),
    ("quotes", "Answer: «Correct»", C),
    ("quotes", "Answer: „Incorrect“", I),
    ("quotes", "I’d say the label “ceiling” isn’t correct — it’s the wall.", I),
    // --- Other languages' punctuation ---
    ("punctuation", "Answer：Correct。", C),
    ("punctuation", "答案：Incorrect", I),
    ("punctuation", "Réponse : Correct !", C),
    ("punctuation", "Final answer\u{00A0}: Incorrect.", I),
    ("punctuation", "ＣＯＲＲＥＣＴ", C),
    ("punctuation", "最终答案：「Correct」", C),
    ("punctuation", "Verdict — Incorrect.", I),
    // --- Thinking style: only the final answer decides ---
    (
        "thinking",
        "<think>\nThe user asks whether \"chair\" is correct or incorrect. At first I thought Incorrect, but the legs look like a chair.\n</think>\n\nCorrect",
        C,
    ),
    (
        "thinking",
        "The outline could be a table... \"Correct\"? No, it is a cabinet, so Incorrect is right.\n</think>\n\nIncorrect",
        I,
    ),
    (
        "thinking",
        "Let me check the region. It looks like a sofa, which makes \"sofa\" correct.\n</think>\n\n**Answer: Correct**",
        C,
    ),
    ("thinking", "<think>Maybe Correct. Maybe Incorrect.</think>", U),
    ("thinking", "I think it is Correct</think>", U),
    (
        "thinking",
        "<think>\nThe red region is a door. So the answer should be Correct, not Incorrect. Wait, the label is \"window\", so",
        U,
    ),
    ("thinking", "<think>Correct? maybe</think>\nIncorrect", I),
    // --- Truncated answers (cut before a verdict) ---
    (
        "truncated",
        "1. The outlined region encloses a tall cabinet next to the refrigerator.\n2. \"refrigerator\" would be",
        U,
    ),
    (
        "truncated",
        "The question is whether \"door\" is correct or incorrect. Looking at the handle and the frame, I",
        U,
    ),
    ("truncated", "1. The region shows a chair.\n2. Is \"chair\" correct? Considering the", U),
    ("truncated", "", U),
    // --- Hypotheticals, attributive uses, questions ---
    (
        "context",
        "If the outline enclosed the sofa, the answer would be Correct; it encloses the wall.",
        U,
    ),
    (
        "context",
        "Final answer: Correct\n\n(If the object were a sofa, the answer would be Incorrect.)",
        C,
    ),
    ("context", "The correct label would be \"cabinet\".", U),
    ("context", "The correct label is \"sofa\", so \"bed\" is incorrect.", I),
    ("context", "To decide whether \"wall\" is correct we must look at the texture.", U),
    ("context", "Is the label correct?", U),
    ("context", "incorrectly labelled", U),
    ("context", "correctness unclear", U),
    ("context", "1. The region shows a sofa. 2. The label fits.", U),
    // --- Hedges and conflicts ---
    (
        "ambiguous",
        "The label is partially correct: the outline covers the chair and part of the table.",
        U,
    ),
    ("ambiguous", "It is probably correct.", U),
    ("ambiguous", "The label is not entirely correct.", U),
    (
        "ambiguous",
        "It is correct that the object is furniture, but the label \"sofa\" is incorrect.",
        U,
    ),
    // --- Self-corrections and repeats: the conclusion wins ---
    ("conclusion", "It looks correct at first, but the answer is Incorrect.", I),
    ("conclusion", "Incorrect? No.\n3. **Correct**", C),
    (
        "conclusion",
        "Answer: Correct.\nWait — the handle is on the wrong side; it is a cabinet door, not a door.\nAnswer: Incorrect.",
        I,
    ),
    ("conclusion", "Answer: INCORRECT", I),
    ("conclusion", "3. Answer \"Correct\"", C),
    ("conclusion", "The label \"door\" is correct. Final answer: Correct.", C),
    // --- Issue 21: the kinds a reader decides at once (tuned on; the held-out part is
    // `tests/heldout.rs`) ---
    // emphasis on a verdict word used attributively after the answer
    ("attributive-emphasis", "Incorrect. The **correct** label would be \"sofa\".", I),
    ("attributive-emphasis", "Answer: Incorrect\n\nThe *correct* category is `cabinet`.", I),
    ("attributive-emphasis", "3. **Incorrect** — the __correct__ term is \"stool\".", I),
    ("attributive-emphasis", "Correct. An *incorrect* label would have been \"table\".", C),
    // a note after the answer that uses the other word hypothetically
    ("hypothetical-note", "Incorrect. It would be correct if the label were \"cabinet\".", I),
    (
        "hypothetical-note",
        "Answer: Correct.\nIt would only be Incorrect if the outline covered the wall.",
        C,
    ),
    ("hypothetical-note", "Incorrect\n\n(\"armchair\" would have been correct.)", I),
    ("hypothetical-note", "Correct — a label such as \"bed\" would be incorrect.", C),
    // `key: yes/no`
    ("key-yes-no", "Correct: No", I),
    ("key-yes-no", "Correct: yes", C),
    ("key-yes-no", "Is the label correct: no, it is a shelf.", I),
    ("key-yes-no", "**Label correct?** Yes", C),
    ("key-yes-no", "Incorrect: no", C),
    ("key-yes-no", "Reasonable and correct: YES.", C),
    // negators other than `not`
    ("negator", "Nothing about the outlined region makes \"sofa\" correct.", I),
    ("negator", "There is no reason to consider the label correct.", I),
    ("negator", "No part of this label is correct.", I),
    ("negator", "None of the evidence makes the label correct.", I),
    ("negator", "In no way is \"table\" correct for this object.", I),
    ("negator", "The label is nowhere near correct.", I),
    ("negator", "No doubt: the label is correct.", C),
    ("negator", "No question about it, the label is correct.", C),
    // clause boundaries at dashes
    ("dash", "This is not a table — the label \"chair\" is correct.", C),
    ("dash", "Not the wall - the label \"door\" is correct.", C),
    ("dash", "It isn't a sofa -- it is a bed, and \"bed\" is correct.", C),
    ("dash", "It is a chair – the label is not correct.", I),
    // `not only … but also`
    ("not-only", "The label is not only correct but also precise.", C),
    ("not-only", "Not only does the outline fit, the label is also correct.", C),
    ("not-only", "\"Chair\" is not only incorrect but misleading.", I),
    // a negation several words before the verdict word
    (
        "distant-negation",
        "I do not think the label \"chair\" for this outlined region is correct.",
        I,
    ),
    (
        "distant-negation",
        "I don't believe the label \"wall\" given to this red region is correct.",
        I,
    ),
    (
        "distant-negation",
        "I cannot say that the label assigned to the highlighted object is correct.",
        I,
    ),
    (
        "distant-negation",
        "I do not see how the label for the outlined region could be incorrect.",
        U,
    ),
    // bare yes or no
    ("bare", "Yes", C),
    ("bare", "No.", I),
    ("bare", "**Yes**", C),
    ("bare", "No, the label does not fit.", I),
    ("bare", "Yes, \"chair\" is a reasonable label.", C),
    // JSON whose keys are not `verdict`
    ("json-keys", "{\"label_correct\": true}", C),
    ("json-keys", "{\"assessment\": \"Incorrect\"}", I),
    ("json-keys", "{\"correct\": \"no\"}", I),
    ("json-keys", "{\"evaluation\": \"correct\", \"object\": \"chair\"}", C),
    ("json-keys", "{\"reasoning\": \"a chair\", \"answer\": \"Correct\"}", C),
    ("json-keys", "{\"is_reasonable\": \"yes\"}", C),
    ("json-keys", "{\"object\": \"chair\", \"label\": \"chair\"}", U),
    // other languages
    ("language", "Correcto", C),
    ("language", "Incorrecto.", I),
    ("language", "La etiqueta \"silla\" es correcta.", C),
    ("language", "La etiqueta no es correcta.", I),
    ("language", "Respuesta: Correcta", C),
    ("language", "Richtig", C),
    ("language", "Falsch", I),
    ("language", "Die Beschriftung ist korrekt.", C),
    ("language", "Das Label ist nicht richtig.", I),
    ("language", "Antwort: Falsch", I),
    ("language", "正确", C),
    ("language", "不正确", I),
    ("language", "答案：错误", I),
    ("language", "这个标签是正确的。", C),
    // a verdict word closing a sentence after "so"
    ("so-word", "The outline encloses a chair, so correct.", C),
    ("so-word", "It is a bed, not a sofa, so incorrect.", I),
    ("so-word", "Is it a sofa? No, it is a bed, so incorrect.", I),
    ("so-word", "The label says table but it is not a table, so Incorrect.", I),
    // still ambiguous: the follow-up decides
    ("ambiguous", "Yes or no? Hard to say.", U),
    ("ambiguous", "No idea.", U),
    ("ambiguous", "{\"label_correct\": null}", U),
    ("ambiguous", "Quizás correcto.", U),
];

#[test]
fn the_corpus_is_read_like_a_reader_would() {
    assert!(CORPUS.len() >= 60, "corpus of {} replies", CORPUS.len());
    let mut wrong = Vec::new();
    for (category, reply, want) in CORPUS {
        let got = parse_verdict(Some(reply));
        if got != *want {
            wrong.push(format!("[{category}] {reply:?}: want {want:?}, got {got:?}"));
        }
    }
    assert!(wrong.is_empty(), "{} of {} wrong:\n{}", wrong.len(), CORPUS.len(), wrong.join("\n"));
}

#[test]
fn a_verdict_word_inside_another_word_or_nothing_at_all_is_no_verdict() {
    for reply in ["incorrectly", "correctly identified", "uncorrected", "CORRECTNESS", "   "] {
        assert_eq!(parse_verdict(Some(reply)), U, "{reply:?}");
    }
    assert_eq!(parse_verdict(None), U);
}

#[test]
fn strip_think_keeps_what_follows_the_last_block() {
    assert_eq!(strip_think("a</think>b</think> c"), " c");
    assert_eq!(strip_think("no tags"), "no tags");
}

#[test]
fn the_held_out_corpus_has_no_opposite_verdict() {
    let (mut right, mut opposite, mut missed) = (0, Vec::new(), Vec::new());
    for (kind, reply, want) in heldout::HELD_OUT {
        let got = parse_verdict(Some(reply));
        if got == *want {
            right += 1;
        } else if got != U && *want != U {
            opposite.push(format!("[{kind}] {reply:?}: want {want:?}, got {got:?}"));
        } else {
            missed.push(format!("[{kind}] {reply:?}: want {want:?}, got {got:?}"));
        }
    }
    let n = heldout::HELD_OUT.len();
    eprintln!("held-out: {right}/{n} read as a reader would; misses:\n{}", missed.join("\n"));
    assert!(opposite.is_empty(), "opposite verdicts:\n{}", opposite.join("\n"));
    assert!(right * 100 >= n * HELD_OUT_FLOOR, "held-out {right}/{n} below {HELD_OUT_FLOOR}%");
}

/// A floor under the held-out score: 52/52 measured when the kinds were fixed (16/52, 15
/// opposite, before), see docs/verify.md.
const HELD_OUT_FLOOR: usize = 95;
