"""Packaging: the two ways `ros2 run maxdt_ros <exe>` must resolve, the interface package, and the
core's independence from ROS.

(a) non-editable `pip install .` (what `make venv` does): `<venv>/lib/maxdt_ros/<exe>` launchers,
    the ament index entries of maxdt_ros and maxdt_interfaces under the venv root;
(b) `maxdt_ros/core` imports no ROS package (read from the source with ast);
(c) colcon from PyPI in a temporary workspace builds both packages the way a ROS 2 install does:
    `colcon build --base-paths <repo> <repo>/msg_defs`;
plus a StateBatch publish/subscribe and a Reset service round trip between two rclpy nodes.

Executables whose modules do not exist yet are skipped with a reason, so this grows with the
project; those that exist must answer `--help` with exit code 0.
"""
import ast
import importlib.util
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PREFIX = Path(sys.prefix)
PACKAGE = 'maxdt_ros'

# name -> module:function, as in setup.py
EXECUTABLES = {
    'maxdt': 'maxdt_ros.cli:main',
    'simulator': 'maxdt_ros.ros.nodes.simulator:main',
    'alignment': 'maxdt_ros.ros.nodes.alignment:main',
    'learner': 'maxdt_ros.ros.nodes.learner:main',
    'recorder': 'maxdt_ros.ros.nodes.recorder:main',
    'controller': 'maxdt_ros.ros.nodes.controller:main',
    'gym_simulator': 'maxdt_ros.ros.nodes.gym_simulator:main',
    'orchestrator': 'maxdt_ros.ros.orchestrator:main',
}
HELP_TIMEOUT_S = 60


def _module_file(module):
    """The source file of `module` in the repo, or None (without importing anything)."""
    parts = module.split('.')
    base = REPO.joinpath(*parts)
    for candidate in (base.with_suffix('.py'), base / '__init__.py'):
        if candidate.is_file():
            return candidate
    return None


def _existing(name):
    module = EXECUTABLES[name].split(':')[0]
    if _module_file(module) is None:
        pytest.skip(f'{module} is not written yet')


def _in_venv():
    return sys.prefix != sys.base_prefix


