#!/usr/bin/env python3
"""A `curate pack --format label-studio` read and edited with Label Studio's own converter
package (PyPI `label-studio-converter`, its `brush.py`: `decode_rle`, `encode_rle`,
`mask2rle`), none of curate's code. Test equipment for tests/cli/label_studio.rs; prints one
JSON line.

  check PACK  Every task of tasks.json: `data.image` is `/data/local-files/?d=<path>` and
              Label Studio's local-files view would serve it with LOCAL_FILES_DOCUMENT_ROOT =
              PACK (label_studio/io_storages/localfiles/views.py: the path normalised,
              joined to the root, inside a Local Files storage at PACK/images) and it is an
              image of the labels' size; one prediction whose results are `brushlabels`
              with from_name `tag`, to_name `image`, `format: "rle"`, the image's
              original_width/height; each RLE decoded by the converter's `decode_rle`
              (reshaped [height, width, 4] as its `decode_from_annotation` does) has all
              four channels equal and values 0 or 255; the regions are disjoint, and painted
              with their label's class id they equal labels/<name>.png pixel for pixel
              (255 where no region is). labeling-config.xml: <Image name="image"
              value="$image">, <BrushLabels name="tag" toName="image"> with one <Label> per
              class of classes.json, in order, `background` = the class colour.
  edit PACK ITEM LABEL X0 Y0 X1 Y1 OUT
              A Label Studio JSON export of the pack, as a person would make it: ITEM's task
              gets an annotation made from its prediction, with the box [X0, X1) x [Y0, Y1)
              erased from every region it touches (re-encoded with the converter's
              `mask2rle`) and a new LABEL region of the box (`mask2rle`) appended; the next
              task gets its prediction submitted unchanged; the others none. Written to OUT.

usage: label_studio.py check PACK | edit PACK ITEM LABEL X0 Y0 X1 Y1 OUT
"""

import contextlib
import io
import json
import os
import posixpath
import sys
import urllib.parse
import xml.etree.ElementTree as ET

import numpy as np
from PIL import Image

# The package's __init__ imports its converter, which needs pandas, nltk, ujson...; brush.py
# needs numpy and Pillow only. The import error it prints is not ours.
with contextlib.redirect_stdout(io.StringIO()):
    from label_studio_converter import brush


# The readers' own verdict line ({"ok": false, "error": ...} and exit 1); this script's folder
# is on sys.path when it runs.
from pack_readers import check, fail  # noqa: E402


def alpha_of(result):
    h, w = result["original_height"], result["original_width"]
    img = np.reshape(brush.decode_rle(result["value"]["rle"]), [h, w, 4])
    return img


