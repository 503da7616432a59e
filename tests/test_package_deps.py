"""Every package.xml declares what its Python modules import (as rosdep keys).

Each Python module of a package in ros2_ws/src is parsed (ast, nothing imported) and each of
its top-level imports (`import a.b` and `from a.b import c` -> `a`; relative imports are the
package's own) is mapped to the rosdep key that provides it:
* the standard library (sys.stdlib_module_names) and the package itself need nothing;
* another package of this workspace, or a ROS package (its name is in the ament index), is its
  own key (e.g. rclpy, std_msgs, flexbot_description);
* a third-party module goes through THIRD_PARTY, an explicit table import -> rosdep key from
  rosdistro's rosdep/python.yaml (checked there: python-control is `python-control-pip`,
  rosbags `python3-rosbags-pip`, mcap_ros2 `mcap-ros2-support`; `mcap`, `optuna` and `cmaes`
  have no key and are declared by an XML comment `<!-- pip: mcap ... -->` naming the pip
  package);
* the test helpers of the repo's tests/ directory and the modules of the package's own test/
  directory (conftest, helpers) are local, not dependencies.
Modules under test/ may rely on <test_depend>; every other module (the package's code and its
setup.py's imports other than setuptools, which the ament_python build type brings) needs
<exec_depend> or <depend>. An import that maps to nothing is a failure too: add it to the table.
Dynamic imports (importlib, __import__) are not seen.
"""
import ast
import os
import re
import sys
import xml.etree.ElementTree as ET

import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
SRC = os.path.join(ROOT, 'ros2_ws', 'src')

# import name -> rosdep key (rosdistro rosdep/python.yaml), or ('pip', name) where no key exists.
THIRD_PARTY = {
    'numpy': 'python3-numpy',
    'scipy': 'python3-scipy',
    'yaml': 'python3-yaml',
    'matplotlib': 'python3-matplotlib',
    'pytest': 'python3-pytest',
    'pinocchio': 'pinocchio',              # a ROS package of the Jazzy distribution
    'control': 'python-control-pip',       # pip package `control` (python-control)
    'rosbags': 'python3-rosbags-pip',
    'mcap_ros2': 'mcap-ros2-support',
    'mcap': ('pip', 'mcap'),               # no rosdep key
    'optuna': ('pip', 'optuna'),           # no rosdep key
    'cmaes': ('pip', 'cmaes'),             # no rosdep key
}
# Imports the build type provides (setup.py of an ament_python package).
BUILD_TYPE = {'setuptools'}
RUNTIME_TAGS = ('depend', 'exec_depend')
TEST_TAGS = ('depend', 'exec_depend', 'test_depend')


def parse_package_xml(path):
    """(name, {tag: set of keys}, set of pip names from `<!-- pip: a, b (...) -->` comments)."""
    with open(path, encoding='utf-8') as f:
        text = f.read()
    root = ET.fromstring(text)
    deps = {}
    for el in root:
        if isinstance(el.tag, str) and el.tag.endswith('depend') and el.text:
            deps.setdefault(el.tag, set()).add(el.text.strip())
    pip = set()
    for comment in re.findall(r'<!--(.*?)-->', text, re.S):
        m = re.search(r'\bpip:\s*([^()]*)', comment)
        if m:
            pip.update(n for n in re.split(r'[\s,]+', m.group(1)) if n)
    return root.findtext('name').strip(), deps, pip


def top_level_imports(path):
    """[(line, top-level name)] of the absolute imports of one Python file."""
    with open(path, encoding='utf-8') as f:
        tree = ast.parse(f.read(), path)
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name.split('.')[0]) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.append((node.lineno, node.module.split('.')[0]))
    return found


def _python_files(pkg_dir):
    for root, dirs, files in os.walk(pkg_dir):
        dirs[:] = [d for d in dirs if not d.startswith('.') and d not in ('__pycache__',)]
        for f in sorted(files):
            if f.endswith('.py'):
                yield os.path.join(root, f)


def _is_ros_package(name):
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix
    try:
        get_package_prefix(name)
    except (PackageNotFoundError, ValueError):
        return False
    return True


def _module_names(directory):
    if not os.path.isdir(directory):
        return set()
    return {f[:-3] for f in os.listdir(directory) if f.endswith('.py')}


