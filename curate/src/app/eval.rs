//! `curate eval`: scores a work directory's label maps against ground truth.

use super::{AppError, out, print_json};
use crate::args::EvalRequest;

/// Prints the scores as a table (or JSON).
pub(super) fn eval(req: &EvalRequest) -> Result<u8, AppError> {
    let report = crate::eval::evaluate(&req.options, &req.config)?;
    if req.json {
        print_json(&report)?;
    } else {
        out(format_args!("{}", crate::eval::table(&report).trim_end()));
    }
    Ok(0)
}
