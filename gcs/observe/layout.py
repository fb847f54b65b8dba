"""The Foxglove layout of a mission: the same file opens on the live server (``--foxglove``)
and on the mission's MCAP log.

* a Map (vehicles' LocationFix, the UGV route, the UAV plans, threat zones, no-go areas) and,
  in a second tab, a 3D view of the belief Grids in frame ``mission``;
* plots of coverage and the believed exposure (``/gcs/status``) and of each vehicle's link
  quality (share of its frames received, ``/gcs/status.vehicles.<name>.rx_percent``);
* the event log (``/gcs/log``);
* the operator's inputs: Service Call panels for ``/operator/report_threat``,
  ``/operator/set_goal``, ``/operator/hold_uav`` and ``/operator/end_mission``, and a Publish
  panel on ``/operator/input``.

Built with foxglove-sdk's layout types (:mod:`foxglove.layouts`); :func:`referenced` lists what
a layout file names, so a test can check it against what the GCS advertises. ``outrider gcs``
and ``outrider demo`` write the layout of their mission into the run folder
(``foxglove_layout.json``); ``docs/foxglove/outrider_layout.json`` is the default mission's.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from typing import Any

import foxglove.layouts as fl

__all__ = ["LAYERS", "layout_json", "mission_layout", "referenced"]

LAYERS = ("exposure", "entropy", "reward", "ownership")

# the colours of gcs.observe.plots / the Rerun view: UGV dark, UAVs in the tab10 order
_COLOURS = ["#1f1f1f", "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b",
            "#e377c2", "#7f7f7f", "#bcbd22", "#17becf"]  # fmt: skip


def _service(name: str, title: str, request: Mapping[str, Any], colour: str) -> fl.ServiceCallPanel:
    return fl.ServiceCallPanel(
        title=title,
        config=fl.ServiceCallConfig(
            service_name=name,
            request_payload=json.dumps(request, indent=2),
            button_text=title,
            button_color=colour,
            timeout_seconds=10,
        ),
    )


def mission_layout(
    vehicles: Sequence[tuple[str, str]], centre_latlon: tuple[float, float] | None = None
) -> fl.Layout:
    """The layout for a mission's vehicles (``(name, type)``, the UGV first)."""
    names = [n for n, _ in vehicles]
    ugv = names[0]
    uavs = names[1:]
    lat, lon = centre_latlon if centre_latlon is not None else (0.0, 0.0)
    map_topics: dict[str, fl.MapTopicSettings] = {}
    colours: dict[str, str] = {}
    for i, n in enumerate(names):
        topic = f"/vehicles/{n}/fix"
        map_topics[topic] = fl.MapTopicSettings(
            history_mode="previous", point_display_mode="arrowhead", point_size=6,
            show_heading=True, order=i,
        )  # fmt: skip
        colours[topic] = _COLOURS[i % len(_COLOURS)]
    map_topics["/ugv/route"] = fl.MapTopicSettings(history_mode="none", order=len(names))
    colours["/ugv/route"] = _COLOURS[0]
    for i, n in enumerate(uavs, start=1):
        map_topics[f"/{n}/plan"] = fl.MapTopicSettings(history_mode="none")
        colours[f"/{n}/plan"] = _COLOURS[i % len(_COLOURS)]
    map_topics["/threats"] = fl.MapTopicSettings(history_mode="none")
    colours["/threats"] = "#d62728"
    map_topics["/operator/no_go"] = fl.MapTopicSettings(history_mode="none")
    colours["/operator/no_go"] = "#7f7f7f"
    mapp = fl.MapPanel(
        title="Mission map",
        config=fl.MapConfig(
            follow_topic=f"/vehicles/{ugv}/fix",
            layer="map",
            topic_colors=colours,
            topic_config=map_topics,
            zoom_level=14,
        ),
    )
    belief = fl.ThreeDeePanel(
        title="Belief layers (frame mission)",
        config=fl.ThreeDeeConfig(
            follow_tf="mission",
            topics={
                f"/belief/{layer}": fl.BaseRendererGridTopicSettings(
                    visible=(layer == "exposure"),
                    color_mode="colormap",
                    color_map="turbo",
                    color_field="value",
                )
                for layer in LAYERS
            },
        ),
    )
    progress = fl.PlotPanel(
        title="Coverage and believed exposure",
        config=fl.PlotConfig(
            paths=[
                fl.PlotSeries(value="/gcs/status.coverage", label="coverage (share of grid)"),
                fl.PlotSeries(
                    value="/gcs/status.estimated_exposure", label="UGV exposure (believed)"
                ),
            ],
            show_legend=True,
        ),
    )
    links = fl.PlotPanel(
        title="Link quality (% of frames received)",
        config=fl.PlotConfig(
            paths=[
                fl.PlotSeries(
                    value=f"/gcs/status.vehicles.{n}.rx_percent",
                    label=n,
                    color=_COLOURS[i % len(_COLOURS)],
                )
                for i, n in enumerate(names)
            ],
            show_legend=True,
            min_y_value=0,
            max_y_value=100,
        ),
    )
    events = fl.LogPanel(title="Events", config=fl.LogConfig(topic_to_render="/gcs/log"))
    uav = uavs[0] if uavs else "uav1"
    operator = fl.TabContainer(
        tabs=[
            fl.TabItem(
                title="Report threat",
                content=_service(
                    "/operator/report_threat",
                    "Report threat",
                    {"lat": lat, "lon": lon, "radius_m": 150, "multiplier": 10, "confidence": 1},
                    "#d62728",
                ),
            ),
            fl.TabItem(
                title="Goal",
                content=_service(
                    "/operator/set_goal", "Set UGV goal", {"lat": lat, "lon": lon}, "#1f77b4"
                ),
            ),
            fl.TabItem(
                title="Hold UAV",
                content=_service("/operator/hold_uav", "Hold UAV", {"uav": uav}, "#ff7f0e"),
            ),
            fl.TabItem(
                title="End",
                content=_service(
                    "/operator/end_mission", "End mission", {"reason": "operator"}, "#7f7f7f"
                ),
            ),
            fl.TabItem(
                title="Any input",
                content=fl.PublishPanel(
                    title="Operator input",
                    config=fl.PublishConfig(
                        topic_name="/operator/input",
                        datatype="outrider.operator.Input",
                        button_text="Send",
                        value=json.dumps(
                            {
                                "kind": "add_no_go",
                                "name": "area1",
                                "lat": lat,
                                "lon": lon,
                                "radius_m": 100,
                            },
                            indent=2,
                        ),
                    ),
                ),
            ),
        ]
    )
    right = fl.SplitContainer(
        direction="column",
        items=[
            fl.SplitItem(proportion=1, content=progress),
            fl.SplitItem(proportion=1, content=links),
            fl.SplitItem(proportion=1, content=events),
            fl.SplitItem(proportion=1, content=operator),
        ],
    )
    left = fl.TabContainer(
        tabs=[fl.TabItem(title="Map", content=mapp), fl.TabItem(title="Belief", content=belief)]
    )
    return fl.Layout(
        content=fl.SplitContainer(
            direction="row",
            items=[
                fl.SplitItem(proportion=2, content=left),
                fl.SplitItem(proportion=1, content=right),
            ],
        )
    )