def check_pack(root):
    classes = json.load(open(os.path.join(root, "classes.json")))
    ids = {c["name"]: c["id"] for c in classes}
    cfg = ET.parse(os.path.join(root, "labeling-config.xml")).getroot()
    check(cfg.tag == "View", "labeling-config.xml: no <View>")
    image = cfg.find("Image")
    check(image is not None and image.get("name") == "image" and image.get("value") == "$image", "no <Image name=image value=$image>")
    tag = cfg.find("BrushLabels")
    check(tag is not None and tag.get("name") == "tag" and tag.get("toName") == "image", "no <BrushLabels name=tag toName=image>")
    labels = [(l.get("value"), l.get("background")) for l in tag.findall("Label")]
    want = [(c["name"], "#%02x%02x%02x" % tuple(c["color"])) for c in classes]
    check(labels == want, "the config's labels are not classes.json's names and colours")
    tasks = json.load(open(os.path.join(root, "tasks.json")))
    check(tasks, "tasks.json holds no task")
    manifest = [json.loads(l) for l in open(os.path.join(root, "manifest.jsonl"))]
    check(sorted(t["data"]["curate_item"] for t in tasks) == sorted(m["name"] for m in manifest), "tasks != manifest items")
    document_root = os.path.abspath(root)
    storage = os.path.join(document_root, "images")
    regions = 0
    for t in tasks:
        d = t["data"]
        url = d["image"]
        check(url.startswith("/data/local-files/?"), f"{url}: not a local-files URL")
        q = urllib.parse.parse_qs(urllib.parse.urlsplit(url).query)
        check(list(q) == ["d"], f"{url}: the query must be d=")
        rel = posixpath.normpath(q["d"][0]).lstrip("/")
        full = os.path.join(document_root, rel)
        check(os.path.isfile(full), f"{url}: Label Studio would not find {full}")
        check(os.path.dirname(full).startswith(storage), f"{url}: not inside the storage {storage}")
        label = np.asarray(Image.open(os.path.join(root, "labels", d["curate_item"] + ".png")))
        h, w = label.shape
        check(Image.open(full).size == (w, h), f"{url}: image size differs from the labels")
        (pred,) = t["predictions"]
        got = np.full((h, w), 255, dtype=np.int64)
        for r in pred["result"]:
            check(r["type"] == "brushlabels" and r["from_name"] == "tag" and r["to_name"] == "image", f"result {r['id']}: type/from/to")
            check(r["value"]["format"] == "rle", "value.format is not rle")
            check((r["original_width"], r["original_height"]) == (w, h), f"result {r['id']}: original size")
            img = alpha_of(r)
            check(all(np.array_equal(img[:, :, c], img[:, :, 3]) for c in range(3)), "channels differ")
            check(set(np.unique(img).tolist()) <= {0, 255}, "values other than 0 and 255")
            m = img[:, :, 3] > 0
            check(m.any(), f"result {r['id']}: an empty region")
            check((got[m] == 255).all(), f"result {r['id']}: overlaps another region")
            (name,) = r["value"]["brushlabels"]
            got[m] = ids[name]
            regions += 1
        bad = int((got != label).sum())
        check(bad == 0, f"{d['curate_item']}: the decoded regions differ from the label PNG at {bad} pixels")
    print(json.dumps({"ok": True, "tasks": len(tasks), "regions": regions}))


def edit(root, item, label, x0, y0, x1, y1, out):
    x0, y0, x1, y1 = int(x0), int(y0), int(x1), int(y1)
    tasks = json.load(open(os.path.join(root, "tasks.json")))
    export = []
    target = [i for i, t in enumerate(tasks) if t["data"]["curate_item"] == item]
    check(len(target) == 1, f"{item}: not one task")
    for n, t in enumerate(tasks):
        task = {"id": 100 + n, "data": t["data"], "annotations": [], "predictions": t["predictions"]}
        result = [dict(r) for r in t["predictions"][0]["result"]]
        if n == target[0]:
            h, w = result[0]["original_height"], result[0]["original_width"]
            edited = []
            for r in result:
                m = alpha_of(r)[:, :, 3]
                if m[y0:y1, x0:x1].any():
                    m = m.copy()
                    m[y0:y1, x0:x1] = 0
                    if not m.any():
                        continue
                    r = dict(r, value=dict(r["value"], rle=brush.mask2rle(m.astype(np.uint8))))
                edited.append(r)
            box = np.zeros((h, w), dtype=np.uint8)
            box[y0:y1, x0:x1] = 255
            edited.append({"id": "edit1", "type": "brushlabels", "from_name": "tag", "to_name": "image",
                           "original_width": w, "original_height": h, "image_rotation": 0,
                           "value": {"format": "rle", "rle": brush.mask2rle(box), "brushlabels": [label]}})
            task["annotations"] = [{"id": 1, "was_cancelled": False, "result": edited}]
        elif n == (target[0] + 1) % len(tasks):
            task["annotations"] = [{"id": 2, "was_cancelled": False, "result": result}]
        export.append(task)
    with open(out, "w") as f:
        json.dump(export, f)
    print(json.dumps({"ok": True, "tasks": len(export)}))


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "check":
        check_pack(sys.argv[2])
    elif len(sys.argv) == 10 and sys.argv[1] == "edit":
        edit(*sys.argv[2:])
    else:
        sys.exit(__doc__)
