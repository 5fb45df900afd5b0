"""Packaging rules from the foundation issue."""

import subprocess
import sys

import vpigeon
from vpigeon import cli


def test_cli_lists_commands(capsys):
    assert cli.main([]) == 0
    out = capsys.readouterr().out
    for name in cli.COMMANDS:
        assert name in out


def test_unknown_command_exits_2(capsys):
    assert cli.main(["no-such-command"]) == 2
    assert "unknown command" in capsys.readouterr().err


def test_every_command_module_imports():
    import importlib

    for module, _ in cli.COMMANDS.values():
        assert hasattr(importlib.import_module(module), "main"), module


def test_controller_never_imports_model_export():
    """Importing every controller module must not pull in the training code."""
    code = (
        "import pkgutil, importlib, sys, controller\n"
        "for m in pkgutil.walk_packages(controller.__path__, 'controller.'):\n"
        "    importlib.import_module(m.name)\n"
        "bad = [m for m in sys.modules if m == 'model_export' or m.startswith('model_export.')]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_version_string():
    assert vpigeon.__version__.count(".") == 2


def test_tests_share_helpers_through_conftest_or_helpers_never_other_test_modules():
    """A test module imports conftest or tests/helpers/, never another test_*.py module."""
    import ast
    from pathlib import Path

    tests = Path(__file__).parent
    offenders = []
    for path in sorted(tests.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            offenders += [f"{path.relative_to(tests)}: {n}" for n in names if n.split(".")[0].startswith("test_")]
    assert not offenders, offenders
