"""Writes the published JSON Schemas of the wire messages (``messages.json_schemas``).

``python -m dtccl.protocol.schemas [DIR]`` (default ``docs/schemas``) writes
``clip-header.schema.json`` and ``clip-ack.schema.json``; tests/protocol checks that the
committed files are what the models generate, so a changed model means regenerated files.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from dtccl.protocol.messages import json_schemas


def render(schema: dict) -> str:
    """The file's text: 2-space indented, keys in the model's order, a final newline."""
    return json.dumps(schema, indent=2, ensure_ascii=False) + "\n"


def write_schemas(folder: str | Path) -> list[Path]:
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name, schema in json_schemas().items():
        path = out / name
        path.write_text(render(schema), encoding="utf-8")
        written.append(path)
    return written


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    for path in write_schemas(args[0] if args else "docs/schemas"):
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
