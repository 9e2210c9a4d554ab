"""Helpers several test modules share (test modules never import one another): the in-process command line,
hand-made frame records, detections of two execution paths compared as sets, the small labelled dataset of the
label and labeller tests, a labeller served on a free port, the browser checks, small videos, and a file server on
127.0.0.1 for downloads."""

from __future__ import annotations

import errno
import functools
import http.client
import importlib.util
import json
import math
import os
import subprocess
import sys
import threading
from collections.abc import Callable
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import cv2
import numpy as np
import pytest
import typer.main
from click.testing import CliRunner
from hypothesis import strategies as st
from PIL import Image

from handover_cli.cli import app
from handover_cli.io.store import atomic_write_json
from handover_cli.labels.book import AUDIT_NAME, LabelBook, journal_path
from handover_cli.labels.server import make_server
from handover_cli.schemas import (
    FeatureStore,
    FrameRecord,
    LabelsAudit,
    frame_key,
)

# --- the command line -------------------------------------------------------------------------------------


@functools.cache
def app_command():
    """The app's click command, built once: typer's `CliRunner.invoke` rebuilds it on every call (~35 ms, thousands
    of calls in the suite)."""
    return typer.main.get_command(app)


class Cli:
    """`cli("slice", "a.mp4")` runs the real app in-process; stdout and stderr stay apart."""

    def __init__(self):
        self.runner = CliRunner()

    def __call__(self, *args: str, input: str | None = None):
        return self.runner.invoke(app_command(), [str(a) for a in args], input=input, catch_exceptions=False)


# --- frame records ----------------------------------------------------------------------------------------------

BOX = [100.0, 200.0, 140.0, 260.0]  # centre (120, 230), 40 × 60
ANGLES = [10.0, -5.0, 2.5]
# Keypoint i at (10 + i, 20 + 2i), score 4.
KEYPOINTS = [[10.0 + i, 20.0 + 2 * i, 4.0] for i in range(17)]
PERSON_BOX = [0.0, 0.0, 60.0, 80.0]


def frame(objects=(BOX,), people=(KEYPOINTS,), faces=(ANGLES,), object_selected=0, person_selected=0, label=None):
    return FrameRecord.model_validate(
        {
            "video_name": "v",
            "frame": 0,
            "label": label,
            "object_detection": {
                "pred_boxes": list(objects),
                "scores": [0.9] * len(objects),
                "labels": ["apple"] * len(objects),
                "selected": object_selected if objects else None,
            },
            "keypoint_detection": {
                "pred_boxes": [PERSON_BOX] * len(people),
                "scores": [0.9] * len(people),
                "pred_keypoints": list(people),
                "selected": person_selected if people else None,
            },
            "head_pose_estimation": {
                "predictions": [{"yaw": y, "pitch": p, "roll": r, "box": [0, 0, 5, 5]} for y, p, r in faces],
                "selected": 0 if faces else None,
            },
        }
    )


# --- the same detections from two execution paths (accelerated and plain, Ray and local, another CPU) -------------

# Two float32 runs of one model agree only up to float rounding: float32 keeps 24 significant bits (6e-8 relative
# per operation), and a detector sums ~10^4 products per output through ~50 layers in an order that each path and
# CPU picks (vector width: AVX2, AVX-512; threads; folded norms), which moves its outputs by up to ~1e-5 relative.
# Box corners of a few hundred pixels then agree within 1e-2 px, scores (a softmax or sigmoid of logits of a few
# units) within 1e-4, keypoint scores (heatmap logits of up to ~10^2) within 1e-3, and head angles (an expectation
# over 66 bins of 3 degrees) within 1e-2 degrees. Near-tied scores may swap places, so detections are paired by
# label and box, never by position.
FP32_BOX_PX = 1e-2
FP32_SCORE = 1e-4
FP32_LOGIT = 1e-3
FP32_DEGREES = 1e-2


def detections_of(result) -> list[tuple[str, list[float], float]]:
    """(label, box, score) of each detection of an ObjectDetection, or of a KeypointDetection ("person")."""
    labels = getattr(result, "labels", None) or ["person"] * len(result.pred_boxes)
    return list(zip(labels, result.pred_boxes, result.scores, strict=True))


