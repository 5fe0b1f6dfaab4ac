"""Every code block of README.md runs as written (issue 12); the minimal pymavlink ground
station and the pytest-plugin example run in tests of their own that also check what they do.

Blocks are taken in README order; each ```python block and each ```sh (or ```bash) block
is run by tests/readme_runner.py in a network namespace of its own, so it uses the README's
own ports (4560, 14580, 14550, 14540, 8765) and meets nothing else on the machine, in one
working directory shared by all blocks, the way a reader goes through the page. Other fences
(text, json, toml, ...) are not code to run.

A block may be preceded by a marker, an HTML comment that GitHub does not show, on the line
just above its opening fence:

    <!-- readme-test: OPTION, OPTION -->

with the options

- ``skip: REASON``: not run; the reason is required (say what runs it instead);
- ``stack``: run while a lockstep stack (sim + FC at ``--speed max``, default ports) runs;
  the default for python blocks, which talk to a vehicle;
- ``no-stack``: run without one; the default for sh blocks, which start their own;
- ``timeout=S``: wall-clock bound in seconds (default 120);
- ``background=S``: a command that runs until stopped (``fofro sitl``): it must still be
  running after S seconds, and then exit 0 or 130 on SIGINT.

A python block with top-level ``await`` (MAVSDK's API is async) runs in an asyncio loop.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
README = REPO / "README.md"
RUNNER = Path(__file__).resolve().parent / "readme_runner.py"
LANGUAGES = {"python": "python", "py": "python", "sh": "sh", "bash": "sh", "shell": "sh"}
DEFAULT_TIMEOUT_S = 120.0

_MARKER = re.compile(r"^\s*<!--\s*readme-test:\s*(.*?)\s*-->\s*$")
_FENCE = re.compile(r"^(?P<indent> {0,3})(?P<fence>`{3,}|~{3,})\s*(?P<info>[^`\s]*)")


@dataclass(frozen=True)
class Block:
    """A fenced code block to run."""

    line: int  # of the opening fence, 1-based
    lang: str  # "python" or "sh"
    code: str
    skip: str | None = None
    stack: bool = False
    stack_speed: str = "max"  # the stack's --speed
    timeout_s: float = DEFAULT_TIMEOUT_S
    background_s: float | None = None

    @property
    def label(self) -> str:
        first = next((ln.strip() for ln in self.code.splitlines() if ln.strip()), "")
        return f"L{self.line}-{self.lang}-{first[:40]}"


def _options(text: str, where: str) -> dict[str, object]:
    """A marker's options; ValueError naming the unknown or malformed one."""
    out: dict[str, object] = {}
    if text.startswith("skip"):
        reason = text[4:].lstrip(":").strip()
        if not reason:
            raise ValueError(f"{where}: 'skip' needs a reason: <!-- readme-test: skip: WHY -->")
        return {"skip": reason}
    for item in filter(None, (part.strip() for part in text.split(","))):
        name, _, value = item.partition("=")
        if name in ("stack", "no-stack") and not value:
            out["stack"] = name == "stack"
        elif name in ("timeout", "background") and value:
            try:
                seconds = float(value)
            except ValueError:
                raise ValueError(f"{where}: {name}={value!r} is not a number of seconds") from None
            out["timeout_s" if name == "timeout" else "background_s"] = seconds
        else:
            raise ValueError(f"{where}: unknown readme-test option {item!r}")
    return out


def code_blocks(markdown: str, source: str = "README.md") -> list[Block]:
    """The python and sh blocks of a Markdown page, with their markers' options."""
    lines = markdown.splitlines()
    blocks: list[Block] = []
    i = 0
    while i < len(lines):
        opening = _FENCE.match(lines[i])
        if opening is None:
            i += 1
            continue
        fence = opening["fence"]
        start = i
        i += 1
        body = []
        while i < len(lines) and not lines[i].strip().startswith(fence[0] * len(fence)):
            body.append(lines[i])
            i += 1
        i += 1  # the closing fence
        lang = LANGUAGES.get(opening["info"].lower())
        above = lines[start - 1] if start > 0 else ""
        marker = _MARKER.match(above)
        if lang is None:
            if marker:
                where = f"{source}:{start}"
                raise ValueError(f"{where}: a readme-test marker on a block that is not python or sh")
            continue
        options = _options(marker.group(1), f"{source}:{start}") if marker else {}
        options.setdefault("stack", lang == "python")
        blocks.append(Block(start + 1, lang, "\n".join(body) + "\n", **options))  # type: ignore[arg-type]  # _options checks the keys
    return blocks


