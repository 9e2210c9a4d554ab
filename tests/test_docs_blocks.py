"""Every code block of README.md and docs/*.md runs, on synthetic data in a temporary folder, or says in the page
why it cannot: a comment line right before the fence, invisible in the rendered page,

    <!-- docs-test: not run (a camera) -->      parsed only: its `handover` lines are checked against the CLI
    <!-- docs-test: synopsis -->                a usage synopsis: each --option it names is one of the command's
    <!-- docs-test: slow -->                    run only with `-m slow`
    <!-- docs-test: from scratch -->            run in a folder without feats.json and runs/ (it makes them)

Shell blocks' `handover` lines run in-process (`| consumer` is left out, `> FILE` keeps stdout), `python -c` lines
are executed; a Python page's blocks run in order as one session. The perception models are fakes
(tests/fake_perception.py) unless a block is about them: the docs' commands are what is tested here.
"""

from __future__ import annotations

import glob
import io
import re
import shlex
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest
import typer
from fake_perception import fake_modules
from helpers import app_command

from handover_cli import api
from handover_cli.dev.synthetic import FRAME_STEP, legacy_items, synthetic_store, write_store
from handover_cli.io.store import atomic_write_json

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
KWAN2020 = ROOT.parent / "shared" / "datasets" / "kwan2020" / "post_processing.json"
FENCE = re.compile(r"^(?P<indent> *)```(?P<lang>[\w-]*)[^\n]*\n(?P<body>.*?)^(?P=indent)```", re.M | re.S)
MARKER = re.compile(r"<!-- docs-test: (?P<what>not run \((?P<why>[^)]+)\)|synopsis|slow|from scratch) -->")
SHELL, PYTHON = ("bash", "sh", "shell"), ("python", "py")
# typer vendors its own click: its usage errors are not click's.
UsageError = next(cls for cls in typer.BadParameter.__mro__ if cls.__name__ == "UsageError")
# Video names the docs' examples use (cam1 ... cam5: 5 splits by video), each FRAMES frames, FRAME_STEP apart (to
# frame 125).
VIDEOS, FRAMES = 5, 26
# What the live page's robot script reads on stdin: a frame line and an event line of `predict --camera`.
LIVE_LINES = (
    '{"key": "camera0/0", "frame": 0, "captured_at": 9e12, "latency_s": 0.1}\n'
    '{"event": "handover_start", "frame": 0, "captured_at": 9e12, "latency_s": 0.1}\n'
)


@dataclass(frozen=True)
class Block:
    page: Path
    line: int
    lang: str
    body: str
    marker: str | None  # "not run", "synopsis", "slow", "from scratch" or None (run)
    why: str | None = None

    @property
    def where(self) -> str:
        return f"{self.page.relative_to(ROOT)}:{self.line}"


def page_blocks(page: Path) -> list[Block]:
    text = page.read_text(encoding="utf-8")
    found = []
    for match in FENCE.finditer(text):
        before = text[: match.start()].rstrip("\n").rsplit("\n", 1)[-1].strip()
        marker = MARKER.fullmatch(before)
        what = None if marker is None else marker["what"].split(" (")[0]
        line = text[: match.start()].count("\n") + 1
        found.append(Block(page, line, match["lang"], match["body"], what, marker and marker["why"]))
    return found


BLOCKS = [block for page in PAGES for block in page_blocks(page)]
CODE = [block for block in BLOCKS if block.lang in SHELL + PYTHON]
SHELL_BLOCKS = [block for block in CODE if block.lang in SHELL]


# --- shell lines ---------------------------------------------------------------------------------------------


@dataclass
class Command:
    argv: list[str]
    stdout_to: str | None = None
    text: str = ""


def commands(body: str) -> list[Command]:
    """The command lines of a shell block: continuations joined, comments, `time` and `VAR=value` prefixes
    dropped, $VAR expanded (an unset one as 1), a pipeline's first command kept, `> FILE` noted."""
    variables: dict[str, str] = {}
    found = []
    for text in body.replace("\\\n", " ").splitlines():
        expanded = re.sub(r"\$\{?(\w+)\}?", lambda m: variables.get(m[1], "1"), text)
        lexer = shlex.shlex(expanded, posix=True, punctuation_chars=True)
        lexer.whitespace_split, lexer.commenters = True, "#"
        tokens = list(lexer)
        if tokens[:1] == ["export"]:
            tokens = tokens[1:]
        while tokens and re.fullmatch(r"\w+=.*", tokens[0]):
            name, value = tokens.pop(0).split("=", 1)
            variables[name] = value
        if tokens[:1] == ["time"]:
            tokens = tokens[1:]
        if not tokens:
            continue
        stop = next((i for i, token in enumerate(tokens) if token in ("|", ">", ";", "&&", "||")), len(tokens))
        stdout_to = tokens[stop + 1] if stop < len(tokens) and tokens[stop] == ">" else None
        found.append(Command(tokens[:stop], stdout_to, text.strip()))
    return found


