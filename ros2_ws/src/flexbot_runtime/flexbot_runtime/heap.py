"""The C heap of a process that moves messages of tens of MB (issue 15 item 5, memory flat).

A run_iteration response with the signals (9 arrays of samples x 6 joints: 20 MB for a 23 s
sweep block), its copy on /flexbot/servo/iteration_signals and their serialised forms in the
middleware are allocated and freed once per iteration, from whichever thread handles them.
glibc serves blocks above its mmap threshold with an mmap of their own, returned when freed,
but it raises that threshold to the size of each such block freed (up to 32 MB), so from the
first large message on they come from the heaps (one arena per thread that allocates), where a
freed block stays part of the process: the table scripts that compose the stack in their own
process grew in steps at their phases with no more memory in use (measured with mallinfo2:
identification J2, 30 s sweep, 243 -> 409 MB RSS after the sweep of which 105 MB free in the
arenas). :func:`release_large_blocks` fixes the threshold (fixing it stops the raising), so a
large block goes back to the system when it is freed.

Below the threshold the same happens at a finer grain: a dense trajectory of the square (24,201
JointTrajectoryPoints, each a few small blocks in rclpy's C message, in its deserialised copy
and in their Python objects) is allocated and freed per set_trajectory, and glibc gives a
heap's free chunks back only from its top, so what a long task freed stays in the process as
free space of the arenas, reused by the next task but counted in RSS (shaping_table's square:
66 MB of the 146 MB it added over the J1 rows were free chunks; no growth from one pass of the
square to the next). :func:`trim` hands the free pages of every arena back (glibc
``malloc_trim``); the shaper's port calls it after each iteration.

The middleware keeps messages too: rmw_fastrtps gives every writer and reader the history
memory policy PREALLOCATED_WITH_REALLOC, whose payload pool keeps each released sample's buffer
for reuse at the largest size it ever had, for the life of the entity, so after one square
iteration the run_iteration reply (the signals, 10.5 MB serialised), the iteration_signals
publisher's sample and the set_trajectory request (24,201 points, ~6 MB) stay allocated in the
process whatever the next messages are (measured, server and client in one process: 10.5 MB of
large blocks still in use after three 24,001-sample replies, 20.5 MB when the signals are also
published; shaping_table's square: 2.2 -> 54 MB).  :func:`release_middleware_buffers` makes
Fast DDS free a sample's buffer when it leaves the history (policy DYNAMIC), keeping
rmw_fastrtps's other settings (then 0 MB and 20-26 MB, the latter the arrays in use).
"""
import ctypes
import ctypes.util
import functools
import os

M_MMAP_THRESHOLD = -3          # malloc.h (glibc)


@functools.lru_cache(maxsize=1)
def _libc():
    """The C library, looked up once: ctypes.util.find_library runs ``ldconfig -p`` in a
    subprocess on every call, and the shaper's port trims after every iteration."""
    return ctypes.CDLL(ctypes.util.find_library('c') or 'libc.so.6')


def release_large_blocks(threshold=1 << 20):
    """Serve every allocation of ``threshold`` bytes or more with an mmap of its own (glibc
    ``mallopt(M_MMAP_THRESHOLD)``), so a freed large message returns its memory at once.

    Affects allocations from now on; call it before the stack is built.  Returns True when the
    setting took, False where there is no glibc (a no-op there).  Raises ValueError for a
    threshold outside 4 kB .. 32 MB (glibc's own bounds)."""
    threshold = int(threshold)
    if not 4096 <= threshold <= 32 << 20:
        raise ValueError(f'threshold must be 4096 .. {32 << 20} bytes, got {threshold}')
    try:
        libc = _libc()
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt.restype = ctypes.c_int
    return mallopt(M_MMAP_THRESHOLD, threshold) == 1


