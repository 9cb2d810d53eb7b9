//! The report's pages: the index, the paginated mask lists (all classes and per class),
//! and a page per panorama; every text from the model or the data is escaped, and the only
//! script is the report's own (`assets/audit.js`).

use std::fmt::Write as _;
use std::path::{Component, Path, PathBuf};

use super::collect::{List, MaskRow, Panorama, Report, slug};
use super::escape;

/// The report's own script: decisions kept in the browser and saved as a file, sorting,
/// the class filter. It reads only `data-` attributes the report wrote.
pub const SCRIPT: &str = r#"(function(){
var body=document.body, KEY='curate-decisions:'+body.dataset.report;
function load(){try{return JSON.parse(localStorage.getItem(KEY))||{};}catch(e){return {};}}
function store(d){localStorage.setItem(KEY,JSON.stringify(d));show();}
function key(tr){return tr.dataset.item+'#'+tr.dataset.mask;}
function show(){
  var d=load(), n=Object.keys(d).length, c=document.getElementById('decided');
  if(c)c.textContent=String(n);
  Array.prototype.forEach.call(document.querySelectorAll('tr[data-mask]'),function(tr){
    var x=d[key(tr)], s=tr.querySelector('.decision');
    tr.classList.remove('d-remove','d-restore','d-relabel');
    if(x){tr.classList.add('d-'+x.action);}
    if(s){s.textContent=x?(x.action==='relabel'?'relabel → '+x.label:x.action):'';}
  });
}
function decide(tr,action,label){
  var d=load(), k=key(tr);
  var x={item:tr.dataset.item,mask:Number(tr.dataset.mask),masks:tr.dataset.masks,action:action};
  if(action==='relabel'){x.label=label;}
  if(d[k]&&d[k].action===action&&(action!=='relabel'||d[k].label===label)){delete d[k];}else{d[k]=x;}
  store(d);
}
var classes={};
Array.prototype.forEach.call(document.querySelectorAll('#classes option'),function(o){classes[o.value]=true;});
document.addEventListener('click',function(e){
  var b=e.target, tr=b.closest&&b.closest('tr[data-mask]');
  if(!b.classList)return;
  if(tr&&b.classList.contains('act-remove'))decide(tr,'remove');
  else if(tr&&b.classList.contains('act-restore'))decide(tr,'restore');
  else if(tr&&b.classList.contains('act-relabel')){
    var v=tr.querySelector('input.relabel').value;
    if(!classes[v]){tr.querySelector('input.relabel').setCustomValidity('not a class');tr.querySelector('input.relabel').reportValidity();return;}
    tr.querySelector('input.relabel').setCustomValidity('');decide(tr,'relabel',v);
  } else if(b.id==='save'){
    var d=load(), list=Object.keys(d).sort().map(function(k){return d[k];});
    var file={format:'curate-decisions/1',work:body.dataset.work,saved:new Date().toISOString(),decisions:list};
    var a=document.createElement('a');
    a.href=URL.createObjectURL(new Blob([JSON.stringify(file,null,1)],{type:'application/json'}));
    a.download='curate-decisions.json';document.body.appendChild(a);a.click();a.remove();
  } else if(b.id==='clear'){if(confirm('Forget every decision made in this report?'))store({});}
});
var f=document.getElementById('f-class');
if(f)f.addEventListener('change',function(){location.href=f.value;});
Array.prototype.forEach.call(document.querySelectorAll('table.sortable th[data-sort]'),function(th){
  th.addEventListener('click',function(){
    var table=th.closest('table'), tb=table.tBodies[0], i=Number(th.dataset.col), num=th.dataset.sort==='num';
    var dir=th.dataset.dir==='asc'?'desc':'asc'; th.dataset.dir=dir;
    var rs=Array.prototype.slice.call(tb.rows);
    rs.sort(function(a,b){var x=a.cells[i].dataset.key||a.cells[i].textContent,y=b.cells[i].dataset.key||b.cells[i].textContent;
      if(num){x=parseFloat(x)||0;y=parseFloat(y)||0;} var r=x<y?-1:x>y?1:0;return dir==='asc'?r:-r;});
    rs.forEach(function(r){tb.appendChild(r);});
  });
});
show();
body.dataset.ready='1';
})();
"#;

