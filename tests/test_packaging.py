"""A quiet install: the current SPDX licence form, the licence files, pip output only on failure."""

from __future__ import annotations

import re
from pathlib import Path

from controller.config import tomllib

ROOT = Path(__file__).resolve().parents[1]


def _pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_license_is_an_spdx_expression_with_its_files():
    p = _pyproject()
    assert p["project"]["license"] == "MIT"  # a string: the table form is deprecated (setuptools warns)
    assert not any(c.startswith("License ::") for c in p["project"].get("classifiers", []))
    for pattern in p["project"]["license-files"]:
        assert list(ROOT.glob(pattern)), pattern
    assert "MIT License" in (ROOT / "LICENSE").read_text()


def test_build_backend_supports_the_spdx_form():
    (req,) = [r for r in _pyproject()["build-system"]["requires"] if r.startswith("setuptools")]
    m = re.fullmatch(r"setuptools>=(\d+)(\.\d+)*", req)
    assert m and int(m.group(1)) >= 77, req  # PEP 639 license / license-files: setuptools 77


def test_nwb_is_an_optional_extra_with_a_pinned_range():
    extras = _pyproject()["project"]["optional-dependencies"]
    (pin,) = extras["nwb"]
    assert re.fullmatch(r"pynwb>=[\d.]+,<\d+", pin)
    assert not any(d.startswith("pynwb") for d in _pyproject()["project"]["dependencies"])


def test_make_installs_quietly_and_shows_pip_output_only_on_failure():
    make = (ROOT / "Makefile").read_text()
    installs = [line.strip() for line in make.splitlines() if "pip install" in line]
    assert installs and all(">" in line and "|| { cat" in line for line in installs), installs
    assert "EXTRAS := test,nwb" in make
