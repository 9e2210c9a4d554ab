"""Shared fixtures. Tests never touch the network: downloads are refused, TORCH_HOME points at tmp."""

from __future__ import annotations

import hashlib
import os
import socket
import tempfile
from dataclasses import replace
from pathlib import Path

# ultralytics (--profile yolo) writes its settings file where this points when it is first imported: not the
# user's home.
os.environ.setdefault("YOLO_CONFIG_DIR", tempfile.mkdtemp(prefix="handover-tests-yolo-"))

import pytest
import torch.hub
from helpers import CHROMEDRIVER, CHROMIUM, Cli, FileServer, build_docs, make_dataset
from standin_weights import StandinWeights, write_standin_weights

from handover_cli import datasets

ROOT = Path(__file__).resolve().parents[1]
SHARED_FIXTURES = ROOT.parent / "shared" / "fixtures"


# The user's own torch cache, captured before any test points TORCH_HOME elsewhere: the slow real-weight
# checks use the pretrained files found there.
USER_TORCH_HOME = Path(os.environ.get("TORCH_HOME") or Path.home() / ".cache" / "torch")
USER_HOPENET = os.environ.get("HANDOVER_HOPENET_WEIGHTS")


def _refuse_download(url, *args, **kwargs):
    raise AssertionError(f"a test tried to download {url}")


@pytest.fixture(autouse=True)
def no_downloads(monkeypatch, tmp_path_factory):
    monkeypatch.setattr(torch.hub, "download_url_to_file", _refuse_download)
    monkeypatch.delenv("HANDOVER_HOPENET_WEIGHTS", raising=False)
    monkeypatch.setenv("TORCH_HOME", str(tmp_path_factory.getbasetemp() / "empty_torch_home"))


def _shared_fixture(name: str) -> Path:
    path = SHARED_FIXTURES / name
    if not path.exists():
        pytest.skip(f"{path} is not present (shared fixtures missing)")
    return path


@pytest.fixture(scope="session")
def astronaut_path() -> Path:
    return _shared_fixture("astronaut.png")


@pytest.fixture(scope="session")
def corsmal_dir() -> Path:
    """The two views of a real handover (README: 77 frames, the handover annotated from frame 56)."""
    return _shared_fixture("corsmal")


@pytest.fixture
def cli() -> Cli:
    return Cli()


@pytest.fixture(scope="session")
def standin_weights(tmp_path_factory) -> StandinWeights:
    """Stand-in checkpoints under the real file names in <tmp>/torch_home/hub/checkpoints, written once."""
    return write_standin_weights(tmp_path_factory.mktemp("standin") / "torch_home")


@pytest.fixture
def standin_torch_home(standin_weights, monkeypatch) -> StandinWeights:
    """TORCH_HOME and HANDOVER_HOPENET_WEIGHTS point at the stand-ins, so production lookup finds them unchanged."""
    monkeypatch.setenv("TORCH_HOME", str(standin_weights.torch_home))
    monkeypatch.setenv("HANDOVER_HOPENET_WEIGHTS", str(standin_weights.hopenet))
    return standin_weights


@pytest.fixture
def pin_kwan2020(monkeypatch):
    """`pin_kwan2020(payload, url)`: the registry's kwan2020 entry pinned to a small payload, so tests never
    serve or download the real file. Returns the patched entry."""

    def pin(payload: bytes, url: str = "http://127.0.0.1:9/unused") -> datasets.DatasetSpec:
        entry = replace(
            datasets.DATASETS["kwan2020"], url=url, sha256=hashlib.sha256(payload).hexdigest(), size=len(payload)
        )
        monkeypatch.setitem(datasets.DATASETS, "kwan2020", entry)
        return entry

    return pin


@pytest.fixture
def browser(tmp_path, monkeypatch):
    """A headless Debian chromium driven by selenium, offline; the modules that use it carry `NEEDS_BROWSER`."""
    webdriver = pytest.importorskip("selenium.webdriver")
    monkeypatch.setenv("SE_OFFLINE", "true")  # never let selenium-manager download a browser or driver
    options = webdriver.ChromeOptions()
    options.binary_location = str(CHROMIUM)
    for argument in (
        "--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run", "--window-size=1280,900",
        f"--user-data-dir={tmp_path / 'chromium-profile'}",
    ):  # fmt: skip
        options.add_argument(argument)
    driver = webdriver.Chrome(service=webdriver.ChromeService(executable_path=str(CHROMEDRIVER)), options=options)
    driver.set_page_load_timeout(20)
    yield driver
    driver.quit()


@pytest.fixture
def file_server(monkeypatch) -> FileServer:
    """A file server on 127.0.0.1 (helpers.FileServer), reached without any proxy of the environment."""
    for name in ("http_proxy", "HTTP_PROXY", "all_proxy", "ALL_PROXY"):
        monkeypatch.delenv(name, raising=False)
    served = FileServer()
    yield served
    served.close()


@pytest.fixture
def closed_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.fixture
def feats(tmp_path) -> Path:
    return make_dataset(tmp_path)


@pytest.fixture(scope="session")
def docs_site(tmp_path_factory) -> Path:
    """The site `mkdocs build --strict` makes of the docs, built once for the tests that read it."""
    return build_docs(tmp_path_factory.mktemp("docs") / "site")
