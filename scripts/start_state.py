#!/usr/bin/env python3
"""Where an iteration starts (issue 9 item 5): J3's arc cost and the share of its first 0.5 s
with the three start states, measured on the composed stack through the servo's services.

* ``load placed``: the sim's reset puts the load exactly on the start posture, the motor
  deflected by N tau_g/k (what the servo asked for before this change);
* ``motor held`` (the default now): the motor at F1 = N q_start as a holding servo keeps it,
  the load in static equilibrium, sagging by tau_g/k;
* ``motor held + deflection compensation``: F1 = N (q_ref + tau_l,ref / k_nominal).

    source scripts/env.sh && python scripts/start_state.py [--task arc:joint_3]
"""
import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', 'tests'))


def run(task, hold_motor, deflection, domain):
    from flexbot_msgs.srv import RunIteration, SetTrajectory
    from harness import ComposedStack
    stack = ComposedStack(domain, args=['--ros-args', '-p', 'servo:deflection_compensation:='
                                        f'{str(deflection).lower()}'])
    sup = stack.supervisor
    if not hold_motor:                       # the old start: the load placed on the posture
        call = sup._call

        def call_load_placed(client, request, timeout):
            if hasattr(request, 'hold_motor'):
                request.hold_motor = False
            return call(client, request, timeout)
        sup._call = call_load_placed
    try:
        r = stack.call(SetTrajectory, '/flexbot/servo/set_trajectory',
                       SetTrajectory.Request(task=task))
        assert r.success, r.message
        r = stack.call(RunIteration, '/flexbot/servo/run_iteration',
                       RunIteration.Request(return_signals=True))
        assert r.success, r.message
        res, sig = r.result, r.signals
        n = res.samples
        e = (np.asarray(sig.motor_position_ref) - np.asarray(sig.motor_position)).reshape(n, 6)
        de = (np.asarray(sig.motor_velocity_ref) - np.asarray(sig.motor_velocity)).reshape(n, 6)
        per_sample = res.w1 * e ** 2 + res.w2 * de ** 2
        j = int(task.split('_')[-1]) - 1 if ':' in task else 2
        first = int(round(0.5 / res.sample_time))
        share = per_sample[:first, j].sum() / per_sample[:, j].sum()
        return res.cost, res.joint_cost[j], share, res.load_error_rms[j]
    finally:
        stack.close()


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--task', default='arc:joint_3')
    ap.add_argument('--domain', type=int, default=77)
    opts = ap.parse_args()
    print(f'task {opts.task}: cost (eq 3.27) and the share of the first 0.5 s of the moving '
          f'joint\'s cost')
    print(f'{"start state":42s} {"cost":>12s} {"joint cost":>12s} {"first 0.5 s":>12s} '
          f'{"load rms [rad]":>15s}')
    for label, hold, defl in (('load placed (before)', False, False),
                              ('motor held (now)', True, False),
                              ('motor held + deflection compensation', True, True)):
        cost, jc, share, load = run(opts.task, hold, defl, opts.domain)
        print(f'{label:42s} {cost:12.6g} {jc:12.6g} {100 * share:11.1f}% {load:15.3e}')


if __name__ == '__main__':
    main()
