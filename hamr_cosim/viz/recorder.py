"""The trial recorder: everything an engineer opens to understand a trial, in one Rerun recording
(`trial.rrd`, and a live viewer when asked), on the timeline `sim_time` (a duration, seconds).

It is fed by the master as one of its observers (`RerunRecorder`, a
`hamr_cosim.cosim.observer.TrialObserver`) in blocks of rows (one block per `output.flush_s` of
simulated time), or from a results table after the fact (`record_results`). Per block it sends, in columnar batches (`send_columns`):

- `signals/<role>/<variable>`: every recorded column as the master records it (one entity per
  variable, one series per vector element);
- the grouped plots of `hamr_cosim.viz.signals` (`legs/<leg>/...`, `actuators/<act>/...`,
  `chassis/...`), every row;
- the 3-D scene of `hamr_cosim.viz.robot3d` (`world/...`), decimated to `pose_rate_hz`
  (default 200 Hz, `VizOptions.pose_rate_hz`, `hamr-cosim run --pose-hz`; 0 turns the 3-D animation off).

At the start: the scenario text, the static geometry (robot, ghost, ground) and the blueprint; at
the end: the metrics (text and scalars) and per-cycle markers (`hamr_cosim.viz.annotations`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import rerun as rr

# a sink that stops taking data (a full disk, a viewer gone) must not hang the trial: Rerun's own
# default is to wait 1e38 s; past this the flush raises and the master stops the recording
FLUSH_TIMEOUT_S = 30.0


class _Columns:
    """`send_columns` of the recorder's most frequent entities (every signal's scalars and every
    link's transform: ~110 calls per block) with their Arrow arrays built here, straight for
    Rerun's native call: the public API's per-call validation and conversion (`rr.Scalars.columns`,
    `rr.Transform3D.columns`, `send_columns`) were ~60 % of the recording's CPU time.  The arrays
    are those the public API builds (tests/test_viz_recording.py compares them); where this Rerun
    has not the calls relied on, the public API is used."""

    def __init__(self, rec):
        self.rec = rec
        try:
            from rerun import _send_columns

            self._send = _send_columns.bindings.send_arrow_chunk
            self._native = rec.to_native()
            self._scalars = rr.Scalars.descriptor_scalars()
            self._translation = rr.Transform3D.descriptor_translation()
            self._quaternion = rr.Transform3D.descriptor_quaternion()
        except AttributeError:
            self._send = None
        self._times = None

    def at(self, t: np.ndarray) -> None:
        """The block's times (sim_time, seconds) for the calls that follow."""
        self._index = [rr.TimeColumn("sim_time", duration=t)]
        self._times = self._index[0].as_arrow_array()
        self._unit = pa.array(np.arange(len(t) + 1, dtype=np.int32))  # one value per row

    def scalars(self, entity: str, values: np.ndarray) -> None:
        """values (n,) or (n, k): one series, or k."""
        if self._send is None:
            self.rec.send_columns(entity, indexes=self._index, columns=rr.Scalars.columns(scalars=values))
            return
        values = np.ascontiguousarray(values, dtype=np.float64)
        k = 1 if values.ndim == 1 else values.shape[1]
        offsets = self._unit if k == 1 else pa.array(np.arange(0, k * len(values) + 1, k, dtype=np.int32))
        self._send(entity, timelines={"sim_time": self._times},
                   components={self._scalars: pa.ListArray.from_arrays(offsets, pa.array(values.ravel()))},
                   recording=self._native)

    def transforms(self, entity: str, translation: np.ndarray, quaternion: np.ndarray) -> None:
        """translation (n, 3), quaternion (n, 4) xyzw."""
        if self._send is None:
            self.rec.send_columns(entity, indexes=self._index,
                                  columns=rr.Transform3D.columns(translation=translation, quaternion=quaternion))
            return
        self._send(entity, timelines={"sim_time": self._times},
                   components={self._translation: self._fixed(translation, 3), self._quaternion: self._fixed(quaternion, 4)},
                   recording=self._native)

    def _fixed(self, values: np.ndarray, size: int) -> pa.Array:
        flat = pa.array(np.ascontiguousarray(values, dtype=np.float32).ravel())
        return pa.ListArray.from_arrays(self._unit, pa.FixedSizeListArray.from_arrays(
            flat, type=pa.list_(pa.field("item", pa.float32(), nullable=False), size)))

