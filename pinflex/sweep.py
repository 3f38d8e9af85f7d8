"""Campaigns: sweeps of independent runs over parameters on Dask, resumable, with loads envelopes.

A sweep is the Cartesian product of its parameters' values; each combination is one *point*, an
independent :func:`pinflex.sim.simulate`, :func:`pinflex.sim.static.static_equilibrium` or
:func:`pinflex.sim.stability.stability` run of the model file with those values. The points run as
tasks of Dask's distributed scheduler: a local cluster of worker processes on this machine by default
(bound to 127.0.0.1, no dashboard), or an existing scheduler (``SweepOptions.scheduler``), the same
code on a cluster.

Parameters (:class:`SweepParameter`) address either

* a model-file value, ``ELEMENT.ATTRIBUTE`` in the file's own units: ``ELEMENT`` is the ``name`` of a
  ``pinflex:`` element (``fold1.to``, ``hinge.law``, ``spar.E`` for a section), or the tag of a
  ``pinflex:`` element that appears once (``flight.velocity``, ``gust.length``); a section attribute
  given on a beam (``spar1.E``) gives that beam its own copy of its section, so that only it
  changes; a joint whose ``law`` the sweep sets keeps only the attributes the new law reads (a
  locked hinge has no ``stiffness``), and the point records what it dropped;
* or a run option (:data:`RUN_OPTIONS`): ``speed`` (m/s, the flight speed along the file's flight
  direction; a stability point's one speed), ``t_end`` and ``dt`` (s, simulate), ``aero`` (the
  run's aerodynamic model), ``angle.JOINT`` (deg, a joint held at this angle by a static or
  stability run).

Several names joined by commas share one list of values (``fold1.from,fold2.from=0:60:7``).

Each point's outcome is written to ``OUT/points/<key>.json`` the moment it arrives (its key hashes
the run kind, the model file's bytes and the point's values), and the sweep's table
``OUT/sweep.csv`` and summary ``OUT/sweep.json`` are rewritten as points arrive, so an interrupted
sweep keeps every finished point and a rerun computes only the points without a file (and, with
``retry_failed``, the failed ones). A point whose run fails (no equilibrium, a run that stopped
early, bad values) is recorded with its reason and the sweep goes on; a point whose worker died is
retried by the scheduler on another worker (three times), so killing a worker loses nothing.

The workers' threads: a local cluster of ``N`` workers on ``C`` cores gives each worker ``max(1,
C // N)`` threads for the compiled kernels and BLAS (:func:`pinflex.set_threads`), set in each task,
so ``N`` workers do not oversubscribe the cores; each worker imports pinflex once (its kernels load
from numba's cache then) and keeps the last few models it built, so the points of one model share
its assembly.

Loads envelopes (:func:`envelope`): over the points of a simulate sweep, the peak root bending
moment, each joint's peak hinge moment and the peak tip displacements, each with its critical
point; a stability sweep gives, for each combination of its other parameters, the flutter speed
where the least damping ratio crosses zero between swept speeds (:func:`flutter_boundary`).

Communication between the client and the workers is Dask's (its serialization); what pinflex writes
and reads back is JSON only.
"""

from __future__ import annotations

import csv
import enum
import hashlib
import itertools
import json
import math
import os
import signal
import threading
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
from defusedxml import ElementTree as SafeET

from .errors import InputError

__all__ = [
    "RunKind",
    "RUN_OPTIONS",
    "SweepError",
    "SweepParameter",
    "SweepOptions",
    "SweepPoint",
    "SweepResult",
    "SWEEP_KEYS",
    "parse_parameter",
    "sweep_points",
    "point_model_text",
    "json_safe",
    "run_point",
    "run_sweep",
    "envelope",
    "flutter_boundary",
    "heat_map",
    "local_threads",
]

PINFLEX_NS = "https://pinflex.dev/schema/1"
ET.register_namespace("pinflex", PINFLEX_NS)


class SweepError(InputError):
    """A sweep that cannot run: a parameter that does not parse or addresses nothing, an output folder that
    cannot be written, a scheduler that cannot be reached. The message names the parameter or the path."""


class RunKind(enum.Enum):
    """What each point of a sweep runs."""

    SIMULATE = "simulate"
    STATIC = "static"
    STABILITY = "stability"


RUN_OPTIONS = {
    "speed": "m/s: the flight speed along the file's flight direction (every run; a stability point's speed)",
    "t_end": "s: the simulated time (simulate)",
    "dt": "s: the time step (simulate)",
    "aero": "the aerodynamic model: uvlm, linear, rom (simulate); uvlm, strip (static); strip, uvlm (stability)",
    "angle.JOINT": "deg: the joint held at this angle (static, stability)",
    "gust": "the gust's kind: sharp-edged, one-minus-cosine, sinusoidal, von-karman (simulate; in place of the file's)",
    "gust_velocity": "m/s: the gust's velocity (simulate; default the file's gust's)",
    "gust_length": "m: the one-minus-cosine gradient H, the wavelength, the von Karman scale (simulate)",
    "gust_start": "s: when the gust's front reaches its origin (simulate)",
}
"""The run options a parameter may set besides model-file values, with their units."""

