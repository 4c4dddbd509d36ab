#!/usr/bin/env python3
"""Write the generated reference pages of docs/ from the code they describe.

    python tools/docs_reference.py           # rewrite docs/reference/parameters.md and cli.md
    python tools/docs_reference.py --check   # exit 1, naming the pages, when either is out of date

The parameter page comes from flexjoint_ros/parameters/schema.py, the command-line page from
flexjoint_ros/app/cli.py's parser; test/test_docs.py runs the same comparison.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from flexjoint_ros.app.clireference import cli_markdown
from flexjoint_ros.parameters.reference import parameters_markdown

REFERENCE = Path(__file__).resolve().parent.parent / "docs" / "reference"
PAGES = {"parameters.md": parameters_markdown, "cli.md": cli_markdown}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="compare only; exit 1 if a page is out of date")
    args = parser.parse_args()
    stale = []
    for name, render in PAGES.items():
        path = REFERENCE / name
        text = render()
        if path.exists() and path.read_text(encoding="utf-8") == text:
            continue
        stale.append(path)
        if not args.check:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text, encoding="utf-8")
            print(f"wrote {path}")
    if args.check and stale:
        print("out of date (run python tools/docs_reference.py): " + ", ".join(map(str, stale)), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
