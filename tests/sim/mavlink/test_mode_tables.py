"""The simulator's flight-mode tables (sim/mavlink/modes.py, the GCS's test oracle) and the
GCS's (gcs/link/modes.py) are written separately; they must agree on every number, and every
mode the GCS picks for a role must do that role on the simulated vehicle."""

from __future__ import annotations

import pytest

from gcs.link.modes import Autopilot, Role, VehicleKind
from gcs.link.modes import mode_table as gcs_table
from sim.mavlink.modes import Behaviour
from sim.mavlink.modes import mode_table as sim_table

CASES = [
    ("ardupilot", "multicopter", Autopilot.ARDUPILOT, VehicleKind.COPTER),
    ("ardupilot", "fixed_wing", Autopilot.ARDUPILOT, VehicleKind.PLANE),
    ("ardupilot", "ugv", Autopilot.ARDUPILOT, VehicleKind.ROVER),
    ("px4", "multicopter", Autopilot.PX4, VehicleKind.COPTER),
    ("px4", "fixed_wing", Autopilot.PX4, VehicleKind.PLANE),
    ("px4", "ugv", Autopilot.PX4, VehicleKind.ROVER),
]
# what the simulated vehicle must do in the mode the GCS uses for a role
ROLE_BEHAVIOURS = {
    Role.MISSION: {Behaviour.AUTO},
    Role.GUIDED: {Behaviour.GUIDED, Behaviour.HOLD},  # PX4 flies DO_REPOSITION in Hold
    Role.HOLD: {Behaviour.HOLD},
    Role.RETURN: {Behaviour.RTL},
    Role.LAND: {Behaviour.LAND, Behaviour.AUTO},  # Plane's AUTOLAND is a mission-like mode
    Role.TAKEOFF: {Behaviour.TAKEOFF, Behaviour.GUIDED},  # Copter takes off in GUIDED
}


@pytest.mark.parametrize(("flavour", "kind", "autopilot", "vkind"), CASES)
def test_every_simulated_mode_has_the_gcs_number(
    flavour: str, kind: str, autopilot: Autopilot, vkind: VehicleKind
) -> None:
    sim = sim_table(flavour, kind)
    gcs = gcs_table(autopilot, vkind)
    for entry in sim.entries:
        assert gcs.custom_mode(entry.name) == entry.custom_mode, entry.name
        assert gcs.name(entry.custom_mode) == entry.name


@pytest.mark.parametrize(("flavour", "kind", "autopilot", "vkind"), CASES)
def test_the_gcs_role_modes_do_their_role_on_the_simulated_vehicle(
    flavour: str, kind: str, autopilot: Autopilot, vkind: VehicleKind
) -> None:
    sim = sim_table(flavour, kind)
    gcs = gcs_table(autopilot, vkind)
    for role in Role:
        if role not in gcs.roles:
            continue
        number = gcs.custom_mode(role)
        entry = sim.lookup(number)
        if entry is None:
            # a mode the simulator does not fly (Plane's AUTOLAND): it must be the landing role
            assert (flavour, kind, role) == ("ardupilot", "fixed_wing", Role.LAND), role
            continue
        assert entry.behaviour in ROLE_BEHAVIOURS[role], (role, entry)
