"""`ros2 run flexbot_control stack`: sim + servo (+ recorder) composed in one process.

The fast path of DESIGN.md section 5: the simulator node, the servo loop node and the recorder
(recording from the start with ``--record PATH``, else on recorder/start) share one executor
in the main thread (flexbot_runtime.spinning.make_loop_executor: a SingleThreadedExecutor with
the direct coupling, whose samples never pass through it; an EventsExecutor with the topics).
By default the sim hands each sample to the servo loop in process and steps with the torque it
returns, the way ros2_control's controller manager calls read, update and write of a hardware
interface (``--coupling direct``); every topic is still published, the motor command
included, so observers and the recorder see what separate processes would send. ``--coupling
topics`` makes the servo answer over the topics instead (an in-process DDS round trip per
sample). The servo's supervision node (its services) spins on its
own executor thread, as in the separate `servo` executable. ``--with-tuning`` also composes the
tuner, identifier and shaper nodes of flexbot_tuning (loaded by their registered component
names, each on its own executor thread); without it they run as their own `ros2 run
flexbot_tuning ...` processes against the stack. Topics, services and parameters are the same
as with the separate processes; parameters go to the node they belong to, e.g.
    ros2 run flexbot_control stack --ros-args -p sim:mode:=lockstep -p servo:w2:=0.3
"""
import sys

import rclpy

from flexbot_control.servo_node import ServoLoop, ServoSupervisor, spin_loop_process
from flexbot_runtime.components import ComponentNotFound, load_component
from flexbot_runtime.spinning import sigint_without_keyboard_interrupt, start_or_exit_code

# the simulator, loaded by its registered name (flexbot_runtime.components): flexbot_control
# does not depend on flexbot_sim, and the servo runs where no simulator is installed
SIM_COMPONENT = 'flexbot_sim::SimNode'
# the tuning nodes of `stack --with-tuning`, likewise by name (flexbot_tuning depends on
# flexbot_control, not the reverse)
TUNING_COMPONENTS = ('flexbot_tuning::TunerNode', 'flexbot_tuning::IdentifierNode',
                     'flexbot_tuning::ShaperNode')


COUPLINGS = ('direct', 'topics')


def build_stack(context=None, with_recorder=True, record=None, coupling='direct', built=None):
    """Create the composed nodes in `context`; returns (loop_nodes, supervisor). The recorder
    (with_recorder) starts writing at once when `record` names a file or directory; otherwise
    it waits for recorder/start. ``built``, a list, gets each node the moment it exists, so a
    caller whose construction is cut off (SIGTERM shuts the context down while a later node is
    built) can still destroy the ones made, the recorder finishing its record.

    coupling: 'direct' (default) hands each sample from the sim to the servo loop in process,
    as ros2_control's controller manager calls its hardware interface's read and write
    (SimNode.attach_controller; every topic is still published, the command included);
    'topics': the servo answers /flexbot/motor/encoders over /flexbot/motor/command exactly as
    separate processes do, an in-process DDS round trip per sample."""
    if coupling not in COUPLINGS:
        raise ValueError(f'coupling must be one of {COUPLINGS}, not {coupling!r}')
    built = [] if built is None else built
    sim = load_component(SIM_COMPONENT)(context=context)
    built.append(sim)
    loop = ServoLoop(context=context, subscribe_samples=coupling == 'topics')
    built.append(loop)
    if coupling == 'direct':
        sim.attach_controller(loop)
        # the servo resets the robot in process too (no DDS round trip; see
        # ServoSupervisor._reset_direct); a sim without post_reset is reset over DDS
        loop.direct_robot = sim if callable(getattr(sim, 'post_reset', None)) else None
    supervisor = ServoSupervisor(loop, context=context)
    built.append(supervisor)
    nodes = [sim, loop]
    if with_recorder:
        try:
            from flexbot_control.bag.recorder_node import Recorder
        except ImportError as exc:  # pragma: no cover - the recorder ships with this package
            sim.get_logger().warn(f'recorder not available: {exc}')
        else:
            from rclpy.parameter import Parameter
            overrides = [Parameter('autostart', value=bool(record))]
            if record:
                overrides.append(Parameter('output', value=str(record)))
            recorder = Recorder(context=context, parameter_overrides=overrides)
            built.append(recorder)
            nodes.append(recorder)
            if coupling == 'direct':
                tap_per_sample_topics(recorder, (sim, loop))
    return nodes, supervisor


