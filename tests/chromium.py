"""What the viewer tests share: the viewer page in a headless Chromium (`sparkd.chromium`, which
the browser bench uses too), and waits on what the page reports."""

from __future__ import annotations

import contextlib
from collections.abc import AsyncIterator
from typing import Any

from sparkd.chromium import Chromium, Page

SUMMARY = "window.sparkViewer ? window.sparkViewer.summary() : null"
"""The page's own figures (`Viewer.summary` in sparkd/viewer/viewer.js)."""


async def summary(page: Page) -> dict[str, Any]:
    return await page.evaluate(SUMMARY) or {}


async def page_until(page: Page, expression: str, timeout_s: float, what: str) -> Any:
    """Wait until `expression` is truthy in the page, looking every 20 ms from inside it (one
    protocol call, not one per look); its value then. Fails after `timeout_s`."""
    waiting = f"""new Promise((resolve) => {{
        const deadline = performance.now() + {timeout_s * 1000};
        const look = () => {{
            let value = null;
            try {{ value = ({expression}); }} catch {{}}
            if (value) resolve(value);
            else if (performance.now() > deadline) resolve(null);
            else setTimeout(look, 20);
        }};
        look();
    }})"""
    value = await page.evaluate(waiting)
    if not value:
        link = await page.evaluate("document.getElementById('link')?.textContent")
        raise AssertionError(f"not within {timeout_s} s: {what}; the page shows {link!r}, "
                             f"its console: {page.console}")  # fmt: skip
    return value


@contextlib.asynccontextmanager
async def viewer_page(url: str, fragment: str = "") -> AsyncIterator[tuple[Chromium, Page]]:
    """A fresh Chromium showing the viewer page of the robot at `url` (with `#fragment`),
    connected: its hello has arrived. The browser is killed at the end."""
    async with Chromium.launch() as browser:
        page = await browser.open(f"{url}/#{fragment}")
        await page_until(page, "window.sparkViewer?.hello", 10.0, "the robot's hello")
        yield browser, page