from hamr_cosim.cosim.observer import TrialEnd, TrialStart
from hamr_cosim.model.description import DEFAULT_SIDECAR
from hamr_cosim.viz import annotations
from hamr_cosim.viz.blueprint import trial_blueprint
from hamr_cosim.viz.signals import ColumnIndex, group_specs, raw_groups, resolve_groups, series_colours

CHASSIS_POSE = ("chassis_x", "chassis_y", "chassis_z", "chassis_roll", "chassis_pitch", "chassis_yaw")
POSE_UNITS = (1e-3, 1e-3, 1e-3, 1.0, 1.0, 1.0)  # SI factor of mm and rad
CONTACT_OK = (40, 170, 60)
CONTACT_SLIDING = (220, 40, 40)
CONE_COLOUR = (230, 180, 30, 160)
GROUND_COLOUR = (200, 200, 190, 255)
APPLICATION_ID = "hamr-cosim"  # the viewer lays out every recording of the application with its blueprint


@dataclass
class VizOptions:
    pose_rate_hz: float = 200.0  # 3-D frames per simulated second; 0: no animation
    force_scale_mm_per_mN: float = 1.0  # contact arrows: 1 mN is this many mm long
    grouped: bool = True  # the per-leg / per-actuator plots
    plan_json: Path | None = None  # the plan for the full-body ghost (else found beside the plan CSV)
    sidecar: Path = DEFAULT_SIDECAR


@dataclass
class TrialContext:
    """What the recorder knows about the trial besides its rows (all optional)."""

    scenario_file: Path | None = None
    scenario: object | None = None  # LoadedScenario
    units: dict | None = None  # column -> unit, SI factor (the results file's schema metadata)
    results_file: Path | None = None
    plan_file: Path | None = None
    mu: float | None = None
    frequency_hz: float | None = None
    x_gains: tuple[float, float] | None = None  # the encoder's X, swing and lift (m/s per A): the true i_m
    notes: list[str] = field(default_factory=list)

    def _scenario_facts(self, sc) -> None:
        self.scenario = sc
        self.frequency_hz = sc.spec.plan.frequency_hz
        self.mu = sc.spec.surface.mu if sc.spec.surface is not None else None
        self.plan_file = self.plan_file or sc.plan_file

    def _robot_facts(self, sidecar: Path) -> None:
        from hamr_cosim.model.description import load_description

        try:
            self.x_gains = load_description(sidecar).encoder_gains
        except Exception as err:  # noqa: BLE001 - the plots without the true i_m are still useful
            self.notes.append(f"the robot description {sidecar} was not read ({err}); no true i_m series")

    @classmethod
    def of_trial(cls, trial: TrialStart, sidecar: Path = DEFAULT_SIDECAR) -> "TrialContext":
        """What the master knows of its trial (`TrialStart`)."""
        ctx = cls(scenario_file=trial.scenario.file, units=trial.units or None,
                  results_file=trial.run_folder / trial.scenario.spec.output.results, plan_file=trial.plan_file)
        ctx._scenario_facts(trial.scenario)
        ctx._robot_facts(sidecar)
        return ctx

    @classmethod
    def for_scenario(cls, scenario_file: Path | str | None, results_file: Path | str | None = None,
                     sidecar: Path = DEFAULT_SIDECAR) -> "TrialContext":
        """For a results file recorded after the fact: the scenario read from its file (if given)."""
        ctx = cls()
        ctx._robot_facts(sidecar)
        if scenario_file is not None:
            from hamr_cosim.scenario import load_scenario

            ctx.scenario_file = Path(scenario_file)
            try:
                ctx._scenario_facts(load_scenario(ctx.scenario_file))
            except Exception as err:  # noqa: BLE001 - a recording without scenario facts is still useful
                ctx.notes.append(f"scenario {scenario_file} not loaded: {err}")
        if results_file is not None:
            ctx.results_file = Path(results_file)
            ctx.units = _units_of(ctx.results_file)
        return ctx