def _run_help(exe, env, cwd):
    try:
        proc = subprocess.run([str(exe), '--help'], env=env, cwd=cwd, capture_output=True,
                              text=True, timeout=HELP_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        pytest.fail(f'{exe} --help did not return within {HELP_TIMEOUT_S} s')
    hint = ''
    if 'ModuleNotFoundError' in proc.stderr and str(PREFIX) in str(exe):
        hint = '\n(the installed copy may be older than the source: `make venv` reinstalls it)'
    assert proc.returncode == 0, (
        f'{exe} --help exited {proc.returncode}\nstdout:\n{proc.stdout[-2000:]}\n'
        f'stderr:\n{proc.stderr[-2000:]}{hint}')
    assert proc.stdout.strip() or proc.stderr.strip(), f'{exe} --help printed nothing'


def _clean_env(**extra):
    """The environment for a child process, without this process's ROS paths."""
    env = {k: v for k, v in os.environ.items()
           if k not in ('AMENT_PREFIX_PATH', 'CMAKE_PREFIX_PATH', 'PYTHONPATH', 'COLCON_PREFIX_PATH')}
    env.update(extra)
    return env


# (a) pip install . ------------------------------------------------------------------------------

@pytest.mark.parametrize('name', sorted(EXECUTABLES))
def test_pip_install_puts_executable_in_lib(name):
    if not _in_venv():
        pytest.skip('not running in a venv (make test runs .venv/bin/python)')
    exe = PREFIX / 'lib' / PACKAGE / name
    assert exe.is_file(), f'{exe} missing: run `make venv` (pip install ., not -e)'
    assert os.access(exe, os.X_OK), f'{exe} is not executable'
    _existing(name)
    # Run from outside the repo so the installed copy, not the source tree, is what runs.
    _run_help(exe, _clean_env(AMENT_PREFIX_PATH=str(PREFIX)), cwd=str(PREFIX))


def test_pip_install_registers_both_packages_in_ament_index():
    if not _in_venv():
        pytest.skip('not running in a venv (make test runs .venv/bin/python)')
    code = (
        'import os\n'
        'from ament_index_python.packages import get_package_prefix, get_package_share_directory\n'
        'for p in ("maxdt_ros", "maxdt_interfaces"):\n'
        '    print(p, get_package_prefix(p), get_package_share_directory(p))\n')
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          env=_clean_env(AMENT_PREFIX_PATH=str(PREFIX)), cwd=str(PREFIX),
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
    found = {line.split()[0]: line.split()[1:] for line in proc.stdout.splitlines()}
    for pkg in ('maxdt_ros', 'maxdt_interfaces'):
        prefix, share = found[pkg]
        assert Path(prefix) == PREFIX
        assert (Path(share) / 'package.xml').is_file()


def test_pip_install_ships_config_files():
    if not _in_venv():
        pytest.skip('not running in a venv (make test runs .venv/bin/python)')
    share = PREFIX / 'share' / PACKAGE
    assert (share / 'package.xml').read_text() == (REPO / 'package.xml').read_text()
    for f in sorted((REPO / 'config').rglob('*')):
        if f.is_file() and not f.name.startswith('.'):
            installed = share / f.relative_to(REPO)
            assert installed.is_file(), f'{installed} missing (make venv reinstalls on change)'


def test_pip_installed_cli_finds_its_configs_without_any_ros_environment():
    """`maxdt run --list` and `maxdt systems` from the installed copy, run outside the repository
    with no AMENT_PREFIX_PATH or PYTHONPATH (a plain `pip install .`): the graph experiments and
    scenarios come from <venv>/share/maxdt_ros/config."""
    if not _in_venv():
        pytest.skip('not running in a venv (make test runs .venv/bin/python)')
    exe = PREFIX / 'bin' / 'maxdt'
    proc = subprocess.run([str(exe), 'run', '--list'], env=_clean_env(), cwd=str(PREFIX),
                          capture_output=True, text=True, timeout=HELP_TIMEOUT_S)
    assert proc.returncode == 0, proc.stderr
    listed = {line.split()[0] for line in proc.stdout.splitlines() if line.strip()}
    assert {f.stem for f in (REPO / 'config' / 'graph').glob('*.yaml')} <= listed, proc.stdout
    assert str(PREFIX / 'share' / PACKAGE / 'config' / 'graph') in proc.stdout
    code = 'from maxdt_ros.experiments.suite import scenario_path\nprint(scenario_path("sm_to_sm"))\n'
    proc = subprocess.run([sys.executable, '-c', code], env=_clean_env(), cwd=str(PREFIX),
                          capture_output=True, text=True, timeout=HELP_TIMEOUT_S)
    assert proc.returncode == 0, proc.stderr
    assert Path(proc.stdout.strip()) == PREFIX / 'share' / PACKAGE / 'config' / 'experiments' / 'sm_to_sm.yaml'


def test_interface_messages_import_and_serialize():
    from rclpy.serialization import deserialize_message, serialize_message

    from maxdt_interfaces.msg import (CommandBatch, InterStateMapping, LearningProgress,
                                      PolicyParameters, StateBatch, TrajectoryBatch)
    from maxdt_interfaces.srv import Reset

    msg = StateBatch(episode_id=7, step=3, n=2, m=2, state_names=['x', 'x_dot'],
                     states=[1.0, 2.0, 3.0, 4.0])
    back = deserialize_message(serialize_message(msg), StateBatch)
    assert (back.episode_id, back.step, back.n, back.m) == (7, 3, 2, 2)
    assert list(back.state_names) == ['x', 'x_dot']
    assert list(back.states) == [1.0, 2.0, 3.0, 4.0]
    fields = {
        CommandBatch: {'episode_id', 'step', 'n', 'k', 'actions'},
        TrajectoryBatch: {'domain', 'system', 'role', 'n', 'horizon', 'm', 'k', 'state_names',
                          'lengths', 'states', 'actions', 'rewards', 'iteration'},
        InterStateMapping: {'source_domain', 'target_domain', 'source_dim', 'target_dim', 'd',
                            'k', 'mu', 'chi_s', 'chi_s_pinv', 'alpha_s', 'alpha_t',
                            'source_offset', 'target_offset', 'procrustes', 'feature_map',
                            'n_source_points', 'n_target_points', 'aligner', 'metadata_json'},
        PolicyParameters: {'system', 'role', 'iteration', 'n_features', 'k', 'theta', 'sigma',
                           'feature_map'},
        LearningProgress: {'role', 'phase', 'iteration', 'total_iterations', 'mean_return',
                           'std_return', 'eval_return', 'wall_time'},
    }
    for cls, names in fields.items():
        have = set(cls.get_fields_and_field_types())
        assert names | {'header'} == have, cls.__name__
    assert set(Reset.Request.get_fields_and_field_types()) == {
        'episode_id', 'n', 'm', 'initial_states'}
    assert Reset.Response.get_fields_and_field_types() == {
        'success': 'boolean', 'message': 'string', 'state': 'maxdt_interfaces/StateBatch'}


def test_state_batch_pub_sub_and_reset_service_round_trip():
    """Two rclpy nodes in one process, on this session's own domain, localhost discovery."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from maxdt_interfaces.msg import StateBatch
    from maxdt_interfaces.srv import Reset

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(os.environ.get('ROS_DOMAIN_ID', '37')))
    try:
        sim = rclpy.create_node('pkg_test_sim', context=context)
        learner = rclpy.create_node('pkg_test_learner', context=context)
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        received = []
        pub = sim.create_publisher(StateBatch, 'pkg_test/state', qos)
        learner.create_subscription(StateBatch, 'pkg_test/state', received.append, qos)

        def reset(request, response):
            response.success = True
            response.message = 'ok'
            response.state = StateBatch(episode_id=request.episode_id, step=0, n=request.n,
                                        m=request.m, states=request.initial_states)
            return response

        sim.create_service(Reset, 'pkg_test/reset', reset)
        client = learner.create_client(Reset, 'pkg_test/reset')
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(sim)
        executor.add_node(learner)

        deadline = time.monotonic() + 20.0
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        assert pub.get_subscription_count() == 1, 'subscriber never matched'
        sent = StateBatch(episode_id=1, step=5, n=3, m=2, state_names=['x', 'v'],
                          states=[float(i) for i in range(6)])
        pub.publish(sent)
        while not received and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        assert received, 'no StateBatch delivered'
        got = received[0]
        assert (got.episode_id, got.step, got.n, got.m) == (1, 5, 3, 2)
        assert list(got.states) == list(sent.states)

        assert client.wait_for_service(timeout_sec=20.0), 'reset service never appeared'
        future = client.call_async(Reset.Request(episode_id=9, n=1, m=2,
                                                 initial_states=[0.5, -0.5]))
        executor.spin_until_future_complete(future, timeout_sec=20.0)
        assert future.done(), 'reset call did not complete'
        result = future.result()
        assert result.success and result.state.episode_id == 9
        assert list(result.state.states) == [0.5, -0.5]
        executor.shutdown()
        sim.destroy_node()
        learner.destroy_node()
    finally:
        rclpy.shutdown(context=context)


# (b) the core is pure numpy ---------------------------------------------------------------------

ROS_MODULE = re.compile(
    r'^(rclpy|rcl\w*|rmw\w*|rosidl\w*|rosbag2\w*|ros2\w*|launch\w*|ament_\w+|tf2\w*|'
    r'\w+_msgs|\w+_srvs|\w+_interfaces|message_filters)$')


def _imports(path, package):
    """Absolute names of the modules imported by the file at `path` (relative imports resolved)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, node.lineno
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split('.')
                base = base[:len(base) - node.level + 1]
                mod = '.'.join(base + ([node.module] if node.module else []))
            else:
                mod = node.module
            yield mod, node.lineno
            for alias in node.names:  # `from maxdt_ros import ros` imports a module too
                yield f'{mod}.{alias.name}', node.lineno
        elif (isinstance(node, ast.Call) and getattr(node.func, 'attr', None) == 'import_module'
              and node.args and isinstance(node.args[0], ast.Constant)):
            yield str(node.args[0].value), node.lineno


def test_core_imports_no_ros_package():
    core = REPO / PACKAGE / 'core'
    files = sorted(core.rglob('*.py'))
    assert files, 'maxdt_ros/core has no Python files'
    bad = []
    for path in files:
        rel = path.relative_to(REPO)
        package = '.'.join(rel.parent.parts)  # the package a relative import starts from
        for mod, line in _imports(path, package):
            top = mod.split('.')[0]
            if ROS_MODULE.match(top) or mod == 'maxdt_ros.ros' or mod.startswith(
                    ('maxdt_ros.ros.', 'maxdt_ros.orchestrator', 'maxdt_ros.cli')):
                bad.append(f'{rel}:{line}: imports {mod}')
    assert not bad, 'maxdt_ros/core must stay pure numpy/scipy:\n' + '\n'.join(bad)


def test_ros_import_check_catches_ros_imports(tmp_path):
    """The scanner itself: it must see plain, from-, relative and importlib imports."""
    src = tmp_path / 'mod.py'
    src.write_text('import numpy\nimport rclpy.node\nfrom std_msgs.msg import Header\n'
                   'from ..ros import convert\nimport importlib\n'
                   'importlib.import_module("sensor_msgs.msg")\n')
    mods = {m for m, _ in _imports(src, 'maxdt_ros.core')}
    assert {'numpy', 'rclpy.node', 'std_msgs.msg', 'maxdt_ros.ros', 'sensor_msgs.msg'} <= mods
    assert not ROS_MODULE.match('numpy') and not ROS_MODULE.match('scipy')


# (c) colcon, the ROS 2 install path -------------------------------------------------------------

@pytest.fixture(scope='module')
def colcon_workspace(tmp_path_factory):
    colcon = PREFIX / 'bin' / 'colcon'
    if not colcon.is_file():
        colcon = shutil.which('colcon')
    if not colcon:
        pytest.skip('colcon not installed (colcon-common-extensions, requirements/test.txt)')
    if shutil.which('cmake') is None or shutil.which('g++') is None:
        pytest.skip('cmake and g++ are needed to build msg_defs')
    ws = tmp_path_factory.mktemp('colcon_ws')
    bin_dir = str(PREFIX / 'bin')
    env = _clean_env(
        # a ROS-like environment made of the wheels in this venv
        AMENT_PREFIX_PATH=str(PREFIX), CMAKE_PREFIX_PATH=str(PREFIX), VIRTUAL_ENV=str(PREFIX),
        PATH=bin_dir + os.pathsep + os.environ.get('PATH', ''),
        CMAKE_BUILD_PARALLEL_LEVEL=str(os.cpu_count() or 2))
    cmd = [str(colcon), '--log-base', str(ws / 'log'), 'build',
           '--build-base', str(ws / 'build'), '--install-base', str(ws / 'install'),
           '--base-paths', str(REPO), str(REPO / 'msg_defs'),
           '--event-handlers', 'console_cohesion+', 'summary+', 'status-']
    start = time.monotonic()
    proc = subprocess.run(cmd, cwd=str(ws), env=env, capture_output=True, text=True,
                          timeout=600)
    took = time.monotonic() - start
    assert proc.returncode == 0, (f'colcon build failed ({took:.0f} s):\n'
                                  f'{proc.stdout[-6000:]}\n{proc.stderr[-3000:]}')
    print(f'colcon build of maxdt_interfaces + maxdt_ros: {took:.0f} s')
    return ws, env


def _colcon_run_env(ws, env):
    install = ws / 'install'
    pyver = f'python{sys.version_info.major}.{sys.version_info.minor}'
    site = [str(install / p / 'lib' / pyver / 'site-packages')
            for p in ('maxdt_ros', 'maxdt_interfaces')]
    run_env = dict(env)
    run_env['AMENT_PREFIX_PATH'] = os.pathsep.join(
        [str(install / 'maxdt_ros'), str(install / 'maxdt_interfaces'), str(PREFIX)])
    run_env['PYTHONPATH'] = os.pathsep.join(site)
    run_env['LD_LIBRARY_PATH'] = os.pathsep.join(
        [str(install / 'maxdt_interfaces' / 'lib')]
        + [p for p in os.environ.get('LD_LIBRARY_PATH', '').split(os.pathsep) if p])
    return run_env


def test_colcon_build_lists_both_packages_in_ament_index(colcon_workspace):
    ws, env = colcon_workspace
    install = ws / 'install'
    code = ('from ament_index_python.packages import get_packages_with_prefixes\n'
            'for k, v in sorted(get_packages_with_prefixes().items()): print(k, v)\n')
    only_ws = dict(env, AMENT_PREFIX_PATH=os.pathsep.join(
        [str(install / 'maxdt_ros'), str(install / 'maxdt_interfaces')]))
    proc = subprocess.run([sys.executable, '-c', code], env=only_ws, cwd=str(ws),
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    found = dict(line.split(maxsplit=1) for line in proc.stdout.splitlines())
    assert Path(found['maxdt_ros']) == install / 'maxdt_ros'
    assert Path(found['maxdt_interfaces']) == install / 'maxdt_interfaces'
    assert (install / 'maxdt_ros' / 'share' / 'maxdt_ros' / 'package.xml').is_file()
    assert (install / 'maxdt_interfaces' / 'share' / 'maxdt_interfaces' / 'msg'
            / 'StateBatch.msg').is_file()


def test_colcon_built_interfaces_import(colcon_workspace):
    ws, env = colcon_workspace
    code = ('import maxdt_interfaces, rclpy\n'
            'from maxdt_interfaces.msg import StateBatch\n'
            'from maxdt_interfaces.srv import Reset\n'
            'from rclpy.serialization import serialize_message\n'
            'assert len(serialize_message(StateBatch(n=1, m=1, states=[1.0]))) > 0\n'
            'print(maxdt_interfaces.__file__)\n')
    proc = subprocess.run([sys.executable, '-c', code], env=_colcon_run_env(ws, env),
                          cwd=str(ws), capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert str(ws / 'install' / 'maxdt_interfaces') in proc.stdout


@pytest.mark.parametrize('name', sorted(EXECUTABLES))
def test_colcon_build_puts_executable_in_lib(colcon_workspace, name):
    ws, env = colcon_workspace
    exe = ws / 'install' / PACKAGE / 'lib' / PACKAGE / name
    assert exe.is_file(), f'{exe} missing'
    assert os.access(exe, os.X_OK), f'{exe} is not executable'
    _existing(name)
    _run_help(exe, _colcon_run_env(ws, env), cwd=str(ws))
