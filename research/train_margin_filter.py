"""Train a zoo run whose env safety filter checks each proposal with the lattice's safety margins.

    python research/train_margin_filter.py --algo irp --env irp-lane-change-v0 -n 30000 --seed 100 -f LOGS

The arguments are ``python -m sb3_irp.train``'s. In this process, ``envs.safety.SafetyFilter.margins`` is set,
the check of ``research/filter_hold.py``'s ``margins`` variant (the lattice's score with its margins: 1 m at each
end of the others' boxes, 0.5 m at each side), so every env the run builds in this process (the
training env and the evaluation env, ``n_envs: 1``) executes and reports the goals of that filter, and the
learner stores them. The replacement is unchanged (the lattice's decision). Evaluate the final model with
``research/filter_hold.py MODEL --filters margins,env``: both filters on the same episodes.

The eighteenth slice measured this filter at action time on models trained with the env's filter; this
script asks whether training with it keeps those numbers (``results/validation/period/README.md``).
"""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> None:
    import envs.safety
    from sb3_irp import train

    envs.safety.SafetyFilter.margins = True
    train.main(sys.argv[1:] if argv is None else argv)


if __name__ == "__main__":
    main()