def _units_of(results: Path) -> dict | None:
    from hamr_cosim.cosim.results import read_units

    try:
        return read_units(results) or None
    except (OSError, ValueError):  # not written (yet): the PORTS.md units are assumed
        return None


def release_closed_streams() -> None:
    """Free the native side (the batcher's and the sinks' threads, their buffers) of every recording
    stream that is closed and no longer referenced from Python.

    Dropping the last Python reference to an rr.RecordingStream does not free it: its __del__ only
    disconnects the orphan (rerun_bindings.disconnect_orphaned_recordings), and the native stream,
    with its threads, stays in rerun's global list of recordings until
    rerun_bindings.flush_and_cleanup_orphaned_recordings() runs, which rerun-sdk 0.46 does only in
    rr.init() and at exit. One process running many trials would keep every trial's threads."""
    if _cleanup["disabled"]:
        return
    import rerun_bindings

    cleanup = getattr(rerun_bindings, "flush_and_cleanup_orphaned_recordings", None)
    if cleanup is not None:
        cleanup()


_cleanup = {"disabled": False}


def disable_stream_cleanup() -> None:
    """A stream whose writer stopped (a full disk) cannot be flushed, and the clean-up above
    flushes before it frees: after one, this process leaves closed streams to the exit."""
    _cleanup["disabled"] = True


def send_blueprint(rec: rr.RecordingStream, blueprint) -> None:
    """rec.send_blueprint(blueprint) (active and default), without its leak in rerun-sdk 0.46: that
    logs the blueprint into a new blueprint stream with a memory sink whose storage refers back to
    the stream (rerun.blueprint.api.create_in_memory_blueprint), a cycle that no clean-up frees, so
    every call kept a stream and its two threads for the life of the process. The same steps here,
    and then the blueprint stream is disconnected, which drops its memory sink and the cycle."""
    import rerun_bindings

    try:
        bp = blueprint.to_blueprint()
        stream = rr.RecordingStream._from_native(rerun_bindings.new_blueprint(
            application_id=APPLICATION_ID, make_default=False, make_thread_default=False, default_enabled=True))
        log_to_stream = bp._log_to_stream
    except AttributeError:  # not the 0.46 internals: the public call, leak and all
        rec.send_blueprint(blueprint)
        return
    try:
        stream.set_time("blueprint", sequence=0)
        log_to_stream(stream)
        storage = stream.memory_recording().storage
        rerun_bindings.send_blueprint(storage, True, True, recording=rec.to_native())
    finally:
        stream.disconnect()


def open_stream(path: Path, name: str, live: bool | str) -> tuple[rr.RecordingStream, str | None]:
    """A recording stream saving to `path`; live=True also spawns a local viewer (its servers bound
    to loopback only: hamr_cosim.viz.viewer.spawn_viewer), live="URL" also streams to the viewer at
    that gRPC URL (e.g. rerun+http://127.0.0.1:9876/proxy).

    The file is written without Rerun's footer (`write_footer=False`): for the footer the sink keeps
    a manifest entry of every chunk in memory until the end, which made the master's memory grow
    with the trial (+35 MB per 15 s of the heuristic trot, ~1500 chunks per simulated second).  The
    viewer and `rerun.chunk.RrdReader` read the file by scanning it; `rerun rrd optimize` adds a footer."""
    # the streams of earlier trials, closed and dropped by now (a caller may hold a closed recorder
    # until its trial returns, so close() alone cannot always free its stream)
    release_closed_streams()
    # A fixed recording id: repeated runs of a scenario are the same recording in the viewer.
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=name)
    live_error = None
    if live:
        try:  # a viewer next to the file: the trial is recorded either way
            if not isinstance(live, str):
                # not rec.spawn: rerun-sdk 0.46's spawn cannot choose the bind address (0.0.0.0)
                from hamr_cosim.viz.viewer import spawn_viewer

                live = spawn_viewer().url
            rec.set_sinks(rr.FileSink(str(path), write_footer=False), rr.GrpcSink(live))
        except Exception as err:  # noqa: BLE001 - no viewer (headless machine): keep the file
            live_error = str(err)
            rec.save(str(path), write_footer=False)
    else:
        rec.save(str(path), write_footer=False)
    return rec, live_error


