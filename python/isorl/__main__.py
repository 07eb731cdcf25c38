"""`python -m isorl ...`: the command line, run in this process (`isorl --help`)."""

import sys

from . import _isorl


def main(argv=None) -> int:
    kind, _, text = _isorl.cli(list(sys.argv[1:] if argv is None else argv))
    if kind in ("ok", "help"):
        print(text, end="")
        return 0
    if kind == "usage":
        print(text, end="", file=sys.stderr)
        return 2
    print(f"error: {text}", file=sys.stderr)
    return 1


if __name__ == "__main__":
    sys.exit(main())
