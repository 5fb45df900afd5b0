"""The fenced code blocks of README.md and docs/*.md, and running their shell blocks (a test helper).

The rules the docs follow (checked by tests/test_docs_examples.py):

- every fenced block names its language: ``sh`` for commands a user runs,
  ``text`` for synopses and output, ``toml``, ``python``, ...;
- every ``sh`` block runs in CI, as written, unless the line before it is
  ``<!-- not-run: REASON -->`` (the test lists every such block);
- ``<!-- ci: "OLD" -> "NEW"; ... -->`` before a block gives smaller sizes for
  CI: each OLD must occur in the block (so the comment cannot drift from it)
  and is replaced by NEW before the block runs;
- the ``sh`` blocks of one file run in order in one fresh folder holding a
  copy of ``docs/`` and ``tests/data/`` (and ``.venv`` linked to the running
  interpreter's environment), with ``bash -e -o pipefail``, so a block may use
  what an earlier block of the same file wrote.
"""

from __future__ import annotations

import dataclasses
import os
import re
import shutil
import signal
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOC_FILES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
SHELL = ("sh", "bash", "shell")
_FENCE = re.compile(r"^(\s*)```(.*)$")
_NOT_RUN = re.compile(r"^<!--\s*not-run:\s*(.*?)\s*-->$")
_CI = re.compile(r"^<!--\s*ci:\s*(.*?)\s*-->$")
_SUB = re.compile(r'"((?:[^"\\]|\\.)*)"\s*->\s*"((?:[^"\\]|\\.)*)"')
BLOCK_TIMEOUT_S = 600


@dataclasses.dataclass(frozen=True)
class Block:
    """One fenced block: where it is, its language, its text and its directives."""

    file: str
    line: int  # 1-based line of the opening fence
    lang: str
    text: str
    not_run: str | None = None
    subs: tuple[tuple[str, str], ...] = ()

    @property
    def name(self) -> str:
        return f"{self.file}:{self.line}"

    def script(self) -> str:
        """The block as CI runs it: each ``ci:`` substitution applied (ValueError if one does not match)."""
        text = self.text
        for old, new in self.subs:
            if old not in text:
                raise ValueError(f"{self.name}: the ci comment replaces {old!r}, which the block "
                                 "does not contain (update the comment with the block)")
            text = text.replace(old, new)
        return text


def _directives(lines: list[str], fence: int) -> tuple[str | None, tuple]:
    """``not-run`` reason and ``ci`` substitutions from the comment lines right above a fence."""
    not_run, subs = None, []
    i = fence - 1
    while i >= 0 and lines[i].strip().startswith("<!--"):
        text = lines[i].strip()
        if (m := _NOT_RUN.match(text)) is not None:
            not_run = m.group(1)
        elif (m := _CI.match(text)) is not None:
            subs = [(a.replace('\\"', '"'), b.replace('\\"', '"')) for a, b in _SUB.findall(m.group(1))]
        i -= 1
    return not_run, tuple(subs)


def blocks(path: Path) -> list[Block]:
    """Every fenced block of a Markdown file, in order."""
    lines = path.read_text(encoding="utf-8").splitlines()
    name = str(path.relative_to(ROOT))
    out, i = [], 0
    while i < len(lines):
        m = _FENCE.match(lines[i])
        if m is None:
            i += 1
            continue
        indent, lang = len(m.group(1)), m.group(2).strip()
        j = i + 1
        while j < len(lines) and not _FENCE.match(lines[j]):
            j += 1
        body = "\n".join(line[indent:] if line[:indent].strip() == "" else line for line in lines[i + 1:j])
        not_run, subs = _directives(lines, i)
        out.append(Block(name, i + 1, lang, body + "\n", not_run, subs))
        i = j + 1
    return out


def all_blocks() -> list[Block]:
    return [b for path in DOC_FILES for b in blocks(path)]


def shell_blocks() -> list[Block]:
    return [b for b in all_blocks() if b.lang in SHELL]


def make_workdir(where: Path) -> Path:
    """A fresh folder as the top of a clone looks to the docs: docs/, tests/data/, .venv."""
    where.mkdir(parents=True, exist_ok=True)
    shutil.copytree(ROOT / "docs", where / "docs")
    shutil.copytree(ROOT / "tests" / "data", where / "tests" / "data")
    (where / ".venv").symlink_to(Path(sys.prefix), target_is_directory=True)
    return where


def run_block(block: Block, workdir: Path) -> subprocess.CompletedProcess:
    """Run one shell block in ``workdir`` (its own process group, killed afterwards)."""
    env = {**os.environ, "PATH": f"{Path(sys.prefix) / 'bin'}{os.pathsep}{os.environ.get('PATH', '')}"}
    env.pop("NOTIFY_SOCKET", None)
    proc = subprocess.Popen(["bash", "-e", "-o", "pipefail", "-x", "-c", block.script()], cwd=workdir,
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    try:
        out, _ = proc.communicate(timeout=BLOCK_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, _ = proc.communicate()
        out += f"\n(killed after {BLOCK_TIMEOUT_S} s)"
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)  # whatever the block left running in the background
        except ProcessLookupError:
            pass
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, "")