def pair_detections(
    a: list[tuple[str, list[float], float]],
    b: list[tuple[str, list[float], float]],
    *,
    threshold: float | None = None,
    box_px: float = FP32_BOX_PX,
    score: float = FP32_SCORE,
) -> dict[int, int]:
    """The detections of two runs, (label, box, score) each, paired as sets: each of `a` with the closest unpaired
    one of `b` of the same label whose corners are within `box_px` and score within `score`. Every detection must
    be paired, except one whose score is within `score` of `threshold` (a near-tie there may fall either side).
    Returns {index in a: index in b}, to compare what else the pairs carry."""
    candidates = []
    for i, (label_a, box_a, score_a) in enumerate(a):
        for j, (label_b, box_b, score_b) in enumerate(b):
            corners = float(np.max(np.abs(np.subtract(box_a, box_b))))
            if label_a == label_b and corners <= box_px and abs(score_a - score_b) <= score:
                candidates.append((corners, i, j))
    pairs: dict[int, int] = {}
    for _, i, j in sorted(candidates):
        if i not in pairs and j not in pairs.values():
            pairs[i] = j

    def borderline(detection) -> bool:
        return threshold is not None and abs(detection[2] - threshold) <= score

    unpaired = [("a", a[i]) for i in range(len(a)) if i not in pairs]
    unpaired += [("b", b[j]) for j in range(len(b)) if j not in pairs.values()]
    unexplained = [item for item in unpaired if not borderline(item[1])]
    assert not unexplained, f"{len(unexplained)} of {len(a)} / {len(b)} detections have no twin: {unexplained[:3]}"
    return pairs


def assert_same_records(got: list, expected: list, *, object_score: float, person_score: float) -> None:
    """Two runs' stores (FrameRecords in the same order) hold the same frames: identity, file, hash, size and status
    exactly; detections paired as sets (`pair_detections`), the selected ones twins of each other; keypoints and
    head angles within float32's tolerance."""
    assert [r.model_dump(exclude=DETECTION_FIELDS) for r in got] == [
        r.model_dump(exclude=DETECTION_FIELDS) for r in expected
    ]
    for mine, theirs in zip(got, expected, strict=True):
        objects = pair_detections(
            detections_of(mine.object_detection), detections_of(theirs.object_detection), threshold=object_score
        )
        assert objects.get(mine.object_detection.selected) == theirs.object_detection.selected, mine.key
        people = pair_detections(
            detections_of(mine.keypoint_detection), detections_of(theirs.keypoint_detection), threshold=person_score
        )
        assert people.get(mine.keypoint_detection.selected) == theirs.keypoint_detection.selected, mine.key
        for i, j in people.items():
            points, twins = (
                np.array(d.pred_keypoints[k]) for d, k in ((mine.keypoint_detection, i), (theirs.keypoint_detection, j))
            )
            assert np.allclose(points[:, :2], twins[:, :2], rtol=0, atol=FP32_BOX_PX), mine.key
            assert np.allclose(points[:, 2], twins[:, 2], rtol=0, atol=FP32_LOGIT), mine.key
        faces, twins = mine.head_pose_estimation, theirs.head_pose_estimation
        assert len(faces.predictions) == len(twins.predictions) and faces.selected == twins.selected, mine.key
        for face, twin in zip(faces.predictions, twins.predictions, strict=True):  # MTCNN's order: by its score
            assert np.allclose(face.box, twin.box, rtol=0, atol=FP32_BOX_PX), mine.key
            angles = [face.yaw, face.pitch, face.roll]
            assert angles == pytest.approx([twin.yaw, twin.pitch, twin.roll], abs=FP32_DEGREES), mine.key


DETECTION_FIELDS = {"object_detection", "keypoint_detection", "head_pose_estimation"}


# --- the labelled dataset ---------------------------------------------------------------------------------

VIDEOS = {"cam1": [0, 10, 20, 30, 40, 50], "cam2": [0, 10, 20, 30]}
WIDTH, HEIGHT = 64, 48


