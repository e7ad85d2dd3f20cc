#!/usr/bin/env python
"""The paper's Fig. (results) from TensorBoard logs: ``sb3_irp.zoo.plot_curves`` (also ``python -m
sb3_irp.zoo.plot_curves``), kept here as the script users run.

    python scripts/plot_curves.py logs -o results/curves.png
"""

from __future__ import annotations

import sys

from sb3_irp.zoo.plot_curves import *  # noqa: F403  (the script's functions, for callers that load it)
from sb3_irp.zoo.plot_curves import main

if __name__ == "__main__":
    sys.exit(main())
