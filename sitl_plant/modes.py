"""PX4 flight modes as they travel in MAVLink: HEARTBEAT custom_mode and DO_SET_MODE.

PX4 packs its mode into HEARTBEAT.custom_mode as ``sub_mode << 24 | main_mode << 16`` and takes
DO_SET_MODE as param1 = base mode (custom-mode-enabled bit set), param2 = main mode, param3 = sub
mode. Only the modes this plant can fly are listed; the main-mode numbers of the others are kept
so that a request for one of them can be refused by name.
"""

from __future__ import annotations

import enum

# PX4 main modes (px4_custom_mode.h).
MAIN_MANUAL = 1
MAIN_ALTCTL = 2
MAIN_POSCTL = 3
MAIN_AUTO = 4
MAIN_ACRO = 5
MAIN_OFFBOARD = 6
MAIN_STABILIZED = 7

# PX4 AUTO sub modes.
SUB_AUTO_READY = 1
SUB_AUTO_TAKEOFF = 2
SUB_AUTO_LOITER = 3
SUB_AUTO_MISSION = 4
SUB_AUTO_RTL = 5
SUB_AUTO_LAND = 6

MAIN_MODE_NAMES = {
    MAIN_MANUAL: "MANUAL",
    MAIN_ALTCTL: "ALTCTL",
    MAIN_POSCTL: "POSCTL",
    MAIN_AUTO: "AUTO",
    MAIN_ACRO: "ACRO",
    MAIN_OFFBOARD: "OFFBOARD",
    MAIN_STABILIZED: "STABILIZED",
}

#: Main modes that need stick input; this plant has no RC, so they are refused on request.
MANUAL_INPUT_MAIN_MODES = frozenset({MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_ACRO, MAIN_STABILIZED})


class FlightMode(enum.Enum):
    """A PX4 navigation state the plant flies; value = (PX4 name, main mode, sub mode)."""

    ALTCTL = ("ALTCTL", MAIN_ALTCTL, 0)
    POSCTL = ("POSCTL", MAIN_POSCTL, 0)
    AUTO_TAKEOFF = ("AUTO.TAKEOFF", MAIN_AUTO, SUB_AUTO_TAKEOFF)
    AUTO_LOITER = ("AUTO.LOITER", MAIN_AUTO, SUB_AUTO_LOITER)
    AUTO_RTL = ("AUTO.RTL", MAIN_AUTO, SUB_AUTO_RTL)
    AUTO_LAND = ("AUTO.LAND", MAIN_AUTO, SUB_AUTO_LAND)
    OFFBOARD = ("OFFBOARD", MAIN_OFFBOARD, 0)

    @property
    def px4_name(self) -> str:
        """PX4's display name, as used in the ground-truth log (``AUTO.LOITER``, ``OFFBOARD``)."""
        return self.value[0]

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT.custom_mode in PX4's encoding."""
        _, main, sub = self.value
        return (sub << 24) | (main << 16)

    @property
    def holds_position(self) -> bool:
        """True for the modes in which the internal position controller holds a point."""
        return self in (FlightMode.ALTCTL, FlightMode.POSCTL, FlightMode.AUTO_LOITER)


def requested_mode_name(main_mode: int, sub_mode: int) -> str:
    """A readable name for a DO_SET_MODE request, also for modes the plant does not fly."""
    main_name = MAIN_MODE_NAMES.get(main_mode, f"main mode {main_mode}")
    if main_mode != MAIN_AUTO:
        return main_name
    for mode in FlightMode:
        if mode.value[1:] == (MAIN_AUTO, sub_mode):
            return mode.px4_name
    return f"AUTO sub mode {sub_mode}"


def mode_from_request(main_mode: int, sub_mode: int) -> FlightMode | None:
    """The FlightMode a DO_SET_MODE (custom) request names, or None if the plant has no such mode.

    AUTO without a sub mode means AUTO.LOITER, as PX4 treats it.
    """
    if main_mode == MAIN_OFFBOARD:
        return FlightMode.OFFBOARD
    if main_mode == MAIN_POSCTL:
        return FlightMode.POSCTL
    if main_mode == MAIN_ALTCTL:
        return FlightMode.ALTCTL
    if main_mode == MAIN_AUTO:
        return {
            0: FlightMode.AUTO_LOITER,
            SUB_AUTO_LOITER: FlightMode.AUTO_LOITER,
            SUB_AUTO_TAKEOFF: FlightMode.AUTO_TAKEOFF,
            SUB_AUTO_LAND: FlightMode.AUTO_LAND,
            SUB_AUTO_RTL: FlightMode.AUTO_RTL,
        }.get(sub_mode)
    return None