def _namespaces_work() -> bool:
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return False
    probe = subprocess.run(
        ["unshare", "--net", "ip", "link", "set", "lo", "up"], capture_output=True, check=False
    )
    return probe.returncode == 0


NEEDS_NAMESPACE = pytest.mark.skipif(
    not _namespaces_work(), reason="needs a private network namespace (unshare --net, as root)"
)


def run_block(block: Block, cwd: Path) -> subprocess.CompletedProcess[str]:
    path = cwd / f".readme-block-{block.line}.{'py' if block.lang == 'python' else 'sh'}"
    path.write_text(block.code)
    cmd = ["unshare", "--net", sys.executable, str(RUNNER), block.lang, str(path)]
    cmd += ["--timeout", str(block.timeout_s)]
    if block.stack:
        cmd += ["--stack", "--stack-speed", block.stack_speed]
    if block.background_s is not None:
        cmd += ["--background", str(block.background_s)]
    # The reader's shell: this environment's python and fofro first on PATH.
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}"}
    try:
        return subprocess.run(
            cmd, cwd=cwd, env=env, capture_output=True, text=True, check=False, timeout=block.timeout_s + 60.0
        )
    finally:
        path.unlink()


@pytest.fixture(scope="module")
def reader_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One working directory for all the README's blocks, as for a reader in a shell at the
    clone's root: the example files are there, and what the blocks write stays out of the clone."""
    where = tmp_path_factory.mktemp("readme")
    (where / "examples").symlink_to(REPO / "examples", target_is_directory=True)
    return where


README_BLOCKS = code_blocks(README.read_text())


def readme_block(containing: str) -> Block:
    """The one README block whose code contains `containing` (for the tests that run a block
    their own way)."""
    found = [b for b in README_BLOCKS if containing in b.code]
    assert len(found) == 1, f"{len(found)} README blocks contain {containing!r}"
    return found[0]


@NEEDS_NAMESPACE
@pytest.mark.parametrize("block", README_BLOCKS, ids=[b.label for b in README_BLOCKS])
def test_readme_block_runs(block: Block, reader_dir: Path) -> None:
    if block.skip is not None:
        pytest.skip(f"README.md:{block.line}: {block.skip}")
    done = run_block(block, reader_dir)
    assert done.returncode == 0, (
        f"README.md:{block.line} ({block.lang}) exited {done.returncode}\n--- block\n{block.code}"
        f"--- stdout\n{done.stdout[-3000:]}\n--- stderr\n{done.stderr[-3000:]}"
    )


def test_the_readme_has_blocks_to_run() -> None:
    assert any(b.skip is None for b in README_BLOCKS), "README.md has no python or sh block that runs"


@NEEDS_NAMESPACE
def test_the_minimal_pymavlink_ground_station_flies_holds_and_lands(tmp_path: Path) -> None:
    """Heartbeats, a target stream before OFFBOARD, 5 m held in OFFBOARD, LAND, disarmed: the
    script checks each itself and exits 1 if one fails. In real time, as against `fofro sitl`:
    the script sends each command once, and in lockstep a loaded machine can make mavutil's
    socket (the kernel's default buffer) drop the COMMAND_ACK among the faster telemetry."""
    snippet = readme_block("def spin(seconds)")
    block = Block(snippet.line, "python", snippet.code, stack=True, stack_speed="1", timeout_s=120.0)
    done = run_block(block, tmp_path)
    assert done.returncode == 0, done.stdout + done.stderr
    lines = done.stdout.splitlines()
    assert lines[:3] == ["armed", "OFFBOARD: climbing to 5 m", "held 5 m for 5 s; landing"]
    assert lines[-1].startswith("landed and disarmed at z = ")
    assert -0.25 < float(lines[-1].split("= ")[1].split()[0]) < -0.15  # resting on the ground again


