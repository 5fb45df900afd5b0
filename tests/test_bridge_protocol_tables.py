"""One table of protocol codes: the Python enums and the C header ``proto.h`` say the same thing."""

from __future__ import annotations

import re
from pathlib import Path

from firmware_bridge import messages as m

PROTO_H = Path(__file__).resolve().parents[1] / "firmware_bridge" / "firmware" / "src" / "core" / "proto.h"


def _c_enum(name: str) -> dict[str, int]:
    body = re.search(r"enum %s \{(.*?)\};" % name, PROTO_H.read_text(), re.S).group(1)
    out = {}
    for key, value in re.findall(r"(\w+)\s*=\s*([^,\n]+)", body):  # "5", "0x85", "1u << 3"
        base, _, shift = value.partition("<<")
        out[key] = int(base.strip().rstrip("u"), 0) << int(shift or 0)
    return out


def test_error_codes_match_the_c_header():
    c = {k.removeprefix("ERR_"): v for k, v in _c_enum("proto_error").items()}
    assert c == {e.name: int(e) for e in m.ErrorCode}
    assert m.ERROR_CODES == {int(e): e.name for e in m.ErrorCode}


def test_message_types_match_the_c_header():
    c = {k.removeprefix("MSG_"): v for k, v in _c_enum("proto_type").items()}
    assert c == {name: cls.TYPE for name, cls in m.BY_NAME.items()}


def test_status_bits_match_the_c_header():
    c = {k: v for k, v in _c_enum("proto_status").items()}
    assert c == {k: getattr(m, k) for k in c}