def tap_per_sample_topics(recorder, nodes):
    """Record the per-sample topics of `nodes` (their ``sample_publishers``,
    flexbot_runtime.sample_publisher.SamplePublisher) through in-process taps of `recorder`
    (Recorder.record_in_process): each message is published and written to the file in the
    same call, with no subscription and executor callback per message. Only with the direct
    coupling, where sim and servo share the recorder's process. Returns the resolved names of
    the topics tapped (those the recorder's include/exclude keep)."""
    tapped = []
    for node in nodes:
        for sp in node.sample_publishers:
            tap = recorder.record_in_process(sp.publisher)
            if tap is not None:
                sp.add_tap(tap)
                tapped.append(sp.topic_name)
    return tapped


def main(args=None):
    """`stack [--record PATH] [--no-recorder] [--ros-args ...]`."""
    import argparse
    from rclpy.utilities import remove_ros_args
    parser = argparse.ArgumentParser(prog='ros2 run flexbot_control stack',
                                     description=__doc__.splitlines()[0])
    parser.add_argument('--record', metavar='PATH', default=None,
                        help='record every topic to this MCAP file or directory from the start')
    parser.add_argument('--no-recorder', action='store_true',
                        help='compose without the recorder node')
    parser.add_argument('--with-tuning', action='store_true',
                        help='also compose the tuner, identifier and shaper nodes')
    parser.add_argument('--coupling', choices=COUPLINGS, default='direct',
                        help='direct: the sim hands each sample to the servo in process '
                        '(default, the fast path); topics: over /flexbot/motor/encoders and '
                        '/flexbot/motor/command as separate processes do')
    opts = parser.parse_args(remove_ros_args(args if args is not None else sys.argv)[1:])
    try:
        from flexbot_control.bag.recorder_node import configure_fastdds_reader_limits
        configure_fastdds_reader_limits()      # before rclpy.init: see the recorder
    except ImportError:  # pragma: no cover
        pass
    # Ctrl-C shuts down without a KeyboardInterrupt inside a sample (or a record write)
    sigint_without_keyboard_interrupt()
    rclpy.init(args=args)

    def build(built):
        nodes, supervisor = build_stack(with_recorder=not opts.no_recorder,
                                        record=opts.record, coupling=opts.coupling, built=built)
        side = []
        for name in (TUNING_COMPONENTS if opts.with_tuning else ()):
            side.append(load_component(name)())
            built.append(side[-1])
        return nodes, supervisor, side

    def not_installed(exc):                  # a component not installed: say so, exit 2
        if not isinstance(exc, ComponentNotFound):
            return None
        return f'{exc}. ' + (
            'The stack composes the simulator with the servo; without it run the servo '
            'alone: ros2 run flexbot_control servo' if SIM_COMPONENT in str(exc) else
            '--with-tuning composes the flexbot_tuning nodes: build flexbot_tuning or run '
            'the stack without --with-tuning')
    # SIGTERM or Ctrl-C while the nodes are built (a demo killed as its stack starts): the
    # nodes made so far are destroyed (the recorder finishes its record), exit 0; a bad
    # parameter: exit 2 (flexbot_runtime.spinning.start_or_exit_code)
    started, code = start_or_exit_code(build, 'stack', running=not_installed)
    from flexbot_runtime.orphans import end_despite_stuck_callbacks
    if started is None:
        return end_despite_stuck_callbacks(code, logger=rclpy.logging.get_logger('stack'))
    nodes, supervisor, side = started
    direct = opts.coupling == 'direct'
    code = spin_loop_process(
        nodes, supervisor,
        'stack ready: ' + ', '.join(n.get_name() for n in nodes)
        + f' on one {"SingleThreadedExecutor" if direct else "EventsExecutor"} '
        f'({opts.coupling} coupling); servo_supervisor on its own'
        + (f'; {", ".join(n.get_name() for n in side)} on theirs' if side else ''),
        side_nodes=side, per_sample_topics=not direct)
    # nodes destroyed, record finished: a callback still waiting (a run_iteration or a goal
    # cut off by SIGTERM) must not keep the process, an orphan, alive for its timeout
    return end_despite_stuck_callbacks(code, logger=rclpy.logging.get_logger('stack'))


if __name__ == '__main__':
    sys.exit(main())