def _command_of(args: list[str]):
    """The click command a `handover` command line reaches, parsed as the CLI parses it (without running it)."""
    command = app_command()
    ctx = command.make_context("handover", list(args), resilient_parsing=False)
    while hasattr(command, "resolve_command"):  # a group: its subcommand takes the rest
        rest = [*getattr(ctx, "_protected_args", []), *ctx.args]
        if not rest:
            break
        name, command, rest = command.resolve_command(ctx, rest)
        ctx = command.make_context(name, rest, parent=ctx, resilient_parsing=False)
    return command


def check_parses(block: Block, command: Command) -> None:
    try:
        _command_of(command.argv[1:])
    except typer.Exit:
        pass  # --help, --version
    except UsageError as err:
        pytest.fail(f"{block.where}: `{command.text}`: {err.format_message()}")


def runnable(command: Command) -> bool:
    return command.argv[0] == "handover" or command.argv[:2] == ["python", "-c"]


# --- the workspace ---------------------------------------------------------------------------------------------


def _video(path: Path, n: int = 8, size=(80, 60)) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 10.0, size)
    for index in range(n):
        writer.write(np.full((size[1], size[0], 3), 5 * (index + 1), np.uint8))
    writer.release()
    return path


def _renamed(store):
    """The synthetic store with the docs' video names (video00 -> cam1)."""
    for record in store.frames:
        record.video_name = f"cam{int(record.video_name.removeprefix('video')) + 1}"
    return store


@pytest.fixture(scope="module")
def template(tmp_path_factory) -> Path:
    """What the docs' commands name, in work/ (their folder) and authors/ beside it: a labelled feats.json (cam1 to
    cam6) with labels.csv, its legacy layout (legacy.json, ../authors/feats_legacy.json), a trained runs/mine,
    frames/ (images of cam1 with a labeller session's labels.json), photos/, clip.mp4, videos/ and
    datasets/mine/videos/, and where the shared dataset is present kwan2020.json and datasets/kwan2020/."""
    root = tmp_path_factory.mktemp("docs-blocks")
    work = root / "work"
    store = _renamed(synthetic_store(n_videos=VIDEOS, frames_per_video=FRAMES, seed=0))
    write_store(store, work / "feats.json")
    rows = "".join(f"{record.key},{record.label}\n" for record in store.frames)
    (work / "labels.csv").write_text("frame,label\n" + rows)
    (root / "authors").mkdir()
    atomic_write_json(root / "authors" / "feats_legacy.json", legacy_items(store))
    atomic_write_json(work / "legacy.json", legacy_items(synthetic_store(n_videos=1, frames_per_video=10, seed=1)))
    rule = api.SmoothingConfig(method="hysteresis")
    config = api.TrainConfig(method="logreg", window=1, smoothing=rule)
    api.train(work / "feats.json", work / "runs" / "mine", config, progress=False)
    for index in range(4):
        image = np.full((60, 80, 3), 40 * (index + 1), np.uint8)
        (work / "frames" / "cam1").mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(work / "frames" / "cam1" / f"cam1_{index * FRAME_STEP:06d}.png"), image)
        (work / "photos").mkdir(exist_ok=True)
        cv2.imwrite(str(work / "photos" / f"photo{index}.jpg"), image)
    api.label(work / "frames", api.LabelOptions(video=["cam1=1"]), progress=False)
    _video(work / "clip.mp4")
    _video(work / "videos" / "take1.mp4")
    _video(work / "datasets" / "mine" / "videos" / "cam1.mp4")
    if KWAN2020.exists():  # where `datasets fetch kwan2020` puts it: present, so nothing is downloaded
        (work / "kwan2020.json").symlink_to(KWAN2020)
        (work / "datasets" / "kwan2020").mkdir(parents=True)
        (work / "datasets" / "kwan2020" / KWAN2020.name).symlink_to(KWAN2020)
    return root


@pytest.fixture
def workspace(template, tmp_path, monkeypatch) -> Path:
    """A copy of the template, the current folder; the perception models are fakes."""
    import handover_cli.perception.loop as extract_loop

    shutil.copytree(template, tmp_path / "docs", symlinks=True)
    monkeypatch.chdir(tmp_path / "docs" / "work")
    monkeypatch.setattr(extract_loop, "default_modules", lambda config: fake_modules())
    monkeypatch.setattr(sys, "stdin", io.StringIO(LIVE_LINES))
    return tmp_path / "docs" / "work"


def _expanded(argv: list[str]) -> list[str]:
    return [match for arg in argv for match in (sorted(glob.glob(arg)) if "*" in arg else [arg])]


