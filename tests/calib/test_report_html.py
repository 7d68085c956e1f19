"""report.html: one self-contained page, opened in a real headless browser (Debian's
Chromium; .ci/run installs it)."""

from __future__ import annotations

import base64
import html
import json
import re
import shutil
import subprocess

import pytest

from spfinger.calib.datasets import load_dataset
from spfinger.calib.pipeline import CalibrationOptions, calibrate
from spfinger.calib.report import write_report
from spfinger.datasets import shipped_dataset
from spfinger.kinematics import nominal_params
from spfinger.kinematics.params import PARAM_NAMES

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    nominal = nominal_params()
    data = load_dataset(shipped_dataset("static_3d.csv"), limits=nominal.limits)
    result = calibrate([data], nominal, CalibrationOptions(folds=3))
    out = tmp_path_factory.mktemp("report")
    write_report(result, out)
    return out / "report.html", result


def test_the_page_is_self_contained_and_holds_the_numbers(report):
    page, result = report
    text = page.read_text()
    # nothing fetched: no external src/href, every image inline and a real PNG
    assert not re.search(r'(src|href)="(?!data:)', text)
    images = re.findall(r'src="data:image/png;base64,([^"]+)"', text)
    assert len(images) >= 4
    for b64 in images:
        assert base64.b64decode(b64)[:8] == b"\x89PNG\r\n\x1a\n"
    s = result.summary
    assert f"{s['train']['calibrated']['rms']:.3f}" in text
    assert f"{s['crossval']['heldout']['calibrated']['rms']:.3f}" in text
    assert "Simulated data (static_3d.csv" in text      # the shipped data are simulated
    for name in PARAM_NAMES:
        assert f'<td class="name">{name}</td>' in text


@pytest.mark.skipif(CHROMIUM is None, reason="needs Debian's chromium (.ci/run installs it)")
def test_chromium_renders_every_section_table_and_plot(report, tmp_path):
    page, result = report
    probe = """<script>
window.addEventListener('load', () => {
  const out = document.createElement('pre'); out.id = 'probe';
  out.textContent = JSON.stringify({
    imgs: [...document.images].map(i => [i.naturalWidth, i.naturalHeight]),
    params: document.querySelectorAll('h2 + table tbody tr').length,
    rows: [...document.querySelectorAll('table')].map(t => t.rows.length),
    h2: [...document.querySelectorAll('h2')].map(h => h.textContent),
    warnings: document.querySelectorAll('.warn li').length});
  document.body.appendChild(out);
});
</script>"""
    probed = tmp_path / "probe.html"
    probed.write_text(page.read_text().replace("</body>", probe + "</body>"))
    run = subprocess.run(
        [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
         "--no-first-run", "--disable-background-networking", "--disable-component-update",
         "--disable-sync", f"--user-data-dir={tmp_path / 'profile'}",
         "--virtual-time-budget=5000", "--dump-dom", probed.as_uri()],
        capture_output=True, text=True, timeout=120)
    found = re.search(r'<pre id="probe">(.*?)</pre>', run.stdout, re.S)
    assert found, run.stderr[-400:]
    got = json.loads(html.unescape(found.group(1)))
    assert got["h2"] == ["Residuals", "Warnings", "What the data determined", "Parameters",
                         "Noise and outliers", "Plots", "Summary as the command printed it"]
    # every plot decoded by the browser at the size matplotlib wrote it
    assert len(got["imgs"]) >= 4 and all(w >= 300 and h >= 300 for w, h in got["imgs"])
    assert 1 + len(PARAM_NAMES) in got["rows"]          # the parameter table, header + 51
    assert got["rows"][0] == 4                           # nominal, registration, calibrated
    assert got["warnings"] == len(result.summary["fit"].get("warnings", []))