SWEEP_KEYS = {
    "model": "the model file",
    "run": "simulate, static or stability",
    "parameters": "name -> the swept values (names joined by commas share their values)",
    "points": "every finished point: index, key, values (name -> value), status, wall_s, result",
    "failed": "the points whose run failed: index, key, values and reason",
    "workers": "the workers the sweep ran on",
    "threads_per_worker": "the compiled kernels' and BLAS threads each task set",
    "wall_s": "s: the sweep's wall time, the cluster's start included",
    "cluster_start_s": "s: the cluster's start and the workers' warm-up (pinflex imported, kernels loaded)",
    "computed": "points computed by this invocation",
    "skipped": "points finished by an earlier invocation (their files read back)",
    "interrupted": "the signal that stopped the sweep, or null",
    "envelope": "simulate: quantity -> value, the critical point's index and values",
    "flutter_boundary": "stability: per combination of the other parameters, the flutter speed (m/s) or null",
}
"""The keys of ``sweep.json`` (and ``--json``), with their meaning."""


@dataclass(frozen=True)
class SweepParameter:
    """One swept parameter: the addresses it sets (all to the same value) and its values.

    Attributes
    ----------
    names : tuple of str
        Model-file addresses ``ELEMENT.ATTRIBUTE`` or run options (:data:`RUN_OPTIONS`).
    values : tuple of float or str
        In the file's units for model values, in the run option's units otherwise.
    """

    names: tuple
    values: tuple

    @property
    def label(self) -> str:
        return ",".join(self.names)


def _value(text: str):
    """A parameter value: a float where it reads as a finite one, else the text."""
    try:
        v = float(text)
    except ValueError:
        return text.strip()
    return v if math.isfinite(v) else text.strip()


def parse_parameter(text: str) -> SweepParameter:
    """``NAME[,NAME...]=START:STOP:N`` (N evenly spaced values) or ``NAME[,NAME...]=V1,V2,...`` (a list;
    one value is a constant), as a :class:`SweepParameter`; raises :class:`SweepError` naming ``text``."""
    names_s, sep, values_s = text.partition("=")
    names = tuple(n.strip() for n in names_s.split(",") if n.strip())
    if not sep or not names or not values_s.strip():
        raise SweepError(f"--param {text!r}: must be NAME=START:STOP:N or NAME=V1,V2,... (NAME[,NAME] an address)")
    for n in names:
        if n not in RUN_OPTIONS and not n.startswith("angle.") and "." not in n:
            raise SweepError(
                f"--param {text!r}: {n!r} is neither ELEMENT.ATTRIBUTE nor a run option "
                f"({', '.join(sorted(RUN_OPTIONS))})"
            )
    parts = values_s.split(":")
    if len(parts) == 3 and "," not in values_s:
        try:
            lo, hi, k = float(parts[0]), float(parts[1]), int(parts[2])
        except ValueError:
            raise SweepError(f"--param {text!r}: START:STOP:N needs two numbers and a whole count") from None
        if not (math.isfinite(lo) and math.isfinite(hi)) or k < 1 or (k > 1 and lo == hi):
            raise SweepError(f"--param {text!r}: START:STOP:N needs finite START != STOP and N >= 1")
        values = tuple(float(v) for v in np.linspace(lo, hi, k))
    else:
        values = tuple(_value(v) for v in values_s.split(","))
        if any(v == "" for v in values):
            raise SweepError(f"--param {text!r}: an empty value in the list")
    if len(set(values)) != len(values):
        raise SweepError(f"--param {text!r}: a value given twice")
    return SweepParameter(names, values)


@dataclass(frozen=True)
class SweepOptions:
    """Options of :func:`run_sweep`.

    Attributes
    ----------
    run : RunKind
    parameters : tuple of SweepParameter
    out : str
        The folder of the point files, the table and the summary.
    workers : int
        Local cluster workers (processes); ignored with ``scheduler``.
    scheduler : str or None
        The address of an existing Dask scheduler (``tcp://host:port``).
    retry_failed : bool
        Compute again the points an earlier invocation recorded as failed.
    progress : bool
        A progress bar on standard error.
    connect_timeout : float
        s: how long to try to reach ``scheduler``.
    """

    run: RunKind
    parameters: tuple
    out: str
    workers: int = 2
    scheduler: str | None = None
    retry_failed: bool = False
    progress: bool = True
    connect_timeout: float = 20.0


@dataclass(frozen=True)
class SweepPoint:
    """One point: its index in the product, its key (its file's name) and its values (address -> value)."""

    index: int
    key: str
    values: dict