/// The report's style sheet.
pub const STYLE: &str = "body{font:14px/1.4 system-ui,sans-serif;margin:24px;color:#222}h1{font-size:22px}h2{font-size:18px;margin-top:28px}table{border-collapse:collapse;margin:12px 0}th,td{border:1px solid #ccc;padding:4px 8px;vertical-align:top;text-align:left}th{background:#f3f3f3}th[data-sort]{cursor:pointer}td.num{text-align:right}pre{white-space:pre-wrap;max-width:520px;max-height:220px;overflow:auto;margin:0;font-size:12px}img.crop{max-width:320px;max-height:320px;display:block}.verdict-incorrect{color:#b00}.verdict-unparsed,.verdict-failed{color:#a60}.wrong{background:#fdd;color:#900;font-weight:600;padding:0 4px}nav a{margin-right:10px}nav .here{font-weight:700}#bar{position:sticky;top:0;background:#fffbe6;border:1px solid #e5d89a;padding:6px 10px;margin:8px 0;z-index:2}tr.d-remove{background:#fde8e8}tr.d-restore{background:#e6f6e6}tr.d-relabel{background:#e8eefc}.decision{display:block;font-weight:600;margin-top:4px}td.decide button{margin:2px 4px 2px 0}input.relabel{width:9em}.panels{display:grid;grid-template-columns:repeat(auto-fit,minmax(420px,1fr));gap:12px}.stack{position:relative}.stack img{width:100%;display:block}.stack img.labels{position:absolute;left:0;top:0;opacity:.6;image-rendering:pixelated}.stack svg{position:absolute;left:0;top:0;width:100%;height:100%}svg path{fill:none;stroke-width:2.5;vector-effect:non-scaling-stroke}svg path.removed{stroke:#f00!important;stroke-dasharray:6 3}svg path.unlabelled{stroke:#fff!important;stroke-dasharray:2 3}figure{margin:0}figure.outlines{grid-column:1/-1}figcaption{font-weight:600;margin:4px 0}";

/// `to` relative to the folder `from`, `/`-separated and percent-encoded for an `href`;
/// absolute `file://` when they share no root. Relative paths (a relative `--out`) are taken
/// from the working directory first.
pub fn href(from: &Path, to: &Path) -> String {
    let (from, to) = (
        std::path::absolute(from).unwrap_or_else(|_| from.to_path_buf()),
        std::path::absolute(to).unwrap_or_else(|_| to.to_path_buf()),
    );
    let a: Vec<Component<'_>> = from.components().collect();
    let b: Vec<Component<'_>> = to.components().collect();
    let common = a.iter().zip(&b).take_while(|(x, y)| x == y).count();
    if common == 0 {
        return file_url(&to);
    }
    let mut parts: Vec<String> = (common..a.len()).map(|_| "..".to_string()).collect();
    parts.extend(b[common..].iter().map(|c| encode(&c.as_os_str().to_string_lossy())));
    parts.join("/")
}

/// A `file://` URL for a path (a relative one, from a relative `--input` or `--out`, is
/// taken from the working directory first).
pub fn file_url(p: &Path) -> String {
    let p = std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf());
    let segs: Vec<String> = p
        .components()
        .filter_map(|c| match c {
            Component::Normal(s) => Some(encode(&s.to_string_lossy())),
            _ => None,
        })
        .collect();
    format!("file:///{}", segs.join("/"))
}

fn encode(seg: &str) -> String {
    let mut o = String::new();
    for b in seg.bytes() {
        if b.is_ascii_alphanumeric() || matches!(b, b'-' | b'_' | b'.' | b'~') {
            o.push(b as char);
        } else {
            let _ = write!(o, "%{b:02X}");
        }
    }
    o
}