class TrialRecorder:
    def __init__(self, path: Path | str, name: str, columns: list[tuple[str, str]], live: bool | str = False, *,
                 context: TrialContext | None = None, options: VizOptions | None = None):
        self.path, self.name, self.columns = Path(path), name, list(columns)
        self.options = opts = options or VizOptions()
        self.rec, self.live_error = open_stream(self.path, name, live)
        self.out = _Columns(self.rec)
        self.ctx = ctx = context if context is not None else TrialContext.for_scenario(None, sidecar=opts.sidecar)
        self.index = index = ColumnIndex.build(self.columns, ctx.units)
        self.raw = raw_groups(self.columns)
        self.groups = resolve_groups(group_specs(ctx.x_gains), index) if opts.grouped else []
        self.t_first: float | None = None
        self.t_last: float | None = None
        self.status_text: str | None = None
        self.status_error = False
        self.pose_frames = 0
        self._last_cell = -np.inf
        self._closed = False
        rec = self.rec
        # series names and colours (static): the grouped plots' legends (the raw signals/ entities
        # stay as the master records them: data on sim_time only)
        for g in self.groups:
            rec.log(g.entity, rr.SeriesLines(names=g.labels, colors=series_colours(g.labels)), static=True)
        if ctx.scenario_file is not None and ctx.scenario_file.is_file():
            from hamr_cosim.scenario.loader import read_scenario_text

            rec.log("trial/scenario", annotations.scenario_document(name, read_scenario_text(ctx.scenario_file),
                                                                    str(ctx.scenario_file)), static=True)
        for note in ctx.notes:
            rec.log("trial/notes", rr.TextLog(note, level=rr.TextLogLevel.WARN), static=True)
        try:
            self._setup_scene()
        except Exception as err:  # noqa: BLE001 - the trial is recorded without its 3-D scene, never lost
            self.kin = None
            rec.log("trial/notes", rr.TextLog(f"3-D scene disabled: {type(err).__name__}: {err}",
                                              level=rr.TextLogLevel.ERROR), static=True)
        send_blueprint(rec, trial_blueprint({g.entity for g in self.groups}, {g.entity: g.title for g in self.groups}))
        rec.flush(timeout_sec=FLUSH_TIMEOUT_S)

    # -- 3-D scene ------------------------------------------------------------------------
    def _cols(self, names, element=-1):
        cols = [self.index.column(n, element) for n in names]
        return None if any(c is None for c in cols) else np.array(cols, dtype=int)

    def _vec_cols(self, base, n):
        cols = [self.index.column(base, i) for i in range(n)]
        return None if any(c is None for c in cols) else np.array(cols, dtype=int)

    def _scaled(self, block, cols, si_to):
        factors = np.array([self.index.si[c] for c in cols]) / np.asarray(si_to)
        return block[:, cols] * factors

    def _setup_scene(self) -> None:
        self.kin = None
        self.plan = None
        self.legs_from_positions = False
        if self.options.pose_rate_hz <= 0:
            return
        from hamr_cosim.viz import robot3d

        rec = self.rec
        self.kin = kin = robot3d.RobotKinematics(self.options.sidecar)
        self.visuals = robot3d.urdf_visuals(kin.urdf_path)
        self.pose_cols = self._cols(CHASSIS_POSE)
        self.deflection_cols = self._vec_cols("tip_deflection", 8)
        self.leg_cols = (self._vec_cols("leg_x", 4), self._vec_cols("leg_z", 4))
        legs_known = self.leg_cols[0] is not None and self.leg_cols[1] is not None
        self.fn_cols = self._vec_cols("contact_fn", 4)
        self.fx_cols = self._vec_cols("contact_fx", 4)
        self.fy_cols = self._vec_cols("contact_fy", 4)
        self.foot_cols = [self._vec_cols(f"foot_{a}", 4) for a in ("x", "y", "z")]
        self.des_cols = (self._vec_cols("leg_des_x", 4), self._vec_cols("leg_des_z", 4))
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        # the ground: a thin slab with a 5 mm grid, top face at z = 0
        x0, x1, y0 = -60.0, 240.0, 40.0  # mm: room for a long trial forward
        rec.log("world/ground", rr.Boxes3D(half_sizes=[[(x1 - x0) / 2, y0, 0.05]], centers=[[(x0 + x1) / 2, 0, -0.05]],
                                           colors=[GROUND_COLOUR], fill_mode="solid"), static=True)
        lines = [[[x, -y0, 0.01], [x, y0, 0.01]] for x in np.arange(x0, x1 + 0.1, 5.0)]
        lines += [[[x0, y, 0.01], [x1, y, 0.01]] for y in np.arange(-y0, y0 + 0.1, 5.0)]
        rec.log("world/ground/grid", rr.LineStrips3D(lines, colors=[(150, 150, 140)], radii=0.03), static=True)
        robot3d.log_link_geometry(rec, "world/robot", self.visuals)
        notes = []
        if self.pose_cols is None:
            notes.append("3-D: the chassis pose (mechanics.chassis_x..yaw) is not recorded; the chassis stands at the origin")
        if self.deflection_cols is None and legs_known:
            self.legs_from_positions = True
            notes.append("3-D: mechanics.tip_deflection is not recorded; the legs are posed from mechanics.leg_x/z "
                         "(inverse leg map, loop closure)")
        elif self.deflection_cols is None:
            notes.append("3-D: neither mechanics.tip_deflection nor leg_x/z are recorded; the legs are drawn at their zero configuration")
        plan_json = self.options.plan_json or robot3d.find_plan_json(self.ctx.plan_file)
        if plan_json is not None:
            try:
                self.plan = robot3d.PlanConfigurations(plan_json)
                robot3d.log_link_geometry(rec, "world/plan", self.visuals, colour=(*robot3d.GHOST_COLOUR, robot3d.GHOST_ALPHA))
                rec.log("trial/plan", rr.TextDocument(f"Planned pose (ghost) from `{plan_json}`"), static=True)
            except (OSError, ValueError, KeyError) as err:
                notes.append(f"3-D: plan {plan_json} not read ({err}); no full-body ghost")
        elif self.des_cols[0] is not None:
            notes.append("3-D: no plan JSON; the ghost shows the planned feet only (controller leg_des_x/z)")
        for note in notes:
            rec.log("trial/notes", rr.TextLog(note, level=rr.TextLogLevel.WARN), static=True)

    def _pose_rows(self, t: np.ndarray) -> np.ndarray:
        """Rows of the block that start a new cell of the 1 / pose_rate_hz grid from the first time."""
        dt = 1.0 / self.options.pose_rate_hz
        t0 = self.t_first
        cells = np.floor((t - t0) / dt + 1e-9)
        sel = np.flatnonzero(cells > self._last_cell)
        if len(sel):
            keep = np.concatenate([[True], cells[sel][1:] != cells[sel][:-1]])
            sel = sel[keep]
            self._last_cell = cells[sel[-1]]
        return sel

    def _send_scene(self, t: np.ndarray, values: np.ndarray) -> None:
        sel = self._pose_rows(t)
        if len(sel) == 0:
            return
        rec, kin = self.rec, self.kin
        from hamr_cosim.viz.robot3d import GHOST_ALPHA, GHOST_COLOUR, quaternions_xyzw, rpy_matrix

        ts, block = t[sel], values[sel]
        n = len(ts)
        index = [rr.TimeColumn("sim_time", duration=ts)]
        if self.pose_cols is not None:
            pose = self._scaled(block, self.pose_cols, POSE_UNITS)
        else:
            pose = np.zeros((n, 6))
            pose[:, 2] = kin.touchdown_z
        defl = self._scaled(block, self.deflection_cols, 1e-3) if self.deflection_cols is not None else None
        if defl is None and self.legs_from_positions:
            lx, lz = self._scaled(block, self.leg_cols[0], 1e-3), self._scaled(block, self.leg_cols[1], 1e-3)
            Q = kin.configurations_from_legs(lx, lz, pose)
        else:
            Q = kin.configurations(defl, pose)
        R, P = kin.poses(Q)
        quat = quaternions_xyzw(R)
        self.out.at(ts)
        for k, link in enumerate(kin.links):
            self.out.transforms(f"world/robot/{link}", P[:, k], quat[:, k])
        self.pose_frames += n
        # feet: from the model (consistent with the drawing) when the legs are animated, else the FMU's
        have_fmu_feet = all(c is not None for c in self.foot_cols)
        if defl is not None or self.legs_from_positions or not have_fmu_feet:
            feet = kin.feet_from_poses(R, P)
        else:
            feet = np.stack([self._scaled(block, c, 1e-3) for c in self.foot_cols], axis=-1)
        self._send_contacts(index, block, feet)
        # the ghost
        if self.plan is not None:
            Rg, Pg = kin.poses(self.plan.at(ts))
            qg = quaternions_xyzw(Rg)
            for k, link in enumerate(kin.links):
                self.out.transforms(f"world/plan/{link}", Pg[:, k], qg[:, k])
        elif self.des_cols[0] is not None and self.des_cols[1] is not None:
            dx, dz = self._scaled(block, self.des_cols[0], 1e-3), self._scaled(block, self.des_cols[1], 1e-3)
            local = kin.neutral_feet.T[None, :, :] + np.stack([dx, np.zeros_like(dx), dz], axis=-1)  # (n, 4, 3)
            Rb = rpy_matrix(pose[:, 3], pose[:, 4], pose[:, 5])
            world = np.einsum("nij,nlj->nli", Rb, local) + pose[:, None, :3]
            rec.send_columns("world/plan/feet", indexes=index, columns=rr.Points3D.columns(
                positions=world.reshape(-1, 3), radii=np.full(4 * n, 0.6),
                colors=np.tile([*GHOST_COLOUR, GHOST_ALPHA], (4 * n, 1))).partition([4] * n))

    def _send_contacts(self, index, block, feet) -> None:
        if self.fn_cols is None:
            return
        fn = self._scaled(block, self.fn_cols, 1e-3)  # mN
        fx = self._scaled(block, self.fx_cols, 1e-3) if self.fx_cols is not None else np.zeros_like(fn)
        fy = self._scaled(block, self.fy_cols, 1e-3) if self.fy_cols is not None else np.zeros_like(fn)
        s = self.options.force_scale_mm_per_mN
        mu = self.ctx.mu
        touching = fn > 1e-3
        lengths = touching.sum(axis=1)
        origins = feet[touching]
        vectors = np.stack([fx, fy, fn], axis=-1)[touching] * s
        ft = np.hypot(fx, fy)[touching]
        sliding = ft >= 0.98 * (mu if mu is not None else np.inf) * fn[touching]
        colours = np.where(sliding[:, None], CONTACT_SLIDING, CONTACT_OK)
        self.rec.send_columns("world/contact/forces", indexes=index, columns=rr.Arrows3D.columns(
            origins=origins, vectors=vectors, colors=colours, radii=np.full(len(origins), 0.15)).partition(lengths.tolist()))
        if mu is None:
            return
        # friction cone hint: the cone mu * fn around the normal, drawn at the normal arrow's tip
        # (each contact: a ring of 17 points and 4 spokes from the foot to it; built for all the
        # block's contacts at once, in frame then leg order)
        ang = np.linspace(0, 2 * np.pi, 17)
        o, h = origins, fn[touching] * s  # (m, 3), (m,)
        r = mu * h
        rings = np.stack([o[:, None, 0] + r[:, None] * np.cos(ang), o[:, None, 1] + r[:, None] * np.sin(ang),
                          np.broadcast_to((o[:, 2] + h)[:, None], (len(o), len(ang)))], -1)  # (m, 17, 3)
        spokes = np.stack([np.broadcast_to(o[:, None, :], (len(o), 4, 3)), rings[:, (0, 4, 8, 12)]], axis=2)  # (m, 4, 2, 3)
        m = len(o)
        if m:
            # the strips as the Arrow array Rerun would build from a list of them, built at once
            # (Rerun converts a list strip by strip: half the recording's time in the cones)
            points = np.concatenate([rings, spokes.reshape(m, 8, 3)], axis=1).astype(np.float32)  # (m, 25, 3)
            starts = (25 * np.arange(m, dtype=np.int32)[:, None] + np.array([0, 17, 19, 21, 23], dtype=np.int32)).ravel()
            strip_type = rr.components.LineStrip3DBatch._ARROW_DATATYPE
            strips = pa.ListArray.from_arrays(
                pa.array(np.append(starts, np.int32(25 * m))),
                pa.FixedSizeListArray.from_arrays(pa.array(points.ravel()), type=strip_type.value_type), type=strip_type)
            self.rec.send_columns("world/contact/friction_cones", indexes=index, columns=rr.LineStrips3D.columns(
                strips=strips, colors=np.tile(CONE_COLOUR, (5 * m, 1)), radii=np.full(5 * m, 0.05)).partition((5 * lengths).tolist()))

    # -- the master's interface -------------------------------------------------------------
    def send(self, t: np.ndarray, values: np.ndarray) -> None:
        """A block of rows (times t, values[rows, columns])."""
        if len(t) == 0:
            return
        t = np.asarray(t, float)
        values = np.asarray(values, float)
        if self.t_first is None:
            self.t_first = float(t[0])
        self.t_last = float(t[-1])
        rec = self.rec
        self.out.at(t)
        for entity, cols in self.raw.items():
            block = values[:, cols]
            # a 2-D block is one batch of len(cols) scalars per row: one series per element
            self.out.scalars(entity, block if len(cols) > 1 else block[:, 0])
        for g in self.groups:
            v = g.values(values)
            self.out.scalars(g.entity, v if v.shape[1] > 1 else v[:, 0])
        if self.kin is not None:
            try:
                self._send_scene(t, values)
            except Exception as err:  # noqa: BLE001 - as above: the signals keep being recorded
                self.kin = None
                rec.log("trial/notes", rr.TextLog(f"3-D scene stopped at t = {t[0]:.6g} s: {type(err).__name__}: {err}",
                                                  level=rr.TextLogLevel.ERROR), static=True)
        rec.flush(timeout_sec=FLUSH_TIMEOUT_S)

    def status(self, t: float, text: str, error: bool) -> None:
        self.status_text, self.status_error = text, error
        self.rec.set_time("sim_time", duration=t)
        self.rec.log("run/status", rr.TextLog(text, level=rr.TextLogLevel.ERROR if error else rr.TextLogLevel.INFO))
        self.rec.flush(timeout_sec=FLUSH_TIMEOUT_S)

    def close(self, metrics: dict | None = None) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self._finish(metrics)
        finally:
            rec, self.rec = self.rec, None
            try:
                rec.flush(timeout_sec=FLUSH_TIMEOUT_S)
            finally:
                rec.disconnect()  # finalises trial.rrd, closes the gRPC connection
            del rec
            release_closed_streams()  # ours too, unless a caller still holds it

    def _finish(self, metrics: dict | None) -> None:
        if self.t_first is None:
            return
        ctx = self.ctx
        if metrics is None and ctx.scenario is not None and ctx.results_file is not None:
            from hamr_cosim.cosim.trial_metrics import trial_metrics_of_file

            try:
                metrics = trial_metrics_of_file(ctx.results_file, ctx.scenario)
            except Exception as err:  # noqa: BLE001
                metrics = {"error": f"metrics could not be computed: {err}"}
        status = None
        if self.status_text is not None:
            status = ("failed: " if self.status_error else "") + self.status_text
        if metrics is not None:
            annotations.log_metrics(self.rec, metrics, self.t_last, status)
        annotations.log_cycle_markers(self.rec, self.t_first, self.t_last, ctx.frequency_hz,
                                      (metrics or {}).get("per_cycle_mm"))