@dataclass
class SweepResult:
    """A sweep's outcome (:data:`SWEEP_KEYS` by :meth:`summary`)."""

    model: str
    run: RunKind
    parameters: tuple
    records: list = field(default_factory=list)
    workers: int = 0
    threads_per_worker: int = 1
    wall_s: float = 0.0
    cluster_start_s: float = 0.0
    computed: int = 0
    skipped: int = 0
    interrupted: str | None = None

    def summary(self) -> dict:
        ok = [r for r in self.records if r["status"] == "ok"]
        failed = [
            {k: r[k] for k in ("index", "key", "values")} | {"reason": r.get("reason")}
            for r in self.records
            if r["status"] != "ok"
        ]
        s = {
            "model": self.model,
            "run": self.run.value,
            "parameters": {p.label: list(p.values) for p in self.parameters},
            "points": sorted(ok, key=lambda r: r["index"]),
            "failed": sorted(failed, key=lambda r: r["index"]),
            "workers": self.workers,
            "threads_per_worker": self.threads_per_worker,
            "wall_s": self.wall_s,
            "cluster_start_s": self.cluster_start_s,
            "computed": self.computed,
            "skipped": self.skipped,
            "interrupted": self.interrupted,
        }
        if self.run is RunKind.SIMULATE:
            s["envelope"] = envelope(ok)
        if self.run is RunKind.STABILITY:
            s["flutter_boundary"] = flutter_boundary(ok, self.parameters)
        return s


