//! `curate audit`: the report pages of a work directory (or their data as JSON).

use super::{AppError, print_json};
use crate::args::AuditRequest;

/// Writes the report (or prints its data) and says what it holds.
pub(super) fn audit(req: &AuditRequest) -> Result<u8, AppError> {
    let (dir, cfg, gt) = (&req.out, &req.config, req.gt.as_ref());
    if req.json {
        print_json(&crate::audit::collect(dir, cfg, gt)?)?;
        return Ok(0);
    }
    let (page, report) = crate::audit::write(dir, cfg, gt, req.html.as_deref())?;
    crate::say!(
        "wrote {} ({} removed, {} unparsed, {} failed of {} verified masks; {} unlabelled; {} panorama pages)",
        page.display(),
        report.removed,
        report.unparsed,
        report.failed,
        report.kept + report.removed + report.failed,
        report.unlabelled,
        report.panorama_pages
    );
    Ok(0)
}
