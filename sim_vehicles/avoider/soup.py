"""Averaging networks' weights: a uniform model soup (Wortsman et al. 2022, "Model soups"), beyond the paper.

DAgger runs of ``distill`` from one network (other seeds, later rounds of one run) stay near it, each a noisy
estimate of the same fit: a round fits a few hundred steps on the labels of a few dozen flights. The mean of
their parameters decides about as their consensus would, and flies at the cost of one network
(``sim-vehicles avoider soup --out FILE.pt SNAPSHOT.pt...``, which writes the ``.npz`` the vehicles fly beside it).
Only networks of one size and one set of settings (``inference.SETTINGS``: what they are shown, how often they
decide) can be averaged; the mean of networks shown different inputs would mean nothing.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sim_vehicles.avoider import weights
from sim_vehicles.avoider.inference import PARAMETERS, SETTINGS, stored_setting


def soup(states: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """The mean of the networks' parameters, with their (shared) settings."""
    if not states:
        raise ValueError("a soup needs at least one network")
    first = states[0]
    for i, state in enumerate(states[1:], start=2):
        shapes = [name for name in PARAMETERS if state[name].shape != first[name].shape]
        if shapes:
            raise ValueError(f"network {i} is not the size of network 1 ({shapes[0]}: {state[shapes[0]].shape} against {first[shapes[0]].shape})")
        settings = [name for name in SETTINGS if stored_setting(state, name) != stored_setting(first, name)]
        if settings:
            raise ValueError(f"network {i} was trained with another {settings[0]} than network 1 "
                             f"({stored_setting(state, settings[0])} against {stored_setting(first, settings[0])})")
    mean = {name: np.mean([state[name] for state in states], axis=0, dtype=np.float64).astype(np.float32) for name in PARAMETERS}
    return mean | {name: np.float32([stored_setting(first, name)]) for name in SETTINGS}


def write_soup(paths: list[Path], out: Path) -> Path:
    """Average the weights files at `paths` into the torch file `out` and its numpy copy beside it; returns the copy."""
    if out.suffix != ".pt":
        raise ValueError(f"--out {out}: must be a .pt file (the .npz the vehicles fly is written beside it)")
    return weights.save(soup([weights.load(path) for path in paths]), out)
