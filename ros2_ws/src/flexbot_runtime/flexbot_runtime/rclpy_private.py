"""The one place FlexBot touches rclpy's private surface (version-checked at import).

Why: publishing serialized bytes through ``Publisher.publish(bytes)`` costs about 2.5 us here,
half of it rclpy's per-call Python wrapper (the message-type check and the handle's context
manager); the rcl publisher's ``publish_raw`` behind ``Publisher.handle`` takes the same bytes
(or a bytearray, no copy on our side) for about 1.2 us. The recorder's drain likewise takes
queued messages through ``Subscription.handle.take_message``. Neither is public API: they are
what rclpy 7.x (ROS 2 Jazzy) has, and they may change in another release.

So this module checks, once at import, that it runs on the rclpy it was written for
(:data:`SUPPORTED_MAJOR`) and that the attributes it uses exist. When both hold,
:func:`raw_publish_function` returns the handle's ``publish_raw``; otherwise it returns the
public ``Publisher.publish`` (with ``bytes(data)``) and logs once why (:data:`FALLBACK_REASON`).
Nothing else in the workspace may use ``.handle``, ``publish_raw`` or other private rclpy
attributes: add what is needed here, behind the same check.
"""
import importlib.metadata
import re

SUPPORTED_MAJOR = 7          # rclpy 7.x: ROS 2 Jazzy

_LOGGER_NAME = 'flexbot_runtime.rclpy_private'
_warned = False


def rclpy_version():
    """The installed rclpy's version string (pip wheels or a ROS install), or None."""
    for dist in ('rclpy', 'ros-rclpy', 'ros_jazzy_rclpy'):
        try:
            return importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            continue
    try:                                   # /opt/ros/<distro>: rclpy's package.xml
        from ament_index_python.packages import get_package_share_directory
        with open(get_package_share_directory('rclpy') + '/package.xml') as f:
            m = re.search(r'<version>\s*([^<\s]+)\s*</version>', f.read())
        return m.group(1) if m else None
    except Exception:  # noqa: BLE001 - no ament index, no rclpy share: unknown
        return None


def check(version, publisher_cls, subscription_cls, impl):
    """Why the private surface cannot be used (a sentence), or None when it can: ``version``
    must be ``SUPPORTED_MAJOR``.x, ``publisher_cls``/``subscription_cls`` (rclpy's Publisher and
    Subscription) must have a ``handle`` property, and ``impl`` (rclpy's C extension) must have
    ``Publisher.publish_raw`` and ``Subscription.take_message``."""
    major = None
    if version:
        m = re.match(r'(\d+)\.', str(version))
        major = int(m.group(1)) if m else None
    if major != SUPPORTED_MAJOR:
        return (f'rclpy {version or "of unknown version"} is not the {SUPPORTED_MAJOR}.x '
                '(Jazzy) this module was written for')
    missing = [f'{cls.__name__}.handle' for cls in (publisher_cls, subscription_cls)
               if not isinstance(getattr(cls, 'handle', None), property)]
    for cls_name, attr in (('Publisher', 'publish_raw'), ('Subscription', 'take_message')):
        if not hasattr(getattr(impl, cls_name, None), attr):
            missing.append(f'_rclpy.{cls_name}.{attr}')
    if missing:
        return f'rclpy {version} lacks {", ".join(missing)}'
    return None


def _check_installed():
    try:
        from rclpy.impl.implementation_singleton import rclpy_implementation as impl
        from rclpy.publisher import Publisher
        from rclpy.subscription import Subscription
    except Exception as exc:  # noqa: BLE001 - any import problem means: do not use it
        return f'rclpy internals do not import ({exc})'
    return check(rclpy_version(), Publisher, Subscription, impl)


FALLBACK_REASON = _check_installed()
"""None when the private fast paths are in use; else why not (the public API is used)."""
AVAILABLE = FALLBACK_REASON is None


def _log_warning(text):
    import rclpy.logging
    rclpy.logging.get_logger(_LOGGER_NAME).warning(text)


def _warn_once():
    global _warned
    if not _warned:
        _warned = True
        _log_warning(f'{FALLBACK_REASON}: publishing the per-sample messages through the '
                     'public Publisher.publish(bytes) (slower, same messages)')


def raw_publish_function(publisher):
    """``publish(data)`` of an rclpy Publisher for serialized CDR ``data`` (bytes or
    bytearray), the per-sample fast path: the rcl publisher's publish_raw, without rclpy's
    per-call wrapper. Only for publishers that live as long as their node (no handle context
    per call). Falls back to ``publisher.publish(bytes(data))`` (logged once) when this rclpy is
    not the one checked for."""
    if AVAILABLE:
        return publisher.handle.publish_raw
    _warn_once()
    public = publisher.publish

    def publish(data):
        public(bytes(data))           # bytes(b) of a bytes object is b itself: no copy
    return publish


def take_queued(subscription, limit):
    """Iterate over up to ``limit`` messages queued on a ``raw=True`` rclpy Subscription,
    taken now, each ``(data, message_info)``: draining a queue in one callback instead of one
    executor wake-up per message (the recorder). Yields nothing when the private surface is
    unavailable (the executor then delivers them one by one, as usual). The subscription's rcl
    handle is held for the whole iteration."""
    if not AVAILABLE:
        return
    handle = subscription.handle
    msg_type = subscription.msg_type
    with handle:
        take = handle.take_message
        for _ in range(limit):
            got = take(msg_type, True)
            if got is None:
                return
            yield got
