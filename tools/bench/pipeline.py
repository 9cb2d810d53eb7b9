#!/usr/bin/env python3
"""Whole-pipeline benchmarks for docs/performance.md (issue 6).

Runs the real `curate` binary on copies of the shipped synthetic fixtures with the fixture
ONNX models and the loopback test VLM server, and reads every figure from the run records
`curate` writes (`OUT/runs/*.json`). Nothing here is estimated: each number printed is
measured by this script on the machine it runs on.

  throughput   images/s end to end, pipelined run vs. the stage-at-a-time alternative
               (one `curate run --only STAGE` over the whole folder per stage, the way a
               batch script would chain the models), with an artificial per-call model
               latency (CURATE_BENCH_MODEL_DELAY_MS) and VLM latency; model-stage idle
               fraction; CPU ms per image outside the models
  memory       peak RSS for 10 and for N (default 1,000) images, cheap settings
  noop         a no-op rerun over 10,000 finished items (fabricated by hard-linking the
               artifacts of a real finished run, see `fabricate`)
  pack         `curate pack --format hf --images link`, `--format coco-panoptic --images link`
               and `--format hf --shards parquet --images copy` over the same 10,000 fabricated
               finished items: wall time and peak RSS (GNU time's maximum resident set size),
               each twice; the parquet shards' names and sizes

  audit        `curate audit` over the same 10,000 fabricated finished items: wall time,
               peak RSS, report and index size, load time of pages in headless chromium

usage: tools/bench/pipeline.py [throughput|memory|noop|pack|audit|all] [--copies 10] [--delay-ms 30]
       [--cheap] [--vlm-latency-ms 200] [--memory-images 1000] [--noop-items 10000] [--keep DIR]

CURATE_BENCH_BIN (and CURATE_BENCH_VLM_BIN) point it at another build, e.g. a baseline, so a
before/after comparison runs the same script on the same machine in one session.
"""

