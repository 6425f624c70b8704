"""Render systemd/torquecomp.service (the gateway unit, on can0) from the template torquecomp@.service.

The two must not drift apart: tests/test_systemd_units.py checks that the committed file equals
this rendering. Run `python tools/render-gateway-unit.py` after editing the template.
"""

from __future__ import annotations

import sys
from pathlib import Path

UNIT_DIR = Path(__file__).resolve().parent.parent / "systemd"
HEADER = """\
# torquecomp: the engine net-torque compensator on the vehicle's CAN interface can0.
# GENERATED from torquecomp@.service by tools/render-gateway-unit.py: edit the template, then re-render.
# For another interface (a bench on vcan0) use the template: torquecomp@vcan0.service.
# Install layout and commands: docs/deployment.md.
"""


def render(template: str, interface: str = "can0") -> str:
    """The template with its instance fixed to `interface` and the template-only lines dropped."""
    body = [line for line in template.splitlines() if not line.startswith("DefaultInstance=")]
    while body and body[0].startswith("#"):
        body.pop(0)  # the template's own header comment
    return HEADER + "\n".join(body).replace("%i", interface) + "\n"


def main() -> int:
    text = render((UNIT_DIR / "torquecomp@.service").read_text(encoding="utf-8"))
    (UNIT_DIR / "torquecomp.service").write_text(text, encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
