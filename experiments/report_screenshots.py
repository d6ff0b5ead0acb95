"""Screenshots of report.html for the documentation (docs/figures/report_<kind>.png).

    python experiments/report_screenshots.py RESULTS_DIR [RESULTS_DIR ...] [--out docs/figures]

Each RESULTS_DIR is a folder a study command wrote (its report.html is rewritten first, from
the folder's files, so the picture shows the current template).  The screenshot is the top of
the page as a laptop shows it (1200 x 1500 CSS pixels): the question, the answer, the warnings,
the key numbers.  Needs Chromium (Debian's `chromium`, or RZEPPA_CHROMIUM=path) and
playwright (the test extra).
"""

from __future__ import annotations

import argparse
import os
import shutil
from pathlib import Path

from rzeppa_jax.htmlreport import load_folder, write_report


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folders", nargs="+", type=Path)
    ap.add_argument("--out", type=Path, default=Path("docs/figures"))
    ap.add_argument("--height", type=int, default=1500, help="CSS pixels of the page shown")
    args = ap.parse_args(argv)
    chromium = os.environ.get("RZEPPA_CHROMIUM") or shutil.which("chromium")
    if chromium is None:
        raise SystemExit("no Chromium found: apt-get install chromium, or set RZEPPA_CHROMIUM")
    from playwright.sync_api import sync_playwright

    args.out.mkdir(parents=True, exist_ok=True)
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium, args=["--no-sandbox"])
        page = browser.new_page(viewport={"width": 1200, "height": args.height})
        for folder in args.folders:
            kind = load_folder(folder)[0]
            html = write_report(folder)
            page.goto(html.resolve().as_uri(), wait_until="load")
            target = args.out / f"report_{kind}.png"
            page.screenshot(path=str(target))
            print(f"{folder} ({kind}) -> {target}")
        browser.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
