"""The README and docs/*.md tell the truth: every shell block a user would run runs, as written.

Rules and the runner are in ``tests/docs_blocks.py``. A block that cannot run
in CI carries ``<!-- not-run: reason -->`` and is listed in :data:`NOT_RUN`
below (so adding one is a visible decision); a block that needs smaller sizes
for CI carries ``<!-- ci: "OLD" -> "NEW" -->``.
"""

from __future__ import annotations

import subprocess
import sys

import pytest

from docs_blocks import all_blocks, make_workdir, run_block, shell_blocks
from conftest import require_egl

#: (file, first line of the block) of every shell block that CI does not run
NOT_RUN = {
    ("README.md", "make demo   # creates .venv, installs vpigeon, runs the main job on the bundled default"),
    ("README.md", "python3 -m venv /opt/vpigeon && /opt/vpigeon/bin/pip install ."),
    ("README.md", "systemctl start vpigeon-x.service"),
    ("docs/calibration.md", "vpigeon calibrate display --config rig.toml --show"),
    ("docs/bundle.md", "make bundle        # OPENBLAS_NUM_THREADS=1 nice -n 10 .venv/bin/python -m model_export.recipe"),
    ("docs/performance.md", "Xvfb :71 -screen 0 1280x720x24 -nolisten tcp &"),
    ("docs/performance.md", "mkdir -p /tmp/vp-d9976e4 build/paper && git archive d9976e4 | tar -x -C /tmp/vp-d9976e4"),
    ("docs/performance.md", "vpigeon bench model --model build/paper-2layer --test-data build/paper/test.npz "
                            "--json build/bench-model.json"),
}
_RUNNABLE = [b for b in shell_blocks() if b.not_run is None]


def test_every_fenced_block_names_its_language():
    unnamed = [b.name for b in all_blocks() if not b.lang]
    assert not unnamed, f"give these blocks a language (sh for commands, text otherwise): {unnamed}"


def test_the_blocks_that_do_not_run_are_listed_with_a_reason():
    marked = {(b.file, b.text.splitlines()[0]): b.not_run for b in shell_blocks() if b.not_run is not None}
    assert set(marked) == set(NOT_RUN), "update NOT_RUN with the <!-- not-run --> blocks of the docs"
    for key, reason in marked.items():
        assert len(reason) > 10, (key, reason)
    print("\nshell blocks not run in CI:\n" + "\n".join(f"  {f}: {line}\n    -> {marked[(f, line)]}"
                                                          for f, line in sorted(marked)))


def test_ci_substitutions_match_their_blocks():
    for b in _RUNNABLE:
        b.script()  # raises when a substitution no longer matches its block


def test_shell_blocks_hold_commands_not_synopses():
    """A synopsis (``[--opt X]``, ``--csv|--npz``) in an sh block would be run: it goes in a text block."""
    for b in shell_blocks():
        for line in b.text.splitlines():
            code = line.split(" #")[0]
            assert "[--" not in code and "|--" not in code, f"{b.name}: {line}"


@pytest.fixture(scope="session")
def doc_runs(tmp_path_factory):
    """Per doc file: its work folder and the results of the blocks run so far."""
    return {"dirs": {}, "results": {}, "factory": tmp_path_factory}


def _run_upto(doc_runs, block):
    same_file = [b for b in _RUNNABLE if b.file == block.file]
    if block.file not in doc_runs["dirs"]:
        name = block.file.replace("/", "_").replace(".", "_")
        doc_runs["dirs"][block.file] = make_workdir(doc_runs["factory"].mktemp(name) / "clone")
    for b in same_file[:same_file.index(block) + 1]:
        if b.name not in doc_runs["results"]:
            doc_runs["results"][b.name] = run_block(b, doc_runs["dirs"][b.file])
    failed = [x.name for x in same_file[:same_file.index(block)] if doc_runs["results"][x.name].returncode]
    return doc_runs["results"][block.name], failed


@pytest.mark.slow
@pytest.mark.parametrize("block", _RUNNABLE, ids=lambda b: b.name)
def test_shell_block_runs_as_written(block, doc_runs):
    require_egl()  # the rig, preview and calibration examples render
    result, failed_before = _run_upto(doc_runs, block)
    note = f" (earlier blocks of this file failed too: {', '.join(failed_before)})" if failed_before else ""
    assert result.returncode == 0, (f"{block.name} failed (exit {result.returncode}){note}:\n"
                                    f"{result.stdout[-6000:]}")
    assert "Traceback (most recent call last)" not in result.stdout, result.stdout[-6000:]


@pytest.mark.slow
def test_make_demo_runs_its_job(tmp_path):
    """What the README's `make demo` runs (after the install), shortened."""
    require_egl()
    proc = subprocess.run([sys.executable, "-m", "vpigeon.cli", "demo", "--seconds", "2", "--out",
                           str(tmp_path / "demo-out")], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "demo done" in proc.stdout and (tmp_path / "demo-out" / "preview.png").is_file()
    assert "starting" in proc.stderr and "session ended" in proc.stderr  # the daemon talks
