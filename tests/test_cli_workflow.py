"""The `vpigeon` entry point: suggestions, logging set-up, closed pipes, errors without tracebacks."""

from __future__ import annotations

import io
import logging
import os
import subprocess
import sys
import types

import pytest

from vpigeon import cli, logsetup
from vpigeon.cliutil import ArgumentParser, output_dir, output_file, suggest
from vpigeon.errors import OutputPathError


def test_unknown_command_suggests_the_closest(capsys):
    assert cli.main(["trian", "--data", "x"]) == 2
    err = capsys.readouterr().err
    assert "error: unknown command 'trian'" in err and "hint: did you mean 'train'?" in err


def test_unknown_command_without_a_close_one_lists_the_commands(capsys):
    assert cli.main(["xyzzy"]) == 2
    err = capsys.readouterr().err
    assert "hint: the commands are listed below" in err and "session" in err


@pytest.mark.parametrize("argv, want", [
    (["session", "lsit", "x"], "did you mean 'list'?"),
    (["ctl", "--sokcet", "x", "status"], "did you mean --socket?"),
    (["ctl", "statsu"], "did you mean 'status'?"),
    (["session", "export", "x", "--nwbb"], "did you mean --nwb?"),
    (["device", "pign", "--url", "sim://"], "did you mean 'ping'?"),
])
def test_mistyped_subcommands_and_options_get_a_suggestion(argv, want, capsys):
    with pytest.raises(SystemExit) as exit_:
        cli.main(argv)
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert "error:" in err and f"hint: {want}" in err


def test_suggestion_parser_subparsers_share_the_class():
    p = ArgumentParser(prog="t")
    sub = p.add_subparsers(dest="cmd")
    assert isinstance(sub.add_parser("x"), ArgumentParser)
    assert suggest("stauts", ["status", "start"]) == "status" and suggest("zz", ["status"]) is None


def test_log_level_option(capsys):
    assert cli.main(["--log-level", "nope", "--version"]) == 2
    assert "--log-level 'nope' is not a log level" in capsys.readouterr().err
    assert cli.main(["--log-level=debug", "--version"]) == 0
    assert cli.main(["--log-level"]) == 2


def test_commands_log_at_their_default_level_and_at_log_level(monkeypatch, capsys):
    seen = {}

    def fake_main(argv):
        seen[argv[0]] = logging.getLogger().level
        logging.getLogger("controller.test").info("hello from %s", argv[0])
        return 0

    monkeypatch.setitem(sys.modules, "fake_cmd", types.SimpleNamespace(main=fake_main))
    monkeypatch.setitem(cli.COMMANDS, "run", ("fake_cmd", ""))
    monkeypatch.setitem(cli.COMMANDS, "ctl", ("fake_cmd", ""))
    monkeypatch.delenv("JOURNAL_STREAM", raising=False)
    assert cli.main(["run"]) == 0
    assert seen["run"] == logging.INFO
    assert "INFO controller.test: hello from run" in capsys.readouterr().err
    assert cli.main(["ctl"]) == 0 and seen["ctl"] == logging.WARNING
    assert "hello" not in capsys.readouterr().err
    assert cli.main(["--log-level", "debug", "ctl"]) == 0 and seen["ctl"] == logging.DEBUG


def test_journal_format_under_systemd(tmp_path, monkeypatch):
    path = tmp_path / "journal"
    with open(path, "w") as stream:
        st = os.fstat(stream.fileno())
        env = {"JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino}"}
        assert logsetup.under_journal(env, stream)
        assert not logsetup.under_journal({"JOURNAL_STREAM": "1:2"}, stream)
        assert not logsetup.under_journal({}, stream)
        monkeypatch.setattr(sys, "stderr", stream)
        handler = logsetup.configure(logging.INFO, env)
        try:
            logging.getLogger("controller.daemon").warning("two\nlines")
            logging.getLogger("controller.daemon").info("ready")
        finally:
            logsetup.remove(handler)
    text = path.read_text()
    assert text.splitlines() == ["<4>controller.daemon: two", "<4>lines", "<6>controller.daemon: ready"]