/// A class name as a folder name (and `_all`).
pub fn class_slug(name: &str) -> String {
    crate::store::sanitize_component(name)
}

/// Where the list page `page` (1-based) of `list` for `class` (`None`: all) lives.
pub fn list_path(list: List, class: Option<&str>, page: usize) -> String {
    format!("lists/{}/{}/{page}.html", list.name(), class.map_or("_all".to_string(), class_slug))
}

/// Page context: how deep below the report folder the page sits, the report id and the
/// vocabulary for the relabel picker.
pub struct Ctx<'a> {
    /// The report folder (absolute).
    pub root: &'a Path,
    /// Identifies the work directory in the browser's stored decisions.
    pub report_id: String,
    /// The work directory (absolute), written into a saved decisions file.
    pub work: &'a Path,
    /// Vocabulary names.
    pub classes: &'a [String],
}

fn head(c: &Ctx<'_>, up: &str, title: &str) -> String {
    let mut s = format!(
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{}</title><style>{STYLE}</style></head>\n<body data-report=\"{}\" data-work=\"{}\">\n",
        escape(title),
        escape(&c.report_id),
        escape(&c.work.display().to_string())
    );
    s.push_str("<datalist id=\"classes\">");
    for n in c.classes {
        let _ = write!(s, "<option value=\"{}\">", escape(n));
    }
    s.push_str("</datalist>\n");
    let _ = writeln!(
        s,
        "<div id=\"bar\"><a href=\"{up}index.html\">audit index</a> · decisions made here: <span id=\"decided\">0</span> <button id=\"save\">save decisions file</button> <button id=\"clear\">clear</button> <small>(apply with <code>curate review apply curate-decisions.json --out WORK</code>)</small></div>"
    );
    s
}

fn tail(up: &str) -> String {
    format!("<script src=\"{up}assets/audit.js\"></script>\n</body></html>\n")
}

fn pct(a: u64, b: u64) -> String {
    if b == 0 { "-".into() } else { format!("{:.1}%", 100.0 * a as f64 / b as f64) }
}

