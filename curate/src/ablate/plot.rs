//! The ablation's plot: mIoU against the crops per panorama, one line per stage (`plotters`).

use std::collections::BTreeMap;
use std::path::Path;

use super::{AblateError, Ablation, Setting};

/// A font for the plot's text: DejaVu Sans or Liberation Sans from the system (Debian's
/// fonts-dejavu-core / fonts-liberation); `None` draws without text.
fn font() -> Option<&'static [u8]> {
    for p in [
        "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
        "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
        "/usr/share/fonts/TTF/DejaVuSans.ttf",
    ] {
        if let Ok(b) = std::fs::read(p) {
            // Registered once per process; plotters keeps fonts for the whole run.
            return Some(Box::leak(b.into_boxed_slice()));
        }
    }
    None
}

/// mIoU against the number of crops per grid, one line per stage, as a PNG. Without grids
/// (a sweep only) the x axis is the setting's position. Returns whether text could be drawn.
pub fn plot(a: &Ablation, path: &Path) -> Result<bool, AblateError> {
    use plotters::prelude::*;
    let fail = |e: String| AblateError(format!("drawing {}: {e}", path.display()));
    static FONT: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let with_text = *FONT.get_or_init(|| {
        font().is_some_and(|b| {
            plotters::style::register_font("sans-serif", FontStyle::Normal, b).is_ok()
        })
    });
    let xs: Vec<f64> = a.settings.iter().enumerate().map(|(i, s)| x_of(s, i)).collect();
    let (x0, x1) = xs.iter().fold((f64::MAX, f64::MIN), |(lo, hi), &x| (lo.min(x), hi.max(x)));
    let ys: Vec<f64> = a.scores.iter().map(|s| 100.0 * s.miou).collect();
    let (y0, y1) = ys.iter().fold((f64::MAX, f64::MIN), |(lo, hi), &y| (lo.min(y), hi.max(y)));
    let (y0, y1) =
        if ys.is_empty() { (0.0, 100.0) } else { ((y0 - 5.0).max(0.0), (y1 + 5.0).min(100.0)) };
    let root = BitMapBackend::new(path, (900, 560)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| fail(e.to_string()))?;
    let mut builder = ChartBuilder::on(&root);
    builder.margin(20);
    if with_text {
        builder
            .caption(format!("curate ablate: {} ({})", a.dataset, a.classes), ("sans-serif", 22))
            .x_label_area_size(45)
            .y_label_area_size(55);
    }
    let mut chart = builder
        .build_cartesian_2d((x0 - 1.0)..(x1 + 1.0), y0..y1)
        .map_err(|e| fail(e.to_string()))?;
    if with_text {
        chart
            .configure_mesh()
            .x_desc(if a.settings.iter().any(|s| s.crops.is_some()) {
                "crops per panorama (views × rows)"
            } else {
                "setting"
            })
            .y_desc("2D mIoU (%)")
            .x_label_formatter(&|x| format!("{x:.0}"))
            .y_label_formatter(&|y| format!("{y:.0}"))
            .draw()
            .map_err(|e| fail(e.to_string()))?;
    } else {
        chart
            .configure_mesh()
            .disable_x_mesh()
            .disable_y_mesh()
            .draw()
            .map_err(|e| fail(e.to_string()))?;
    }
    for (stage, color) in [
        ("raw", RGBColor(200, 120, 0)),
        ("matched", RGBColor(30, 110, 200)),
        ("verified", RGBColor(30, 160, 60)),
        ("consensus", RGBColor(170, 40, 150)),
    ] {
        let families = families(a, stage);
        let n_families = families.len();
        let mut pts = Vec::new();
        for (k, (v, mut line)) in families.into_iter().enumerate() {
            line.sort_by(|p, q| p.0.total_cmp(&q.0));
            // Dashed: the smaller V.
            let dashed = n_families > 1 && k + 1 < n_families;
            let style = color.stroke_width(2);
            let series = if dashed {
                chart.draw_series(DashedLineSeries::new(line.clone(), 8, 5, style))
            } else {
                chart.draw_series(LineSeries::new(line.clone(), style))
            }
            .map_err(|e| fail(e.to_string()))?;
            if with_text {
                let label = match v {
                    Some(v) if n_families > 1 => format!("{stage}, {v} views"),
                    _ => stage.to_string(),
                };
                series.label(label).legend(move |(x, y)| {
                    if dashed {
                        PathElement::new(vec![(x, y), (x + 8, y)], style)
                    } else {
                        PathElement::new(vec![(x, y), (x + 20, y)], style)
                    }
                });
            }
            pts.extend(line);
        }
        if pts.is_empty() {
            continue;
        }
        chart
            .draw_series(pts.iter().map(|&p| Circle::new(p, 4, color.filled())))
            .map_err(|e| fail(e.to_string()))?;
        // Each point of the first line drawn gets its grid's name (4x5 and 5x4 share an x).
        if with_text && stage == "raw" {
            let labels = point_labels(a, stage);
            chart
                .draw_series(labels.into_iter().map(|(p, name, n)| {
                    EmptyElement::at(p) + Text::new(name, (6, 4 + 14 * (n - 1)), ("sans-serif", 13))
                }))
                .map_err(|e| fail(e.to_string()))?;
        }
    }
    if with_text {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(|e| fail(e.to_string()))?;
    }
    root.present().map_err(|e| fail(e.to_string()))?;
    Ok(with_text)
}

/// A setting's x: its number of crops, else its position.
fn x_of(s: &Setting, i: usize) -> f64 {
    s.crops.map_or(i as f64 + 1.0, f64::from)
}

/// The points of `stage`, one line per number of views (the paper's table has a row per V):
/// 4x5 and 5x4 share an x but not a line.
fn families(a: &Ablation, stage: &str) -> BTreeMap<Option<u32>, Vec<(f64, f64)>> {
    let views =
        |s: &Setting| s.grid.as_deref().and_then(|g| g.split('x').next()?.parse::<u32>().ok());
    let mut families: BTreeMap<Option<u32>, Vec<(f64, f64)>> = BTreeMap::new();
    for (i, s) in a.settings.iter().enumerate() {
        if let Some(x) = a.scores.iter().find(|x| x.setting == s.name && x.stage == stage) {
            families.entry(views(s)).or_default().push((x_of(s, i), 100.0 * x.miou));
        }
    }
    families
}

/// Each point of `stage` with its grid's name, and its rank among the points at its x
/// (4x5 and 5x4 share an x), so the names stack instead of overlapping.
fn point_labels(a: &Ablation, stage: &str) -> Vec<((f64, f64), String, i32)> {
    let mut seen: BTreeMap<u64, i32> = BTreeMap::new();
    a.settings
        .iter()
        .enumerate()
        .filter_map(|(i, s)| {
            let x = a.scores.iter().find(|x| x.setting == s.name && x.stage == stage)?;
            let n = seen.entry(x_of(s, i).to_bits()).or_default();
            *n += 1;
            let name = s.grid.clone().unwrap_or_else(|| s.name.clone());
            Some(((x_of(s, i), 100.0 * x.miou), name, *n))
        })
        .collect()
}
