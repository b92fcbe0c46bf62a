"""``doraemon report``'s page in headless Chromium with the network off: the checks the browser
test makes, and the README's screenshot ``docs/report.png``.

Example (from the repository root; needs chromium):

    .venv/bin/python docs/screenshots/report_page.py                  # writes docs/report.png
    .venv/bin/python docs/screenshots/report_page.py --page report.html --out shot.png

Without ``--page`` it records a small ablation (``doraemon record --grid
ablation.dorsal_stream=true,false``, 12 tiny episodes) into a temporary folder and
reports it grouped by ``ablation.dorsal_stream``. :func:`check` loads a page
with every host name unresolvable and reads back what the page drew: the
tables' rows, each plot's SVG (its element count and drawn size), each
thumbnail's load state, and every error or ``console.error`` the page raised.
It needs no Node: a copy of the page gets a checking script, and Chromium's
``--dump-dom`` prints the DOM after the scripts ran.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]

OFFLINE = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
           "--no-first-run", "--disable-extensions", "--disable-sync", "--hide-scrollbars",
           "--host-resolver-rules=MAP * ~NOTFOUND", "--enable-logging=stderr", "--v=0"]

# Runs first in the page: every error and console.error is kept for the report.
_HOOK = """<script>window.__errors=[];
window.addEventListener('error',function(e){window.__errors.push(String(e.message||e.type));},true);
document.addEventListener('securitypolicyviolation',function(e){
  window.__errors.push('CSP blocked '+e.blockedURI);});
(function(){var err=console.error;console.error=function(){
  window.__errors.push(Array.prototype.join.call(arguments,' '));err.apply(console,arguments);};})();
</script>"""

# Runs once the page has loaded (every image loaded or failed, the page's own scripts run):
# what the page drew, as JSON in a <pre>.
_CHECK = """<script>window.addEventListener('load',function(){
function rows(id){var t=document.getElementById(id);if(!t){return null;}
  return Array.prototype.map.call(t.tBodies[0].rows,function(r){
    return Array.prototype.map.call(r.cells,function(c){return c.textContent.trim();});});}
var out={errors:window.__errors,tables:{},plots:[],thumbs:[]};
document.querySelectorAll('table[id]').forEach(function(t){out.tables[t.id]=rows(t.id);});
document.querySelectorAll('figure.plot').forEach(function(f){var s=f.querySelector('svg');
  var b=s?s.getBoundingClientRect():{width:0,height:0};
  out.plots.push({id:f.id,elements:s?s.querySelectorAll('path,rect,line,polyline,text,use').length:0,
                  width:b.width,height:b.height});});
document.querySelectorAll('img').forEach(function(i){
  out.thumbs.push({alt:i.alt,complete:i.complete,width:i.naturalWidth,height:i.naturalHeight});});
var ep=document.getElementById('episodes');
if(ep){var head=ep.tHead.rows[0].cells,col=-1;
  for(var k=0;k<head.length;k++){if(head[k].textContent.trim()==='steps'){col=k;}}
  head[col].click();
  out.sorted_steps=Array.prototype.map.call(ep.tBodies[0].rows,function(r){
    return r.cells[col].getAttribute('data-v');});
  var f=document.getElementById('filter');f.value=ep.tBodies[0].rows[0].cells[1].textContent;
  f.dispatchEvent(new Event('input'));
  out.filtered=Array.prototype.filter.call(ep.tBodies[0].rows,function(r){
    return r.style.display!=='none';}).length;
  out.shown=document.getElementById('shown').textContent;}
var pre=document.createElement('pre');pre.id='__check';pre.textContent=JSON.stringify(out);
document.body.appendChild(pre);});</script>"""


def chromium() -> str | None:
    """The browser: $CHROMIUM if it names one that runs, else chromium on the PATH."""
    named = os.environ.get("CHROMIUM")
    if named:
        return shutil.which(named)
    return shutil.which("chromium") or shutil.which("chromium-browser")


def missing() -> str | None:
    """Why the page cannot be opened in a browser here, or None when it can."""
    return None if chromium() else "chromium is not installed (apt-get install chromium)"


def _browser(args: list[str], timeout: float) -> subprocess.CompletedProcess[str]:
    exe = chromium()
    if exe is None:
        raise RuntimeError(missing())
    with tempfile.TemporaryDirectory(prefix="chromium-") as profile:
        return subprocess.run([exe, *OFFLINE, f"--user-data-dir={profile}", *args],
                              capture_output=True, text=True, timeout=timeout, check=False)


def check(page: Path, *, timeout: float = 120) -> dict[str, Any]:
    """Open ``page`` offline and report what it drew (see the module's docstring); the
    browser's own console lines that report an error are added to ``errors``."""
    text = page.read_text(encoding="utf-8")
    head = text.index("<head>") + len("<head>")
    tail = text.rindex("</body>")
    probe = text[:head] + _HOOK + text[head:tail] + _CHECK + text[tail:]
    with tempfile.TemporaryDirectory(prefix="report-check-") as tmp:
        copy = Path(tmp) / page.name
        copy.write_text(probe, encoding="utf-8")
        res = _browser(["--virtual-time-budget=5000", "--dump-dom", copy.as_uri()], timeout)
    m = re.search(r'<pre id="__check">(.*?)</pre>', res.stdout, re.S)
    if m is None:
        raise RuntimeError(f"the page's check did not run: {res.stderr[-2000:]}")
    import html

    out: dict[str, Any] = json.loads(html.unescape(m[1]))
    out["errors"] += [line for line in res.stderr.splitlines()
                      if "CONSOLE" in line and ("Uncaught" in line or "Error" in line
                                                or "Refused" in line)]
    return out


def shoot(page: Path, png: Path, *, width: int = 1280, height: int = 1400,
          timeout: float = 120) -> Path:
    """A screenshot of the top of ``page`` (network off)."""
    png.parent.mkdir(parents=True, exist_ok=True)
    res = _browser([f"--window-size={width},{height}", f"--screenshot={png}",
                    "--virtual-time-budget=3000", page.resolve().as_uri()], timeout)
    if not png.exists():
        raise RuntimeError(f"no screenshot: {res.stderr[-2000:]}")
    return png


def _doraemon(*args: str) -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    subprocess.run([sys.executable, "-m", "doraemon_replay.cli.main", *args], check=True,
                   env=env, cwd=ROOT)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--page", type=Path, default=None, help="an existing report to shoot")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "report.png")
    args = ap.parse_args(argv)
    if missing():
        print(missing(), file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="report-figure-") as tmp:
        page = args.page
        if page is None:
            logs = Path(tmp) / "ablation"
            _doraemon("record", "--house-seeds", "1-6", "--episodes", "1", "--out", str(logs),
                      "--grid", "ablation.dorsal_stream=true,false", "--set", "sim.width=320",
                      "--set", "sim.height=180", "--max-steps", "20")
            page = Path(tmp) / "report.html"
            _doraemon("report", str(logs), "--by", "ablation.dorsal_stream", "--action-changes",
                      "--title", "doraemon report: dorsal stream ablation", "--out", str(page))
        shoot(page, args.out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
