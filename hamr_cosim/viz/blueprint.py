"""The layout a trial opens with (Rerun blueprint, saved in the recording and sent to live viewers).

Left: the 3-D robot (mm, z up) above the run's text (metrics, scenario, status/cycle log).
Right, tabs (the first is what one sees first):
  Overview   chassis height, attitude, normal forces of all feet, tracking errors of all legs
  Legs x/z   per leg planned / true / estimated / mocap leg x and z
  Tracking   per leg tracking error (true - planned) and estimation error (estimated - true)
  Contact    per leg ground force (normal, fx, fy) and foot position
  Voltages   per actuator u_sig, u_ff, u_act
  Currents   per actuator shunt current, i_m true (tip velocity / X) and estimated (encoder)
  Raw        every recorded signal as the master recorded it (signals/<role>/<variable>)
Views whose entities are not in the recording are left out.
"""

from __future__ import annotations

import rerun.blueprint as rrb

from hamr_cosim.viz.signals import ACTUATORS, LEGS


def _ts(entity: str, name: str) -> rrb.TimeSeriesView:
    return rrb.TimeSeriesView(origin=f"/{entity}", name=name, plot_legend=rrb.PlotLegend(corner="RightTop"))


def trial_blueprint(entities: set[str], titles: dict[str, str] | None = None) -> rrb.Blueprint:
    """`entities`: the plot entities that exist (e.g. "legs/FL/x"); `titles`: their plot titles."""
    titles = titles or {}

    def views(names):
        return [_ts(e, titles.get(e, e)) for e in names if e in entities]

    def grid(name, names, columns=2):
        vs = views(names)
        return rrb.Grid(*vs, grid_columns=columns, name=name) if vs else None

    tabs = [
        grid("Overview", ["chassis/height", "chassis/attitude", "legs/all/contact_normal",
                          "legs/all/tracking_error_x", "legs/all/tracking_error_z", "chassis/position"]),
        grid("Legs x/z", [f"legs/{leg}/{a}" for leg in LEGS for a in ("x", "z")]),
        grid("Tracking", [f"legs/{leg}/{a}" for leg in LEGS for a in ("tracking_error", "estimation_error")]),
        grid("Contact", [f"legs/{leg}/{a}" for leg in LEGS for a in ("contact_force", "foot")]),
        grid("Voltages", [f"actuators/{act}/voltage" for act in ACTUATORS]),
        grid("Currents", [f"actuators/{act}/current" for act in ACTUATORS]),
        grid("Tip deflection", [f"actuators/{act}/tip_deflection" for act in ACTUATORS]),
    ]
    tabs = [t for t in tabs if t is not None]
    tabs.append(rrb.TimeSeriesView(origin="/signals", name="Raw signals"))
    plots = rrb.Tabs(*tabs, name="Signals", active_tab=0)
    # the camera follows the chassis, looking at the robot from the front left, above the ground
    eye = rrb.EyeControls3D(kind="Orbital", position=(70.0, 105.0, 40.0), look_target=(15.0, -15.0, 3.0), eye_up=(0.0, 0.0, 1.0),
                            tracking_entity="/world/robot/chassis")
    scene = rrb.Spatial3DView(origin="/world", name="HAMR-VI (mm)", line_grid=rrb.LineGrid3D(visible=False),
                              eye_controls=eye)
    text = rrb.Tabs(
        rrb.TextDocumentView(origin="/trial/metrics", name="Metrics"),
        rrb.TextDocumentView(origin="/trial/scenario", name="Scenario"),
        rrb.TextLogView(origin="/", name="Run log"),
        name="Trial",
    )
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Vertical(scene, text, row_shares=[3, 1]), plots, column_shares=[2, 3]),
        rrb.TimePanel(timeline="sim_time", state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        collapse_panels=False,
    )
