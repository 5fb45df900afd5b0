"""The C side of the sync device: unit tests of the portable core on the host
(against the shared vectors) and the ATmega328P build with its size report.

Both run ``make -C firmware_bridge/firmware``; a missing toolchain skips
locally and fails in CI (tests/conftest.py).
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

from conftest import require_program

FIRMWARE = Path(__file__).resolve().parents[1] / "firmware_bridge" / "firmware"
ATMEGA328P_FLASH_BYTES = 32768 - 512  # minus the Optiboot bootloader
ATMEGA328P_SRAM_BYTES = 2048
STACK_RESERVE_BYTES = 512


def _make(target: str) -> subprocess.CompletedProcess:
    require_program("make", "apt-get install make")
    return subprocess.run(["make", "-s", "-C", str(FIRMWARE), target], capture_output=True, text=True, timeout=300)


def test_c_unit_tests_pass_against_shared_vectors():
    require_program("cc", "apt-get install gcc")
    result = _make("test")
    out = result.stdout + result.stderr
    assert result.returncode == 0, out
    summary = re.search(r"(\d+) passed, (\d+) failed", out)
    assert summary, out
    assert int(summary.group(2)) == 0
    assert int(summary.group(1)) > 1000  # codec sweeps + vectors + behaviour checks
    vectors = re.search(r"vectors: (\d+) lines checked", out)
    assert vectors and int(vectors.group(1)) >= 13, out  # at least one of every message type


def test_avr_build_fits_the_atmega328p():
    require_program("avr-gcc", "apt-get install gcc-avr avr-libc binutils-avr")
    require_program("avr-size", "apt-get install binutils-avr")
    result = _make("avr")
    out = result.stdout + result.stderr
    assert result.returncode == 0, out
    program = re.search(r"Program:\s+(\d+) bytes", out)
    data = re.search(r"Data:\s+(\d+) bytes", out)
    assert program and data, out
    assert 1000 < int(program.group(1)) < ATMEGA328P_FLASH_BYTES
    assert int(data.group(1)) < ATMEGA328P_SRAM_BYTES - STACK_RESERVE_BYTES
    hex_file = FIRMWARE / "build" / "avr" / "vpigeon-fw.hex"
    assert hex_file.read_text().startswith(":")


def test_receive_path_survives_random_input_under_sanitizers():
    """tests/fuzz_framer.c without clang: 20000 pseudo-random inputs into the core,
    under ASan/UBSan; it aborts on a malformed reply, inconsistent counters, or a
    good PING left unanswered after the garbage."""
    require_program("cc", "apt-get install gcc")
    result = _make("fuzz-smoke")
    out = result.stdout + result.stderr
    assert result.returncode == 0, out
    assert "20000 inputs, no failure" in out