import argparse
import json
import os
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
# CURATE_BENCH_BIN / CURATE_BENCH_VLM_BIN measure another build (a baseline) the same way.
BIN = Path(os.environ.get("CURATE_BENCH_BIN", ROOT / "target" / "release" / "curate"))
VLM_BIN = Path(os.environ.get("CURATE_BENCH_VLM_BIN", ROOT / "target" / "release" / "curate-test-vlm"))
FIXTURES = ROOT / "fixtures" / "synth"
CONFIG = ROOT / "configs" / "fixtures.toml"
CHEAP = ["--set", "sam3.points_per_side=8", "--set", "sam3.points_per_side_y=4"]


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Vlm:
    """The test VLM server (test equipment) on a free loopback port."""

    def __init__(self, latency_ms):
        self.port = free_port()
        self.proc = subprocess.Popen(
            [str(VLM_BIN), "--port", str(self.port), "--latency-ms", str(latency_ms)],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        for _ in range(100):
            try:
                socket.create_connection(("127.0.0.1", self.port), timeout=0.1).close()
                break
            except OSError:
                time.sleep(0.05)
        self.url = f"http://127.0.0.1:{self.port}/v1"

    def close(self):
        self.proc.send_signal(signal.SIGTERM)
        self.proc.wait()


def make_input(dst, n_images):
    """A synth dataset of `n_images` panoramas hard-linked from the 6 fixture panoramas:
    `scene_00000/` holds one copy of each, named `<fixture scene>_<fixture image>`."""
    originals = sorted(p.parent for p in FIXTURES.glob("*/*/rgb.jpg"))
    dst.mkdir(parents=True)
    shutil.copy(FIXTURES / "synth.json", dst / "synth.json")
    for i in range(n_images):
        src = originals[i % len(originals)]
        d = dst / f"scene_{i // len(originals):05d}" / f"{src.parent.name}_{src.name}"
        d.mkdir(parents=True)
        for f in src.iterdir():
            os.link(f, d / f.name)


def curate(args, env=None, check=True):
    e = dict(os.environ)
    e.update(env or {})
    t = time.perf_counter()
    p = subprocess.run([str(BIN), *args], env=e, capture_output=True, text=True)
    wall = time.perf_counter() - t
    if check and p.returncode != 0:
        sys.exit(f"curate {' '.join(args)} failed ({p.returncode}):\n{p.stderr[-3000:]}")
    return wall


def records(out):
    return [json.loads(p.read_text()) for p in sorted((out / "runs").glob("*.json"))]


def common(vlm):
    return ["--config", str(CONFIG), "--set", f"verify.base_url={vlm.url}", "--quiet"]


def throughput(tmp, a):
    n = a.copies * 6
    inp = tmp / "in-throughput"
    make_input(inp, n)
    vlm = Vlm(a.vlm_latency_ms)
    env = {"CURATE_BENCH_MODEL_DELAY_MS": str(a.delay_ms)}
    knobs = ["--set", "runtime.intra_threads=1", *(CHEAP if a.cheap else [])]
    try:
        out = tmp / "pipelined"
        wall = curate(["run", "--input", str(inp), "--out", str(out), *common(vlm), *knobs], env)
        rec = records(out)[-1]
        base = tmp / "staged"
        stage_walls = {}
        for stage in rec["stages"]:
            stage_walls[stage] = curate(
                ["run", "--input", str(inp), "--out", str(base), "--only", stage,
                 *common(vlm), *knobs], env)
    finally:
        vlm.close()
    same = subprocess.run(["diff", "-r", "-q", str(out / "labels"), str(base / "labels")],
                          capture_output=True).returncode == 0
    staged = sum(stage_walls.values())
    grid = "SAM3 grid 8×4 (--cheap)" if a.cheap else "SAM3 grid 24×12 (configs/fixtures.toml)"
    print(f"## throughput: {n} images, {grid}, model delay {a.delay_ms} ms/call, "
          f"VLM latency {a.vlm_latency_ms} ms, runtime.intra_threads=1")
    print(f"pipelined run      {wall:8.1f} s  {n / wall:6.2f} images/s")
    print(f"stage at a time    {staged:8.1f} s  {n / staged:6.2f} images/s  "
          + "  ".join(f"{k} {v:.1f}s" for k, v in stage_walls.items()))
    print(f"speed-up           {staged / wall:8.2f}x   labels identical: {same}")
    print("stage     workers  busy_ms  wait_ms  idle")
    for stage, t in rec["totals"].items():
        busy, wait = t["worker_busy_ms"], t["worker_wait_ms"]
        idle = wait / (busy + wait) if busy + wait else 0.0
        print(f"{stage:9} {t['workers']:7} {busy:8} {wait:8}  {idle:6.1%}")
    cpu, model_cpu = rec["process_cpu_ms"], rec["model_thread_cpu_ms"]
    print(f"process CPU {cpu} ms, inside model calls {model_cpu} ms → "
          f"outside the models {(cpu - model_cpu) / n:.0f} CPU ms/image")
    print(f"peak RSS {rec['peak_rss_kib'] / 1024:.0f} MiB")


def memory(tmp, a):
    vlm = Vlm(0)
    try:
        print(f"## memory: cheap settings ({' '.join(CHEAP[1::2])}), VLM latency 0")
        for n in (10, a.memory_images):
            inp = tmp / f"in-mem-{n}"
            make_input(inp, n)
            out = tmp / f"mem-{n}"
            wall = curate(["run", "--input", str(inp), "--out", str(out), *common(vlm), *CHEAP])
            rec = records(out)[-1]
            print(f"{n:6} images  {wall:7.1f} s  peak RSS {rec['peak_rss_kib'] / 1024:7.0f} MiB")
            shutil.rmtree(out)
            shutil.rmtree(inp)
    finally:
        vlm.close()


def fabricate(out, inp):
    """Turns `out`, a finished run over the first copy (`scene_00000`, the 6 fixture
    panoramas) of `inp`, into a finished work directory over every item of `inp`: each
    item's artifacts are hard links of its original's, and the records that name the item
    (`item.json`, `source.json`, the export record) are rewritten for it. The stage
    fingerprints are those of a real run because image bytes, configuration and models are
    the same."""
    count = 0
    for rgb in sorted(inp.glob("*/*/rgb.jpg")):
        d = rgb.parent
        scene, image = d.parent.name, d.name
        count += 1
        if scene == "scene_00000":
            continue
        src = out / "work" / "synth" / "scene_00000" / image
        dst = out / "work" / "synth" / scene / image
        shutil.copytree(src, dst, copy_function=os.link)

        def rewrite(name, edit):
            r = json.loads((src / name).read_text())
            edit(r)
            (dst / name).unlink()
            (dst / name).write_text(json.dumps(r, indent=2))

        rewrite("item.json", lambda r: r.update(
            scene_id=scene, rgb=str(rgb), gt_label=str(d / "semantic.png")))
        rewrite("source.json", lambda r: r.update(path=str(rgb)))
        old = f"labels/synth/scene_00000/{image}.png"
        new = f"labels/synth/{scene}/{image}.png"

        def relabel(r):
            r["stats"]["label"] = new
            r["outputs"] = {new: r["outputs"][old]}
            if "output_sizes" in r:
                r["output_sizes"] = {new: r["output_sizes"][old]}

        rewrite("export/stage.json", relabel)
        (out / new).parent.mkdir(parents=True, exist_ok=True)
        os.link(out / old, out / new)
    return count


def noop(tmp, a):
    inp = tmp / "in-noop"
    make_input(inp, a.noop_items)
    out = tmp / "noop"
    vlm = Vlm(0)
    try:
        # A real finished run over the first 6 items, then the other items fabricated.
        curate(["run", "--input", str(inp), "--out", str(out), "--filter", "synth/scene_00000/*",
                *common(vlm), *CHEAP])
        n = fabricate(out, inp)
        args = ["run", "--input", str(inp), "--out", str(out), *common(vlm), *CHEAP]
        walls = [curate(args) for _ in range(4)]
        rec = records(out)[-1]
        ran = {k: v["ran"] for k, v in rec["totals"].items()}
        skipped = {k: v["skipped"] for k, v in rec["totals"].items()}
        status_wall = curate(["status", "--out", str(out)])
    finally:
        vlm.close()
    if any(ran.values()) or rec["items"] != n:
        sys.exit(f"the rerun was not a no-op over {n} items: {rec['items']} items, ran {ran}")
    print(f"## no-op rerun over {n} finished items (ran nothing: skipped {skipped})")
    print(f"first (the manifest is rewritten for the fabricated items) {walls[0]:.2f} s, then "
          + ", ".join(f"{w:.2f}" for w in walls[1:])
          + f" s; median of the last three {statistics.median(walls[1:]):.2f} s")
    print(f"curate status over the same: {status_wall:.2f} s")


def fabricated_work(tmp, a, name):
    """A work directory of a.noop_items finished items (verified labels), fabricated."""
    inp = tmp / f"in-{name}"
    make_input(inp, a.noop_items)
    out = tmp / f"{name}-work"
    vlm = Vlm(0)
    try:
        curate(["run", "--input", str(inp), "--out", str(out), "--filter", "synth/scene_00000/*",
                *common(vlm), *CHEAP])
        n = fabricate(out, inp)
        # One run over everything so that config.toml and the manifest cover all items.
        curate(["run", "--input", str(inp), "--out", str(out), *common(vlm), *CHEAP])
    finally:
        vlm.close()
    return out, n


def pack(tmp, a):
    out, n = fabricated_work(tmp, a, "pack")
    results = []
    # (label, --format and its options); parquet embeds the bytes, so it copies (link is refused).
    variants = (("hf", ["--format", "hf", "--images", "link"]),
                ("coco-panoptic", ["--format", "coco-panoptic", "--images", "link"]),
                ("hf --shards parquet", ["--format", "hf", "--shards", "parquet", "--images", "copy"]))
    for label, opts in variants:
        to = tmp / f"pack-{label.replace(' ', '_')}"
        for _ in range(2):
            t = time.perf_counter()
            p = subprocess.run(["/usr/bin/time", "-f", "%M %e %U %S", str(BIN), "pack", "--out", str(out),
                                "--to", str(to), *opts],
                               capture_output=True, text=True)
            wall = time.perf_counter() - t
            if p.returncode != 0:
                sys.exit(f"curate pack failed ({p.returncode}):\n{p.stderr[-3000:]}")
            rss_kib, _, user, sys_s = p.stderr.strip().splitlines()[-1].split()
            results.append((label, wall, int(rss_kib), float(user) + float(sys_s)))
        lines = sum(1 for _ in open(to / "manifest.jsonl"))
        if lines != n:
            sys.exit(f"the {label} pack holds {lines} items, expected {n}")
        if "parquet" in label:
            shards = sorted((to / "data").glob("*.parquet"))
            sizes = [f.stat().st_size for f in shards]
            print(f"{label}: {len(shards)} shards ({', '.join(f.name for f in shards)}), "
                  f"largest {max(sizes) / 1e6:.1f} MB, total {sum(sizes) / 1e6:.1f} MB")
    print(f"## curate pack over {n} finished items (verified labels, 1024×512; load {os.getloadavg()[0]:.1f})")
    for label, wall, rss, cpu in results:
        print(f"{label}: wall {wall:.2f} s, CPU {cpu:.2f} s, peak RSS {rss / 1024:.0f} MiB")


def audit(tmp, a):
    out, n = fabricated_work(tmp, a, "audit")
    t = time.perf_counter()
    p = subprocess.run(["/usr/bin/time", "-f", "%M %e %U %S", str(BIN), "audit", "--out", str(out)],
                       capture_output=True, text=True)
    wall = time.perf_counter() - t
    if p.returncode != 0:
        sys.exit(f"curate audit failed ({p.returncode}):\n{p.stderr[-3000:]}")
    rss_kib = int(p.stderr.strip().splitlines()[-1].split()[0])
    report = out / "audit"
    files = [f for f in report.rglob("*") if f.is_file()]
    index = report / "index.html"
    lists = sorted((report / "lists").rglob("*.html"))
    print(f"## curate audit over {n} finished items")
    print(f"curate audit: wall {wall:.1f} s, peak RSS {rss_kib / 1024:.0f} MiB; report {len(files)} files, "
          f"{sum(f.stat().st_size for f in files) / 2**20:.0f} MiB; index.html {index.stat().st_size / 1024:.1f} KiB; "
          f"{len(lists)} list pages, the largest {max(f.stat().st_size for f in lists) / 1024:.1f} KiB")
    from selenium import webdriver
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service
    opts = Options()
    for arg in ["--headless=new", "--no-sandbox", "--disable-gpu", "--window-size=1400,1800"]:
        opts.add_argument(arg)
    opts.binary_location = os.environ.get("CHROMIUM", "/usr/bin/chromium")
    d = webdriver.Chrome(service=Service(os.environ.get("CHROMEDRIVER", "/usr/bin/chromedriver")), options=opts)
    try:
        pages = [("index.html", index)] + [(str(f.relative_to(report)), f) for f in lists[:1]]
        pano = sorted((report / "pano").glob("*.html"))[:1]
        pages += [(str(f.relative_to(report)), f) for f in pano]
        for name, f in pages:
            times = []
            for _ in range(3):
                d.get("about:blank")
                d.get(f.as_uri())
                ms = d.execute_script(
                    "const t = performance.getEntriesByType('navigation')[0]; return t.loadEventEnd - t.startTime;")
                times.append(ms)
            rows = d.execute_script("return document.querySelectorAll('tr').length;")
            print(f"headless chromium, {name}: load {statistics.median(times):.0f} ms (median of 3), {rows} table rows")
    finally:
        d.quit()


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("what", nargs="?", default="all",
                    choices=["throughput", "memory", "noop", "pack", "audit", "all"])
    ap.add_argument("--copies", type=int, default=10)
    ap.add_argument("--delay-ms", type=int, default=30)
    ap.add_argument("--vlm-latency-ms", type=int, default=200)
    ap.add_argument("--cheap", action="store_true",
                    help="throughput with the 8×4 SAM3 grid: model time is mostly the delay")
    ap.add_argument("--memory-images", type=int, default=1000)
    ap.add_argument("--noop-items", type=int, default=10000)
    ap.add_argument("--keep", type=Path, help="work here and keep it (default: a temp dir)")
    a = ap.parse_args()
    for b in (BIN, VLM_BIN):
        if not b.exists():
            sys.exit(f"{b} missing: cargo build --release -p curate -p testkit")
    tmp = a.keep or Path(tempfile.mkdtemp(prefix="curate-bench-"))
    tmp.mkdir(parents=True, exist_ok=True)
    print(f"# curate pipeline benchmarks, {time.strftime('%Y-%m-%d')}, "
          f"{os.cpu_count()} CPUs, {os.uname().machine}, in {tmp}")
    try:
        for what, f in (("throughput", throughput), ("memory", memory), ("noop", noop), ("pack", pack), ("audit", audit)):
            if a.what in (what, "all"):
                f(tmp, a)
                sys.stdout.flush()
    finally:
        if not a.keep:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
