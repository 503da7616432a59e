"""flexbot_runtime.heap: large blocks go back to the system when freed (the table scripts'
memory over a run, issue 15 item 5)."""
import ctypes.util
import os
import subprocess
import sys

import pytest

from flexbot_runtime.heap import release_large_blocks

# Large transient blocks of growing size, each followed by a small block that stays, as the
# signals of iterations of growing length among the objects a run keeps. With glibc's dynamic
# mmap threshold (raised by the first large block freed) they come from the heap and each
# freed one stays a hole in it; with the threshold fixed each is an mmap of its own.
CHILD = """
import sys
from flexbot_runtime.heap import release_large_blocks
if sys.argv[1] == 'fixed':
    assert release_large_blocks()
def rss():
    with open('/proc/self/statm') as f:
        return int(f.read().split()[1]) * 4096 / 2**20
big = bytearray(16 << 20)
del big
before = rss()
keep = []
for k in range(10):
    big = bytearray((8 + k) << 20)
    keep.append(bytearray(1000))
    del big
print(rss() - before)
"""


def _growth(mode):
    out = subprocess.run([sys.executable, '-c', CHILD, mode], capture_output=True, text=True,
                         timeout=60, check=True).stdout
    return float(out.strip().splitlines()[-1])


@pytest.mark.skipif(not sys.platform.startswith('linux') or not ctypes.util.find_library('c'),
                    reason='glibc only')
def test_freed_large_blocks_leave_the_process():
    default, fixed = _growth('default'), _growth('fixed')
    assert default > 16.0, f'the test no longer shows the retention ({default:.1f} MB)'
    assert fixed < 5.0, f'{fixed:.1f} MB stayed with the threshold fixed'


@pytest.mark.parametrize('bad', [0, 4095, (32 << 20) + 1, -1])
def test_a_threshold_outside_glibcs_bounds_is_refused(bad):
    with pytest.raises(ValueError, match='threshold'):
        release_large_blocks(bad)


# Small blocks freed below one that stays, as the points of a long trajectory message among
# the objects a run keeps: glibc returns a heap's free space only from its top, so they stay
# in RSS until trim() gives their pages back.
TRIM_CHILD = """
import sys
from flexbot_runtime.heap import release_large_blocks, trim
release_large_blocks()
def rss():
    with open('/proc/self/statm') as f:
        return int(f.read().split()[1]) * 4096 / 2**20
before = rss()
blocks = [bytearray(1000) for _ in range(60000)]     # ~60 MB of 1 kB blocks from malloc
keep = bytearray(1000)                                # above them: the heap's top stays used
del blocks
freed = rss() - before
released = trim() if sys.argv[1] == 'trim' else None
print(freed, rss() - before, released)
"""


def _after_free(mode):
    out = subprocess.run([sys.executable, '-c', TRIM_CHILD, mode], capture_output=True,
                         text=True, timeout=60, check=True).stdout
    freed, after, released = out.strip().splitlines()[-1].split()
    return float(freed), float(after), released


@pytest.mark.skipif(not sys.platform.startswith('linux') or not ctypes.util.find_library('c'),
                    reason='glibc only')
def test_trim_returns_the_free_chunks_inside_the_heap():
    kept, still, _ = _after_free('none')
    assert kept > 40.0 and still > 40.0, \
        f'the test no longer shows the retention ({kept:.1f} MB after the free)'
    kept, after, released = _after_free('trim')
    assert kept > 40.0, f'the test no longer shows the retention ({kept:.1f} MB)'
    assert after < 10.0 and released == 'True', \
        f'{after:.1f} MB of ~60 MB freed stayed after trim() (returned {released})'


def test_middleware_buffers_profile_sets_the_policy_and_keeps_rmws_settings(monkeypatch):
    from flexbot_runtime.heap import release_middleware_buffers
    for var in ('FASTRTPS_DEFAULT_PROFILES_FILE', 'RMW_FASTRTPS_USE_QOS_FROM_XML',
                'RMW_FASTRTPS_PUBLICATION_MODE'):
        # set, then delete: monkeypatch records an absent variable only through setenv, and
        # the call below sets two of them in os.environ; left behind, every later subprocess
        # of the suite would load the removed profile (Fast DDS: "XMLPARSER Error")
        monkeypatch.setenv(var, '')
        monkeypatch.delenv(var)
    monkeypatch.setenv('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
    path = release_middleware_buffers()
    assert path and os.environ['FASTRTPS_DEFAULT_PROFILES_FILE'] == path
    assert os.environ['RMW_FASTRTPS_USE_QOS_FROM_XML'] == '1'
    with open(path) as f:
        xml = f.read()
    os.remove(path)
    assert xml.count('<historyMemoryPolicy>DYNAMIC</historyMemoryPolicy>') == 2
    assert xml.count('<data_sharing><kind>OFF</kind></data_sharing>') == 2
    assert '<publishMode><kind>SYNCHRONOUS</kind></publishMode>' in xml
    assert xml.count('PREALLOCATED_WITH_REALLOC') == 2          # the builtin discovery histories


@pytest.mark.parametrize('env', [{'RMW_IMPLEMENTATION': 'rmw_cyclonedds_cpp'},
                                 {'FASTRTPS_DEFAULT_PROFILES_FILE': '/tmp/other.xml'},
                                 {'RMW_FASTRTPS_USE_QOS_FROM_XML': '1'}])
def test_middleware_buffers_leave_another_rmw_or_profile_alone(monkeypatch, env):
    from flexbot_runtime.heap import release_middleware_buffers
    for var in ('FASTRTPS_DEFAULT_PROFILES_FILE', 'RMW_FASTRTPS_USE_QOS_FROM_XML'):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    before = dict(os.environ)
    assert release_middleware_buffers() is None
    assert dict(os.environ) == before


def test_middleware_buffers_refuse_an_unknown_publication_mode(monkeypatch):
    from flexbot_runtime.heap import release_middleware_buffers
    for var in ('FASTRTPS_DEFAULT_PROFILES_FILE', 'RMW_FASTRTPS_USE_QOS_FROM_XML'):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
    monkeypatch.setenv('RMW_FASTRTPS_PUBLICATION_MODE', 'FAST')
    before = dict(os.environ)
    with pytest.raises(ValueError, match='RMW_FASTRTPS_PUBLICATION_MODE'):
        release_middleware_buffers()
    assert dict(os.environ) == before


def test_middleware_buffers_test_leaves_no_profile_behind():
    # runs after the test above (file order): its variables must be gone again
    assert 'FASTRTPS_DEFAULT_PROFILES_FILE' not in os.environ or \
        os.path.exists(os.environ['FASTRTPS_DEFAULT_PROFILES_FILE'])
    assert os.environ.get('RMW_FASTRTPS_USE_QOS_FROM_XML') != '1' or \
        'FASTRTPS_DEFAULT_PROFILES_FILE' in os.environ