/// The index: run summary, per-class table, the lists, the confusion matrix.
pub fn index(c: &Ctx<'_>, r: &Report) -> String {
    let mut s = head(c, "", "curate audit");
    s.push_str("<h1>curate audit</h1>\n<h2>Run summary</h2>\n<table id=\"summary\"><tbody>\n");
    let mut rows: Vec<(&str, String)> = vec![
        ("panoramas", r.items.to_string()),
        ("panoramas verified", r.verified_items.to_string()),
        ("not fresh (left out; run `curate run`)", r.not_fresh.to_string()),
        ("SAM3 masks", r.sam3_masks.to_string()),
        ("masks labelled by matching", r.labelled_masks.to_string()),
        ("unlabelled masks", r.unlabelled.to_string()),
        ("kept by the verifier", r.kept.to_string()),
        ("removed", format!("{} ({})", r.removed, pct(r.removed, r.kept + r.removed))),
        ("unparsed", r.unparsed.to_string()),
        ("failed", r.failed.to_string()),
        ("labels exported from", r.label_source.clone()),
    ];
    if !r.consensus.is_empty() {
        let d: Vec<String> = r.consensus.iter().map(|(k, n)| format!("{k} {n}")).collect();
        rows.push(("consensus decisions (under each verdict in the lists)", d.join(", ")));
    }
    for (k, v) in rows {
        let _ = writeln!(s, "<tr><th>{}</th><td class=\"num\">{}</td></tr>", escape(k), escape(&v));
    }
    s.push_str("</tbody></table>\n<h2>Masks to look at</h2>\n<ul id=\"lists\">\n");
    for l in List::ALL {
        let n = r.lists.get(&l).map_or(0, Vec::len);
        let _ = writeln!(
            s,
            "<li><a href=\"{}\">{}</a>: {n}</li>",
            list_path(l, None, 1),
            escape(l.title())
        );
    }
    s.push_str("</ul>\n");
    if let Some(cf) = &r.confusion {
        let _ = write!(
            s,
            "<h2>Against ground truth ({})</h2>\n<p>The verifier judged {} labelled masks with a ground-truth majority; it got <span class=\"wrong\">{}</span> wrong (removed a correct label or kept a wrong one); such masks are flagged in the lists.</p>\n<p>Confusion of the exported labels (pixels, rows: ground truth, normalised per row):</p>\n{}\n",
            escape(&cf.dataset),
            cf.judged,
            cf.verifier_wrong,
            super::assets::confusion_svg(&cf.classes, &cf.counts)
        );
    }
    s.push_str("<h2>Per class</h2>\n<table id=\"per-class\" class=\"sortable\"><thead><tr>");
    for (i, (h, num)) in [
        ("class", false),
        ("verified", true),
        ("kept", true),
        ("removed", true),
        ("removal rate", true),
        ("unparsed/failed", true),
        ("unlabelled, second-best here", true),
        ("pixel share", true),
    ]
    .iter()
    .enumerate()
    {
        let _ = write!(
            s,
            "<th data-col=\"{i}\" data-sort=\"{}\">{h}</th>",
            if *num { "num" } else { "text" }
        );
    }
    s.push_str("</tr></thead><tbody>\n");
    for (name, row) in &r.per_class {
        let rate = if row.verified > 0 { row.removed as f64 / row.verified as f64 } else { 0.0 };
        let _ = writeln!(
            s,
            "<tr><td><a href=\"{}\">{}</a></td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\" data-key=\"{rate:.6}\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\" data-key=\"{:.6}\">{:.2}%</td></tr>",
            list_path(List::Removed, Some(name), 1),
            escape(name),
            row.verified,
            row.kept,
            row.removed,
            pct(row.removed, row.verified),
            row.problems,
            row.unlabelled_near,
            row.pixel_share,
            100.0 * row.pixel_share
        );
    }
    s.push_str("</tbody></table>\n");
    s.push_str(&tail(""));
    s
}

/// What consensus did with a mask, under its verdict: the decision, the class after, the top
/// votes and a shared verdict.
fn consensus_note(c: &crate::audit::collect::ConsensusCell) -> String {
    let after = c.after.as_deref().map_or("unlabelled".to_string(), escape);
    let votes: Vec<String> =
        c.votes.iter().take(3).map(|(k, n)| format!("{} {n}", escape(k))).collect();
    let mut note =
        format!("<br><small class=\"consensus\">consensus: {} → {after}", escape(&c.decision));
    if !votes.is_empty() {
        let _ = write!(note, " · votes: {}", votes.join(", "));
    }
    if let Some(sh) = &c.shared {
        let _ = write!(note, " · {}", escape(sh));
    }
    note.push_str("</small>");
    note
}

