"""Read a trial recording back with Rerun's own reader (`rerun.chunk.RrdReader`): per entity its
`sim_time` samples and component values, and the blueprint's views. Used by the tests and by
`hamr-cosim view --summary`."""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rerun.chunk import RrdReader


@dataclass
class EntityData:
    times: list = field(default_factory=list)  # seconds per row (None for static rows)
    components: dict = field(default_factory=dict)  # "Archetype:field" -> list of values per row

    @property
    def n(self) -> int:
        return len(self.times)

    def column(self, component: str) -> list:
        return self.components.get(component, [])

    def timed(self, component: str) -> tuple[np.ndarray, list]:
        """(times, values) of the rows on sim_time, sorted by time."""
        pairs = [(t, v) for t, v in zip(self.times, self.column(component)) if t is not None]
        pairs.sort(key=lambda p: p[0])
        return np.array([p[0] for p in pairs]), [p[1] for p in pairs]

    def scalars(self, component: str = "Scalars:scalars") -> tuple[np.ndarray, np.ndarray]:
        """Scalar series as (times, values[rows, series])."""
        t, v = self.timed(component)
        return t, np.array([np.asarray(x, float) for x in v])


def rrd_reader(path: Path | str) -> RrdReader:
    """trial.rrd is written without Rerun's footer (its manifest grows in memory with every chunk,
    see hamr_cosim/viz/recorder.py): the reader scans the whole file, as it says in a warning that
    is no news here."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="RRD file has no footer")
        return RrdReader(str(path))


def read_recording(path: Path | str) -> dict[str, EntityData]:
    out: dict[str, EntityData] = {}
    for chunk in rrd_reader(path).stream():
        batch = chunk.to_record_batch()
        data = out.setdefault(chunk.entity_path, EntityData())
        n = batch.num_rows
        if "sim_time" in batch.schema.names:
            col = batch.column("sim_time").cast("int64").to_pylist()
            times = [None if x is None else x * 1e-9 for x in col]
        else:
            times = [None] * n
        before = len(data.times)
        data.times.extend(times)
        for name in batch.schema.names:
            if ":" in name:
                data.components.setdefault(name, [None] * before).extend(batch.column(name).to_pylist())
        for comp in data.components.values():  # components this chunk does not carry
            comp.extend([None] * (len(data.times) - len(comp)))
    return out


def blueprint_views(path: Path | str) -> list[dict]:
    """The views of the recording's blueprint: class, name, origin (empty without a blueprint)."""
    reader = rrd_reader(path)
    views = []
    for store in reader.blueprints():
        for chunk in reader.stream(store=store):
            rb = chunk.to_record_batch()
            keys = [k for k in ("ViewBlueprint:class_identifier", "ViewBlueprint:display_name", "ViewBlueprint:space_origin")
                    if k in rb.schema.names]
            if "ViewBlueprint:class_identifier" not in keys:
                continue
            batch = {k: rb.column(k).to_pylist() for k in keys}
            for i in range(len(batch["ViewBlueprint:class_identifier"])):
                def first(key):
                    v = batch.get(key, [None] * (i + 1))[i]
                    return v[0] if isinstance(v, list) and v else v

                views.append({"class": first("ViewBlueprint:class_identifier"), "name": first("ViewBlueprint:display_name"),
                              "origin": first("ViewBlueprint:space_origin")})
    return views


def summary(path: Path | str) -> str:
    rec = read_recording(path)
    lines = [f"{path}: {len(rec)} entities, {len(blueprint_views(path))} blueprint views"]
    for name in sorted(rec):
        d = rec[name]
        timed = [t for t in d.times if t is not None]
        span = f"  t {min(timed):.4g} .. {max(timed):.4g} s" if timed else "  static"
        lines.append(f"  {name:48s} {d.n:7d} rows{span}")
    return "\n".join(lines)