def _model_sha(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def sweep_points(model_text: str, run: RunKind, parameters) -> list[SweepPoint]:
    """The points of the product of ``parameters`` (the first varies slowest), keyed by
    ``sha256(run, model bytes, values)``."""
    sha = _model_sha(model_text)
    points = []
    for index, combo in enumerate(itertools.product(*(p.values for p in parameters))):
        values = {name: v for p, v in zip(parameters, combo) for name in p.names}
        blob = json.dumps([run.value, sha, sorted(values.items())], sort_keys=True)
        points.append(SweepPoint(index, hashlib.sha256(blob.encode()).hexdigest()[:20], values))
    return points


# ---------------------------------------------------------------------------------------------- model values

_SECTION_ATTRIBUTES = {"E", "G", "A", "Iy", "Iz", "J", "rho", "kappa_y", "kappa_z", "Ay", "Az"}
_LAW_ATTRIBUTES = {
    "prescribed": {"from", "to", "start", "duration"},
    "locked": {"from"},
    "free": {"from", "stop_stiffness", "stop_damping"},
    "spring_damper": {"from", "stiffness", "damping", "rest", "stop_stiffness", "stop_damping"},
}


def _local(tag: str) -> str:
    return tag.rsplit("}", 1)[-1]


def _is_pinflex(el) -> bool:
    return isinstance(el.tag, str) and el.tag.startswith("{" + PINFLEX_NS + "}")


def _format(v) -> str:
    return format(v, ".12g") if isinstance(v, float) else str(v)


def _find(root, element: str, address: str, path: str):
    """The ``pinflex:`` element named ``element`` (or the one element of that tag)."""
    ours = [el for el in root.iter() if _is_pinflex(el)]
    named = [el for el in ours if el.get("name") == element]
    if len(named) > 1:
        tags = ", ".join(sorted({_local(el.tag) for el in named}))
        raise SweepError(f"--param {address}: {path} has several pinflex elements named {element!r} ({tags})")
    if named:
        return named[0]
    tagged = [el for el in ours if _local(el.tag) == element]
    if len(tagged) == 1:
        return tagged[0]
    if len(tagged) > 1:
        raise SweepError(f"--param {address}: {path} has {len(tagged)} <pinflex:{element}> elements: name one")
    raise SweepError(f"--param {address}: {path} has no pinflex element named {element!r} nor a <pinflex:{element}>")


def _own_section(root, beam, address: str, path: str):
    """The section element of ``beam``, copied under a name of its own where other beams share it."""
    name = beam.get("section")
    sections = [el for el in root.iter() if _is_pinflex(el) and _local(el.tag) == "section" and el.get("name") == name]
    if not sections:
        raise SweepError(f"--param {address}: beam {beam.get('name')!r} of {path} names no section it has")
    own = f"{name}__{beam.get('name')}"
    copies = [el for el in root.iter() if _is_pinflex(el) and _local(el.tag) == "section" and el.get("name") == own]
    if copies:
        return copies[0]
    copy = ET.Element(sections[0].tag, dict(sections[0].attrib))
    copy.set("name", own)
    parent = next(p for p in root.iter() if sections[0] in list(p))
    parent.insert(list(parent).index(sections[0]) + 1, copy)
    beam.set("section", own)
    return copy


def point_model_text(text: str, path: str, values: dict) -> tuple[str, list]:
    """The model file ``text`` with the point's model-file values set: ``(new text, dropped)``, where
    ``dropped`` lists the ``JOINT.ATTRIBUTE`` that a law set by the point does not read (removed)."""
    model_values = {k: v for k, v in values.items() if k not in RUN_OPTIONS and not k.startswith("angle.")}
    if not model_values:
        return text, []
    try:
        root = SafeET.fromstring(text)
    except SafeET.ParseError as exc:
        raise SweepError(f"{path}: not well-formed XML ({exc})") from None
    laws = []
    for address, v in model_values.items():
        element, _, attribute = address.partition(".")
        if not attribute:
            raise SweepError(f"--param {address}: needs ELEMENT.ATTRIBUTE")
        el = _find(root, element, address, path)
        if _local(el.tag) == "beam" and attribute in _SECTION_ATTRIBUTES:
            el = _own_section(root, el, address, path)
        el.set(attribute, _format(v))
        if _local(el.tag) == "joint" and attribute == "law":
            laws.append(el)
    dropped = []
    for el in laws:
        reads = _LAW_ATTRIBUTES.get(el.get("law"))
        if reads is None:
            continue  # the loader names the bad law
        for attribute in sorted(set(el.attrib) - {"name", "law"} - reads):
            del el.attrib[attribute]
            dropped.append(f"{el.get('name')}.{attribute}")
    return ET.tostring(root, encoding="unicode"), dropped


# ---------------------------------------------------------------------------------------------- one point


def local_threads(workers: int) -> int:
    """The threads each of ``workers`` local workers gets: the cores this process may use, shared out."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cores = os.cpu_count() or 1
    return max(1, cores // max(1, workers))


@lru_cache(maxsize=8)
def _system(text: str, path: str):
    """The assembled system of a model text (a worker keeps its last few: a sweep's points share models)."""
    from . import assembly, io

    return assembly.build_system(io.loads_model(text, path))


def _speed_velocity(spec, speed: float | None) -> tuple:
    V = np.asarray(spec.flight.velocity, dtype=float)
    if speed is None:
        return tuple(V.tolist())
    direction = V / np.linalg.norm(V) if np.any(V) else np.array([1.0, 0.0, 0.0])
    return tuple((float(speed) * direction).tolist())


def _angles(values: dict) -> dict:
    return {k[len("angle.") :]: float(np.deg2rad(float(v))) for k, v in values.items() if k.startswith("angle.")}


def json_safe(value):
    """``value`` as JSON takes it: NumPy numbers and arrays as Python's, non-finite floats as ``None``, keys
    as strings."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, (np.floating, float)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    return value


def point_gust(spec, values: dict):
    """The run's gust where the point sets one of the gust options: the file's gust with those changed, or a
    new one of kind ``gust``; ``None`` where the point sets none."""
    from .aero import gust as gu

    given = {k: values[k] for k in ("gust", "gust_velocity", "gust_length", "gust_start") if k in values}
    if not given:
        return None
    base = spec.gust
    if base is None and ("gust" not in given or "gust_velocity" not in given):
        raise SweepError(f"{spec.path} has no <pinflex:gust>: a gust sweep gives gust (the kind) and gust_velocity")
    kind = given.get("gust", base.kind if base is not None else None)
    velocity = float(given.get("gust_velocity", base.velocity if base is not None else 0.0))
    length = given.get("gust_length", base.length if base is not None else None)
    start = float(given.get("gust_start", base.start if base is not None else 0.0))
    extra = {} if base is None else {"origin": base.origin, "direction": base.direction, "seed": base.seed}
    return gu.Gust(kind, velocity, None if length is None else float(length), start=start,
                   free_stream=tuple(spec.flight.velocity) if np.any(spec.flight.velocity) else (1.0, 0.0, 0.0),
                   **extra)  # fmt: skip


def _run_simulate(text, path, values):
    from . import sim

    system = _system(text, path)
    if "speed" in values:  # the flight velocity of the file, scaled to the point's speed
        V = _speed_velocity(system.spec, values["speed"])
        text, _ = point_model_text(text, path, {"flight.velocity": " ".join(format(v, ".17g") for v in V)})
        system = _system(text, path)
    kw = {k: float(values[k]) for k in ("t_end", "dt") if k in values}
    gust = point_gust(system.spec, values)
    if gust is not None:
        kw["gust"] = gust
    if "aero" in values:
        kw["aero_model"] = sim.AeroModel(values["aero"])
    if _angles(values):
        raise SweepError(
            "angle.JOINT holds a joint in static and stability runs; a simulate sweep sets the law (JOINT.from)"
        )
    result = sim.simulate(system, sim.SimulationOptions(**kw))
    s = result.summary
    s.pop("components", None)
    if s.get("stopped_because") != "t_end reached":
        return {"status": "failed", "reason": f"the run stopped early: {s.get('stopped_because')}", "result": s}
    return {"status": "ok", "result": s}


def _run_static(text, path, values):
    from .sim import static

    system = _system(text, path)
    opts = static.StaticOptions(angles=_angles(values), velocity=_speed_velocity(system.spec, values.get("speed")))
    if "aero" in values:
        opts = static.StaticOptions(**{**opts.__dict__, "aero": static.StaticAero(values["aero"])})
    return {"status": "ok", "result": static.static_equilibrium(system, opts).summary()}


def _run_stability(text, path, values):
    from .sim import stability

    system = _system(text, path)
    if "speed" not in values:
        raise SweepError("a stability sweep needs the parameter speed (m/s): each point is one speed")
    kw = {"angles": _angles(values)}
    if "aero" in values:
        kw["aero"] = stability.StabilityAero(values["aero"])
    result = stability.stability(system, [float(values["speed"])], stability.StabilityOptions(**kw))
    s = result.summary()
    if not s["eigenvalues"]:
        return {"status": "failed", "reason": s["stopped_because"] or "no eigenvalues", "result": s}
    s["least_damping_ratio"], s["least_damped_frequency_rad_s"] = result.least_damping(0)
    s["grows"] = bool(s["least_damping_ratio"] < -stability.UNSTABLE_DAMPING)
    return {"status": "ok", "result": s}


_RUNNERS = {RunKind.SIMULATE: _run_simulate, RunKind.STATIC: _run_static, RunKind.STABILITY: _run_stability}


def run_point(model_text: str, model_path: str, run: str, values: dict, threads: int) -> dict:
    """One point, as a worker runs it: ``{"status": "ok" | "failed", "result" | "reason", "wall_s", "dropped"}``.

    Sets the task thread's compiled-kernel and BLAS threads to ``threads`` first. Any exception of the
    run is the point's failure (its type and message); only the worker's death escapes.
    """
    from . import set_threads

    set_threads(threads)
    t0 = time.perf_counter()
    try:
        text, dropped = point_model_text(model_text, model_path, values)
        out = _RUNNERS[RunKind(run)](text, model_path, values)
        out["dropped"] = dropped
    except Exception as exc:  # noqa: BLE001 -- a point's failure is data: the sweep records it and goes on
        out = {"status": "failed", "reason": f"{type(exc).__name__}: {exc}"}
    out["wall_s"] = time.perf_counter() - t0
    return json_safe(out)


def _warm_worker() -> float:
    """Import the simulator on a worker (its compiled kernels load once there): the seconds it took."""
    t0 = time.perf_counter()
    from . import sim  # noqa: F401
    from .sim import stability, static  # noqa: F401

    return time.perf_counter() - t0


# ---------------------------------------------------------------------------------------------- envelopes


def _scalar_quantities(run: RunKind, result: dict) -> dict:
    """The point's scalar results by name (nested dicts flattened with dots)."""
    out = {}
    for k, v in result.items():
        if isinstance(v, bool) or v is None:
            continue
        if isinstance(v, (int, float)):
            out[k] = float(v)
        elif isinstance(v, dict):
            for kk, vv in v.items():
                if isinstance(vv, (int, float)) and not isinstance(vv, bool):
                    out[f"{k}.{kk}"] = float(vv)
    if run is RunKind.SIMULATE and isinstance(result.get("wing_tip_displacement_m"), list):
        out["wing_tip_displacement_norm_m"] = float(np.linalg.norm(result["wing_tip_displacement_m"]))
    return out


def envelope(points: list) -> dict:
    """Over the finished points of a simulate sweep: the peak root bending moment, each joint's peak hinge
    moment (``joint_torque_peak_Nm.JOINT``), the peak tip displacements, and the peak lift, each as
    ``{"value", "index", "values"}`` of its critical point."""
    names = ["root_bending_moment_peak_Nm", "max_tip_deflection_m", "wing_tip_displacement_norm_m", "lift_peak_N"]
    joints = sorted({j for p in points for j in (p["result"].get("joint_torque_peak_Nm") or {})})
    names += [f"joint_torque_peak_Nm.{j}" for j in joints]
    env = {}
    for name in names:
        best = None
        for p in points:
            v = _scalar_quantities(RunKind.SIMULATE, p["result"]).get(name)
            if v is not None and (best is None or abs(v) > abs(best[0])):
                best = (v, p)
        if best is not None:
            env[name] = {"value": best[0], "index": best[1]["index"], "values": best[1]["values"]}
    return env


def _tracked_damping(before: dict, growing: dict, fallback: float) -> float:
    """The damping ratio at the lower speed of the mode that grows at the higher one: the oscillatory
    mode nearest in frequency to the growing eigenvalue's (the least damping ratio there may be an
    undamped mode the air does not touch, at zero, not the mode that flutters); ``fallback`` where the
    points carry no modes."""
    target = growing.get("least_damped_frequency_rad_s")
    freqs, zetas = before.get("frequency_rad_s"), before.get("damping_ratio")
    if target is None or not freqs or not zetas or not freqs[0]:
        return fallback
    pairs = [(f, z) for f, z in zip(freqs[0], zetas[0]) if f is not None and z is not None]
    if not pairs:
        return fallback
    return float(min(pairs, key=lambda fz: abs(fz[0] - target))[1])


def flutter_boundary(points: list, parameters) -> list:
    """A stability sweep's flutter speeds: for each combination of the parameters other than ``speed``, the
    speed where the growing mode's damping ratio crosses zero between the first growing swept speed and
    the one below (linear in between; the mode below is the one nearest in frequency; the first swept
    speed where a mode grows there already, ``flutter_below_swept``), ``None``
    where no mode grows; with the divergence speed of the last point. A point grows where its least
    damping ratio is below ``-pinflex.sim.stability.UNSTABLE_DAMPING``, as the flutter search decides."""
    others = [p for p in parameters if "speed" not in p.names]
    groups: dict = {}
    for p in points:
        key = tuple(p["values"][q.names[0]] for q in others)
        groups.setdefault(key, []).append(p)
    out = []
    for key, members in sorted(groups.items(), key=lambda kv: str(kv[0])):
        members = sorted(members, key=lambda p: p["values"]["speed"])
        speeds = [float(p["values"]["speed"]) for p in members]
        zeta = [p["result"].get("least_damping_ratio") for p in members]
        grows = [bool(p["result"].get("grows")) for p in members]
        flutter = None
        for k in range(len(members)):
            if grows[k]:
                if k == 0:
                    flutter = speeds[0]
                else:  # the growing mode's damping ratio, zero between the bracketing speeds
                    before = _tracked_damping(members[k - 1]["result"], members[k]["result"], zeta[k - 1])
                    w = before / (before - zeta[k]) if before != zeta[k] else 1.0
                    flutter = speeds[k - 1] + min(max(w, 0.0), 1.0) * (speeds[k] - speeds[k - 1])
                break
        out.append({
            "values": {q.label: v for q, v in zip(others, key)},
            "flutter_speed": flutter,
            "flutter_below_swept": bool(flutter is not None and flutter == speeds[0]),
            "divergence_speed": members[-1]["result"].get("divergence_speed"),
            "speeds": speeds,
            "least_damping_ratio": zeta,
        })  # fmt: skip
    return out


def _default_quantity(run: RunKind) -> str:
    return {RunKind.SIMULATE: "root_bending_moment_peak_Nm", RunKind.STATIC: "root_bending_moment_Nm",
            RunKind.STABILITY: "least_damping_ratio"}[run]  # fmt: skip


def heat_map(summary: dict, axes: tuple | None = None, quantity: str | None = None) -> dict:
    """The grid of ``quantity`` over two parameters (``axes``: two of their names; default the first two with
    several values): over the other parameters its largest magnitude (its least value for a damping ratio).

    Returns
    -------
    dict
        ``x``, ``y`` (labels), ``x_values``, ``y_values``, ``quantity``, ``grid`` (len(y) x len(x), ``None``
        where no point finished).
    """
    run = RunKind(summary["run"])
    quantity = quantity or _default_quantity(run)
    params = summary["parameters"]
    if axes is None:
        axes = tuple([k for k, v in params.items() if len(v) > 1][:2])
    axes = tuple(next((label for label in params if a == label or a in label.split(",")), a) for a in axes)
    if len(axes) != 2 or any(a not in params for a in axes):
        raise SweepError(f"heat map axes {list(axes)}: need two of the swept parameters {list(params)}")
    xs, ys = params[axes[0]], params[axes[1]]
    least = quantity.endswith("damping_ratio")
    grid = [[None] * len(xs) for _ in ys]
    first = {a: a.split(",")[0] for a in axes}
    for p in summary["points"]:
        v = _scalar_quantities(run, p["result"]).get(quantity)
        if v is None:
            continue
        i, j = ys.index(p["values"][first[axes[1]]]), xs.index(p["values"][first[axes[0]]])
        old = grid[i][j]
        if old is None or (v < old if least else abs(v) > abs(old)):
            grid[i][j] = v
    return {"x": axes[0], "y": axes[1], "x_values": xs, "y_values": ys, "quantity": quantity, "grid": grid}


# ---------------------------------------------------------------------------------------------- the sweep


def _write_json_atomic(path: Path, data) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(json_safe(data), indent=1, allow_nan=False))
    os.replace(tmp, path)


def _read_point(path: Path) -> dict | None:
    """A point file of an earlier invocation, or ``None`` where it is unreadable (then computed again)."""
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and data.get("status") in ("ok", "failed") else None


def write_table(path: Path, run: RunKind, parameters, records: list) -> None:
    """``sweep.csv``: one row per finished point (index, key, status, the parameters, the scalar results)."""
    labels = [p.names[0] for p in parameters]
    rows, columns = [], []
    for r in sorted(records, key=lambda r: r["index"]):
        q = _scalar_quantities(run, r.get("result") or {})
        for k in q:
            if k not in columns:
                columns.append(k)
        rows.append((r, q))
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["index", "key", "status", *labels, *columns, "reason"])
        for r, q in rows:
            w.writerow([r["index"], r["key"], r["status"], *(r["values"][n] for n in labels),
                        *(q.get(c, "") for c in columns), r.get("reason") or ""])  # fmt: skip
    os.replace(tmp, path)


