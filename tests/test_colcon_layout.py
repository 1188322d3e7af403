"""The five packages build with colcon and their executables resolve the way `ros2 run` does.

`ros2 run P E` finds the prefix of P through the ament index (AMENT_PREFIX_PATH, the marker
share/ament_index/resource_index/packages/P) and executes <prefix>/lib/P/E through its
shebang. The ROS 2 CLI is not on PyPI, so these tests do the same steps with
ament_index_python against a colcon build made from a copy of the packages, in the
environment that `source install/setup.bash` gives.

The first group checks the package manifests without colcon and always runs.
"""

import os
import re
import shutil
import subprocess
import sys
import time
import warnings
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ['pkm_msgs_py', 'pkm_controller', 'pkm_plant', 'pkm_shaper', 'bringup_scripts']
# Workspace packages each one imports (docs/architecture.md).
WORKSPACE_DEPENDS = {
    'pkm_msgs_py': set(),
    'pkm_controller': {'pkm_msgs_py'},
    'pkm_plant': {'pkm_msgs_py'},
    'pkm_shaper': {'pkm_msgs_py', 'pkm_controller', 'pkm_plant'},
    'bringup_scripts': {'pkm_msgs_py', 'pkm_controller', 'pkm_plant', 'pkm_shaper'},
}
# (package, executable, module:function) as declared in each setup.py.
EXECUTABLES = [
    ('pkm_plant', 'plant', 'pkm_plant.plant_node:main'),
    ('pkm_controller', 'controller', 'pkm_controller.controller_node:main'),
    ('pkm_shaper', 'shaper', 'pkm_shaper.shaper_node:main'),
    ('bringup_scripts', 'pkm', 'bringup_scripts.cli:main'),
]


COLCON = Path(sys.executable).parent / 'colcon'
BUILD_TIMEOUT_S = 300
RUN_TIMEOUT_S = 120
# A missing module of the workspace itself, as opposed to any other error.
MISSING_OWN_MODULE = re.compile(
    r"ModuleNotFoundError: No module named '((?:pkm_\w+|bringup_scripts)[\w.]*)'")


def _manifest(pkg):
    return ET.parse(ROOT / pkg / 'package.xml').getroot()


def _module_file(spec):
    module = spec.split(':')[0]
    return ROOT / module.split('.')[0] / Path(*module.split('.')).with_suffix('.py')


# --- manifests (no colcon needed) ----------------------------------------------------------


@pytest.mark.parametrize('pkg', PACKAGES)
def test_package_manifest_is_format_3_ament_python(pkg):
    root = _manifest(pkg)
    assert root.tag == 'package' and root.get('format') == '3'
    assert root.findtext('name') == pkg
    assert root.findtext('export/build_type') == 'ament_python'
    assert (ROOT / pkg / 'resource' / pkg).is_file(), 'ament index marker resource/<pkg>'
    assert (ROOT / pkg / pkg / '__init__.py').is_file()


@pytest.mark.parametrize('pkg', PACKAGES)
def test_setup_cfg_installs_scripts_where_ros2_run_looks(pkg):
    text = (ROOT / pkg / 'setup.cfg').read_text()
    assert f'script_dir=$base/lib/{pkg}' in text
    assert f'install_scripts=$base/lib/{pkg}' in text


@pytest.mark.parametrize('pkg', PACKAGES)
def test_package_xml_declares_workspace_dependencies(pkg):
    declared = {e.text for e in _manifest(pkg).iter('exec_depend')}
    assert WORKSPACE_DEPENDS[pkg] <= declared
    # Nothing may depend on bringup_scripts, the composition root.
    assert 'bringup_scripts' not in declared


def test_workspace_dependency_graph_has_no_cycle():
    declared = {
        pkg: {e.text for e in _manifest(pkg).iter('exec_depend')} & set(PACKAGES)
        for pkg in PACKAGES}
    done, visiting = set(), []

    def visit(pkg):
        assert pkg not in visiting, f'dependency cycle: {visiting + [pkg]}'
        if pkg in done:
            return
        visiting.append(pkg)
        for dep in declared[pkg]:
            visit(dep)
        visiting.pop()
        done.add(pkg)

    for pkg in PACKAGES:
        visit(pkg)


