"""The two packages build with colcon into a normal ROS 2 install space.

This is the route a full ROS 2 Jazzy install uses (`colcon build`, then
`ros2 run tocsd_ros planner`). Nothing is fetched from the network: colcon, the
ament/rosidl build tools and the dependencies all come from this venv.
"""
import os
import shutil
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
VENV = Path(sys.prefix)
IGNORE = shutil.ignore_patterns('__pycache__', '*.pyc', '*.egg-info', 'build', 'install', 'log')
PY_SITE = f'lib/python{sys.version_info.major}.{sys.version_info.minor}/site-packages'


def _copy_sources(src_dir):
    shutil.copytree(REPO / 'msg_defs' / 'tocsd_msgs', src_dir / 'tocsd_msgs', ignore=IGNORE)
    pkg = src_dir / 'tocsd_ros'
    pkg.mkdir()
    for name in ('package.xml', 'setup.py', 'setup.cfg', 'resource', 'config', 'tocsd_ros'):
        path = REPO / name
        if path.is_dir():
            shutil.copytree(path, pkg / name, ignore=IGNORE)
        else:
            shutil.copy2(path, pkg / name)


@pytest.fixture(scope='module')
def colcon_ws(tmp_path_factory):
    """A workspace with both packages, built once for this module."""
    colcon = VENV / 'bin' / 'colcon'
    if not colcon.exists():
        pytest.skip('colcon is not installed in this environment')
    ws = tmp_path_factory.mktemp('colcon_ws')
    _copy_sources(ws / 'src')
    env = dict(os.environ)
    env.update(AMENT_PREFIX_PATH=str(VENV), CMAKE_PREFIX_PATH=str(VENV),
               PATH=f'{VENV / "bin"}:{env.get("PATH", "/usr/bin:/bin")}',
               COLCON_HOME=str(ws / '.colcon'), PIP_NO_INDEX='1')
    for var in ('COLCON_PREFIX_PATH', 'PYTHONPATH'):
        env.pop(var, None)
    cmd = [str(colcon), '--log-base', str(ws / 'log'), 'build',
           '--base-paths', str(ws / 'src'),
           '--build-base', str(ws / 'build'), '--install-base', str(ws / 'install'),
           '--event-handlers', 'console_direct-', 'desktop_notification-',
           '--cmake-args', '-DBUILD_TESTING=OFF', f'-DPython3_EXECUTABLE={sys.executable}']
    start = time.monotonic()
    proc = subprocess.run(cmd, cwd=ws, env=env, capture_output=True, text=True, timeout=600)
    elapsed = time.monotonic() - start
    assert proc.returncode == 0, f'colcon build failed:\n{proc.stdout[-6000:]}\n{proc.stderr[-4000:]}'
    print(f'colcon build: {elapsed:.1f} s')
    return ws


def test_planner_executable_installed(colcon_ws):
    planner = colcon_ws / 'install' / 'tocsd_ros' / 'lib' / 'tocsd_ros' / 'planner'
    assert planner.is_file()
    assert planner.stat().st_mode & stat.S_IXUSR
    for exe in ('replay', 'tocsd'):
        assert (planner.parent / exe).is_file(), exe


def test_ament_index_entries(colcon_ws):
    install = colcon_ws / 'install'
    for pkg in ('tocsd_ros', 'tocsd_msgs'):
        marker = install / pkg / 'share' / 'ament_index' / 'resource_index' / 'packages' / pkg
        assert marker.is_file(), marker
        assert (install / pkg / 'share' / pkg / 'package.xml').is_file()


def test_config_installed_with_subfolders(colcon_ws):
    share = colcon_ws / 'install' / 'tocsd_ros' / 'share' / 'tocsd_ros'
    sources = [p for p in (REPO / 'config').rglob('*') if p.is_file() and '__pycache__' not in p.parts]
    assert sources, 'config/ holds no files'
    for path in sources:
        rel = path.relative_to(REPO)
        assert (share / rel).is_file(), f'{rel} not installed'


def test_ros2_run_lookup_and_generated_interfaces(colcon_ws, ros_env):
    """Find the executable the way `ros2 run` does and import the install space's tocsd_msgs."""
    install = colcon_ws / 'install'
    env = dict(ros_env)
    env.update(
        AMENT_PREFIX_PATH=os.pathsep.join([str(install / 'tocsd_ros'), str(install / 'tocsd_msgs'),
                                           str(VENV)]),
        PYTHONPATH=os.pathsep.join([str(install / 'tocsd_ros' / PY_SITE),
                                    str(install / 'tocsd_msgs' / PY_SITE)]),
        LD_LIBRARY_PATH=os.pathsep.join(filter(None, [str(install / 'tocsd_msgs' / 'lib'),
                                                      env.get('LD_LIBRARY_PATH', '')])))
    code = (
        'import os, ament_index_python as a, tocsd_msgs.srv as s;'
        'p = a.get_package_prefix("tocsd_ros");'
        'print(os.path.join(p, "lib", "tocsd_ros", "planner"));'
        'print(s.__file__);'
        'print(a.get_package_share_directory("tocsd_msgs"))')
    proc = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    planner, srv_module, msgs_share = proc.stdout.split()
    assert Path(planner) == install / 'tocsd_ros' / 'lib' / 'tocsd_ros' / 'planner'
    assert Path(srv_module).is_relative_to(install / 'tocsd_msgs')
    assert Path(msgs_share) == install / 'tocsd_msgs' / 'share' / 'tocsd_msgs'
