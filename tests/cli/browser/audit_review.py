#!/usr/bin/env python3
"""Drives the audit report in a real browser (Selenium WebDriver with Debian's chromium and
chromium-driver): filters by class, pages through kept masks, marks one removed mask
restored, one kept mask removed and one unlabelled mask relabelled, saves the decisions
file, and checks that model text renders as text on every page type.

usage: audit_review.py REPORT_INDEX DOWNLOAD_DIR [SCREENSHOT_DIR]
Prints one JSON object: the decisions made ({"restore": [item, mask], ...}) and the saved
file's path. Test equipment for tests/cli/audit.rs; never part of curate.
"""
import json
import os
import sys
import time
import urllib.parse
from pathlib import Path

from selenium import webdriver
from selenium.webdriver.chrome.options import Options
from selenium.webdriver.chrome.service import Service
from selenium.webdriver.common.by import By
from selenium.webdriver.support.ui import Select, WebDriverWait

index, downloads = Path(sys.argv[1]), Path(sys.argv[2])
shots = Path(sys.argv[3]) if len(sys.argv) > 3 else None
root = index.parent
opts = Options()
for a in ["--headless=new", "--no-sandbox", "--disable-gpu", "--window-size=1400,1800",
          "--no-first-run", "--disable-background-networking", "--disable-component-update"]:
    opts.add_argument(a)
opts.binary_location = os.environ.get("CHROMIUM", "/usr/bin/chromium")
opts.add_experimental_option("prefs", {"download.default_directory": str(downloads),
                                       "download.prompt_for_download": False})
d = webdriver.Chrome(service=Service(os.environ.get("CHROMEDRIVER", "/usr/bin/chromedriver")), options=opts)
d.execute_cdp_cmd("Page.setDownloadBehavior", {"behavior": "allow", "downloadPath": str(downloads)})
wait = WebDriverWait(d, 20)


def fail(msg):
    d.quit()
    sys.exit(msg)


def load(url):
    d.get(url)
    wait.until(lambda drv: drv.execute_script("return document.body.dataset.ready") == "1")
    check_safe()


def check_safe():
    """The reply's markup stays text: no element from it, no handler ran, one script."""
    scripts = d.find_elements(By.TAG_NAME, "script")
    if len(scripts) != 1 or not scripts[0].get_attribute("src").endswith("assets/audit.js"):
        fail(f"{d.current_url}: scripts {[s.get_attribute('outerHTML')[:80] for s in scripts]}")
    if d.find_elements(By.CSS_SELECTOR, "[onerror], [onload], a[href^='javascript:' i]"):
        fail(f"{d.current_url}: an element with a handler or a javascript: link")
    if "pwned" in d.title or d.execute_script("return window.pwned === 1"):
        fail(f"{d.current_url}: model text ran")
    # Every image and link of the report leads to a file that is there (a report from a
    # relative --out once pointed at file:///W/work/...).
    urls = d.execute_script(
        "return Array.from(document.images).map(i => i.src)"
        ".concat(Array.from(document.links).map(a => a.href))")
    for u in urls:
        if u.startswith("file://"):
            p = Path(urllib.parse.unquote(urllib.parse.urlparse(u).path))
            if not p.exists():
                fail(f"{d.current_url}: {u} leads nowhere")


def shot(name):
    if shots:
        d.save_screenshot(str(shots / f"{name}.png"))


def rows():
    return d.find_elements(By.CSS_SELECTOR, "#masks tbody tr[data-mask]")


def key(tr):
    return [tr.get_attribute("data-item"), int(tr.get_attribute("data-mask"))]


load(index.as_uri())
shot("index")
d.execute_script("localStorage.clear()")
# Filter the removed masks by class, from the list page's class picker.
load((root / "lists/removed/_all/1.html").as_uri())
shot("removed")
everything = len(rows())
labels = sorted({tr.get_attribute("data-label") for tr in rows()})
target = labels[0]
pick = Select(d.find_element(By.ID, "f-class"))
pick.select_by_visible_text(target)
wait.until(lambda drv: "/_all/" not in drv.current_url)
wait.until(lambda drv: drv.execute_script("return document.body.dataset.ready") == "1")
check_safe()
filtered = rows()
if not filtered or any(tr.get_attribute("data-label") != target for tr in filtered):
    fail(f"class filter {target}: {[tr.get_attribute('data-label') for tr in filtered]}")
if len(labels) > 1 and len(filtered) >= everything:
    fail("the filter did not narrow the list")
# Restore one removed mask.
restored = key(filtered[0])
filtered[0].find_element(By.CSS_SELECTOR, "button.act-restore").click()
if "d-restore" not in filtered[0].get_attribute("class"):
    fail("restore not shown")
# Page through the kept masks; remove one on the second page.
load((root / "lists/kept/_all/1.html").as_uri())
first_page = [key(tr) for tr in rows()]
nxt = d.find_elements(By.CSS_SELECTOR, "nav.pager a.next")
if not nxt:
    fail("the kept list has one page only: the test needs audit.page_size below the sample")
nxt[0].click()
wait.until(lambda drv: drv.current_url.endswith("/2.html"))
wait.until(lambda drv: drv.execute_script("return document.body.dataset.ready") == "1")
check_safe()
shot("kept-page-2")
second_page = rows()
if not second_page or any(key(tr) in first_page for tr in second_page):
    fail("page 2 repeats page 1")
removed = key(second_page[0])
second_page[0].find_element(By.CSS_SELECTOR, "button.act-remove").click()
# Relabel one unlabelled mask as a chair.
load((root / "lists/unlabelled/_all/1.html").as_uri())
shot("unlabelled")
tr = rows()[0]
relabelled = key(tr)
box = tr.find_element(By.CSS_SELECTOR, "input.relabel")
box.send_keys("not a class")
tr.find_element(By.CSS_SELECTOR, "button.act-relabel").click()
if "d-relabel" in tr.get_attribute("class"):
    fail("a label outside the vocabulary was accepted")
box.clear()
box.send_keys("chair")
tr.find_element(By.CSS_SELECTOR, "button.act-relabel").click()
if "d-relabel" not in tr.get_attribute("class"):
    fail("relabel not shown")
# The panorama page of the relabelled mask shows the decision made elsewhere.
pano = root / "pano" / (relabelled[0].replace("/", "__") + ".html")
load(pano.as_uri())
shot("panorama")
mark = d.find_element(By.CSS_SELECTOR, f"tr[data-mask='{relabelled[1]}'] .decision").text
if "chair" not in mark:
    fail(f"the panorama page does not show the decision: {mark!r}")
count = d.find_element(By.ID, "decided").text
if count != "3":
    fail(f"decisions counted: {count}")
d.find_element(By.ID, "save").click()
saved = downloads / "curate-decisions.json"
for _ in range(100):
    if saved.exists() and saved.stat().st_size > 0:
        break
    time.sleep(0.1)
else:
    fail("the decisions file was not saved")
data = json.loads(saved.read_text())
got = sorted((x["action"], x["item"], x["mask"]) for x in data["decisions"])
want = sorted([("restore", *restored), ("remove", *removed), ("relabel", *relabelled)])
if got != want:
    fail(f"saved {got}, expected {want}")
d.quit()
print(json.dumps({"restore": restored, "remove": removed, "relabel": relabelled, "file": str(saved)}))
