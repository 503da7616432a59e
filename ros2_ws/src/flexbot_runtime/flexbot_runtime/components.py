"""Node components by registered name, the way ROS 2 composition loads components.

rclcpp_components finds a component class through the ament index resource type
``rclcpp_components`` (one file per package, lines ``class_name;library``) and loads it by
name, so a container never links against the component's package. rclpy has no such
container; this is the same idea for Python nodes: a package registers its node classes in the
ament index resource type ``flexbot_components`` (file
``share/ament_index/resource_index/flexbot_components/<package>``, lines
``<package>::<Class>;<module>:<attribute>``), and :func:`load_component` imports the class
only when asked. The composed stack loads the simulator as ``flexbot_sim::SimNode`` this way, so
flexbot_control never imports flexbot_sim, and a servo on a machine without the simulator
(a real robot) starts without it. No node is created here.
"""
import importlib

RESOURCE_TYPE = 'flexbot_components'


class ComponentNotFound(LookupError):
    """No installed package registers the requested component."""


def list_components() -> dict:
    """{component name: 'module:attribute'} of every registered component."""
    from ament_index_python.resources import get_resource, get_resources
    out = {}
    for package in sorted(get_resources(RESOURCE_TYPE)):
        content, _ = get_resource(RESOURCE_TYPE, package)
        for line in content.splitlines():
            line = line.strip()
            if not line or line.startswith('#'):
                continue
            name, sep, target = line.partition(';')
            if not sep or ':' not in target:
                raise ValueError(f'ament index {RESOURCE_TYPE}/{package}: malformed line '
                                 f'{line!r} (expected <pkg>::<Class>;<module>:<attribute>)')
            out[name.strip()] = target.strip()
    return out


def load_component(name: str):
    """The class registered as ``name`` (e.g. 'flexbot_sim::SimNode'); ComponentNotFound with
    what is installed when no package registers it or its module cannot be imported."""
    components = list_components()
    if name not in components:
        known = ', '.join(sorted(components)) or 'none'
        raise ComponentNotFound(
            f'node component {name!r} is not installed (no package registers it in the ament '
            f'index resource {RESOURCE_TYPE!r}; registered: {known})')
    module_name, _, attribute = components[name].partition(':')
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ComponentNotFound(f'node component {name!r} is registered but its module '
                                f'{module_name!r} does not import: {exc}') from exc
    try:
        return getattr(module, attribute)
    except AttributeError:
        raise ComponentNotFound(f'node component {name!r}: module {module_name!r} has no '
                                f'{attribute!r}') from None
