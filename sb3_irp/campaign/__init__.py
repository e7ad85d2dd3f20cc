"""Resumable sweeps: methods x scenarios x seeds, each cell trained by ``sb3_irp.train`` and evaluated by
``sb3_irp.evaluate``, on a local process pool or on a Ray cluster.

``python -m sb3_irp.campaign run CAMPAIGN.yml [--workers N] [--ray ADDRESS|auto|local] [--max-hours H] [--dry-run]``
and ``python -m sb3_irp.campaign status CAMPAIGN.yml``; the file format and the resume semantics are in
``docs/usage.md`` ("Campaigns").

* :mod:`~sb3_irp.campaign.spec`: the campaign file, loaded and checked (one-line errors naming the key).
* :mod:`~sb3_irp.campaign.cells`: the cells (their definitions, hashes, result paths and states).
* :mod:`~sb3_irp.campaign.worker`: one cell in one process (train, evaluate, learning curve).
* :mod:`~sb3_irp.campaign.runner`: scheduling on a local pool or Ray, ``--max-hours``, progress, Ctrl-C.
* :mod:`~sb3_irp.campaign.status`: the done / running / missing / failed grid and the hours left.
"""

from sb3_irp.campaign.cells import Cell, CellState, cell_state, expand_cells
from sb3_irp.campaign.spec import Campaign, MethodSpec, load_campaign

__all__ = ["Campaign", "Cell", "CellState", "MethodSpec", "cell_state", "expand_cells", "load_campaign"]