class RerunRecorder:
    """The trial recording as one of the master's observers (`hamr_cosim.cosim.observer`): opens
    `output.rrd` in the run folder at the trial's start, takes the rows as the master writes them,
    and ends with the status and the metrics the master computed.

    live: False (file only), True (spawn a local viewer too) or a viewer's gRPC URL."""

    def __init__(self, options: VizOptions | None = None, live: bool | str = False):
        self.options, self.live = options or VizOptions(), live
        self.recorder: TrialRecorder | None = None
        self.broken = False
        self.files: dict[str, Path] = {}
        self.summary: dict = {"live_viewer": None}

    def start(self, trial: TrialStart) -> None:
        path = trial.run_folder / trial.scenario.spec.output.rrd
        self.files["rrd"] = path
        self.recorder = TrialRecorder(path, trial.name, trial.columns, self.live, options=self.options,
                                      context=TrialContext.of_trial(trial, self.options.sidecar))
        if self.live:
            self.summary["live_viewer"] = self.recorder.live_error or "streamed"

    def rows(self, t: np.ndarray, values: np.ndarray) -> None:
        try:
            self.recorder.send(t, values)
        except Exception:
            self.broken = True  # a sink that stopped (a full disk): the master stops calling rows
            raise

    def finish(self, end: TrialEnd) -> None:
        if self.recorder is None:
            return
        if self.broken:  # only release the stream: its writer takes nothing more
            self.recorder.rec.disconnect()
            return
        self.recorder.status(end.sim_end, end.text, error=end.status != "ok")
        self.recorder.close(end.metrics)

    def abandon(self) -> None:
        """Rerun's exit-time flush of a stream whose writer stopped would wait forever: unregister it."""
        rr.unregister_shutdown()
        disable_stream_cleanup()


