"""The labeller end to end in a real headless Chromium (Debian's chromium + chromium-driver): keys, a shift-range,
a reload that resumes at the first unlabelled frame, and the labels on disk. Keeps a screenshot at
`runs/test-artifacts/labeller.png`."""

from __future__ import annotations

import shutil
import threading
from pathlib import Path

import pytest
from helpers import NEEDS_BROWSER, audit_of, make_dataset, stored_labels, unlabelled, wait_for

from handover_cli.labels.book import LabelBook
from handover_cli.labels.server import make_server

ARTIFACTS = Path(__file__).resolve().parents[1] / "runs" / "test-artifacts"

pytestmark = NEEDS_BROWSER


@pytest.fixture
def served(tmp_path):
    feats = make_dataset(tmp_path, images=True, labels={"cam1/0": 1})
    server = make_server(LabelBook.open(feats), port=0, user="browser-test")
    thread = threading.Thread(target=server.serve_forever, args=(0.05,), daemon=True)
    thread.start()
    yield server, feats
    server.shutdown()
    server.server_close()


def current_key(driver) -> str:
    return driver.execute_script("return document.body.dataset.current")


def press(driver, *keys) -> None:
    from selenium.webdriver.common.action_chains import ActionChains

    ActionChains(driver).send_keys(*keys).perform()


def press_with_shift(driver, *keys) -> None:
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.keys import Keys

    ActionChains(driver).key_down(Keys.SHIFT).send_keys(*keys).key_up(Keys.SHIFT).perform()


def saved(driver) -> None:
    wait_for(driver, "document.getElementById('save-status').dataset.state === 'idle'")


def test_label_from_the_keyboard_reload_and_find_it_on_disk(browser, served, tmp_path):
    from selenium.webdriver.common.keys import Keys

    server, feats = served
    browser.get(server.url)
    wait_for(browser, "document.body.dataset.ready === '1'")
    assert current_key(browser) == "cam1/10"  # resumes at the first unlabelled frame
    wait_for(browser, "document.getElementById('frame-canvas').dataset.drawn === 'cam1/10'")
    canvas = browser.find_element("id", "frame-canvas").get_attribute
    assert (canvas("data-objects"), canvas("data-people"), canvas("data-faces")) == ("1", "1", "1")

    press(browser, "1")  # cam1/10 handover, moves on
    press(browser, "0")  # cam1/20 not
    assert current_key(browser) == "cam1/30"
    press_with_shift(browser, Keys.ARROW_RIGHT, Keys.ARROW_RIGHT)
    assert browser.find_element("id", "selection-info").text.startswith("3 frames selected")
    press(browser, "1")  # cam1/30..cam1/50 handover
    press(browser, Keys.ARROW_LEFT, "u")  # cam1/40 unset again
    press(browser, "n")  # next unlabelled after cam1/50: cam2/0
    assert current_key(browser) == "cam2/0"
    press_with_shift(browser, Keys.ARROW_RIGHT)
    press(browser, "0")  # cam2/0..cam2/10 not
    saved(browser)
    progress = browser.find_element("id", "progress")
    assert progress.get_attribute("data-labelled") == "7"

    expected = unlabelled(cam1_0=1, cam1_10=1, cam1_20=0, cam1_30=1, cam1_50=1, cam2_0=0, cam2_10=0)
    assert stored_labels(feats) == expected
    sources = {(e.source, e.user) for e in audit_of(feats).events}
    assert sources == {("browser", "browser-test")}

    browser.refresh()
    wait_for(browser, "document.body.dataset.ready === '1'")
    assert current_key(browser) == "cam1/40"  # the first unlabelled frame again
    assert browser.find_element("id", "progress").get_attribute("data-labelled") == "7"
    cells = browser.find_elements("css selector", ".video-row[data-video='cam1'] .cell")
    assert [cell.get_attribute("class").split()[1] for cell in cells] == [
        "label-1", "label-1", "label-0", "label-1", "label-u", "label-1",
    ]  # fmt: skip
    press(browser, Keys.HOME, Keys.ARROW_RIGHT)  # the frame with detections, for the screenshot
    wait_for(browser, "document.getElementById('frame-canvas').dataset.drawn === 'cam1/10'")

    shot = tmp_path / "labeller.png"
    assert browser.save_screenshot(str(shot))
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(shot, ARTIFACTS / "labeller.png")
    assert stored_labels(feats) == expected
