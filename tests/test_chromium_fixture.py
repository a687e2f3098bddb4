"""The ``chromium`` page check (tests/conftest.py) finds each fault it looks for, and only it."""

from __future__ import annotations

import base64
import io

import matplotlib.pyplot as plt
import numpy as np
import pytest

_PNG = io.BytesIO()
plt.imsave(_PNG, np.zeros((2, 3)), format="png")  # 3 px wide, 2 px high
CLEAN = f"""<!doctype html><html><head><meta charset="utf-8"><title>t</title></head><body>
<h2>Small</h2><table><tr><th>a</th><td>1</td></tr></table>
<img alt="dot" src="data:image/png;base64,{base64.b64encode(_PNG.getvalue()).decode()}">
</body></html>"""

FAULTS = {
    "console": ("<script>console.error('boom')</script>", "console: boom"),
    "exception": ("<script>null.x</script>", "console: TypeError"),
    "wide_table": (
        '<h2>Wide</h2><table><tr><td style="min-width:3000px">x</td></tr></table>',
        "table under 'Wide': ",
    ),
    "scrolls": (
        '<div style="overflow-x:auto"><p style="width:3000px">long</p></div>',
        "<div> scrolls sideways",
    ),
    "broken_image": ('<img alt="missing" src="no-such-file.png">', "image not loaded"),
    "web": ('<img alt="web" src="https://example.org/a.png">', "loads from outside the page"),
}


@pytest.mark.browser
def test_a_clean_page_has_no_problems(tmp_path, chromium):
    page = tmp_path / "clean.html"
    page.write_text(CLEAN)
    shown = chromium(page)
    assert shown.viewport_px <= 1400 and len(shown.tables) == len(shown.images) == 1
    assert (shown.images[0]["width"], shown.images[0]["height"]) == (3, 2)
    assert shown.problems() == []


@pytest.mark.browser
@pytest.mark.parametrize("fault", FAULTS)
def test_each_fault_is_found(tmp_path, chromium, fault):
    html, expected = FAULTS[fault]
    page = tmp_path / f"{fault}.html"
    page.write_text(CLEAN.replace("</body>", html + "</body>"))
    problems = chromium(page).problems()
    assert any(p.startswith(expected) for p in problems), problems
