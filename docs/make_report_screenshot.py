"""Regenerate docs/report.png, the README's screenshot of the statistics report.

    rotr-data build --out data/sample            # the default 1 h sample world (or any built dataset)
    python docs/make_report_screenshot.py data/sample

Renders DIR/stats/report.html in headless Chromium (Debian's ``chromium`` package) at 1280 px wide, keeps the
top of the page (summary, warnings, funnel, the first plots) and writes it 960 px wide, palette-quantized so
the PNG stays small.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from PIL import Image

BROWSERS = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset_dir", type=Path)
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "report.png")
    ap.add_argument("--height", type=int, default=2300, help="Page height to keep (px at 1280 wide).")
    ap.add_argument("--width", type=int, default=960, help="Width of the written PNG (px).")
    a = ap.parse_args()
    page = a.dataset_dir / "stats" / "report.html"
    if not page.is_file():
        print(f"error: {page}: no report (run `rotr-data build --out {a.dataset_dir}` first)", file=sys.stderr)
        return 2
    exe = os.environ.get("ROTR_CHROMIUM") or next((p for p in map(shutil.which, BROWSERS) if p), None)
    if exe is None:
        print("error: no Chromium on PATH (apt-get install chromium)", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        shot = Path(tmp) / "page.png"
        args = [exe, "--headless=new", "--disable-gpu", "--hide-scrollbars", f"--user-data-dir={tmp}/profile",
                f"--window-size=1280,{a.height}", f"--screenshot={shot}", page.resolve().as_uri()]
        if hasattr(os, "geteuid") and os.geteuid() == 0:
            args.insert(1, "--no-sandbox")
        subprocess.run(args, check=True, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                       stderr=subprocess.DEVNULL, timeout=120)
        img = Image.open(shot).convert("RGB")
    img = img.resize((a.width, round(img.height * a.width / img.width)), Image.LANCZOS)
    img.quantize(colors=256, method=Image.Quantize.FASTOCTREE).save(a.out, optimize=True)
    print(f"wrote {a.out} ({a.out.stat().st_size / 1024:.0f} KB, {img.width}x{img.height} px)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
