//! `curate synth`: writes the synthetic scenes with their exact ground truth.

use super::AppError;
use crate::args::SynthRequest;

/// Writes the scenes; a bad option is a usage error (exit 1), a failed write a runtime one.
pub(super) fn synth(req: &SynthRequest) -> Result<u8, AppError> {
    let out = &req.out;
    let n = crate::synth::write_dataset(out, &req.options).map_err(|e| match e {
        crate::synth::SynthError::Option(m) => AppError::Usage(m),
        e => AppError::fatal(format!("writing {}", out.display()), e),
    })?;
    crate::say!("wrote {n} panoramas ({} scenes) to {}", req.options.scenes, out.display());
    Ok(0)
}