@pytest.mark.parametrize('pkg, exe, spec', EXECUTABLES)
def test_pip_install_puts_console_script_in_venv_bin(pkg, exe, spec):
    from importlib import metadata
    try:
        dist = metadata.distribution(pkg)
    except metadata.PackageNotFoundError:
        pytest.skip(f'{pkg} is not pip-installed in this environment (run `make venv`)')
    eps = {e.name: e.value for e in dist.entry_points if e.group == 'console_scripts'}
    assert eps.get(exe) == spec
    script = Path(sys.executable).parent / exe
    assert script.is_file() and os.access(script, os.X_OK), script


@pytest.mark.parametrize('pkg, exe, spec', EXECUTABLES)
def test_console_script_module_exists(pkg, exe, spec):
    assert _module_file(spec).is_file(), f'{exe}: {spec} names a module that does not exist'


# --- colcon build + ros2-run-style resolution ----------------------------------------------


def _sourced_env(install, base_env):
    """Environment after `source <install>/setup.bash`, as a user of `ros2 run` has it."""
    out = subprocess.run(
        ['bash', '-c', 'source "$0/setup.bash" >/dev/null && env -0', str(install)],
        env=base_env, capture_output=True, timeout=RUN_TIMEOUT_S, check=True).stdout
    return dict(item.split('=', 1) for item in out.decode().split('\0') if '=' in item)


@pytest.fixture(scope='module')
def colcon_install(tmp_path_factory):
    if not COLCON.is_file():
        pytest.skip(f'colcon is not installed next to {sys.executable} '
                    '(pip install colcon-common-extensions, or `make venv`)')
    work = tmp_path_factory.mktemp('colcon_ws')
    ignore = shutil.ignore_patterns('__pycache__', '*.egg-info', '.pytest_cache')
    for pkg in PACKAGES:
        shutil.copytree(ROOT / pkg, work / 'src' / pkg, ignore=ignore)
    base_env = {k: v for k, v in os.environ.items()
                if k not in ('COLCON_PREFIX_PATH', 'PYTHONPATH', 'COLCON_DEFAULTS_FILE')}
    # The venv is the underlay, as /opt/ros/jazzy is on a ROS 2 install.
    base_env['AMENT_PREFIX_PATH'] = sys.prefix
    base_env['COLCON_HOME'] = str(work / 'colcon_home')
    start = time.monotonic()
    proc = subprocess.run(
        [str(COLCON), '--log-base', str(work / 'log'), 'build',
         '--base-paths', str(work / 'src'),
         '--build-base', str(work / 'build'), '--install-base', str(work / 'install'),
         '--event-handlers', 'console_direct-', 'console_cohesion-'],
        cwd=work, env=base_env, capture_output=True, text=True, timeout=BUILD_TIMEOUT_S)
    seconds = time.monotonic() - start
    assert proc.returncode == 0, f'colcon build failed:\n{proc.stdout}\n{proc.stderr}'
    print(f'colcon build of {len(PACKAGES)} packages: {seconds:.1f} s')
    if seconds > 60:
        warnings.warn(f'colcon build of {len(PACKAGES)} packages took {seconds:.0f} s')
    install = work / 'install'
    return install, _sourced_env(install, base_env), work


def test_colcon_build_installs_index_markers_manifests_and_data(colcon_install):
    install, env, _ = colcon_install
    for pkg in PACKAGES:
        prefix = install / pkg
        assert (prefix / 'share/ament_index/resource_index/packages' / pkg).is_file()
        assert (prefix / 'share' / pkg / 'package.xml').is_file()
    presets = sorted(p.name for p in (ROOT / 'pkm_msgs_py/pkm_msgs_py/presets').glob('*.yaml'))
    params = install / 'pkm_msgs_py/share/pkm_msgs_py/params'
    assert presets and sorted(p.name for p in params.glob('*.yaml')) == presets
    launch = sorted(p.name for p in (ROOT / 'bringup_scripts/bringup_scripts/launch')
                    .glob('*.launch.py'))
    share_launch = install / 'bringup_scripts/share/bringup_scripts/launch'
    assert sorted(p.name for p in share_launch.glob('*.launch.py')) == launch
    for pkg in PACKAGES:
        assert str(install / pkg) in env['AMENT_PREFIX_PATH'].split(os.pathsep)


