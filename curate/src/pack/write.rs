//! One item of a pack: its map as the export composes it (a curator's decisions applied),
//! at the label size, and its files (label PNG, panoptic PNG, image) written.

use std::path::Path;

use super::*;

/// The map of `source` at the working size with a curator's decisions (`curate review`)
/// applied as the export applies them — the pixel patch only `with_pixels` — and, where the
/// mask decisions recomposed it, its instances.
fn composed_map(
    states: &ItemStates,
    source: LabelSource,
    config: &Config,
    with_pixels: bool,
) -> Result<(Vec<u8>, Option<Vec<u16>>), PackError> {
    let (w, h) = (config.erp.width, config.erp.width / 2);
    let mut sem = source.artifact().read(states, w, h)?.as_raw().to_vec();
    let key = states.record.key().as_path();
    let overrides = crate::overrides::ItemOverrides::read(&states.dir)
        .map_err(|e| PackError::Usage(format!("{key}: reading its overrides: {e}")))?;
    let mut composed = None;
    if let Some(ov) = &overrides {
        if source == LabelSource::Matched && !ov.masks.is_empty() {
            let (s, i) = crate::stages::export::compose_with(states, ov)
                .map_err(|e| PackError::Usage(format!("{key}: {}", e.chain())))?;
            sem = s;
            composed = Some(i);
        }
        if with_pixels {
            ov.apply_pixels(&states.dir, &mut sem, w, h)
                .map_err(|e| PackError::Usage(format!("{key}: {e}")))?;
        }
    }
    Ok((sem, composed))
}

/// The map of `source` at the working size as the export composes it, without the pixel
/// patch of an earlier `review import` unless `with_pixels`.
pub(crate) fn working_map(
    states: &ItemStates,
    source: LabelSource,
    config: &Config,
    with_pixels: bool,
) -> Result<Vec<u8>, PackError> {
    Ok(composed_map(states, source, config, with_pixels)?.0)
}

/// The map of `source` and, for panoptic packs, its instances, at the label size.
fn read_maps(
    item: &Item,
    source: LabelSource,
    config: &Config,
    instances: bool,
) -> Result<(Vec<u8>, Option<Vec<u16>>), PackError> {
    let (w, h) = (config.erp.width, config.erp.width / 2);
    let (sem, composed) = composed_map(&item.states, source, config, true)?;
    let inst = if let (true, Some(i)) = (instances, composed) {
        Some(i)
    } else if instances {
        Some(match source {
            LabelSource::Raw => component_instances(&sem, w, h),
            LabelSource::Matched => {
                crate::stages::matching::INSTANCES_MATCHED.read(&item.states, w, h)?
            }
            LabelSource::Verified => {
                crate::stages::verify::INSTANCES_VERIFIED.read(&item.states, w, h)?
            }
            LabelSource::Consensus => {
                crate::stages::consensus::INSTANCES_CONSENSUS.read(&item.states, w, h)?
            }
        })
    } else {
        None
    };
    if (item.label_w, item.label_h) == (w, h) {
        return Ok((sem, inst));
    }
    // `export.original_size`: the labels the export writes, nearest neighbour on centres.
    let (lw, lh) = (item.label_w, item.label_h);
    let sem = projection::resize_nearest(&sem, w, h, lw, lh);
    let inst = inst.map(|i| projection::resize_nearest(&i, w, h, lw, lh));
    Ok((sem, inst))
}

