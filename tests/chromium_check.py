"""The comparison report as a reader sees it: opened in headless Chromium (selenium + chromedriver)."""

import shutil
from pathlib import Path


def check_in_chromium(report_html: str | Path, screenshot: str | Path | None = None, width: int = 1400) -> list[str]:
    """
    Open the report in headless Chromium and return what a reader would see broken.

    :param report_html: the report's HTML file
    :param screenshot: where to save a screenshot of the whole page (none: no screenshot)
    :param width: window width [px]
    :return: problems: images that did not load, severe browser-console messages; empty when the page is fine
    """
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", f"--window-size={width},1000"):
        options.add_argument(flag)
    options.binary_location = shutil.which("chromium") or shutil.which("chromium-browser") or ""
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(options=options, service=Service(shutil.which("chromedriver")))
    try:
        driver.get(Path(report_html).resolve().as_uri())
        broken = driver.execute_script(
            "return Array.from(document.images).filter(i => !(i.complete && i.naturalWidth > 0)).map(i => i.src)"
        )
        problems = [f"image did not load: {src}" for src in broken]
        problems += [f"console: {entry['message']}" for entry in driver.get_log("browser") if entry["level"] == "SEVERE"]
        if screenshot is not None:
            height = driver.execute_script("return document.documentElement.scrollHeight")
            driver.set_window_size(width, min(int(height) + 100, 16000))
            driver.save_screenshot(str(screenshot))
        return problems
    finally:
        driver.quit()