/// One row of a mask table; `up` leads from the page to the report folder.
fn mask_row(s: &mut String, m: &MaskRow, up: &str) {
    let label = m.label.as_deref().unwrap_or("");
    let verdict = m.verdict.as_deref().unwrap_or("");
    let _ = write!(
        s,
        "<tr data-item=\"{}\" data-mask=\"{}\" data-masks=\"{}\" data-label=\"{}\" data-verdict=\"{}\" data-list=\"{}\">",
        escape(&m.item),
        m.mask,
        escape(&m.masks),
        escape(label),
        escape(verdict),
        m.list.name()
    );
    let _ = write!(
        s,
        "<td><a href=\"{up}pano/{}.html#m{}\"><img class=\"crop\" loading=\"lazy\" alt=\"mask {}\" src=\"{up}{}\"></a></td>",
        slug(&m.item),
        m.mask,
        m.mask,
        escape(&m.crop)
    );
    let _ = write!(
        s,
        "<td>{}<br><small>{} · mask {}</small></td>",
        if label.is_empty() { "<i>no class</i>".to_string() } else { escape(label) },
        escape(&m.item),
        m.mask
    );
    let _ = write!(
        s,
        "<td class=\"verdict-{v}\">{v}{}{}</td>",
        if m.removed { " (removed)" } else { "" },
        m.consensus.as_ref().map_or(String::new(), consensus_note),
        v = escape(verdict)
    );
    let mut reply = m.reply.clone();
    if let Some(e) = &m.error {
        reply.push_str(&format!("\n[error] {e}"));
    }
    let _ = write!(s, "<td><pre>{}</pre></td>", escape(&reply));
    let second =
        m.second.as_ref().map_or("-".to_string(), |(c, v)| format!("{} ({v:.2})", escape(c)));
    let _ = write!(
        s,
        "<td class=\"num\" data-key=\"{}\">{}<br><small>IoU {:.3}<br>2nd: {}</small></td>",
        m.area, m.area, m.best_iou, second
    );
    let gt = match (&m.gt, m.verifier_wrong) {
        (Some(g), Some(true)) => {
            format!("{} <span class=\"wrong\">verifier wrong</span>", escape(g))
        }
        (Some(g), _) => escape(g),
        (None, _) => "-".into(),
    };
    let _ = write!(s, "<td>{gt}</td>");
    s.push_str("<td class=\"decide\">");
    if m.label.is_some() {
        s.push_str("<button class=\"act-remove\">remove</button><button class=\"act-restore\">restore</button>");
    }
    s.push_str("<input class=\"relabel\" list=\"classes\" placeholder=\"class…\"><button class=\"act-relabel\">relabel</button><span class=\"decision\"></span></td></tr>\n");
}

const MASK_HEADER: &str = "<thead><tr><th>crop</th><th>label</th><th>verdict</th><th>reply</th><th data-col=\"4\" data-sort=\"num\">area · match</th><th>ground truth</th><th>decision</th></tr></thead>";

/// A page of a mask list: `rows` is the whole list (of one class or all), shown from
/// `page` (1-based) in pages of `size`; `classes` the classes this list has, for the filter.
pub fn list_page(
    c: &Ctx<'_>,
    list: List,
    class: Option<&str>,
    rows: &[&MaskRow],
    page: usize,
    size: usize,
    classes: &[String],
) -> String {
    let up = "../../../";
    let pages = rows.len().div_ceil(size).max(1);
    let title = match class {
        Some(cl) => format!("{} — {cl}", list.title()),
        None => list.title().to_string(),
    };
    let mut s = head(c, up, &format!("curate audit: {title}"));
    let _ = writeln!(s, "<h1>{}</h1>", escape(&title));
    s.push_str("<nav id=\"tabs\">");
    for l in List::ALL {
        let cls = if l == list { " class=\"here\"" } else { "" };
        let target = if l == List::Unlabelled { None } else { class };
        let _ =
            write!(s, "<a{cls} href=\"{up}{}\">{}</a>", list_path(l, target, 1), escape(l.title()));
    }
    s.push_str("</nav>\n");
    if list != List::Unlabelled {
        s.push_str("<p>class: <select id=\"f-class\">");
        let all = format!("{up}{}", list_path(list, None, 1));
        let _ = write!(
            s,
            "<option value=\"{all}\"{}>all classes</option>",
            if class.is_none() { " selected" } else { "" }
        );
        for cl in classes {
            let _ = write!(
                s,
                "<option value=\"{up}{}\"{}>{}</option>",
                list_path(list, Some(cl), 1),
                if class == Some(cl.as_str()) { " selected" } else { "" },
                escape(cl)
            );
        }
        s.push_str("</select></p>\n");
    }
    let start = (page - 1) * size;
    let end = (start + size).min(rows.len());
    let _ = writeln!(
        s,
        "<p>masks {}–{} of <span id=\"total\">{}</span> · page <span id=\"page\">{page}</span> of {pages}</p>",
        if rows.is_empty() { 0 } else { start + 1 },
        end,
        rows.len()
    );
    let pager = |s: &mut String| {
        s.push_str("<nav class=\"pager\">");
        if page > 1 {
            let _ = write!(s, "<a class=\"prev\" href=\"{}.html\">previous</a>", page - 1);
        }
        if page < pages {
            let _ = write!(s, "<a class=\"next\" href=\"{}.html\">next</a>", page + 1);
        }
        s.push_str("</nav>\n");
    };
    pager(&mut s);
    let _ = writeln!(s, "<table id=\"masks\" class=\"sortable\">{MASK_HEADER}<tbody>");
    for m in &rows[start..end] {
        mask_row(&mut s, m, up);
    }
    s.push_str("</tbody></table>\n");
    pager(&mut s);
    s.push_str(&tail(up));
    s
}

