"""The exported animation of the README's default run in a real browser (headless Chromium).

CI installs Debian's ``chromium`` and ``chromium-driver`` and sets ``PINFLEX_REQUIRE_BROWSER=1``, so
there a missing browser is a failure; elsewhere the test is skipped without one.
"""

from __future__ import annotations

import io as _io
import os
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from pinflex import assembly as asm
from pinflex import io
from pinflex import sim as sm
from pinflex import viz as vz

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
DRIVER = shutil.which("chromedriver")


def _driver():
    missing = [n for n, p in (("chromium", CHROMIUM), ("chromedriver", DRIVER)) if p is None]
    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.options import Options
        from selenium.webdriver.chrome.service import Service
    except ImportError:
        missing.append("selenium")
    if missing:
        if os.environ.get("PINFLEX_REQUIRE_BROWSER"):
            pytest.fail(f"browser test required but {', '.join(missing)} missing (see .ci/run)")
        pytest.skip(f"no {', '.join(missing)}")
    opts = Options()
    opts.binary_location = CHROMIUM
    for a in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--window-size=1000,700",
              "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist",
              "--host-resolver-rules=MAP * ~NOTFOUND"):  # fmt: skip
        opts.add_argument(a)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(service=Service(DRIVER), options=opts)


@pytest.fixture(scope="module")
def default_run_html(tmp_path_factory):
    """The README's default run (the folding wing, 1 s), recorded and exported."""
    system = asm.build_system(io.load_model(str(ROOT / "models" / "folding_wing_level.urdf")))
    rec = vz.FrameRecorder(system)
    res = sm.simulate(system, sm.SimulationOptions(), observer=rec)
    assert res.summary["stopped_because"] == "t_end reached"
    path = vz.export_html(rec.frames(), tmp_path_factory.mktemp("html") / "folding_wing.html", title="folding_wing")
    return path, res


def _png(driver) -> np.ndarray:
    import matplotlib.image as mpimg

    return mpimg.imread(_io.BytesIO(driver.get_screenshot_as_png()), format="png")[..., :3]


def test_default_run_animation_in_chromium(default_run_html):
    path, _ = default_run_html
    assert path.stat().st_size < 20e6  # the bound for the default run
    driver = _driver()
    try:
        driver.get(path.as_uri())
        for _ in range(100):
            if driver.execute_script("return !!(window.pinflex && window.pinflex.ready)"):
                break
            time.sleep(0.1)
        else:
            pytest.fail(f"the player did not start: {driver.get_log('browser')}")
        assert driver.execute_script("return window.pinflex.frames") == 201
        # compare the 3-D scene only: hide the controls and the legend (the time label changes with t)
        driver.execute_script(
            "for (const id of ['pf-bar', 'pf-legend']) document.getElementById(id).style.visibility = 'hidden'"
        )
        shots = {}
        for t in (0.0, 1.0):
            assert driver.execute_script(f"return window.pinflex.seek({t})") == pytest.approx(t)
            time.sleep(0.5)
            shots[t] = _png(driver)
        driver.execute_script("window.pinflex.setVisible(false)")
        time.sleep(0.5)
        empty = _png(driver)
        driver.execute_script("window.pinflex.setVisible(true)")
        requests = driver.execute_script("return performance.getEntriesByType('resource').map(e => e.name)")
        errors = [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]
    finally:
        driver.quit()
    assert requests == [], requests  # everything came from the file itself
    assert errors == [], errors
    a, b = shots[0.0], shots[1.0]
    assert a.std() > 0.05, "the canvas is blank"
    # the aircraft is drawn: hiding pinflex's objects changes a visible part of the picture
    drawn = np.abs(a - empty).max(axis=-1) > 0.1
    assert drawn.mean() > 0.003, drawn.mean()
    # and it moves: the folded wing at 1 s is not the flat wing at 0 s
    moved = np.abs(a - b).max(axis=-1) > 0.1
    assert moved.mean() > 0.002, moved.mean()