/// Writes one item's files under `stage_dir` (the pack being built).
#[allow(clippy::too_many_arguments)]
pub(super) fn write_item(
    item: &Item,
    dir: &Path,
    source: LabelSource,
    config: &Config,
    opts: &PackOptions,
    vocab: &Vocabulary,
    stuff: &StuffClasses,
) -> Result<Written, PackError> {
    let key = item.key();
    let image_err = |source| PackError::Image { item: key.clone(), source };
    let fmt = opts.format;
    let panoptic = fmt == PackFormat::CocoPanoptic;
    // Label Studio's regions and CVAT's object masks are per instance too.
    let instances = panoptic || matches!(fmt, PackFormat::LabelStudio | PackFormat::Voc);
    let (sem, inst) = read_maps(item, source, config, instances)?;
    let counts = Counts::of(&sem);
    if let Some(value) = counts.foreign_value(vocab.len()) {
        return Err(PackError::ForeignLabel {
            item: key,
            stage: source,
            value,
            classes: vocab.len(),
        });
    }
    let (w, h) = (item.label_w, item.label_h);
    let label_rel = fmt.label_rel(item.split, &item.name);
    if opts.shards.is_some() {
        return embedded_row(item, sem, counts, source, opts);
    }
    if fmt == PackFormat::Voc {
        let rgb = projection::Rgb8::from_raw(w, h, voc::paint(&sem))
            .map_err(|e| PackError::Usage(format!("{key}: the label map: {e}")))?;
        write_atomic(&dir.join(&label_rel), &png_rgb(&label_rel, &rgb).map_err(image_err)?)?;
    } else {
        let gray = projection::Gray8::from_raw(w, h, sem.clone())
            .map_err(|e| PackError::Usage(format!("{key}: the label map: {e}")))?;
        write_atomic(&dir.join(&label_rel), &png_gray(&label_rel, &gray).map_err(image_err)?)?;
    }
    let mut ls_task = None;
    let mut cvat_object = None;
    match (fmt, &inst) {
        (PackFormat::LabelStudio, Some(inst)) => {
            let base = super::import::base_map(&item.states, source, config)?;
            ls_task = Some(super::labelstudio::task_line(
                item,
                &sem,
                inst,
                super::import::base_fingerprint(&base, config),
                vocab,
                &super::labelstudio::url_prefix(opts)?,
                format!("curate {} {source}", crate::store::TOOL_VERSION),
            )?);
        }
        (PackFormat::Voc, Some(inst)) => {
            let rel = format!("SegmentationObject/{}.png", item.name);
            let (rgb, _) = voc::object_map(&sem, inst);
            let rgb = projection::Rgb8::from_raw(w, h, rgb)
                .map_err(|e| PackError::Usage(format!("{key}: the object map: {e}")))?;
            cvat_object = Some(png_rgb(&rel, &rgb).map_err(image_err)?);
        }
        _ => {}
    }
    let mut segments = Vec::new();
    let mut rles = Vec::new();
    if let (true, Some(inst), Some(rel)) =
        (panoptic, inst, fmt.panoptic_rel(item.split, &item.name))
    {
        let p = panoptic::segments(&sem, &inst, w, stuff);
        // The thing segments as COCO instances (`instances_{split}.json`).
        let things: Vec<u32> = p
            .segments
            .iter()
            .filter(|s| stuff.is_thing(s.category_id - panoptic::COCO_ID_OFFSET))
            .map(|s| s.id)
            .collect();
        rles = things.iter().copied().zip(panoptic::segment_rles(&p, w, h, &things)).collect();
        let rgb = projection::Rgb8::from_raw(w, h, p.rgb)
            .map_err(|e| PackError::Usage(format!("{key}: the panoptic map: {e}")))?;
        write_atomic(&dir.join(&rel), &png_rgb(&rel, &rgb).map_err(image_err)?)?;
        segments = p.segments;
        // Panoptic FPN's separated semantic map (detectron2's `prepare_panoptic_fpn.py`):
        // things 0, stuff 1.., void 255.
        let lut = stuff.separated_lut(vocab.len()).ok_or_else(|| {
            PackError::Usage(
                "more than 254 stuff classes: detectron2's panoptic-FPN stuff maps cannot hold them; make fewer classes stuff (--stuff)".into(),
            )
        })?;
        let rel = fmt.panoptic_stuff_rel(item.split, &item.name);
        let gray =
            projection::Gray8::from_raw(w, h, sem.iter().map(|&c| lut[c as usize]).collect())
                .map_err(|e| PackError::Usage(format!("{key}: the stuff map: {e}")))?;
        write_atomic(&dir.join(&rel), &png_gray(&rel, &gray).map_err(image_err)?)?;
    }
    let rgb_path = &item.states.record.rgb;
    let image_rel = fmt.image_rel(item.split, &item.name, item.image.ext());
    let image_path = dir.join(&image_rel);
    if let Some(parent) = image_path.parent() {
        std::fs::create_dir_all(parent).map_err(io_err("creating directory", parent))?;
    }
    match item.image {
        ImagePlan::Copy(_) => {
            std::fs::copy(rgb_path, &image_path)
                .map_err(io_err("copying the source to", &image_path))?;
        }
        ImagePlan::Link(_) => {
            std::fs::hard_link(rgb_path, &image_path).map_err(|source| PackError::Link {
                item: key.clone(),
                from: rgb_path.clone(),
                to: image_path.clone(),
                source,
            })?;
        }
        ImagePlan::Png | ImagePlan::Jpeg => {
            write_atomic(&image_path, &image_bytes(item, &image_rel, opts.jpeg_quality)?)?;
        }
    }
    let verify = verify_record(item, source);
    Ok(Written { counts, segments, rles, verify, ls_task, cvat_object, row: None })
}