/// A panorama's page: the label maps over the panorama side by side, every mask's outline,
/// the table of its listed masks.
pub fn panorama_page(
    c: &Ctx<'_>,
    p: &Panorama,
    rows: &[MaskRow],
    colors: &dyn Fn(u32) -> [u8; 3],
) -> String {
    let up = "../";
    let page_dir: PathBuf = c.root.join("pano");
    let mut s = head(c, up, &format!("curate audit: {}", p.item));
    s.push_str(&super::assets::class_filter(&(0..255).map(colors).collect::<Vec<_>>()));
    let _ = write!(
        s,
        "<h1>{}</h1>\n<p><a href=\"{}\">source image</a> · <a href=\"{}\">work folder</a></p>\n<div class=\"panels\">",
        escape(&p.item),
        escape(&file_url(&p.source)),
        escape(&file_url(&p.work_dir))
    );
    let src = file_url(&p.source);
    for (name, map) in &p.maps {
        let _ = write!(
            s,
            "<figure class=\"map-{n}\"><figcaption>{n}</figcaption><div class=\"stack\"><img src=\"{}\" alt=\"panorama\"><img class=\"labels\" style=\"filter:url(#classes)\" src=\"{}\" alt=\"{n} labels\"></div></figure>",
            escape(&src),
            escape(&href(&page_dir, map)),
            n = escape(name)
        );
    }
    let [w, h] = p.size;
    let _ = write!(
        s,
        "<figure class=\"outlines\"><figcaption>masks (dashed red: removed; dotted white: unlabelled)</figcaption><div class=\"stack\"><img src=\"{}\" alt=\"panorama\"><svg viewBox=\"0 0 {w} {h}\" preserveAspectRatio=\"none\">",
        escape(&src)
    );
    for m in &p.masks {
        let class = match (&m.label, m.removed) {
            (None, _) => "unlabelled",
            (Some(_), true) => "removed",
            (Some(_), false) => "kept",
        };
        let [r, g, b] = m.label_id.map_or([255, 255, 255], colors);
        let _ = write!(
            s,
            "<path id=\"m{}\" class=\"{class}\" stroke=\"rgb({r},{g},{b})\" d=\"{}\"><title>mask {}: {} {}</title></path>",
            m.mask,
            m.path,
            m.mask,
            escape(m.label.as_deref().unwrap_or("(no class)")),
            escape(m.verdict.as_deref().unwrap_or(""))
        );
    }
    s.push_str("</svg></div></figure></div>\n<h2>Masks</h2>\n");
    let _ = writeln!(s, "<table id=\"masks\" class=\"sortable\">{MASK_HEADER}<tbody>");
    for m in rows {
        mask_row(&mut s, m, up);
    }
    s.push_str("</tbody></table>\n");
    s.push_str(&tail(up));
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn relative_links_climb_and_encode() {
        let from = Path::new("/out/audit/pano");
        assert_eq!(href(from, Path::new("/out/work/a b/x.png")), "../../work/a%20b/x.png");
        assert_eq!(file_url(Path::new("/data/r#1/p.jpg")), "file:///data/r%231/p.jpg");
    }
}
