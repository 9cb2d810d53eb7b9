//! The class question of `verify.on_incorrect = "relabel"`.

use super::*;

/// The class question: the judge's class if listed, else "none of these" (the last
/// option), or, where the error model errs, another option; constrained replies are the
/// bare option (choice, regex) or `{"class": …}` (schema), an unconstrained one is a
/// sentence.
pub(super) fn class_answer(
    state: &State,
    req: &Req,
    v: &Value,
    question: &str,
    image: Option<&[u8]>,
    listed: &[String],
) -> Option<Reply> {
    let p = state.options.profile;
    state.class_questions.fetch_add(1, Ordering::SeqCst);
    let Some(bytes) = image else { return error(p, 400, "no image in the request") };
    let Ok(img) = image::load_from_memory(bytes) else {
        return error(p, 400, "image does not decode");
    };
    let rgb = img.to_rgb8();
    let j = judge(rgb.as_raw(), rgb.width() as usize, rgb.height() as usize);
    let none = listed.last().cloned().unwrap_or_default();
    let right =
        j.class.and_then(|c| listed.iter().find(|o| o.as_str() == c).cloned()).unwrap_or(none);
    let chosen = if errs(state, bytes, question, "class") && listed.len() > 1 {
        let k = listed.iter().position(|o| *o == right).unwrap_or(0);
        listed[(k + 1) % listed.len()].clone()
    } else {
        right
    };
    let plain = |text: &str| json!({"role": "assistant", "content": text});
    let text = match class_constraint(p, v) {
        Some((options, json)) if options == listed => {
            state.class_constrained.fetch_add(1, Ordering::SeqCst);
            if json { json!({"class": chosen}).to_string() } else { chosen }
        }
        _ => format!("The outlined object looks like a {chosen}, I think."),
    };
    Some(Reply::json(200, completion(state, req, plain(&text), "stop")))
}
