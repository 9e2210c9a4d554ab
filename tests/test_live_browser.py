"""The live preview (`predict --preview PORT`) in a real headless Chromium: the MJPEG page shows a frame, and the
frame it shows changes as new ones are served."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from helpers import NEEDS_BROWSER, wait_for

from handover_cli.stages.live.preview import Preview

pytestmark = NEEDS_BROWSER

# The shown frame's centre pixel, read through a canvas (same origin, so readable).
CENTRE = """
const img = document.getElementById('live');
if (!img.complete || !img.naturalWidth) return null;
const canvas = document.createElement('canvas');
canvas.width = img.naturalWidth; canvas.height = img.naturalHeight;
const context = canvas.getContext('2d');
context.drawImage(img, 0, 0);
const [r, g, b] = context.getImageData(img.naturalWidth / 2, img.naturalHeight / 2, 1, 1).data;
return r > 128 && b < 128 ? 'red' : b > 128 && r < 128 ? 'blue' : 'other';
"""


@pytest.fixture
def preview():
    """A preview fed alternately red and blue frames, ten a second, until the test ends."""
    server = Preview(0).start()
    stop = threading.Event()

    def feed():
        colours = ((255, 0, 0), (0, 0, 255))
        index = 0
        while not stop.wait(0.1):
            server.show(np.full((120, 160, 3), colours[index % 2], np.uint8))
            index += 1

    thread = threading.Thread(target=feed, daemon=True)
    thread.start()
    yield server
    stop.set()
    thread.join()
    server.close()


def test_the_preview_page_shows_a_frame_and_updates(browser, preview):  # noqa: F811
    browser.get(preview.url)
    wait_for(browser, "document.getElementById('live').naturalWidth === 160")
    seen = set()

    def both_colours(driver) -> bool:
        seen.add(driver.execute_script(CENTRE))
        return {"red", "blue"} <= seen

    from selenium.webdriver.support.ui import WebDriverWait

    WebDriverWait(browser, 10, poll_frequency=0.03).until(both_colours)