class _Interrupt(BaseException):
    """SIGINT or SIGTERM while the sweep waits for its points. A ``BaseException``, as ``KeyboardInterrupt``:
    the signal may arrive inside ``future.result()``, whose ``except Exception`` must not take it for a lost
    point."""


def _client(options: SweepOptions):
    """``(client, cluster or None, workers, threads)``: a local cluster on 127.0.0.1, or the scheduler's."""
    from dask.distributed import Client, LocalCluster

    if options.scheduler:
        try:
            client = Client(options.scheduler, timeout=f"{options.connect_timeout}s")
        except (OSError, TimeoutError) as exc:
            raise SweepError(f"--scheduler {options.scheduler}: cannot connect ({exc})") from None
        info = client.scheduler_info()["workers"]
        hosts: dict = {}
        for w in info.values():
            hosts[w["host"]] = hosts.get(w["host"], 0) + 1
        per_host = max(hosts.values()) if hosts else 1
        return client, None, len(info), max(1, (os.cpu_count() or 1) // per_host)
    threads = local_threads(options.workers)
    env = {"PINFLEX_THREADS": str(threads), "OMP_NUM_THREADS": str(threads), "OPENBLAS_NUM_THREADS": str(threads),
           "MKL_NUM_THREADS": str(threads)}  # fmt: skip
    cluster = LocalCluster(
        n_workers=options.workers, threads_per_worker=1, processes=True, host="127.0.0.1",
        dashboard_address=None, env=env, silence_logs=50,
    )  # fmt: skip
    return Client(cluster), cluster, options.workers, threads


def _check_run_options(text: str, path: str, run: RunKind, values: dict) -> None:
    """The run options a sweep's every point would fail on, named before any worker starts: a stability
    sweep without ``speed``, ``angle.JOINT`` in a simulate sweep or for a joint the file has no law for,
    the gust options where they mean nothing."""
    angles = [k for k in values if k.startswith("angle.")]
    if run is RunKind.STABILITY and "speed" not in values:
        raise SweepError("a stability sweep needs the parameter speed (m/s): each point is one speed")
    if run is RunKind.SIMULATE and angles:
        raise SweepError(f"--param {angles[0]}: angle.JOINT holds a joint in static and stability runs; a simulate "
                         "sweep sets the joint's law (JOINT.from, JOINT.law)")  # fmt: skip
    gusts = [k for k in values if k.startswith("gust") and k in RUN_OPTIONS]
    if run is not RunKind.SIMULATE and gusts:
        raise SweepError(f"--param {gusts[0]}: a gust run option belongs to a simulate sweep")
    if angles:
        root = SafeET.fromstring(text)
        joints = {el.get("name") for el in root.iter("joint")}
        for k in angles:
            if k[len("angle.") :] not in joints:
                raise SweepError(f"--param {k}: {path} has no URDF <joint> named {k[len('angle.') :]!r}")


def run_sweep(model_path: str, options: SweepOptions) -> SweepResult:
    """Run (or continue) the sweep of ``model_path`` (see the module notes).

    Raises
    ------
    SweepError
        A parameter that addresses nothing in the model file (checked on the first point before any
        worker starts), an output folder that cannot be written, a scheduler that cannot be reached.
    """
    t0 = time.perf_counter()
    path = Path(model_path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise SweepError(f"{model_path}: cannot be read ({exc.strerror or exc})") from None
    if not options.parameters:
        raise SweepError("a sweep needs at least one --param")
    names = [n for p in options.parameters for n in p.names]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise SweepError(f"--param {twice[0]}: given twice")
    points = sweep_points(text, options.run, options.parameters)
    point_model_text(text, model_path, points[0].values)  # an address that finds nothing fails here, named
    _check_run_options(text, model_path, options.run, points[0].values)
    out = Path(options.out)
    try:
        (out / "points").mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SweepError(f"--out {options.out}: cannot be written ({exc.strerror or exc})") from None
    result = SweepResult(str(model_path), options.run, options.parameters)
    todo = []
    for p in points:
        old = _read_point(out / "points" / f"{p.key}.json")
        if old is not None and (old["status"] == "ok" or not options.retry_failed):
            result.records.append(old | {"index": p.index, "key": p.key, "values": p.values})
        else:
            todo.append(p)
    result.skipped = len(result.records)
    if todo:
        _compute(text, model_path, options, todo, result, out)
    result.wall_s = time.perf_counter() - t0
    _finish(result, out)
    return result


def _finish(result: SweepResult, out: Path) -> None:
    write_table(out / "sweep.csv", result.run, result.parameters, result.records)
    _write_json_atomic(out / "sweep.json", result.summary())


def _compute(text: str, model_path: str, options: SweepOptions, todo: list, result: SweepResult, out: Path):
    """Submit ``todo`` and record each point as it arrives; SIGINT/SIGTERM stop the wait, the points kept."""
    from dask.distributed import as_completed
    from tqdm import tqdm

    previous = {}

    def stop(signum, frame):
        raise _Interrupt(signal.Signals(signum).name)

    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, stop)
    client = cluster = None
    bar = tqdm(total=len(todo), desc="sweep", unit="point", disable=not options.progress, file=None)
    try:
        t0 = time.perf_counter()
        client, cluster, result.workers, result.threads_per_worker = _client(options)
        client.run(_warm_worker)
        result.cluster_start_s = time.perf_counter() - t0
        model_future = client.scatter(text, broadcast=True)
        futures = {
            client.submit(run_point, model_future, model_path, options.run.value, p.values, result.threads_per_worker,
                          key=f"pinflex-point-{p.key}", pure=False): p
            for p in todo
        }  # fmt: skip
        last_table = time.perf_counter()
        for fut in as_completed(futures):
            p = futures[fut]
            try:
                rec = fut.result()
            except Exception as exc:  # noqa: BLE001 -- the worker died on it three times: a lost point
                rec = {"status": "lost", "reason": f"{type(exc).__name__}: {exc}"}
            rec |= {"index": p.index, "key": p.key, "values": p.values}
            if rec["status"] in ("ok", "failed"):
                _write_json_atomic(out / "points" / f"{p.key}.json", rec)
            result.records.append(rec)
            result.computed += 1
            bar.update(1)
            if time.perf_counter() - last_table > 2.0:
                _finish(result, out)
                last_table = time.perf_counter()
    except _Interrupt as exc:
        result.interrupted = str(exc)
    finally:
        bar.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()


# ---------------------------------------------------------------------------------------------- the figure


def plot_sweep(summary: dict, path: str, axes: tuple | None = None, quantity: str | None = None) -> Path:
    """The sweep's figure (PNG): the heat map of ``quantity`` over two parameters (:func:`heat_map`, the
    envelope's critical point circled), or its curve where one parameter varies; a stability sweep adds
    its flutter speeds against its first other parameter."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run = RunKind(summary["run"])
    quantity = quantity or _default_quantity(run)
    varied = [k for k, v in summary["parameters"].items() if len(v) > 1]
    boundary = summary.get("flutter_boundary") or []
    panels = 1 + bool(boundary and any(b["values"] for b in boundary))
    fig, ax = plt.subplots(1, panels, figsize=(6.5 * panels, 4.8), squeeze=False)
    a = ax[0, 0]
    if len(varied) >= 2 or axes is not None:
        hm = heat_map(summary, axes, quantity)
        grid = np.array([[np.nan if v is None else v for v in row] for row in hm["grid"]], dtype=float)
        im = a.imshow(grid, origin="lower", aspect="auto", cmap="viridis")
        a.set_xticks(range(len(hm["x_values"])), [_format(v) for v in hm["x_values"]], rotation=45)
        a.set_yticks(range(len(hm["y_values"])), [_format(v) for v in hm["y_values"]])
        a.set_xlabel(hm["x"])
        a.set_ylabel(hm["y"])
        fig.colorbar(im, ax=a, label=quantity)
        if np.isfinite(grid).any():
            flat = np.nanargmin(grid) if quantity.endswith("damping_ratio") else np.nanargmax(np.abs(grid))
            i, j = np.unravel_index(flat, grid.shape)
            a.plot(j, i, "o", mfc="none", mec="red", ms=14, mew=2, label="critical")
            a.legend(loc="upper right")
    elif varied:
        name = varied[0]
        first = name.split(",")[0]
        pts = sorted(summary["points"], key=lambda p: str(p["values"][first]))
        xs = [p["values"][first] for p in pts]
        ys = [_scalar_quantities(run, p["result"]).get(quantity, np.nan) for p in pts]
        a.plot(range(len(xs)) if any(isinstance(x, str) for x in xs) else xs, ys, "o-")
        a.set_xlabel(name)
        a.set_ylabel(quantity)
        a.grid(True, alpha=0.3)
    a.set_title(f"{Path(summary['model']).name}: {run.value} sweep, {len(summary['points'])} points"
                f" ({len(summary['failed'])} failed)")  # fmt: skip
    if panels == 2:
        b = ax[0, 1]
        label = next(iter(boundary[0]["values"]))
        xs = [bd["values"][label] for bd in boundary]
        fl = [np.nan if bd["flutter_speed"] is None else bd["flutter_speed"] for bd in boundary]
        dv = [np.nan if bd["divergence_speed"] is None else bd["divergence_speed"] for bd in boundary]
        b.plot(xs, fl, "o-", label="flutter")
        b.plot(xs, dv, "s--", label="divergence")
        b.set_xlabel(label)
        b.set_ylabel("speed (m/s)")
        b.grid(True, alpha=0.3)
        b.legend()
        b.set_title("flutter boundary (zero damping between swept speeds)")
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
