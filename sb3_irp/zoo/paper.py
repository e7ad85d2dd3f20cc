"""The paper's reported numbers, as reference data for the tables that put ours beside them."""

from __future__ import annotations

#: The paper's Table 1 (best scores during training, CARLA), reference data copied from 5_result.tex:
#: PAPER_TABLE_1[scenario id][algo] = (average reward per time step, collision rate, success rate), rates in [0, 1].
PAPER_TABLE_1: dict[str, dict[str, tuple[float, float, float]]] = {
    "irp-obstacles-v0": {  # scenario 1
        "ddpg_control": (0.0589, 0.4281, 0.2065),
        "ddpg": (0.0942, 0.2832, 0.7095),
        "rp": (0.1854, 0.1483, 0.8415),
        "irp": (0.2194, 0.1347, 0.8481),
        "irp_up": (0.2297, 0.05682, 0.9386),
    },
    "irp-traffic-v0": {  # scenario 2
        "ddpg_control": (0.0383, 0.6171, 0.2168),
        "ddpg": (0.0912, 0.4304, 0.5673),
        "rp": (0.2200, 0.1675, 0.8279),
        "irp": (0.2252, 0.08385, 0.9150),
        "irp_up": (0.2460, 0.05782, 0.9411),
    },
    "irp-lane-change-v0": {  # scenario 3
        "ddpg_control": (0.0073, 0.6004, 0.1581),
        "ddpg": (0.1424, 0.4212, 0.1962),
        "rp": (0.1980, 0.1416, 0.8586),
        "irp": (0.2083, 0.05913, 0.9385),
        "irp_up": (0.2250, 0.03590, 0.9608),
    },
    "irp-overtake-v0": {  # scenario 4
        "ddpg_control": (0.0694, 0.7843, 0.06911),
        "ddpg": (0.0909, 0.5465, 0.3784),
        "rp": (0.1870, 0.3187, 0.6767),
        "irp": (0.2173, 0.2155, 0.7840),
        "irp_up": (0.2299, 0.1826, 0.8191),
    },
}

#: the paper's ordering of the methods (Table 1's rows, each claimed better than the one before)
PAPER_ORDER: tuple[str, ...] = ("ddpg_control", "ddpg", "rp", "irp", "irp_up")
