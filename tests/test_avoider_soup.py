"""Averaging networks' weights (``sim-vehicles avoider soup``)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch

from sim_vehicles.avoider import weights
from sim_vehicles.avoider.drl import ALONE_WEIGHTS, WEIGHTS, load_policy
from sim_vehicles.avoider.inference import PARAMETERS
from sim_vehicles.avoider.network import PolicyNetwork, network_for
from sim_vehicles.avoider.soup import soup

HOST, OTHERS = np.array([5.0, 0.2, 1.0, 0.5]), np.array([[3.0, 0.5, -1.0, 0.0, 0.5, 1.0, 2.0]])


def shifted(state: dict, by: float) -> dict:
    return {name: array + np.float32(by) if name in PARAMETERS else array for name, array in state.items()}


def soup_command(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "sim_vehicles", "avoider", "soup", *args], capture_output=True, text=True, timeout=120)


def test_the_soup_is_the_mean_of_the_parameters_with_the_shared_settings():
    shipped = weights.load(ALONE_WEIGHTS)
    mean = soup([shifted(shipped, -0.1), shifted(shipped, 0.3)])
    for name in PARAMETERS:
        np.testing.assert_allclose(mean[name], shipped[name] + 0.1, atol=1e-6)
    assert mean["detour"][0] == shipped["detour"][0] == 1.0
    np.testing.assert_array_equal(soup([shipped])["lstm.weight_ih_l0"], shipped["lstm.weight_ih_l0"])


def test_networks_of_other_sizes_or_settings_are_refused():
    shipped = weights.load(ALONE_WEIGHTS)
    other_setting = weights.load(WEIGHTS)  # drl's network: taught without the detour
    with pytest.raises(ValueError, match="detour"):
        soup([shipped, other_setting])
    small = {name: np.asarray(t) for name, t in PolicyNetwork(hidden=32, detour=True, wall_points=1.0, speed_normalised=True,
                                                               decision_period=0.05).state_dict().items()}
    with pytest.raises(ValueError, match="not the size"):
        soup([shipped, small])
    with pytest.raises(ValueError, match="at least one"):
        soup([])


def test_the_command_writes_weights_torch_and_the_vehicles_fly_alike(tmp_path):
    shipped = weights.load(ALONE_WEIGHTS)
    for i, by in enumerate((-0.01, 0.03)):
        torch.save({name: torch.from_numpy(array) for name, array in shifted(shipped, by).items()}, tmp_path / f"s{i}.pt")
    run = soup_command(str(tmp_path / "s0.pt"), str(tmp_path / "s1.pt"), "--out", str(tmp_path / "soup.pt"))
    assert run.returncode == 0, run.stderr
    onboard = load_policy(tmp_path / "soup.npz")
    net = network_for(torch.load(tmp_path / "soup.pt", weights_only=True))
    with torch.no_grad():
        logits, _ = net(torch.tensor(HOST[None], dtype=torch.float32), torch.tensor(OTHERS[None], dtype=torch.float32), torch.tensor([1]))
    np.testing.assert_allclose(onboard.logits(HOST, OTHERS), logits[0].numpy(), rtol=1e-4, atol=1e-5)
    assert onboard.detour and onboard.wall_points == 1.0
    np.testing.assert_allclose(weights.load(tmp_path / "soup.npz")["body.0.bias"], shipped["body.0.bias"] + 0.01, atol=1e-6)


def test_bad_soup_input_is_refused_with_a_message(tmp_path):
    missing = soup_command(str(tmp_path / "none.pt"), "--out", str(tmp_path / "soup.pt"))
    assert missing.returncode != 0 and "no trained weights" in missing.stderr and "Traceback" not in missing.stderr
    mixed = soup_command(str(ALONE_WEIGHTS), str(WEIGHTS), "--out", str(tmp_path / "soup.pt"))
    assert mixed.returncode != 0 and "detour" in mixed.stderr and "Traceback" not in mixed.stderr
    suffix = soup_command(str(ALONE_WEIGHTS), "--out", str(tmp_path / "soup.npz"))
    assert suffix.returncode != 0 and "must be a .pt file" in suffix.stderr and "Traceback" not in suffix.stderr
    assert not (tmp_path / "soup.pt").exists()
