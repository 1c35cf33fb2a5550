"""The ArduSub parameters ground stations read (issue 15 item 6), and the documented count.

Names, MAVLink types and defaults from ArduPilot's ``ArduSub/Parameters.cpp`` (4.5 names:
SYSID_THISMAV and SYSID_MYGCS were renamed only in 4.7), ``ArduSub/Parameters.h`` (types) and
``ArduSub/config.h`` (FS_PRESS_MAX_DEFAULT 105000 Pa, FS_TEMP_MAX_DEFAULT 62 degC,
FS_EKF_ACTION_DEFAULT disabled, FS_LEAK_WARN_ONLY ...). QGroundControl's Sub failsafe summary
(``APMSubFailsafesSummary.qml``) reads the FS_* ones; MAVSDK's param plugin waits 3 s on each
missing one (``tests/test_clients_params.py`` reads them with MAVSDK).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest
from gcs_harness import GcsLink, M, of_type

from ipi_mav.autopilot.params import PARAM_SPECS, ParamStore
from ipi_mav.autopilot.setup import AutopilotSetup, build_core
from ipi_mav.gcs.port import build_gcs_ports

DOC = Path(__file__).resolve().parents[1] / "docs" / "ground-station.md"

_I8, _I16, _I32, _F = (M.MAV_PARAM_TYPE_INT8, M.MAV_PARAM_TYPE_INT16, M.MAV_PARAM_TYPE_INT32,
                       M.MAV_PARAM_TYPE_REAL32)

#: name: (MAVLink type, ArduSub default)
ARDUSUB = {
    "SYSID_THISMAV": (_I16, 1), "SYSID_MYGCS": (_I16, 255), "FRAME_CONFIG": (_I8, 1),
    "FS_LEAK_ENABLE": (_I8, 1), "FS_PRESS_ENABLE": (_I8, 0), "FS_PRESS_MAX": (_I32, 105000),
    "FS_TEMP_ENABLE": (_I8, 0), "FS_TEMP_MAX": (_I8, 62), "FS_EKF_ACTION": (_I8, 0),
    "FS_EKF_THRESH": (_F, 0.8), "FS_TERRAIN_ENAB": (_I8, 0), "FS_CRASH_CHECK": (_I8, 0),
    "FS_GCS_ENABLE": (_I8, 2), "FS_PILOT_TIMEOUT": (_F, 3.0), "SURFACE_DEPTH": (_F, -10.0),
}


def _list(link: GcsLink) -> list[Any]:
    """Every PARAM_VALUE of one PARAM_REQUEST_LIST (paced over ticks: ipi_mav.gcs.param_list)."""
    replies = link.send(M.MAVLink_param_request_list_message(1, 1))
    for k in range(1, 40):  # bounded: the whole table goes out in a few ticks
        replies += link.tick(0.01 * k)
    return of_type(replies, "PARAM_VALUE")


def test_the_ardusub_parameters_clients_read_are_served_with_ardusub_types() -> None:
    link = GcsLink()
    values = {v.param_id: v for v in _list(link)}
    for name, (ptype, default) in ARDUSUB.items():
        v = values[name]
        assert v.param_type == ptype, name
        assert v.param_value == pytest.approx(default, rel=1e-6), name


def test_stored_not_flown_parameters_are_set_echoed_and_persisted(tmp_path: Path) -> None:
    path = tmp_path / "v.parm"
    store = ParamStore(path=path)
    link = GcsLink(params=store)
    r = link.send(M.MAVLink_param_set_message(1, 1, b"FS_PRESS_MAX", 110000.0, _F))
    (v,) = of_type(r, "PARAM_VALUE")
    assert (v.param_id, v.param_value, v.param_type) == ("FS_PRESS_MAX", 110000.0, _I32)
    r = link.send(M.MAVLink_param_set_message(1, 1, b"FRAME_CONFIG", 9.0, _F))  # 0..7
    assert of_type(r, "PARAM_VALUE")[0].param_value == 1.0  # refused: unchanged
    assert ParamStore(path=path).get("FS_PRESS_MAX") == 110000.0


def test_a_saved_sysid_thismav_applies_at_the_next_start(tmp_path: Path) -> None:
    path = tmp_path / "v.parm"
    core = build_core(AutopilotSetup())
    (port,) = build_gcs_ports(["udpin:127.0.0.1:0"], core=core, params_path=path)
    try:
        assert port.core.config.system_id == 1
        assert port.core.params.get("SYSID_THISMAV") == 1.0  # seeded from the autopilot's id
        port.core.params.set("SYSID_THISMAV", 7)
    finally:
        port.close()
    (port,) = build_gcs_ports(["udpin:127.0.0.1:0"], core=build_core(AutopilotSetup()),
                              params_path=path)
    try:  # ArduPilot: SYSID_THISMAV is @RebootRequired; here: at the next start
        assert port.core.config.system_id == 7
        assert port.core.params.get("SYSID_THISMAV") == 7.0
    finally:
        port.close()


def test_the_documented_parameter_count_is_what_a_list_request_sends() -> None:
    sent = _list(GcsLink())
    n = len(sent)
    assert n == len(PARAM_SPECS) and {v.param_count for v in sent} == {n}
    text = DOC.read_text(encoding="utf-8")
    stated = {int(x) for x in re.findall(r"(?:sends|Received) (\d+) parameters", text)}
    assert stated == {n}, f"docs/ground-station.md states {stated} parameters; {n} are sent"
    rows = re.findall(r"^\| `([A-Z0-9_]+)` \| (INT8|INT16|INT32|REAL32) \|", text, re.M)
    assert [name for name, _ in rows] == [s.name for s in PARAM_SPECS]  # the table is complete
