"""A process's default Fast DDS XML profile (no rclpy here).

Fast DDS reads the file named by ``FASTRTPS_DEFAULT_PROFILES_FILE`` when the first participant
of the process is created, i.e. at the first ``rclpy.init``; the profiles marked
``is_default_profile`` then apply to every entity, under the ROS QoS each one asks for.  Used by
the recorder (deep reader queues) and by flexbot_runtime.heap (buffers freed with the samples).
"""
import atexit
import os
import tempfile

__all__ = ['install_default_profile']


def install_default_profile(xml, prefix='flexbot_fastdds_'):
    """Write ``xml`` to a temporary file, point ``FASTRTPS_DEFAULT_PROFILES_FILE`` at it (this
    process and the ones it starts) and remove the file when the process exits.  Returns the
    path.  The caller decides whether a profile may be installed (another RMW, a profile
    already set)."""
    fd, path = tempfile.mkstemp(prefix=prefix, suffix='.xml')
    with os.fdopen(fd, 'w') as f:
        f.write(xml)
    os.environ['FASTRTPS_DEFAULT_PROFILES_FILE'] = path
    atexit.register(lambda: os.path.exists(path) and os.remove(path))
    return path
