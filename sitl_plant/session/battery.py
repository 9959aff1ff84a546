"""The simulated 4S battery: drained by the rotors' thrust, for SYS_STATUS and BATTERY_STATUS."""

from __future__ import annotations

from typing import Sequence


class Battery:
    """Current from thrust (0.4 A idle), consumed charge, and a linear 4S voltage curve."""

    def __init__(self, capacity_mah: float, thrust_max_n: float) -> None:
        self.capacity_mah = capacity_mah
        self.thrust_max_n = thrust_max_n
        self.consumed_mah = 0.0
        self.current_a = 0.0

    def integrate(self, rotor_thrust_n: Sequence[float], armed: bool, dt_s: float) -> None:
        """Draw the current of ``rotor_thrust_n`` (idle when disarmed) for ``dt_s`` seconds."""
        thrust_share = float(sum(rotor_thrust_n)) / self.thrust_max_n
        self.current_a = (0.4 + 30.0 * thrust_share) if armed else 0.4
        self.consumed_mah += self.current_a * dt_s / 3.6

    def voltage_and_remaining(self) -> tuple[float, int]:
        """(pack voltage V, remaining %) now."""
        remaining = max(0.0, 1.0 - self.consumed_mah / self.capacity_mah)
        voltage = 4.0 * (3.5 + 0.7 * remaining) - 0.01 * self.current_a
        return voltage, int(round(100.0 * remaining))
