"""MAVSDK reads the ArduSub parameters ground stations ask for (issue 15 item 6).

MAVSDK's param plugin asks with PARAM_REQUEST_READ and gives up after its timeout (3 s, then
retries) on a name the vehicle does not have; every one here must come back with its ArduSub
type and default (``ArduSub/Parameters.cpp``, ``ArduSub/config.h``). SYSID_MYGCS is flown (the
pilot-input and GCS-failsafe filters use it), the others of the list are stored, not flown.
On 127.0.0.1 and a free port; every wait bounded.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from gcs_emulator import Emulator

pytestmark = pytest.mark.clients

INTS = {"SYSID_THISMAV": 1, "SYSID_MYGCS": 255, "FRAME_CONFIG": 1, "FS_LEAK_ENABLE": 1,
        "FS_PRESS_ENABLE": 0, "FS_PRESS_MAX": 105000, "FS_TEMP_ENABLE": 0, "FS_TEMP_MAX": 62,
        "FS_EKF_ACTION": 0, "FS_TERRAIN_ENAB": 0, "FS_CRASH_CHECK": 0}
FLOATS = {"FS_EKF_THRESH": 0.8}


def test_mavsdk_reads_and_sets_the_ardusub_parameters(tmp_path: Path) -> None:
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.param import Param

    with Emulator(tmp_path, speedup=2.0, initial_depth_m=5.0) as emu:
        sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        try:
            sdk.add_any_connection(f"udpout://127.0.0.1:{emu.gcs_port}")
            system = sdk.first_autopilot(20.0)
            assert system is not None, "MAVSDK found no autopilot"
            par = Param(system)
            got = {name: par.get_param_int(name) for name in INTS}
            assert got == INTS
            for name, value in FLOATS.items():
                assert par.get_param_float(name) == pytest.approx(value)
            par.set_param_int("FS_PRESS_MAX", 110000)  # stored and echoed
            assert par.get_param_int("FS_PRESS_MAX") == 110000
        finally:
            sdk.destroy()
        assert emu.alive()
