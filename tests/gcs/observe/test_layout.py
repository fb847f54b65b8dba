"""The shipped Foxglove layout is the default mission's, and names only topics the GCS logs and
services it serves (the live check against a running GCS is in tests/gcs/cli/test_operator_e2e)."""

from __future__ import annotations

import json
from pathlib import Path

from gcs.live.operator import REQUEST_FIELDS
from gcs.observe.layout import LAYERS, for_mission, mission_layout, referenced

ROOT = Path(__file__).resolve().parents[3]
SHIPPED = ROOT / "docs" / "foxglove" / "outrider_layout.json"


def test_the_shipped_layout_is_the_default_missions() -> None:
    assert SHIPPED.read_text(encoding="utf-8") == for_mission(
        str(ROOT / "missions/default.toml")
    ), (
        "regenerate it: python -m gcs.observe.layout missions/default.toml "
        "> docs/foxglove/outrider_layout.json"
    )


def test_a_layout_names_each_vehicle_layer_status_and_operator_service() -> None:
    vehicles = [("rover", "ugv"), ("hawk", "fixed_wing"), ("kite", "multicopter")]
    topics, services = referenced(json.loads(mission_layout(vehicles).to_json()))
    assert {"/vehicles/rover/fix", "/vehicles/hawk/fix", "/vehicles/kite/fix"} <= topics
    assert {"/hawk/plan", "/kite/plan", "/ugv/route", "/threats", "/operator/no_go"} <= topics
    assert {f"/belief/{layer}" for layer in LAYERS} <= topics
    assert {"/gcs/status", "/gcs/log", "/operator/input"} <= topics
    assert services <= {f"/operator/{k}" for k in REQUEST_FIELDS}
    assert "/operator/report_threat" in services


def test_referenced_finds_what_a_broken_layout_names() -> None:
    layout = json.loads(mission_layout([("ugv", "ugv")]).to_json())
    layout["content"]["items"][1]["content"]["items"][0]["content"]["config"]["paths"][0][
        "value"
    ] = "/no/such/topic.field"
    topics, _ = referenced(layout)
    assert "/no/such/topic" in topics
