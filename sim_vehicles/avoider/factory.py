"""The one place that builds an onboard avoider, from a scenario's vehicle settings.

Every user (the fleet's vehicles, a UTM_AVOIDER switch in flight, the evaluation) builds its
avoider here, so the sensing range, the control rate and the per-vehicle seed come from the
scenario's ``[vehicles]`` table instead of constants of their own.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from planner.scenario import Vehicles
from sim_vehicles.avoider.base import Avoider
from sim_vehicles.avoider.safety import SafetyFilter
from sim_vehicles.avoider.straight import StraightAvoider
from utm_protocol.avoiders import AVOIDER_NAMES

if TYPE_CHECKING:
    from sim_vehicles.avoider.inference import NumpyPolicy

DEFAULTS = Vehicles()


@dataclass(frozen=True)
class AvoiderSettings:
    """What an avoider needs to know of its vehicle: how far it senses, how often it is asked, its seed."""

    sensing_range: float = DEFAULTS.sensing_range
    control_rate_hz: float = DEFAULTS.control_rate_hz
    seed: int = 0

    @classmethod
    def for_vehicle(cls, vehicles: Vehicles, seed: int) -> "AvoiderSettings":
        """A scenario's vehicle settings, seeded per vehicle (its UAV id) so that vehicles draw differently."""
        return cls(vehicles.sensing_range, vehicles.control_rate_hz, seed)

    @property
    def dt(self) -> float:
        return 1.0 / self.control_rate_hz


def _drl(settings: AvoiderSettings, policy: "NumpyPolicy | None") -> Avoider:
    from sim_vehicles.avoider.drl import make_drl

    return make_drl(settings.seed, policy, settings.sensing_range)


def _drl_raw(settings: AvoiderSettings, policy: "NumpyPolicy | None") -> Avoider:
    from sim_vehicles.avoider.drl import DrlPolicy

    return DrlPolicy(policy, settings.sensing_range, seed=settings.seed)


AVOIDERS: dict[str, Callable[[AvoiderSettings, "NumpyPolicy | None"], Avoider]] = {
    "straight": lambda settings, policy: StraightAvoider(),
    "safe": lambda settings, policy: SafetyFilter(StraightAvoider(), name="safe"),  # straight, with the safety filter
    "drl": _drl,  # learned policy + course + detour + filter
    "drl-raw": _drl_raw,  # the learned policy alone
}
assert set(AVOIDERS) == set(AVOIDER_NAMES), "every avoider of the contract is built here"


def make_avoider(name: str, settings: AvoiderSettings = AvoiderSettings(), policy: "NumpyPolicy | None" = None) -> Avoider:
    """The avoider `name` for a vehicle with these settings; `policy` replaces the shipped network (drl, drl-raw)."""
    try:
        build = AVOIDERS[name]
    except KeyError:
        raise ValueError(f"unknown avoider {name!r} (known: {', '.join(AVOIDER_NAMES)})") from None
    return build(settings, policy)
