"""The avoider network's weights on disk.

Training writes torch files (``.pt``: a state dict, or a training ``checkpoint.pt`` holding one
under "net"); vehicles fly the same arrays from a numpy file beside it (``.npz``, the same names),
so the flight code loads them without torch. ``load`` reads either kind, importing torch only
for a ``.pt``; torch files are always read with ``weights_only=True`` (tensors and plain data,
never code).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sim_vehicles.avoider.inference import PARAMETERS, SETTINGS


def numpy_file(path: Path) -> Path:
    """Where the numpy copy of a torch weights file lives: beside it, as .npz."""
    return Path(path).with_suffix(".npz")


def _checked(state: dict, path: Path) -> dict[str, np.ndarray]:
    missing = [name for name in PARAMETERS if name not in state]
    if missing:
        raise ValueError(f"{path}: not the avoider network's weights (missing {', '.join(missing[:3])})")
    arrays = {name: np.asarray(state[name], dtype=np.float32) for name in PARAMETERS}
    return arrays | {name: np.asarray(state[name], dtype=np.float32).reshape(1) for name in SETTINGS if name in state}


def _load_torch(path: Path) -> dict[str, np.ndarray]:
    import torch

    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many kinds for a file that is not its own
        raise ValueError(f"{path}: not a weights file ({exc.__class__.__name__})") from None
    state = state.get("net", state) if isinstance(state, dict) else state
    if not isinstance(state, dict):
        raise ValueError(f"{path}: not a weights file (holds {type(state).__name__})")
    return _checked({k: v.numpy() if hasattr(v, "numpy") else v for k, v in state.items()}, path)


def load(path: str | Path) -> dict[str, np.ndarray]:
    """The network's arrays from a .npz (numpy only) or a .pt / checkpoint (through torch)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no trained weights at {path}: run `sim-vehicles avoider train --weights {path.with_suffix('.pt')}`")
    if path.suffix != ".npz":
        return _load_torch(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            return _checked(dict(data.items()), path)
    except (OSError, ValueError) as exc:
        if str(path) in str(exc):
            raise
        raise ValueError(f"{path}: not a numpy weights file ({exc.__class__.__name__})") from None


def save(state: dict[str, np.ndarray], path: str | Path) -> Path:
    """Write `state` as the torch weights file `path` and the numpy copy the vehicles fly beside it; returns the copy."""
    import torch

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({name: torch.from_numpy(np.asarray(array)) for name, array in state.items()}, path)
    return save_numpy(state, path)


def save_numpy(state: dict[str, np.ndarray], path: str | Path) -> Path:
    """Write the arrays the vehicles fly (.npz) for a torch weights file at `path`."""
    out = numpy_file(Path(path))
    np.savez(out, **_checked(state, out))
    return out