def _resolve_like_ros2_run(pkg, exe, env, monkeypatch):
    from ament_index_python.packages import get_package_prefix
    monkeypatch.setenv('AMENT_PREFIX_PATH', env['AMENT_PREFIX_PATH'])
    return Path(get_package_prefix(pkg)) / 'lib' / pkg / exe


def _shebang_interpreter(path):
    with open(path, 'rb') as f:
        first = f.readline().decode(errors='replace')
    assert first.startswith('#!'), f'{path} has no shebang: {first!r}'
    words = first[2:].split()
    if Path(words[0]).name == 'env':
        words = words[1:]
    return Path(shutil.which(words[0]) or words[0])


def _fail_if_own_module_missing(spec, stderr=''):
    """A missing module of the workspace fails the test with its name (not a bare traceback)."""
    source = _module_file(spec)
    if not source.is_file():
        pytest.fail(f'{source.relative_to(ROOT)}, the module of {spec}, does not exist')
    missing = MISSING_OWN_MODULE.search(stderr)
    if missing:
        pytest.fail(f'workspace module {missing.group(1)} is missing (importing {spec})')


@pytest.mark.parametrize('pkg, exe, spec', EXECUTABLES)
def test_ros2_run_finds_executable_in_install_space(colcon_install, monkeypatch,
                                                     pkg, exe, spec):
    install, env, _ = colcon_install
    path = _resolve_like_ros2_run(pkg, exe, env, monkeypatch)
    assert path == install / pkg / 'lib' / pkg / exe
    assert path.is_file() and os.access(path, os.X_OK), path
    interpreter = _shebang_interpreter(path)
    assert interpreter.name.startswith('python'), interpreter
    assert interpreter.is_file() and os.access(interpreter, os.X_OK), interpreter


@pytest.mark.parametrize('pkg, exe, spec', EXECUTABLES)
def test_node_entry_point_loads_from_install_space(colcon_install, monkeypatch,
                                                    pkg, exe, spec):
    # The nodes spin until stopped, so load the entry point the way the executable's
    # wrapper does, without calling it.
    install, env, work = colcon_install
    path = _resolve_like_ros2_run(pkg, exe, env, monkeypatch)
    code = ('import importlib.metadata as md, sys\n'
            'dist = md.distribution(sys.argv[1])\n'
            'ep = next(e for e in dist.entry_points\n'
            '          if e.group == "console_scripts" and e.name == sys.argv[2])\n'
            'assert callable(ep.load()), ep\n'
            'print(sys.modules[ep.module].__file__)\n')
    proc = subprocess.run(
        [str(_shebang_interpreter(path)), '-c', code, pkg, exe], cwd=work, env=env,
        capture_output=True, text=True, timeout=RUN_TIMEOUT_S)
    if proc.returncode != 0:
        _fail_if_own_module_missing(spec, proc.stderr)
    assert proc.returncode == 0, proc.stderr
    loaded_from = Path(proc.stdout.strip().splitlines()[-1])
    assert install / pkg in loaded_from.parents, f'{spec} loaded from {loaded_from}'


def test_ros2_run_bringup_scripts_pkm_help(colcon_install, monkeypatch):
    install, env, work = colcon_install
    path = _resolve_like_ros2_run('bringup_scripts', 'pkm', env, monkeypatch)
    proc = subprocess.run([str(path), '--help'], cwd=work, env=env,
                          capture_output=True, text=True, timeout=RUN_TIMEOUT_S)
    if proc.returncode != 0:
        _fail_if_own_module_missing('bringup_scripts.cli:main', proc.stderr)
    assert proc.returncode == 0, proc.stderr
    assert 'usage' in proc.stdout.lower()