def trim():
    """Return the free pages of every malloc arena to the system (glibc ``malloc_trim(0)``:
    free chunks inside the heaps too, not only at their top, which is all glibc trims by
    itself).  The memory in use is untouched; a later allocation faults the pages in again.
    Takes 1-25 ms with ~100 MB free in the arenas.  Returns True when memory was released,
    False when none was or where there is no glibc (a no-op there)."""
    try:
        libc = _libc()
        malloc_trim = libc.malloc_trim
    except (OSError, AttributeError):
        return False
    malloc_trim.argtypes = (ctypes.c_size_t,)
    malloc_trim.restype = ctypes.c_int
    return malloc_trim(0) == 1


#: Fast DDS profile: what rmw_fastrtps (Jazzy) sets when it does not leave the middleware's
#: defaults (builtin discovery histories PREALLOCATED_WITH_REALLOC, data sharing off, the
#: publish mode of RMW_FASTRTPS_PUBLICATION_MODE, default SYNCHRONOUS), with the writers' and
#: readers' history memory policy DYNAMIC instead of PREALLOCATED_WITH_REALLOC
_DYNAMIC_PROFILE = """<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <participant profile_name="flexbot_participant" is_default_profile="true">
      <rtps>
        <builtin>
          <readerHistoryMemoryPolicy>PREALLOCATED_WITH_REALLOC</readerHistoryMemoryPolicy>
          <writerHistoryMemoryPolicy>PREALLOCATED_WITH_REALLOC</writerHistoryMemoryPolicy>
        </builtin>
      </rtps>
    </participant>
    <data_writer profile_name="flexbot_dynamic_writer" is_default_profile="true">
      <qos>
{publish_mode}        <data_sharing><kind>OFF</kind></data_sharing>
      </qos>
      <historyMemoryPolicy>DYNAMIC</historyMemoryPolicy>
    </data_writer>
    <data_reader profile_name="flexbot_dynamic_reader" is_default_profile="true">
      <qos>
        <data_sharing><kind>OFF</kind></data_sharing>
      </qos>
      <historyMemoryPolicy>DYNAMIC</historyMemoryPolicy>
    </data_reader>
  </profiles>
</dds>
"""


def release_middleware_buffers():
    """Let Fast DDS free each message's buffer when the sample leaves its writer's or reader's
    history (history memory policy DYNAMIC), instead of keeping a pool of buffers as large as
    the largest message each entity ever carried (module docstring).

    Writes a default XML profile with rmw_fastrtps's own settings besides the policy to a
    temporary file and sets ``FASTRTPS_DEFAULT_PROFILES_FILE`` and
    ``RMW_FASTRTPS_USE_QOS_FROM_XML=1`` (without the latter rmw_fastrtps overrides the policy);
    the ROS QoS of each entity still applies on top.  Call before the process's first
    ``rclpy.init``.  Returns the profile's path, or None (nothing changed) when another RMW is
    selected or either variable is already set (another profile, e.g. the recorder's reader
    limits, is in charge).  Raises ValueError for an RMW_FASTRTPS_PUBLICATION_MODE other than
    SYNCHRONOUS, ASYNCHRONOUS, AUTO or empty."""
    from .fastdds import install_default_profile
    rmw = os.environ.get('RMW_IMPLEMENTATION') or 'rmw_fastrtps_cpp'
    if not rmw.startswith('rmw_fastrtps') or os.environ.get('FASTRTPS_DEFAULT_PROFILES_FILE') \
            or os.environ.get('RMW_FASTRTPS_USE_QOS_FROM_XML'):
        return None
    mode = os.environ.get('RMW_FASTRTPS_PUBLICATION_MODE', '') or 'SYNCHRONOUS'
    if mode not in ('SYNCHRONOUS', 'ASYNCHRONOUS', 'AUTO'):
        raise ValueError(f'RMW_FASTRTPS_PUBLICATION_MODE must be SYNCHRONOUS, ASYNCHRONOUS or '
                         f'AUTO, got {mode!r}')
    line = '' if mode == 'AUTO' else f'        <publishMode><kind>{mode}</kind></publishMode>\n'
    path = install_default_profile(_DYNAMIC_PROFILE.format(publish_mode=line),
                                   prefix='flexbot_fastdds_dynamic_')
    os.environ['RMW_FASTRTPS_USE_QOS_FROM_XML'] = '1'
    return path
