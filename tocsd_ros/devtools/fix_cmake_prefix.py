"""Point CMake files of the ros-jazzy-* wheels at this interpreter's include directories.

The wheels were built under /opt/python/cp311-cp311; some exported ``*.cmake`` files
under <prefix>/share name that prefix for the Python and numpy include directories,
which makes CMake fail with "Imported target ... includes non-existent path".
Rewrites them to the running interpreter's real paths. Idempotent.

Usage: <venv>/bin/python tocsd_ros/devtools/fix_cmake_prefix.py [<prefix>]   (default: sys.prefix)
"""
import sys
import sysconfig
from pathlib import Path

import numpy

BUILD_PREFIX = '/opt/python/cp311-cp311'
REPLACEMENTS = {
    BUILD_PREFIX + '/lib/python3.11/site-packages/numpy/_core/include': numpy.get_include(),
    BUILD_PREFIX + '/include/python3.11': sysconfig.get_paths()['include'],
}


def main(argv):
    prefix = Path(argv[1] if len(argv) > 1 else sys.prefix)
    changed = 0
    for path in sorted((prefix / 'share').rglob('*.cmake')):
        try:
            text = path.read_text()
        except (UnicodeDecodeError, OSError):
            continue
        if BUILD_PREFIX not in text:
            continue
        new = text
        for old, real in REPLACEMENTS.items():
            new = new.replace(old, real)
        if new != text:
            path.write_text(new)
            changed += 1
        if BUILD_PREFIX in new:
            print(f'warning: {path} still names {BUILD_PREFIX}', file=sys.stderr)
    print(f'fix_cmake_prefix: {changed} file(s) rewritten under {prefix / "share"}')


if __name__ == '__main__':
    main(sys.argv)
