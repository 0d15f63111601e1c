"""Headless Chromium from the system packages, driven by Selenium with the system chromedriver.

`.ci/run` installs both (apt: chromium, chromium-driver); where they are missing the tests that
need them fail with a message saying so, never skip.
"""

from __future__ import annotations

import contextlib
import shutil
import time

CHROMIUM = ("chromium", "chromium-browser", "google-chrome")
PAGE_DATA = """
const doc = window.Bokeh && Bokeh.documents && Bokeh.documents[0];
return arguments[0].map(name => {
  const model = doc && doc.get_model_by_name(name);
  if (!model) return null;
  const data = model.data;
  const out = {};
  for (const key of Object.keys(data)) out[key] = Array.from(data[key], v => (v && v.length !== undefined && typeof v !== 'string') ? Array.from(v) : v);
  return out;
});
"""


def find_binary(names: tuple[str, ...]) -> str:
    for name in names:
        found = shutil.which(name)
        if found:
            return found
    raise AssertionError(f"none of {', '.join(names)} is installed: the browser tests need Chromium and chromedriver "
                         "(apt-get install chromium chromium-driver; .ci/run does)")


@contextlib.contextmanager
def chromium(width: int = 1500, height: int = 950):
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    for arg in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", f"--window-size={width},{height}",
                "--enable-unsafe-swiftshader", "--proxy-server=127.0.0.1:9"):
        options.add_argument(arg)  # all but loopback (which Chromium never proxies) goes to a dead proxy: the page must need no internet
    options.binary_location = find_binary(CHROMIUM)
    driver = webdriver.Chrome(service=Service(find_binary(("chromedriver",))), options=options)
    try:
        yield driver
    finally:
        driver.quit()


def page_data(driver, name: str) -> dict | None:
    """The columns of the page's Bokeh data source `name`, as the page holds them now."""
    return page_snapshot(driver, name)[0]


def page_snapshot(driver, *names: str) -> list[dict | None]:
    """The columns of several data sources at one instant (one script, so no server update falls between
    them: read one after another, UAVs that move between updates were compared across two of them)."""
    return driver.execute_script(PAGE_DATA, list(names))


def wait_page_data(driver, name: str, ready, timeout: float, what: str) -> dict:
    deadline = time.time() + timeout
    data = None
    while time.time() < deadline:
        data = page_data(driver, name)
        if data is not None and ready(data):
            return data
        time.sleep(0.2)
    raise AssertionError(f"the page never showed {what} within {timeout:.0f} s (last {name}: {data})")


def page_text(driver, name: str) -> str | None:
    """The text of the page's Bokeh model `name` (a Div)."""
    return driver.execute_script("const d = window.Bokeh && Bokeh.documents[0]; const m = d && d.get_model_by_name(arguments[0]);"
                                 "return m ? m.text : null;", name)


def open_page(driver, url: str, timeout: float = 60.0) -> None:
    """Load `url` once its server answers and its Bokeh document is up."""
    deadline = time.time() + timeout
    while time.time() < deadline:
        try:
            driver.get(url)
            if page_data(driver, "regions") is not None or _document_up(driver, 5.0):
                return
        except Exception:  # the server is not up yet: connection refused
            pass
        time.sleep(0.5)
    raise AssertionError(f"{url} did not serve the map within {timeout:.0f} s")


def _document_up(driver, timeout: float) -> bool:
    deadline = time.time() + timeout
    while time.time() < deadline:
        if page_data(driver, "regions") is not None:
            return True
        time.sleep(0.2)
    return False


def loaded_from_elsewhere(driver, origin: str) -> list[str]:
    """Every script and style sheet the page loaded from anywhere but `origin` (a CDN, say)."""
    sources = driver.execute_script(
        "return Array.from(document.querySelectorAll('script[src], link[href]')).map(e => e.src || e.href)"
        ".concat(performance.getEntriesByType('resource').map(r => r.name));")
    return [s for s in sources if s and not s.startswith(origin) and not s.startswith(("data:", "blob:"))]