def test_closed_stdout_ends_quietly(tmp_path):
    """`vpigeon ... | head` closes the pipe early: no BrokenPipeError traceback."""
    read_end, write_end = os.pipe()
    os.close(read_end)  # the reader is gone before the first write
    proc = subprocess.run([sys.executable, "-m", "vpigeon.cli", "--help"], stdout=write_end,
                          stderr=subprocess.PIPE, text=True)
    os.close(write_end)
    assert proc.returncode == 141 and proc.stderr == ""
    read_end, write_end = os.pipe()
    os.close(read_end)
    proc = subprocess.run([sys.executable, "-m", "vpigeon.cli", "session", "list", str(tmp_path)],
                          stdout=write_end, stderr=subprocess.PIPE, text=True)
    os.close(write_end)
    assert proc.returncode == 141 and "Traceback" not in proc.stderr


def test_an_unexpected_os_error_on_a_file_is_an_error_line(monkeypatch, capsys):
    def fake_main(argv):
        open("/nonexistent/dir/file.txt")

    monkeypatch.setitem(sys.modules, "fake_cmd", types.SimpleNamespace(main=fake_main))
    monkeypatch.setitem(cli.COMMANDS, "demo", ("fake_cmd", ""))
    assert cli.main(["demo"]) == 2
    err = capsys.readouterr().err
    assert "error: /nonexistent/dir/file.txt: No such file or directory" in err and "hint:" in err


def test_output_paths_one_rule(tmp_path):
    out = output_file(tmp_path / "a" / "b" / "x.json")
    assert out.parent.is_dir()
    assert output_dir(tmp_path / "c" / "d").is_dir()
    (tmp_path / "f").write_text("x")
    with pytest.raises(OutputPathError, match="is a file, not a folder"):
        output_dir(tmp_path / "f")
    with pytest.raises(OutputPathError, match="a file is in the way"):
        output_file(tmp_path / "f" / "x.json")
    with pytest.raises(OutputPathError, match="is a folder, not a file"):
        output_file(tmp_path / "c")


def test_bench_checks_its_output_paths_before_running(tmp_path, monkeypatch, capsys):
    from benchmarks import cli as bench_cli
    from benchmarks import model_step
    monkeypatch.setattr(model_step, "main", lambda argv: pytest.fail("the benchmark ran"))
    (tmp_path / "f").write_text("x")
    assert cli.main(["bench", "model", "--json", str(tmp_path / "f" / "x.json")]) == 2
    assert "a file is in the way" in capsys.readouterr().err
    assert cli.main(["bench", "--seconds", "1", f"--json={tmp_path}"]) == 2
    assert "is a folder, not a file" in capsys.readouterr().err
    ran = []
    monkeypatch.setattr(model_step, "main", lambda argv: ran.append(argv) or 0)
    assert cli.main(["bench", "model", "--json", str(tmp_path / "new" / "x.json")]) == 0
    assert ran and (tmp_path / "new").is_dir()
    assert bench_cli.option_values(["--json", "a", "--json=b", "--raw", "c"], "--json") == ["a", "b"]


def test_bench_unknown_benchmark_suggests(capsys):
    assert cli.main(["bench", "modle"]) == 2
    assert "did you mean 'model'?" in capsys.readouterr().err


class _Tty(io.StringIO):
    def isatty(self):
        return True


def test_bench_wall_progress_bar_counts_to_the_planned_total():
    from benchmarks.cli import WallProgress, planned_rig_seconds
    out = _Tty()
    with WallProgress(3, "bench rig", file=out) as progress:
        progress._t0 -= 2.0  # two seconds in
        progress.tick()
        progress._t0 -= 5.0  # past the plan: held at total - 1 until the run ends
        progress.tick()
    text = out.getvalue()
    assert "bench rig" in text and "3/3 s" in text and "2/3 s" in text
    assert planned_rig_seconds(["--seconds", "10", "--naive-seconds", "0"]) == 10 + 10  # ours, serial
    assert planned_rig_seconds(["--seconds", "10", "--serial-seconds", "2", "--naive-seconds", "5"]) == 17
    assert planned_rig_seconds(["--seconds", "10", "--variants", "ours"]) == 10