def check_package(pkg_dir, workspace_packages, local_helpers=(), is_ros_package=_is_ros_package):
    """The problems of one package: one line each, naming the module, the import and the key."""
    xml_path = os.path.join(pkg_dir, 'package.xml')
    name, deps, pip = parse_package_xml(xml_path)
    local = set(local_helpers) | _module_names(os.path.join(pkg_dir, 'test'))
    problems = []
    for path in _python_files(pkg_dir):
        rel = os.path.relpath(path, os.path.dirname(pkg_dir))
        in_test = os.path.relpath(path, pkg_dir).split(os.sep)[0] == 'test'
        tags = TEST_TAGS if in_test else RUNTIME_TAGS
        declared = set().union(*(deps.get(t, set()) for t in tags))
        for line, mod in top_level_imports(path):
            if mod in sys.stdlib_module_names or mod == name:
                continue
            if (in_test and mod in local) or (os.path.basename(path) == 'setup.py'
                                              and mod in BUILD_TYPE):
                continue
            key = THIRD_PARTY.get(mod)
            if key is None and (mod in workspace_packages or is_ros_package(mod)):
                key = mod
            where = f'{rel}:{line} imports {mod!r}'
            if key is None:
                problems.append(f'{where}: no rosdep key known for it (add it to THIRD_PARTY '
                                'in tests/test_package_deps.py)')
            elif isinstance(key, tuple):
                if key[1] not in pip:
                    problems.append(f'{where}: it has no rosdep key; {name}/package.xml needs '
                                    f'a comment <!-- pip: {key[1]} -->')
            elif key not in declared:
                problems.append(f'{where}: rosdep key {key!r} missing from {name}/package.xml '
                                f'(as {" or ".join("<%s>" % t for t in tags)})')
    return problems


def _packages():
    return sorted(d for d in os.listdir(SRC)
                  if os.path.isfile(os.path.join(SRC, d, 'package.xml')))


@pytest.mark.parametrize('package', _packages())
def test_package_xml_declares_every_import(package):
    problems = check_package(os.path.join(SRC, package), set(_packages()),
                             local_helpers=_module_names(HERE))
    assert not problems, '\n'.join(problems)


def test_the_expected_packages_are_checked():
    assert {'flexbot_msgs', 'flexbot_sim', 'flexbot_control', 'flexbot_tuning'} <= \
        set(_packages())


# --- the checker itself finds what is missing ----------------------------------------------

def _write(path, text):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, 'w', encoding='utf-8') as f:
        f.write(text)


PKG_XML = '''<?xml version="1.0"?>
<package format="3">
  <name>demo_pkg</name>
  <version>0.0.0</version>
  <description>d</description>
  <maintainer email="a@b.c">a</maintainer>
  <license>Apache-2.0</license>
{deps}
</package>
'''


def _demo(tmp_path, deps, module, test_module='', setup='import setuptools\n'):
    pkg = tmp_path / 'demo_pkg'
    _write(str(pkg / 'package.xml'), PKG_XML.format(deps=deps))
    _write(str(pkg / 'demo_pkg' / '__init__.py'), '')
    _write(str(pkg / 'demo_pkg' / 'mod.py'), module)
    _write(str(pkg / 'test' / 'test_mod.py'), test_module)
    _write(str(pkg / 'test' / 'helpers.py'), '')
    _write(str(pkg / 'setup.py'), setup)
    return check_package(str(pkg), {'demo_pkg', 'other_pkg'}, local_helpers={'harness'},
                         is_ros_package=lambda n: n in ('rclpy', 'std_msgs'))


def test_checker_names_module_import_and_missing_key(tmp_path):
    problems = _demo(tmp_path, '<exec_depend>python3-yaml</exec_depend>',
                     'import os\nimport yaml\nfrom numpy.linalg import norm\n'
                     'from . import sibling\nimport demo_pkg.x\n')
    assert problems == [
        "demo_pkg/demo_pkg/mod.py:3 imports 'numpy': rosdep key 'python3-numpy' missing from "
        'demo_pkg/package.xml (as <depend> or <exec_depend>)']


def test_checker_test_depend_serves_tests_only(tmp_path):
    deps = '<test_depend>python3-scipy</test_depend>\n<test_depend>python3-pytest</test_depend>'
    problems = _demo(tmp_path, deps, 'import scipy\n',
                     'import pytest\nimport scipy\nimport helpers\nimport harness\n')
    assert len(problems) == 1, problems
    assert problems[0].startswith("demo_pkg/demo_pkg/mod.py:1 imports 'scipy'")
    assert 'python3-scipy' in problems[0]


def test_checker_ros_workspace_pip_and_unknown_imports(tmp_path):
    deps = ('<depend>rclpy</depend>\n<exec_depend>other_pkg</exec_depend>\n'
            '<!-- pip: mcap (no rosdep key) -->')
    problems = _demo(tmp_path, deps,
                     'import rclpy\nimport other_pkg.a\nimport mcap.reader\nimport std_msgs.msg\n'
                     'import optuna\nimport control\nimport leftpad\n',
                     setup='from setuptools import setup\nimport yaml\n')
    text = '\n'.join(problems)
    assert len(problems) == 5, text
    assert "mod.py:4 imports 'std_msgs': rosdep key 'std_msgs' missing" in text
    assert "mod.py:5 imports 'optuna': it has no rosdep key; demo_pkg/package.xml needs a " \
           'comment <!-- pip: optuna -->' in text
    assert "mod.py:6 imports 'control': rosdep key 'python-control-pip' missing" in text
    assert "mod.py:7 imports 'leftpad': no rosdep key known" in text
    assert "setup.py:2 imports 'yaml': rosdep key 'python3-yaml' missing" in text