def detections() -> dict:
    keypoints = [[20.0 + i, 10.0 + 2 * i, 1.0] for i in range(17)]
    return {
        "object_detection": {
            "pred_boxes": [[30.0, 20.0, 44.0, 34.0]],
            "scores": [0.97],
            "labels": ["apple"],
            "selected": 0,
        },
        "keypoint_detection": {
            "pred_boxes": [[12.0, 4.0, 40.0, 46.0]],
            "scores": [0.99],
            "pred_keypoints": [keypoints],
            "selected": 0,
        },
        "head_pose_estimation": {
            "predictions": [{"yaw": 10.0, "pitch": -5.0, "roll": 0.0, "box": [18.0, 4.0, 30.0, 16.0], "score": 0.99}],
            "selected": 0,
        },
    }


def make_dataset(root: Path, videos: dict = VIDEOS, images: bool = False, labels: dict | None = None) -> Path:
    """`root/feats.json` with frames `frames/<video>/<video>_<frame:06d>.jpg` (written when `images`); the frame
    cam1/10 carries one object, one person and one face."""
    labels = labels or {}
    records = []
    for video, frames in videos.items():
        for index, frame in enumerate(frames):
            file = f"frames/{video}/{video}_{frame:06d}.jpg"
            if images:
                (root / file).parent.mkdir(parents=True, exist_ok=True)
                Image.new("RGB", (WIDTH, HEIGHT), (40 * index % 255, 90, 160)).save(root / file)
            key = frame_key(video, frame)
            extra = detections() if key == "cam1/10" else {}
            records.append(
                FrameRecord(
                    video_name=video, frame=frame, file=file, width=WIDTH, height=HEIGHT, label=labels.get(key), **extra
                )
            )
    path = root / "feats.json"
    atomic_write_json(path, FeatureStore(frames=records))
    return path


def stored_labels(path: Path) -> dict:
    return {record.key: record.label for record in FeatureStore.model_validate_json(path.read_text()).frames}


def audit_of(path: Path) -> LabelsAudit:
    """The label journal of the store `path` (`FEATS.labels.json`), or of the frames folder `path`."""
    journal = path / AUDIT_NAME if path.is_dir() else journal_path(path)
    return LabelsAudit.model_validate_json(journal.read_text())


def unlabelled(**labels) -> dict:
    base = {frame_key(video, frame): None for video, frames in VIDEOS.items() for frame in frames}
    return {**base, **{key.replace("_", "/"): value for key, value in labels.items()}}


def write_csv(tmp_path: Path, text: str, name: str = "labels.csv") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


# --- a served labeller ------------------------------------------------------------------------------------


class Served:
    def __init__(self, target: Path, **open_options):
        self.book = LabelBook.open(target, **open_options)
        self.server = make_server(self.book, port=0, user="tester")
        self.thread = threading.Thread(target=self.server.serve_forever, args=(0.02,), daemon=True)
        self.thread.start()

    def request(self, method: str, path: str, body: bytes | str | None = None, headers: dict | None = None):
        """Sends `path` exactly as given (no normalisation); returns (status, headers, parsed JSON or bytes)."""
        connection = http.client.HTTPConnection("127.0.0.1", self.server.port, timeout=10)
        try:
            connection.putrequest(method, path, skip_host="Host" in (headers or {}), skip_accept_encoding=True)
            data = body.encode() if isinstance(body, str) else body
            for name, value in {
                **({"Content-Length": str(len(data))} if data is not None else {}),
                **(headers or {}),
            }.items():
                connection.putheader(name, value)
            connection.endheaders(data)
            response = connection.getresponse()
            raw = response.read()
            kind = response.getheader("Content-Type", "")
            return response.status, response, json.loads(raw) if kind == "application/json" else raw
        finally:
            connection.close()

    def post(self, payload, headers: dict | None = None):
        body = payload if isinstance(payload, str | bytes) else json.dumps(payload)
        return self.request("POST", "/api/labels", body, {"Content-Type": "application/json", **(headers or {})})

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()


# --- a real browser ---------------------------------------------------------------------------------------

CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")
NEEDS_BROWSER = [
    pytest.mark.browser,
    pytest.mark.skipif(
        not (CHROMIUM.exists() and CHROMEDRIVER.exists()),
        reason="needs Debian's chromium and chromium-driver (apt-get install -y chromium chromium-driver)",
    ),
]


def wait_for(driver, condition: str, timeout: float = 10):
    from selenium.webdriver.support.ui import WebDriverWait

    WebDriverWait(driver, timeout, poll_frequency=0.05).until(lambda d: d.execute_script(f"return {condition}"))


# --- the docs site ------------------------------------------------------------------------------------------

REPOSITORY = Path(__file__).resolve().parents[1]
NEEDS_MKDOCS = pytest.mark.skipif(
    importlib.util.find_spec("mkdocs") is None or importlib.util.find_spec("material") is None,
    reason="mkdocs or mkdocs-material is not installed (they are dev dependencies: pip install -e '.[dev]')",
)


def build_docs(site: Path) -> Path:
    """`mkdocs build --strict` of the repository's docs into `site` (a broken link or anchor fails it)."""
    env = {**os.environ, "PYTHONPATH": str(REPOSITORY), "NO_MKDOCS_2_WARNING": "1"}
    command = [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(site)]
    result = subprocess.run(command, cwd=REPOSITORY, env=env, capture_output=True, text=True, check=False)
    assert result.returncode == 0, result.stderr
    return site


# --- small videos: frame i is a flat grey of level(i) ---------------------------------------------------

W, H, N, FPS = 64, 48, 30, 30.0


def level(index: int) -> int:
    """Frame i is a flat grey of this level, so a written frame tells which index it came from."""
    return 10 + 8 * index


def write_video(path: Path, fourcc: str, n: int = N) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), FPS, (W, H))
    assert writer.isOpened()
    for index in range(n):
        writer.write(np.full((H, W, 3), level(index), np.uint8))
    writer.release()
    return path


# --- a file server on 127.0.0.1, for downloads ------------------------------------------------------------------


class FileServer:
    """Serves `routes` on 127.0.0.1: path -> (body, Content-Length), or path -> a function that answers the request
    itself (given the handler: a redirect, a slow drip); every request's path is recorded."""

    def __init__(self):
        self.routes: dict[str, tuple[bytes, int] | Callable[[BaseHTTPRequestHandler], None]] = {}
        self.requests: list[str] = []
        server = self

        class Handler(BaseHTTPRequestHandler):
            def do_GET(self):
                server.requests.append(self.path)
                route = server.routes.get(self.path)
                if route is None:
                    self.send_error(404)
                elif callable(route):
                    route(self)
                else:
                    body, length = route
                    self.send_response(200)
                    self.send_header("Content-Length", str(length))
                    self.end_headers()
                    self.wfile.write(body)

            def log_message(self, *args):
                pass

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.httpd.daemon_threads = True
        self.thread = threading.Thread(target=self.httpd.serve_forever, args=(0.01,), daemon=True)
        self.thread.start()

    def serve(self, path: str, body: bytes, length: int | None = None) -> str:
        self.routes[path] = (body, len(body) if length is None else length)
        return self.url(path)

    def answer(self, path: str, respond: Callable[[BaseHTTPRequestHandler], None]) -> str:
        self.routes[path] = respond
        return self.url(path)

    def url(self, path: str) -> str:
        return f"http://127.0.0.1:{self.httpd.server_address[1]}{path}"

    def close(self):
        self.httpd.shutdown()
        self.httpd.server_close()
        self.thread.join()


# --- a full disk ------------------------------------------------------------------------------------------------------


ENOSPC_LINE = "cannot write (No space left on device); free some space or choose another location"


def enospc(*args):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


# --- odd numbers ------------------------------------------------------------------------------------------------------


NON_FINITE = st.sampled_from([math.nan, math.inf, -math.inf])


# --- error lines ------------------------------------------------------------------------------------------------------


def one_error_line(result, code: int = 1) -> str:
    assert result.exit_code == code, result.output
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    return lines[0]


DIGITS = "9" * 5000  # more than int() converts