/// What the verifier recorded for the item, for the card.
fn verify_record(item: &Item, source: LabelSource) -> Option<VerifyRecord> {
    if source != LabelSource::Verified {
        return None;
    }
    let dir = item.states.dir.join(StageId::Verify.name());
    StageRecord::read(&dir).ok().flatten().and_then(|r| crate::stages::verify::RECORD.read(&r).ok())
}

/// The image's bytes as the pack stores them: the source's, or re-encoded at the label size.
fn image_bytes(item: &Item, rel: &str, quality: u8) -> Result<Vec<u8>, PackError> {
    let key = item.key();
    let image_err = |source| PackError::Image { item: key.clone(), source };
    let rgb_path = &item.states.record.rgb;
    match item.image {
        ImagePlan::Copy(_) | ImagePlan::Link(_) => {
            std::fs::read(rgb_path).map_err(|e| io_err("reading the source", rgb_path)(e).into())
        }
        ImagePlan::Png | ImagePlan::Jpeg => {
            // The image the labels were computed on: the pipeline's own area resize.
            let (w, h) = (item.label_w, item.label_h);
            let rgb = decode_rgb(rgb_path).map_err(image_err)?;
            let rgb = if (rgb.width(), rgb.height()) == (w, h) {
                rgb
            } else {
                projection::resize_area(&rgb, w, h)
            };
            if item.image == ImagePlan::Png {
                png_rgb(rel, &rgb)
            } else {
                jpeg_rgb(rel, &rgb, quality)
            }
            .map_err(image_err)
        }
    }
}

/// An item of a parquet pack: its row, the image and label embedded, nothing written.
fn embedded_row(
    item: &Item,
    sem: Vec<u8>,
    counts: Counts,
    source: LabelSource,
    opts: &PackOptions,
) -> Result<Written, PackError> {
    let key = item.key();
    let image_err = |source| PackError::Image { item: key.clone(), source };
    let label_path = format!("labels/{}.png", item.name);
    let image_path = format!("images/{}.{}", item.name, item.image.ext());
    let gray = projection::Gray8::from_raw(item.label_w, item.label_h, sem)
        .map_err(|e| PackError::Usage(format!("{key}: the label map: {e}")))?;
    let label = png_gray(&label_path, &gray).map_err(image_err)?;
    let image = image_bytes(item, &image_path, opts.jpeg_quality)?;
    let r = &item.states.record;
    let pose = match &r.pose {
        Some(p) => {
            serde_json::to_string(p).map_err(|source| PackError::Json { what: "a pose", source })?
        }
        None => String::new(),
    };
    let row = shards::Row {
        image,
        image_path,
        label,
        label_path,
        dataset: r.dataset.clone(),
        scene_id: r.scene_id.clone(),
        image_id: r.image_id.clone(),
        pose,
    };
    Ok(Written {
        counts,
        segments: Vec::new(),
        rles: Vec::new(),
        verify: verify_record(item, source),
        ls_task: None,
        cvat_object: None,
        row: Some(row),
    })
}
