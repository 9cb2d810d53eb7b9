//! The words that change what a verdict word says: negators, hedges, softeners,
//! attributive nouns, hypotheticals, questions and the markers that introduce an answer.

pub(super) fn negator(w: &str) -> bool {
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
pub(super) fn raises_negation(w: &str, next: Option<&str>) -> bool {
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
pub(super) fn negates_other(w: &str, next: Option<&str>) -> bool {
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

pub(super) fn hedge(w: &str) -> bool {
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
pub(super) fn softener(w: &str) -> bool {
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
pub(super) fn attributive_noun(w: &str) -> bool {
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

pub(super) fn hypothetical(w: &str) -> bool {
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
pub(super) fn asking(w: &str) -> bool {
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

pub(super) fn marker(w: &str) -> bool {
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
pub(super) fn marker_filler(w: &str) -> bool {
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