def run_shell(block: Block, cli) -> None:
    for command in commands(block.body):
        if command.argv[0] == "handover":
            result = cli(*_expanded(command.argv[1:]))
            assert result.exit_code == 0, f"{block.where}: `{command.text}` exited {result.exit_code}: {result.stderr}"
            if command.stdout_to is not None:
                Path(command.stdout_to).write_text(result.stdout)
        else:
            exec(compile(command.argv[2], f"{block.where} (python -c)", "exec"), {})


# --- the tests -------------------------------------------------------------------------------------------------


def test_the_blocks_are_found_and_every_marker_is_one():
    assert len(CODE) >= 40
    assert {block.marker for block in CODE} >= {None, "not run", "synopsis", "slow", "from scratch"}
    for page in PAGES:
        lines = page.read_text(encoding="utf-8").splitlines()
        for number, line in enumerate(lines, 1):
            if "docs-test" in line:
                where = f"{page.relative_to(ROOT)}:{number}"
                assert MARKER.fullmatch(line.strip()), f"{where}: not a docs-test marker: {line.strip()}"
                assert number < len(lines) and lines[number].lstrip().startswith("```"), (
                    f"{where}: a docs-test marker goes on the line right before a code block's fence"
                )


@pytest.mark.parametrize("block", CODE, ids=lambda block: block.where)
def test_a_block_runs_here_or_says_why_not(block):
    if block.lang in SHELL and block.marker not in ("not run", "synopsis"):
        stray = [command.text for command in commands(block.body) if not runnable(command)]
        assert not stray, (
            f"{block.where}: `{stray[0]}` cannot run in the tests; put <!-- docs-test: not run (why) --> right "
            "before the fence (a camera, a cluster, the network, a GPU, minutes of CPU)"
        )


@pytest.mark.parametrize("block", [b for b in SHELL_BLOCKS if b.marker != "synopsis"], ids=lambda b: b.where)
def test_every_handover_line_parses(block):
    for command in commands(block.body):
        if command.argv[0] == "handover":
            check_parses(block, command)


@pytest.mark.parametrize("block", [b for b in SHELL_BLOCKS if b.marker == "synopsis"], ids=lambda b: b.where)
def test_a_synopsis_names_only_the_commands_options(block):
    lines = block.body.replace("\\\n", " ").splitlines()
    checked = 0
    for number, line in enumerate(lines):
        if not line.startswith("handover "):
            continue
        text = " ".join([line, *(rest for rest in lines[number + 1 :] if rest.startswith(" "))])
        names = re.match(r"handover ((?:[a-z-]+ )*?)(?=[A-Z\[<-]|$)", text)[1].split()
        group = app_command()
        for name in names:
            group = group.commands[name]
        offered = {opt for param in group.params for opt in (*param.opts, *param.secondary_opts)}
        named = set(re.findall(r"(?<![\w-])(--?[a-z][a-z0-9-]*)", text))
        unknown = sorted(named - offered)
        assert not unknown, f"{block.where}: `handover {' '.join(names)}` has no option {', '.join(unknown)}"
        checked += 1
    assert checked, f"{block.where}: a synopsis with no `handover` line"


RUN = [b for b in SHELL_BLOCKS if b.marker in (None, "slow", "from scratch")]


@pytest.mark.parametrize(
    "block",
    [pytest.param(b, marks=pytest.mark.slow) if b.marker == "slow" else b for b in RUN],
    ids=lambda b: b.where,
)
def test_a_shell_block_runs(block, workspace, cli):
    if "kwan2020" in block.body and not KWAN2020.exists():
        pytest.skip(f"{KWAN2020} is not present")
    if block.marker == "from scratch":
        (workspace / "feats.json").unlink()
        shutil.rmtree(workspace / "runs")
    run_shell(block, cli)


PYTHON_PAGES = sorted({block.page for block in CODE if block.lang in PYTHON and block.marker is None})
# Pages whose Python examples are known to fail, with why: each is a strict xfail, so a fix shows. None now.
BROKEN: dict[str, str] = {}


@pytest.mark.parametrize(
    "page",
    [
        pytest.param(page, marks=pytest.mark.xfail(strict=True, reason=BROKEN[name]))
        if (name := str(page.relative_to(ROOT))) in BROKEN
        else page
        for page in PYTHON_PAGES
    ],
    ids=lambda page: str(page.relative_to(ROOT)),
)
def test_a_pages_python_runs(page, workspace):
    session: dict = {"__name__": "__main__"}
    for block in page_blocks(page):
        if block.lang in PYTHON and block.marker is None:
            exec(compile(block.body, block.where, "exec"), session)


def test_markers_render_as_html_comments():
    markdown = pytest.importorskip("markdown")
    for page in {block.page for block in CODE if block.marker is not None}:
        html = markdown.markdown(page.read_text(encoding="utf-8"), extensions=["pymdownx.superfences", "tables"])
        shown = re.sub(r"<!--.*?-->", "", html, flags=re.S)
        assert "docs-test" not in shown, f"{page.relative_to(ROOT)}: a docs-test marker shows in the page"
