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
"""
import ctypes
import ctypes.util

M_MMAP_THRESHOLD = -3          # malloc.h (glibc)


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
        libc = ctypes.CDLL(ctypes.util.find_library('c') or 'libc.so.6')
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
        libc = ctypes.CDLL(ctypes.util.find_library('c') or 'libc.so.6')
        malloc_trim = libc.malloc_trim
    except (OSError, AttributeError):
        return False
    malloc_trim.argtypes = (ctypes.c_size_t,)
    malloc_trim.restype = ctypes.c_int
    return malloc_trim(0) == 1
