#!/usr/bin/env python3
"""Print the nominal model (flexbot_description, what the servo and the tuners know) beside the
plant's truth (flexbot_sim, what only the simulator reads), per joint, at the identification
posture with the 2 kg payload: the README's nominal-vs-truth table (DESIGN.md section 7).

    source scripts/env.sh && python scripts/nominal_vs_truth.py
"""
from flexbot_description import linearize as lin
from flexbot_description.params import load_robot_params
from flexbot_sim.truth import load_truth_params


def main():
    truth, nominal = load_truth_params(), load_robot_params()
    print('| joint | k_j truth / nominal [N m/rad] | d_j truth / nominal [N m s/rad] | '
          'J_l truth / nominal [kg m^2] | antiresonance truth / nominal [Hz] | '
          'resonance truth / nominal [Hz] |')
    print('|---|---|---|---|---|---|')
    for i in range(6):
        t = lin.two_mass_parameters(truth, i, 'identification')
        n = lin.two_mass_parameters(nominal, i, 'identification')
        (at, rt), (an, rn) = lin.antiresonance_resonance(t), lin.antiresonance_resonance(n)
        print(f'| J{i + 1} | {t.kj:.4g} / {n.kj:.4g} ({100 * (n.kj / t.kj - 1):+.0f} %) | '
              f'{t.dj:.3g} / {n.dj:.3g} (x{n.dj / t.dj:.2g}) | '
              f'{t.Jl:.4g} / {n.Jl:.4g} ({100 * (n.Jl / t.Jl - 1):+.1f} %) | '
              f'{at:.2f} / {an:.2f} | {rt:.2f} / {rn:.2f} |')


if __name__ == '__main__':
    main()
