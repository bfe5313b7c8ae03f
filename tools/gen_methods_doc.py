"""Regenerate docs/methods.md from the methods' option declarations.

Run ``python tools/gen_methods_doc.py`` after changing a declaration; a test fails while
the page and the declarations disagree.
"""

from __future__ import annotations

from pathlib import Path

from magfit.methods import registry

HEADER = """# Methods and their options

This page is generated from the option declarations in the code
(`python tools/gen_methods_doc.py`); do not edit it by hand. Give options as
`magfit fit … --option NAME=VALUE` or as keywords of `magfit.fit`. An unknown name or an
invalid value is refused before any work, with the valid names or values. The mathematics
of each method is in [theory.md](theory.md).

"""


def main() -> None:
    path = Path(__file__).resolve().parents[1] / "docs" / "methods.md"
    path.write_text(HEADER + registry.option_tables() + "\n", encoding="utf-8")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