# -- the harness itself ---------------------------------------------------------------------------

_PAGE = """\
Intro.

```sh
fofro --help
```

<!-- readme-test: skip: an interactive session -->
```sh
mavproxy.py
```

```json
{"not": "code"}
```

<!-- readme-test: no-stack, timeout=5 -->
````python
print("```")
````

<!-- readme-test: stack, background=3 -->
~~~bash
fofro sitl
~~~
"""


def test_blocks_and_markers_are_read() -> None:
    blocks = code_blocks(_PAGE)
    assert [(b.line, b.lang, b.code, b.skip, b.stack, b.timeout_s, b.background_s) for b in blocks] == [
        (3, "sh", "fofro --help\n", None, False, DEFAULT_TIMEOUT_S, None),
        (8, "sh", "mavproxy.py\n", "an interactive session", False, DEFAULT_TIMEOUT_S, None),
        (17, "python", 'print("```")\n', None, False, 5.0, None),
        (22, "sh", "fofro sitl\n", None, True, DEFAULT_TIMEOUT_S, 3.0),
    ]


@pytest.mark.parametrize(
    ("marker", "problem"),
    [
        ("skip", "'skip' needs a reason"),
        ("skip:", "'skip' needs a reason"),
        ("timeout=soon", "timeout='soon' is not a number"),
        ("stak", "unknown readme-test option 'stak'"),
    ],
)
def test_bad_markers_are_errors(marker: str, problem: str) -> None:
    with pytest.raises(ValueError, match=re.escape(problem)):
        code_blocks(f"<!-- readme-test: {marker} -->\n```sh\ntrue\n```\n")


def test_a_marker_on_a_block_that_does_not_run_is_an_error() -> None:
    with pytest.raises(ValueError, match="not python or sh"):
        code_blocks("<!-- readme-test: skip: x -->\n```text\nhello\n```\n")


@NEEDS_NAMESPACE
@pytest.mark.parametrize(
    ("block", "expected"),
    [
        (Block(1, "sh", "true\nfalse\ntrue\n"), 1),  # -e: a failing line fails the block
        (Block(1, "sh", "false | true\n"), 1),  # pipefail
        (Block(1, "python", "raise SystemExit(3)\n"), 3),
        (Block(1, "python", "import asyncio\nawait asyncio.sleep(0)\n"), 0),  # top-level await
        (Block(1, "sh", "sleep 30\n", timeout_s=1.0), 1),  # over its timeout
        # Stopped by SIGINT. `exec`, so that sleep takes the signal itself: one that landed
        # between bash's fork of sleep and its exec would be taken by bash's handler in the
        # child and lost, and bash waits for its foreground child before acting on its own.
        (Block(1, "sh", "exec sleep 30\n", background_s=0.5, timeout_s=5.0), 0),
        (Block(1, "sh", "true\n", background_s=2.0), 1),  # a server that does not stay up
    ],
)
def test_the_runner_reports_failures(block: Block, expected: int, tmp_path: Path) -> None:
    assert run_block(block, tmp_path).returncode == expected


@NEEDS_NAMESPACE
def test_blocks_see_the_default_ports_free_and_the_stack_on_them(tmp_path: Path) -> None:
    code = (
        "from ground.client import GroundClient\n"
        "with GroundClient.connect('udpin:127.0.0.1:14550', heartbeat_timeout_s=20) as gcs:\n"
        "    print(gcs.wait_until(lambda t: t.position_ned_m is not None, 10.0).position_ned_m)\n"
    )
    done = run_block(Block(1, "python", code, stack=True), tmp_path)
    assert done.returncode == 0, done.stderr
