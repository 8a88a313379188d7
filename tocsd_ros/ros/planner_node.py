"""Placeholder entry point; the real implementation replaces this file."""
import sys


def main(argv=None):
    print('not implemented yet', file=sys.stderr)
    return 2


if __name__ == '__main__':
    sys.exit(main())