def record_results(results, rrd_path: Path | str, *, name: str = "trial", scenario_file: Path | str | None = None,
                   context: TrialContext | None = None, options: VizOptions | None = None, live: bool | str = False,
                   metrics: dict | None = None, block_rows: int = 2500) -> TrialRecorder:
    """Record a results table (`hamr_cosim.cosim.results.Results`, or a results file's path, read
    block by block) as a trial recording, in blocks of `block_rows` rows as the master would stream it."""
    from hamr_cosim.cosim.results import Results, iter_results, read_units

    results_file = None
    if isinstance(results, Results):
        blocks, units = [results], results.units
    else:
        results_file = Path(results)
        blocks, units = iter_results(results_file), read_units(results_file)
    if context is None:
        context = TrialContext.for_scenario(scenario_file, results_file, (options or VizOptions()).sidecar)
        if context.units is None:
            context.units = units or None
    rec = None
    t_end = 0.0
    for block in blocks:
        names = list(block.columns)
        if rec is None:
            rec = TrialRecorder(rrd_path, name, [tuple(c.split(".", 1)) for c in names], live, context=context,
                                options=options)
        values = np.column_stack([block.columns[c] for c in names]) if names else np.zeros((len(block.time), 0))
        for start in range(0, len(block.time), block_rows):
            rec.send(block.time[start:start + block_rows], values[start:start + block_rows])
        t_end = float(block.time[-1]) if len(block.time) else t_end
    if rec is None:
        names = [c for c in units if c != "time"]
        rec = TrialRecorder(rrd_path, name, [tuple(c.split(".", 1)) for c in names], live, context=context, options=options)
    rec.status(t_end, "recorded from results", False)
    rec.close(metrics)
    return rec
