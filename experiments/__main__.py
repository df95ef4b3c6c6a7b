"""``python -m experiments default``: the main job (placeholder until the full study lands)."""

import sys


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    print("experiments: nothing here yet", argv)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
