"""Packaging for tocsd_ros (ament_python; also installable with plain pip)."""
import os
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'tocsd_ros'
HERE = os.path.dirname(os.path.abspath(__file__))


def tree(src, dest):
    """data_files entries for every file below `src`, keeping sub-folders under `dest`."""
    entries = {}
    for root, _dirs, files in os.walk(os.path.join(HERE, src)):
        rel_root = os.path.relpath(root, HERE)
        paths = sorted(os.path.join(rel_root, f) for f in files
                       if not f.endswith(('.pyc', '~')))
        if paths:
            sub = os.path.relpath(root, os.path.join(HERE, src))
            target = dest if sub == '.' else os.path.join(dest, sub)
            entries[target] = paths
    return sorted(entries.items())


share = os.path.join('share', PACKAGE)
data_files = [
    ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
    (share, ['package.xml']),
    (os.path.join(share, 'launch'), sorted(glob(os.path.join(PACKAGE, 'launch', '*.launch.py')))),
] + tree('config', os.path.join(share, 'config'))

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(include=[PACKAGE, PACKAGE + '.*']),
    package_data={PACKAGE: ['py.typed']},
    data_files=data_files,
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='tocsd_ros maintainers',
    maintainer_email='maintainers@tocsd-ros.org',
    description='Multi-contact motion planning service (CEM-MD over whole-body trajectory optimisation) for ROS 2.',
    license='BSD-3-Clause',
    python_requires='>=3.10',
    entry_points={
        'console_scripts': [
            'planner = tocsd_ros.entry:planner',
            'replay = tocsd_ros.entry:replay',
            'tocsd = tocsd_ros.entry:tocsd',
        ],
    },
)