def layout_json(layout: fl.Layout) -> str:
    """The layout as the file Foxglove imports (indented, stable)."""
    return json.dumps(json.loads(layout.to_json()), indent=2, sort_keys=True) + "\n"


def referenced(layout: Any) -> tuple[set[str], set[str]]:
    """The topics and the services a layout (its JSON, parsed) names: map, 3D, plot, log and
    publish topics; service call panels' services."""
    topics: set[str] = set()
    services: set[str] = set()

    def walk(node: Any) -> None:
        if isinstance(node, dict):
            for key, value in node.items():
                if key in ("topicConfig", "topicColors", "topics") and isinstance(value, dict):
                    topics.update(k for k in value if k.startswith("/"))
                elif key in ("followTopic", "topicToRender", "topicName") and isinstance(
                    value, str
                ):
                    topics.add(value)
                elif key == "serviceName" and isinstance(value, str):
                    services.add(value)
                elif key == "value" and isinstance(value, str) and value.startswith("/"):
                    topics.add(value.split(".", 1)[0])  # a message path: /topic.field...
                walk(value)
        elif isinstance(node, list):
            for item in node:
                walk(item)

    walk(layout)
    return topics, services


def for_mission(path: str) -> str:
    """The layout JSON of a mission file (its vehicles; the templates at its UGV start)."""
    from pathlib import Path

    from gcs.mission import build_controller, controller_vehicles, load_mission

    mission = load_mission(Path(path))
    _controller, world = build_controller(Path(path).read_text(encoding="utf-8"), str(path))
    lat, lon = world.terrain.grid.cell_to_latlon(*world.start_cell)
    vehicles = [(v.name, v.type) for v in controller_vehicles(mission)]
    return layout_json(mission_layout(vehicles, (round(float(lat), 6), round(float(lon), 6))))


if __name__ == "__main__":  # python -m gcs.observe.layout MISSION.toml > layout.json
    import sys

    sys.stdout.write(for_mission(sys.argv[1] if len(sys.argv) > 1 else "missions/default.toml"))
