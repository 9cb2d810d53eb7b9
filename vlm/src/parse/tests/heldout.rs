//! The held-out corpus (issue 21): written on 2026-12-21 before the parser was changed for
//! the issue's kinds, and never tuned on: the parser was fixed against `tests.rs`'s corpus
//! only, then scored here. Phrasings are deliberately different from that corpus. A miss
//! here is reported, not fixed by adding a rule for the exact phrase; an opposite verdict
//! (Correct read as Incorrect or back) fails the test.

use super::super::Parsed;

const C: Parsed = Parsed::Correct;
const I: Parsed = Parsed::Incorrect;
const U: Parsed = Parsed::Unparsed;

/// (kind, reply, what a careful reader decides)
pub(super) const HELD_OUT: &[(&str, &str, Parsed)] = &[
    // emphasis on a verdict word used attributively after the answer
    ("attributive-emphasis", "3. Incorrect\n\nThe _correct_ class here is \"bookshelf\".", I),
    ("attributive-emphasis", "Verdict: Incorrect. A more **correct** name for it: armchair.", I),
    ("attributive-emphasis", "Correct — calling it *incorrect* labelling would be unfair.", C),
    ("attributive-emphasis", "**Incorrect**. The **correct** one is \"wardrobe\".", I),
    // a note after the answer using the other word hypothetically
    (
        "hypothetical-note",
        "Answer: Correct\n\nNote: a label like \"table\" would have been incorrect.",
        C,
    ),
    ("hypothetical-note", "Incorrect.\nHad it said \"lamp\", it would be correct.", I),
    ("hypothetical-note", "3. Incorrect — with the label \"rug\" this would be Correct.", I),
    (
        "hypothetical-note",
        "Correct. (Were the outline on the wall, \"ceiling\" would be incorrect.)",
        C,
    ),
    // key: yes/no
    ("key-yes-no", "Label correct: Yes", C),
    ("key-yes-no", "- Correct: no\n- Reason: the outline covers a radiator.", I),
    ("key-yes-no", "Is the label correct? -> No.", I),
    ("key-yes-no", "correct = yes", C),
    ("key-yes-no", "Incorrect: Yes, it is a mirror, not a window.", I),
    // negators other than `not`
    ("negator", "Nothing suggests that \"sink\" is correct; the outline is a bathtub.", I),
    ("negator", "I see no reason to call this label correct.", I),
    ("negator", "No part of the outlined area makes \"curtain\" correct.", I),
    ("negator", "The label is anything but correct.", I),
    ("negator", "None of the visible cues make \"toilet\" correct here.", I),
    ("negator", "There is no doubt the label is correct.", C),
    // clause boundaries at dashes
    ("dash", "It is not a cabinet – \"dresser\" is correct.", C),
    ("dash", "The region isn't the floor -- so the label \"rug\" is correct.", C),
    ("dash", "Not a chair at all — the label is incorrect.", I),
    // not only … but also
    ("not-only", "\"Desk\" is not only correct but also the most specific label.", C),
    ("not-only", "Not only is the outline tight, the label \"door\" is also correct.", C),
    // negation several words before the verdict word
    (
        "distant-negation",
        "I do not believe that the label \"pillow\" for the outlined cushion on the sofa is correct.",
        I,
    ),
    (
        "distant-negation",
        "I don't consider the name given to this outlined piece of furniture correct.",
        I,
    ),
    (
        "distant-negation",
        "It is not true that the proposed label for the object under the window is correct.",
        I,
    ),
    // bare yes or no
    ("bare", "Yes.", C),
    ("bare", "no", I),
    ("bare", "Yes, it is.", C),
    ("bare", "No, it isn't.", I),
    // JSON whose keys are not `verdict`
    ("json-keys", "{\"label_is_correct\": true}", C),
    ("json-keys", "{\"status\": \"Incorrect\", \"why\": \"it is a shelf\"}", I),
    ("json-keys", "```json\n{\"correctness\": \"correct\"}\n```", C),
    ("json-keys", "{\"reasonable\": false}", I),
    ("json-keys", "{\"output\": \"Incorrect\"}", I),
    // other languages
    ("language", "Respuesta: Incorrecto", I),
    ("language", "La etiqueta es correcta.", C),
    ("language", "La etiqueta \"silla\" no es correcta.", I),
    ("language", "Antwort: Richtig", C),
    ("language", "Die Bezeichnung ist nicht korrekt.", I),
    ("language", "Falsch.", I),
    ("language", "答案：正确", C),
    ("language", "标签不正确。", I),
    ("language", "错误", I),
    // a verdict word closing a sentence after "so"
    ("so-word", "The red outline hugs a floor lamp, so incorrect.", I),
    ("so-word", "It clearly has a backrest and four legs, so correct.", C),
    ("so-word", "The label says \"bed\" but it is not a bed, so incorrect.", I),
    // ambiguous ones still go to the follow-up
    ("ambiguous", "Hard to tell, could be correct.", U),
    ("ambiguous", "Yes and no.", U),
    ("ambiguous", "{\"status\": \"unsure\"}", U),
    ("ambiguous", "Es difícil de decir.", U),
];
