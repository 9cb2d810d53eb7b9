//! `curate project --explain`: the geometry of a configuration (focal length, fields of
//! view, coverage).

use super::{AppError, out, print_json};
use crate::args::ProjectRequest;
use crate::stages::project::ProjectStage;

pub(super) fn explain(req: &ProjectRequest) -> Result<u8, AppError> {
    let (config, json) = (&req.config, req.json);
    let grid = projection::CropGrid::new(config.projection.grid_spec())
        .map_err(|e| AppError::Usage(format!("projection: {e}")))?;
    let erp = projection::Erp::new(config.erp.width)
        .map_err(|e| AppError::Usage(format!("erp.width: {e}")))?;
    let cov = projection::SplatMap::new(&grid, erp).coverage();
    let spec = grid.spec();
    let derived = config.projection.fov_deg.is_none();
    if json {
        let v = serde_json::json!({
            "erp": {"width": erp.width(), "height": erp.height()},
            "views": spec.views, "rows": spec.rows,
            "crop": {"width": spec.crop_width, "height": spec.crop_height},
            "view": {"width": spec.crop_width, "height": spec.view_height()},
            "focal_px": grid.focal(),
            "focal_source": if derived { "overlap_h" } else { "fov_deg" },
            "hfov_deg": grid.hfov().to_degrees(),
            "view_vfov_deg": grid.view_vfov().to_degrees(),
            "crop_vfov_deg": grid.crop_vfov().to_degrees(),
            "overlap_h_px": grid.achieved_overlap_h(),
            "coverage": {
                "pixel_fraction": cov.pixel_fraction,
                "solid_angle_fraction": cov.solid_angle_fraction,
                "full_rows_lat_deg": [cov.full_rows_down_to.to_degrees(), cov.full_rows_up_to.to_degrees()],
                "overlap_fraction": cov.overlap_fraction,
            },
            "crops": ProjectStage::new(&config.erp, &config.projection).map_err(AppError::Usage)?.cameras().crops,
        });
        print_json(&v)?;
        return Ok(0);
    }
    let mut lines: Vec<String> = Vec::new();
    lines.push(format!("ERP working size     {}x{}", erp.width(), erp.height()));
    lines.push(format!(
        "grid                 {} views x {} rows = {} crops of {}x{} px",
        spec.views,
        spec.rows,
        spec.views * spec.rows,
        spec.crop_width,
        spec.crop_height
    ));
    lines.push(format!(
        "view                 {}x{} px (rows·c_h − (rows−1)·o_v), yaw step {:.1}°",
        spec.crop_width,
        spec.view_height(),
        360.0 / spec.views as f64
    ));
    lines.push(format!(
        "focal length f       {:.3} px ({})",
        grid.focal(),
        if derived {
            format!("derived from overlap_h = {} px", spec.overlap_h)
        } else {
            "from fov_deg".into()
        }
    ));
    lines.push(format!("horizontal FOV       {:.2}°", grid.hfov().to_degrees()));
    lines.push(format!(
        "vertical FOV         {:.2}° per view, {:.2}° per crop",
        grid.view_vfov().to_degrees(),
        grid.crop_vfov().to_degrees()
    ));
    lines.push(format!(
        "overlap on horizon   {:.2} px between neighbouring views",
        grid.achieved_overlap_h()
    ));
    lines.push(format!(
        "coverage             {:.1}% of ERP pixels, {:.1}% of the sphere; every longitude seen between {:.1}° and {:.1}° latitude",
        100.0 * cov.pixel_fraction,
        100.0 * cov.solid_angle_fraction,
        cov.full_rows_down_to.to_degrees(),
        cov.full_rows_up_to.to_degrees()
    ));
    lines.push(format!("seen by ≥ 2 crops    {:.1}% of ERP pixels", 100.0 * cov.overlap_fraction));
    lines.push("crops (index view row: yaw, cy):".to_string());
    for c in grid.crops() {
        lines.push(format!(
            "  {:02} {} {}: yaw {:6.1}°, cy {:7.1}",
            c.index,
            c.view,
            c.row,
            c.yaw.to_degrees(),
            c.cy
        ));
    }
    for l in lines {
        if !out(format_args!("{l}")) {
            break;
        }
    }
    Ok(0)
}
