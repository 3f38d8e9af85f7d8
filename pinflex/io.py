"""URDF-like model files: the joint tree in URDF, pinflex components in their own XML namespace.

A model file is a URDF ``<robot>`` whose links and joints Pinocchio reads as usual
(:func:`pinocchio.buildModelFromXML`); pinflex elements live in the namespace
``https://pinflex.dev/schema/1`` (prefix ``pinflex`` by convention) as children of ``<robot>``:

``<pinflex:units length="m|mm" angle="rad|deg"/>``
    Units of the pinflex elements (default m, rad); URDF elements stay SI and radians.
``<pinflex:root type="fixed|free"/>``
    The tree's root: clamped (wind tunnel, default) or a free-flying joint.
``<pinflex:section name=... E= G= A= Iy= Iz= J= [rho= ky= kz=]/>``
    Engineering properties (:meth:`pinflex.beam.Section.from_properties`), or the stiffness form
    ``EA= GAy= GAz= GJ= EIy= EIz= m= Ixx= [Iyy= Izz= mass_centre="y z"]`` (N, N m^2, kg/m, kg m, m):
    ``Ixx`` about the beam axis, ``mass_centre`` the mass centre's offset in the section plane (its
    ``y`` toward the section's ``z x x``, forward on a wing along ``+y`` with ``up`` the default).
``<pinflex:beam name= link= section= elements= [up="x y z"]>`` with ``<pinflex:point xyz=/>`` (at least two)
    A beam component on a link: its reference axis through the points (link frame), ``elements``
    per straight segment, section ``z`` toward ``up`` (default ``0 0 1``); optional
    ``<pinflex:reduction route="full|linear|H2|H2+H3" [retained= torsion= chordwise= | band="LOW HIGH"] [statics= condensed=]/>``.
``<pinflex:surface name= beam= chordwise= spanwise= [x_ref= sweep= dihedral= origin=]>`` with ``<pinflex:station y= chord= [twist= camber=]/>``
    A lifting surface (:class:`pinflex.planform.Planform`, link frame) attached to a beam; ``sweep`` and
    ``dihedral`` (one value, or one per patch between stations) and ``twist`` in the declared angle unit.
``<pinflex:joint name= law="prescribed|locked|free|spring_damper" [from= to= start= duration= stiffness= damping= rest= stop_stiffness= stop_damping=]/>``
    A joint's morphing law: a prescribed fold-angle history (smooth step from ``from`` to ``to``
    over ``duration`` starting at ``start``), locked, free, or a spring-damper. A free or spring joint
    stops at the URDF joint's ``<limit lower= upper=>`` (rad, as URDF; a bound not given is no stop): past
    a stop it feels a penalty torque of stiffness ``stop_stiffness`` and damping ``stop_damping`` (N m/rad,
    default :data:`pinflex.spec.STOP_STIFFNESS`; N m s/rad, default 0; both rise over the first
    0.01 rad, :meth:`pinflex.assembly.JointRole.stop_torque`); ``from`` and ``rest`` lie inside.
``<pinflex:morphing surface= kind="span|chord" amount= [from= to= start= duration=]/>``
    Continuous morphing of a surface (:class:`pinflex.spec.MorphingLaw`, eq:sliding_attachment): its
    attachment chart slides over the beam's section field with the parameter ``alpha(t)``, a smooth step
    from ``from`` (default 0) to ``to`` (default 1) like a prescribed joint; ``kind="span"`` stretches
    the surface along its beam, its outermost station by ``amount`` (length unit) per unit ``alpha``;
    ``kind="chord"`` extends the chord aft by ``amount`` (flat stations only). The chart is checked at
    both ends of the law: it stays on its beam and does not fold.
``<pinflex:flight velocity="vx vy vz" [density= gravity="gx gy gz" symmetry="none|xz"]/>``
    The flight condition (air velocity in the world frame, m/s; kg/m^3; m/s^2); ``symmetry="xz"``
    makes the plane ``y = 0`` of the world frame a mirror for the aerodynamics (a half model on a
    wind-tunnel wall, or one half of a symmetric aircraft: :mod:`pinflex.aero.lattice`).
``<pinflex:gust kind="sharp-edged|one-minus-cosine|sinusoidal|von-karman" velocity= [length= start= origin="x y z" direction="x y z" seed= extent= reference_velocity= alleviation=]/>``
    A frozen gust carried by the flight velocity (:mod:`pinflex.aero.gust`; SI like the flight condition:
    m/s, m, s): ``velocity`` its amplitude (the one-minus-cosine peak, the von Karman intensity), ``length``
    the one-minus-cosine gradient H, the sinusoid's wavelength or the von Karman scale, ``start`` when the
    front reaches ``origin`` (default 0 and the world origin), ``direction`` default up (``0 0 1``); a
    one-minus-cosine gust may give ``reference_velocity`` (and ``alleviation``, default 1) instead of
    ``velocity``: the CS-25.341(a) design velocity for its gradient.

The file is parsed with :mod:`defusedxml` (no DTDs, no entity expansion, no external
references). Every mistake is a :class:`ModelFileError` naming the file, the element and the
value.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from . import attachment as at
from . import beam as bm
from . import reduction as rd
from .aero.gust import Gust, GustError, GustKind
from .errors import InputError
from .planform import Camber, Planform, PlanformError, Spacing
from .spec import (
    LIMITS,
    STOP_STIFFNESS,
    BeamSpec,
    FlightSpec,
    JointLaw,
    JointLawKind,
    ModelLimits,
    ModelSpec,
    MorphingKind,
    MorphingLaw,
    RootKind,
    RouteKind,
    SurfaceSpec,
    SymmetryPlane,
    TipStatics,
)
from .urdf import UrdfTreeError, check_tree

__all__ = [
    "NAMESPACE",
    "ModelFileError",
    "JointLaw",
    "JointLawKind",
    "BeamSpec",
    "ModelSpec",
    "RootKind",
    "RouteKind",
    "SurfaceSpec",
    "FlightSpec",
    "SymmetryPlane",
    "load_model",
    "loads_model",
]

NAMESPACE = "https://pinflex.dev/schema/1"
_NS = "{" + NAMESPACE + "}"
_LENGTH = {"m": 1.0, "mm": 1e-3}
_ANGLE = {"rad": 1.0, "deg": np.pi / 180.0}
_LIMIT = 1e15  # no physical input of a model file comes near this; larger values would overflow squares
_KNOWN = {"units", "root", "section", "beam", "surface", "joint", "flight", "gust", "morphing"}
_FLOAT = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|[+-]?(?:inf|infinity|nan)", re.ASCII | re.IGNORECASE)
_INT = re.compile(r"[+-]?\d+", re.ASCII)
_NAME = re.compile(r"""\b(?:name|link|joint|beam|section)\s*=\s*(["'])(.*?)\1""", re.DOTALL)
_PREFIX = re.compile(r"""xmlns:pinflex\s*=\s*(["'])(.*?)\1""")
_SINGLE = ("units", "root", "flight", "gust")  # at most one each: a second would silently replace the first
_CHILDREN = {"beam": {"point", "reduction"}, "surface": {"station"}}
_ENGINEERING = {"E", "G", "nu", "A", "Iy", "Iz", "J", "rho", "ky", "kz"}
_STIFFNESS = {"EA", "GAy", "GAz", "GJ", "EIy", "EIz", "m", "Ixx", "Iyy", "Izz", "mass_centre"}
_ATTRIBUTES = {
    "units": {"length", "angle"},
    "root": {"type"},
    "section": {"name"} | _ENGINEERING | _STIFFNESS,
    "beam": {"name", "link", "section", "elements", "up"},
    "point": {"xyz"},
    "reduction": {"route", "retained", "condensed", "torsion", "statics", "chordwise", "band"},
    "surface": {"name", "beam", "link", "chordwise", "spanwise", "x_ref", "sweep", "dihedral", "origin"},
    "station": {"y", "chord", "twist", "camber"},
    "joint": {
        "name",
        "law",
        "from",
        "to",
        "start",
        "duration",
        "stiffness",
        "damping",
        "rest",
        "stop_stiffness",
        "stop_damping",
    },
    "flight": {"velocity", "density", "gravity", "symmetry"},
    "morphing": {"surface", "kind", "amount", "from", "to", "start", "duration"},
    "gust": {
        "kind",
        "velocity",
        "length",
        "start",
        "origin",
        "direction",
        "seed",
        "extent",
        "reference_velocity",
        "alleviation",
    },
}
_LAW_ATTRIBUTES = {  # what each law reads besides name and law; anything else would be ignored
    JointLawKind.PRESCRIBED: {"from", "to", "start", "duration"},
    JointLawKind.LOCKED: {"from"},
    JointLawKind.FREE: {"from", "stop_stiffness", "stop_damping"},
    JointLawKind.SPRING_DAMPER: {"from", "stiffness", "damping", "rest", "stop_stiffness", "stop_damping"},
}


class ModelFileError(InputError):
    """A model file that cannot be loaded; the message names the file, the element and the value."""


class _Ctx:
    def __init__(self, path: str):
        self.path = path
        self.length = 1.0
        self.angle = 1.0
        self.limits: ModelLimits = LIMITS
        self.elements = 0  # beam elements and bound panels so far, against the model's limits
        self.panels = 0

    def fail(self, el, msg: str):
        tag = el.tag.replace(_NS, "pinflex:") if el is not None else "file"
        name = el.get("name") if el is not None else None
        where = f"<{tag}" + (f" name={name!r}" if name else "") + ">"
        raise ModelFileError(f"{self.path}: {where}: {msg}")

    def text(self, el, attr: str, default=None, required: bool = False):
        v = el.get(attr)
        if v is None:
            if required:
                self.fail(el, f"missing attribute {attr!r}")
            return default
        return v

    def number(
        self, el, attr: str, default=None, *, required=False, positive=False, nonneg=False, scale=1.0, integer=False
    ):
        v = self.text(el, attr, None, required)
        if v is None:
            return default
        if not (_INT if integer else _FLOAT).fullmatch(v.strip()):
            self.fail(el, f"attribute {attr!r} must be a{'n integer' if integer else ' number'}, got {v!r}")
        x = int(v) if integer else float(v)
        if not np.isfinite(x) or abs(x) > _LIMIT:
            self.fail(el, f"attribute {attr!r} must be finite and below {_LIMIT:.0e} in magnitude, got {v!r}")
        if positive and not x > 0:
            self.fail(el, f"attribute {attr!r} must be positive, got {v!r}")
        if nonneg and x < 0:
            self.fail(el, f"attribute {attr!r} must be non-negative, got {v!r}")
        return x if integer else x * scale

    def vector(self, el, attr: str, n: int | None = 3, default=None, *, required=False, scale=1.0):
        v = self.text(el, attr, None, required)
        if v is None:
            return default
        parts = v.split()
        if (n is not None and len(parts) != n) or not parts:
            self.fail(el, f"attribute {attr!r} needs {n} numbers, got {v!r}")
        if not all(_FLOAT.fullmatch(p) for p in parts):
            self.fail(el, f"attribute {attr!r} must be numbers, got {v!r}")
        x = np.array([float(p) for p in parts])
        if not np.all(np.isfinite(x)) or np.abs(x).max() > _LIMIT:
            self.fail(el, f"attribute {attr!r} must be finite and below {_LIMIT:.0e} in magnitude, got {v!r}")
        return x * scale


def load_model(path: str | Path) -> ModelSpec:
    """Load a model file (see the module notes for the format).

    Raises
    ------
    ModelFileError
        Naming the file, the element and the value.
    """
    p = Path(path)
    limit = LIMITS.file_bytes
    try:
        if not p.is_file():
            raise ModelFileError(f"{p}: not a regular file")
        with open(p, "rb") as f:
            data = f.read(limit + 1)  # never more: a device or a growing file cannot fill the memory
        if len(data) > limit:
            raise ModelFileError(f"{p}: larger than the model-file limit of {limit} bytes")
        text = data.decode("utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise ModelFileError(f"{p}: cannot read the model file: {exc}") from None
    return loads_model(text, str(p))


def loads_model(text: str, path: str = "<string>") -> ModelSpec:
    """Load a model from its XML text; ``path`` names it in error messages."""
    import defusedxml.ElementTree as det
    from defusedxml import DefusedXmlException

    ctx = _Ctx(path)
    if len(text) > LIMITS.file_bytes:
        raise ModelFileError(f"{path}: larger than the model-file limit of {LIMITS.file_bytes} bytes")
    for m in _NAME.finditer(text):  # XML turns these into spaces, Pinocchio's reader keeps them: names would differ
        if any(ch in m.group(2) for ch in "\t\n\r"):
            raise ModelFileError(f"{path}: the name {m.group(2)!r} holds a tab or a line break")
    for m in _PREFIX.finditer(text):
        if m.group(2) != NAMESPACE:
            raise ModelFileError(
                f"{path}: the prefix 'pinflex' is bound to {m.group(2)!r}, not the pinflex schema {NAMESPACE!r}: "
                "nothing under it would be read"
            )
    try:
        root = det.fromstring(text)
    except DefusedXmlException as exc:
        raise ModelFileError(f"{path}: rejected by the hardened XML parser ({type(exc).__name__}: {exc})") from None
    except Exception as exc:  # noqa: BLE001 - any parse failure of untrusted text is a model error
        raise ModelFileError(f"{path}: not well-formed XML: {exc}") from None
    if root.tag != "robot":
        ctx.fail(root, f"the root element must be <robot>, got <{root.tag}>")
    name = root.get("name") or Path(path).stem
    try:
        tree = check_tree(root, path)
    except UrdfTreeError as exc:
        raise ModelFileError(str(exc)) from None
    links, joints = set(tree.links), tree.joint_types
    _check_pinflex_elements(ctx, root)
    pf = lambda tag: root.findall(_NS + tag)  # noqa: E731
    for el in pf("units"):
        ln, an = el.get("length", "m"), el.get("angle", "rad")
        if ln not in _LENGTH:
            ctx.fail(el, f"unknown length unit {ln!r} (known: {', '.join(_LENGTH)})")
        if an not in _ANGLE:
            ctx.fail(el, f"unknown angle unit {an!r} (known: {', '.join(_ANGLE)})")
        ctx.length, ctx.angle = _LENGTH[ln], _ANGLE[an]
    root_type = RootKind.FIXED
    for el in pf("root"):
        text_ = ctx.text(el, "type", "fixed")
        try:
            root_type = RootKind(text_)
        except ValueError:
            ctx.fail(el, f"root type must be 'fixed' or 'free', got {text_!r}")
    pin_model = _pinocchio_tree(ctx, text, root_type)
    sections = {}
    for el in pf("section"):
        sn = ctx.text(el, "name", required=True)
        if sn in sections:
            ctx.fail(el, "duplicate section name")
        sections[sn] = _section(ctx, el)
    beams = {}
    for el in pf("beam"):
        spec = _beam(ctx, el, links, sections)
        if spec.name in beams:
            ctx.fail(el, "duplicate beam name")
        other = [b.name for b in beams.values() if b.link == spec.link]
        if other:
            ctx.fail(el, f"link {spec.link!r} already carries beam {other[0]!r} (one beam per link)")
        beams[spec.name] = spec
    surfaces = {}
    for el in pf("surface"):
        sn = ctx.text(el, "name", required=True)
        if sn in surfaces:
            ctx.fail(el, "duplicate surface name")
        surfaces[sn] = _surface(ctx, el, beams, links)
    laws = {}
    for el in pf("joint"):
        law = _joint_law(ctx, el, joints, root)
        if law.joint in laws:
            ctx.fail(el, "a second law for the same joint")
        laws[law.joint] = law
    flight = FlightSpec()
    for el in pf("flight"):
        flight = FlightSpec(
            velocity=ctx.vector(el, "velocity", 3, np.zeros(3)),
            density=ctx.number(el, "density", 1.225, positive=True),
            gravity=ctx.vector(el, "gravity", 3, np.zeros(3)),
            symmetry=_symmetry(ctx, el),
        )
    gust = None
    for el in pf("gust"):
        gust = _gust(ctx, el, flight)
    morphing = {}
    for el in pf("morphing"):
        law, surface = _morphing(ctx, el, surfaces, beams)
        if law.surface in morphing:
            ctx.fail(el, f"a second morphing law for surface {law.surface!r}")
        morphing[law.surface], surfaces[law.surface] = law, surface
    return ModelSpec(name=name, path=path, pin_model=pin_model, root=root_type, sections=sections, beams=beams,
                     surfaces=surfaces, joint_laws=laws, flight=flight, gust=gust, morphing=morphing)  # fmt: skip


def _morphing(ctx: _Ctx, el, surfaces, beams) -> tuple[MorphingLaw, SurfaceSpec]:
    """``<pinflex:morphing surface= kind=span|chord amount= [from= to= start= duration=]>``: the law and the
    surface re-attached on its sliding chart (eq:sliding_attachment), checked at both ends of the law."""
    sn = ctx.text(el, "surface", required=True)
    if sn not in surfaces:
        ctx.fail(el, f"no <pinflex:surface> named {sn!r}")
    kind_s = ctx.text(el, "kind", required=True)
    try:
        kind = MorphingKind(kind_s)
    except ValueError:
        ctx.fail(el, f"kind must be one of {', '.join(k.value for k in MorphingKind)}, got {kind_s!r}")
    amount = ctx.number(el, "amount", required=True, scale=ctx.length)
    if amount == 0.0:
        ctx.fail(el, "amount=0 moves nothing: give the chart's travel (m) per unit of the parameter")
    a = ctx.number(el, "from", 0.0)
    law = MorphingLaw(surface=sn, kind=kind, amount=amount, start_value=a, end_value=ctx.number(el, "to", 1.0),
                      start=ctx.number(el, "start", 0.0, nonneg=True),
                      duration=ctx.number(el, "duration", 1.0, positive=True))  # fmt: skip
    att, beam = surfaces[sn]
    pf = att.planform
    cambers = pf.camber if isinstance(pf.camber, tuple) else (pf.camber,)
    if kind is MorphingKind.CHORD and any(c.m > 0.0 for c in cambers):
        ctx.fail(el, f"surface {sn!r}: a chord morphing extends the mean line past the trailing edge: flat "
                     "stations only (camber='0000')")  # fmt: skip
    try:
        chart = at.morphing_chart(att.chart, kind.value, amount)
        moved = at.attach(pf, att.beam, chart=chart, panels=att.panels, spacing=att.spacing, name=att.name)
        for alpha in (law.start_value, law.end_value):
            try:
                at.check_morphing(moved, alpha)
            except at.AttachmentError as exc:
                ctx.fail(el, f"at alpha={alpha:g}: {exc}")
    except at.AttachmentError as exc:
        ctx.fail(el, str(exc))
    return law, SurfaceSpec(moved, beam)


def _gust(ctx: _Ctx, el, flight: FlightSpec) -> Gust:
    """``<pinflex:gust>``: a :class:`pinflex.aero.gust.Gust` carried by the flight velocity (SI)."""
    kind_text = ctx.text(el, "kind", required=True)
    try:
        kind = GustKind(kind_text)
    except ValueError:
        ctx.fail(el, f"kind must be one of {', '.join(k.value for k in GustKind)}, got {kind_text!r}")
    velocity = ctx.number(el, "velocity")
    reference = ctx.number(el, "reference_velocity")
    alleviation = ctx.number(el, "alleviation", positive=True)
    if reference is not None and kind is not GustKind.ONE_MINUS_COSINE:
        ctx.fail(el, f"reference_velocity is the CS-25 design velocity of a one-minus-cosine gust, not of {kind.value}")
    if alleviation is not None and reference is None:
        ctx.fail(el, "alleviation scales reference_velocity: give reference_velocity")
    if (velocity is None) == (reference is None):
        ctx.fail(el, "give velocity (m/s) or, for a one-minus-cosine gust, reference_velocity: exactly one")
    if not np.any(flight.velocity):
        ctx.fail(el, "a frozen gust is carried by the flight velocity: <pinflex:flight velocity=...> is zero")
    common = dict(
        start=ctx.number(el, "start", 0.0),
        origin=tuple(ctx.vector(el, "origin", 3, np.zeros(3))),
        direction=tuple(ctx.vector(el, "direction", 3, np.array([0.0, 0.0, 1.0]))),
        free_stream=tuple(flight.velocity),
        seed=ctx.number(el, "seed", 0, integer=True, nonneg=True),
        extent=ctx.number(el, "extent", None, positive=True),
    )
    try:
        if reference is not None:
            return Gust.cs25(ctx.number(el, "length", required=True), reference, alleviation or 1.0, **common)
        return Gust(kind, velocity, ctx.number(el, "length", None, positive=True), **common)
    except GustError as exc:
        ctx.fail(el, str(exc))


def _symmetry(ctx: _Ctx, el) -> SymmetryPlane:
    """The ``symmetry`` attribute of ``<pinflex:flight>``: ``none`` (the default) or ``xz``."""
    text_ = ctx.text(el, "symmetry", "none")
    try:
        return SymmetryPlane(text_)
    except ValueError:
        ctx.fail(el, f"symmetry must be 'none' or 'xz' (the mirror plane y = 0), got {text_!r}")


def _near_namespace(uri: str) -> bool:
    """Whether a foreign namespace URI looks like a mistyped pinflex schema (a file that would run rigid)."""
    import difflib

    return "pinflex" in uri.lower() or difflib.SequenceMatcher(None, uri, NAMESPACE).ratio() >= 0.8


def _check_pinflex_elements(ctx: _Ctx, root) -> None:
    """Refuse pinflex content that would be ignored: a near-miss namespace, an unknown or misplaced
    element, an attribute no element reads, a second ``units``, ``root`` or ``flight``."""
    parent_of = {c: el for el in root.iter() for c in el}
    counts = dict.fromkeys(_SINGLE, 0)
    counts_in = {}
    for el in root.iter():
        if not isinstance(el.tag, str) or not el.tag.startswith("{"):
            parent = parent_of.get(el)
            if parent is not None and isinstance(parent.tag, str) and parent.tag.startswith(_NS):
                ctx.fail(el, f"a child of <{parent.tag.replace(_NS, 'pinflex:')}> outside the pinflex namespace")
            if parent is root and el.tag in _KNOWN - {"joint"}:
                ctx.fail(el, f"<{el.tag}> without the pinflex namespace is not read: write <pinflex:{el.tag}>")
            continue
        if el.tag.startswith(_NS) and (el.text or "").strip():
            ctx.fail(el, f"text content {el.text.strip()[:40]!r} is not read (values go in attributes)")
        if el.tag.startswith(_NS):
            ns_attrs = [a for a in el.attrib if a.startswith(_NS)]
            if ns_attrs:
                ctx.fail(
                    el, f"attribute {ns_attrs[0].replace(_NS, 'pinflex:')!r} is not read: write it without a prefix"
                )
            if el.tag == _NS + "reduction":
                key = id(parent_of.get(el))
                counts_in[key] = counts_in.get(key, 0) + 1
                if counts_in[key] > 1:
                    ctx.fail(el, "a second <pinflex:reduction> in the same beam")
        uri, local = el.tag[1:].split("}", 1)
        if uri != NAMESPACE:
            if _near_namespace(uri):
                ctx.fail(el, f"namespace {uri!r} is not the pinflex schema {NAMESPACE!r}: nothing in it would be read")
            continue
        parent = parent_of.get(el)
        place = "robot" if parent is root else parent.tag.replace(_NS, "") if parent is not None else None
        allowed = _KNOWN if place == "robot" else _CHILDREN.get(place, set())
        if local not in allowed:
            named = f" name={parent.get('name')!r}" if place != "robot" and parent.get("name") else ""
            where = "<robot>" if place == "robot" else f"<{parent.tag.replace(_NS, 'pinflex:')}{named}>"
            known = ", ".join(sorted(allowed)) or "none"
            ctx.fail(el, f"unknown pinflex element in {where} (known there: {known})")
        extra = sorted(a for a in el.attrib if not a.startswith("{") and a not in _ATTRIBUTES[local])
        if extra:
            ctx.fail(el, f"unknown attribute {extra[0]!r} (known: {', '.join(sorted(_ATTRIBUTES[local]))})")
        if local in counts:
            counts[local] += 1
            if counts[local] > 1:
                ctx.fail(el, f"a second <pinflex:{local}> (one per file)")


def _pinocchio_tree(ctx: _Ctx, text: str, root_type: RootKind):
    import pinocchio as pin

    try:
        model = (
            pin.buildModelFromXML(text, pin.JointModelFreeFlyer())
            if root_type is RootKind.FREE
            else pin.buildModelFromXML(text)
        )
    except Exception as exc:  # noqa: BLE001 - Pinocchio's URDF errors come as several types
        raise ModelFileError(f"{ctx.path}: the URDF joint tree is invalid: {exc}") from None
    for j in range(1, model.njoints):
        M, I = model.jointPlacements[j], model.inertias[j]
        values = np.concatenate([M.homogeneous.ravel(), [I.mass], I.inertia.ravel()])
        if not (np.all(np.isfinite(values)) and np.abs(values).max() <= _LIMIT):
            raise ModelFileError(
                f"{ctx.path}: <joint name={model.names[j]!r}>: non-finite origin or inertia in the URDF tree"
            )
        if I.mass < 0:
            raise ModelFileError(
                f"{ctx.path}: <joint name={model.names[j]!r}>: negative link mass {I.mass} in the URDF tree"
            )
    return model


def _section(ctx: _Ctx, el) -> bm.Section:
    L = ctx.length
    given = set(el.attrib) - {"name"}
    if "E" in given and given & _STIFFNESS:
        ctx.fail(
            el, f"attribute {sorted(given & _STIFFNESS)[0]!r} of the stiffness form in an engineering-form section (E=)"
        )
    if "E" not in given and given & _ENGINEERING:
        ctx.fail(el, f"attribute {sorted(given & _ENGINEERING)[0]!r} of the engineering form without 'E'")
    try:
        if el.get("E") is not None:
            kw = {k: ctx.number(el, k, required=True, positive=True, scale=s)
                  for k, s in (("E", 1.0), ("A", L**2), ("Iy", L**4), ("Iz", L**4), ("J", L**4))}  # fmt: skip
            G = ctx.number(el, "G", None, positive=True)
            nu = ctx.number(el, "nu", None, positive=True)
            if G is not None and nu is not None:
                ctx.fail(el, "give the shear modulus 'G' or the Poisson ratio 'nu', not both")
            if G is None and nu is None:
                ctx.fail(el, "needs the shear modulus 'G' or the Poisson ratio 'nu'")
            shear = {k: ctx.number(el, k, 5.0 / 6.0, positive=True) for k in ("ky", "kz")}
            return bm.Section.from_properties(**kw, G=G, nu=nu, **shear, rho=ctx.number(el, "rho", 0.0, nonneg=True))
        stiff = [ctx.number(el, k, required=True, positive=True) for k in ("EA", "GAy", "GAz", "GJ", "EIy", "EIz")]
        m = ctx.number(el, "m", required=True, nonneg=True)
        inert = [
            ctx.number(el, "Ixx", 0.0, nonneg=True),
            ctx.number(el, "Iyy", 0.0, nonneg=True),
            ctx.number(el, "Izz", 0.0, nonneg=True),
        ]
        c = ctx.vector(el, "mass_centre", 2, np.zeros(2), scale=L)
        return bm.Section(stiffness=np.diag(stiff), mass=_offset_mass(m, inert, c))
    except bm.BeamInputError as exc:
        ctx.fail(el, str(exc))


def _offset_mass(m: float, inertia, centre) -> np.ndarray:
    """The section mass ``[[m I, -m c^], [m c^, J_O]]`` of mass ``m`` (kg/m) whose centre lies at
    ``c = (0, y, z)`` (m) in the section plane, with the inertias ``inertia = (Ixx, Iyy, Izz)`` (kg m)
    about the section's own axes (Ixx about the beam axis, as aeroelastic data give it) and the
    product of inertia ``-m y z`` the offset brings: kinetic energy ``1/2 m |v + w x c|^2 + ...``."""
    c = np.array([0.0, float(centre[0]), float(centre[1])])
    C = np.array([[0.0, -c[2], c[1]], [c[2], 0.0, -c[0]], [-c[1], c[0], 0.0]])
    J = np.diag(np.asarray(inertia, dtype=float))
    J[1, 2] = J[2, 1] = -m * c[1] * c[2]
    M = np.zeros((6, 6))
    M[:3, :3], M[:3, 3:], M[3:, :3], M[3:, 3:] = m * np.eye(3), -m * C, m * C, J
    return M


def _frames_along(ctx, el, points: np.ndarray, up: np.ndarray, per_segment: int) -> np.ndarray:
    poses = []
    nseg = len(points) - 1
    for j in range(nseg):
        t = points[j + 1] - points[j]
        Lj = np.linalg.norm(t)
        if not Lj > 0:
            ctx.fail(el, f"points {j} and {j + 1} coincide: a zero-length segment")
        ex = t / Lj
        ez = up - ex * (up @ ex)
        if np.linalg.norm(ez) < 1e-9:
            ctx.fail(el, f"'up' {up.tolist()} is parallel to segment {j}")
        ez /= np.linalg.norm(ez)
        R = np.column_stack([ex, np.cross(ez, ex), ez])
        for k in range(per_segment + (1 if j == nseg - 1 else 0)):
            G = np.eye(4)
            G[:3, :3], G[:3, 3] = R, points[j] + t * k / per_segment
            poses.append(G)
    return np.array(poses)


def _beam(ctx: _Ctx, el, links, sections) -> BeamSpec:
    name = ctx.text(el, "name", required=True)
    link = ctx.text(el, "link", required=True)
    if link not in links:
        ctx.fail(el, f"link {link!r} is not a <link> of the file")
    sec = ctx.text(el, "section", required=True)
    if sec not in sections:
        ctx.fail(el, f"unknown section {sec!r}")
    lim = ctx.limits
    n = ctx.number(el, "elements", required=True, positive=True, integer=True)
    up = ctx.vector(el, "up", 3, np.array([0.0, 0.0, 1.0]))
    points = el.findall(_NS + "point")
    if len(points) > lim.points_per_beam:
        ctx.fail(el, f"{len(points)} <pinflex:point>, above the limit of {lim.points_per_beam}")
    if len(points) < 2:
        ctx.fail(el, f"needs at least two <pinflex:point xyz=...> on its reference axis, got {len(points)}")
    n_total = n * (len(points) - 1)
    if n_total > lim.elements_per_beam:
        ctx.fail(el, f"elements={n} on {len(points) - 1} segments: {n_total} elements, above the limit of "
                     f"{lim.elements_per_beam} per beam")  # fmt: skip
    ctx.elements += n_total
    if ctx.elements > lim.elements:
        ctx.fail(el, f"{ctx.elements} beam elements in the model so far, above the limit of {lim.elements}")
    pts = [ctx.vector(p, "xyz", 3, required=True, scale=ctx.length) for p in points]
    poses = _frames_along(ctx, el, np.array(pts), up, n)
    try:
        model = bm.beam_from_poses(name, poses, sections[sec])
    except bm.BeamInputError as exc:
        ctx.fail(el, str(exc))
    route, retained, condensed, torsion, statics, chordwise = RouteKind.FULL, 3, None, 0, TipStatics.NONE, 0
    band = None
    red = el.find(_NS + "reduction")
    if red is not None:
        text_ = ctx.text(red, "route", "full")
        try:
            route = RouteKind(text_)
        except ValueError:
            ctx.fail(red, f"beam {name!r}: route must be one of {', '.join(k.value for k in RouteKind)}, got {text_!r}")
        retained = ctx.number(red, "retained", 3, positive=True, integer=True)
        condensed = ctx.number(red, "condensed", None, positive=True, integer=True)
        torsion = ctx.number(red, "torsion", 0, integer=True)
        if torsion < 0:
            ctx.fail(red, f"beam {name!r}: torsion must be a whole number of modes >= 0, got {torsion}")
        chordwise = ctx.number(red, "chordwise", 0, integer=True)
        if chordwise < 0:
            ctx.fail(red, f"beam {name!r}: chordwise must be a whole number of modes >= 0, got {chordwise}")
        text_ = ctx.text(red, "statics", "none")
        try:
            statics = TipStatics(text_)
        except ValueError:
            ctx.fail(
                red, f"beam {name!r}: statics must be one of {', '.join(k.value for k in TipStatics)}, got {text_!r}"
            )
        free = 6 * n_total  # the root node is clamped
        cap = {RouteKind.H2: lim.retained_quadratic, RouteKind.H2_H3: lim.retained_cubic}.get(route, lim.retained)
        band = _band(ctx, red, name, model)
        total = retained + torsion + chordwise + len(statics.components)
        in_plane = chordwise + len(statics.in_plane_components)
        if band is not None:
            modes = rd.band_modes(model, band)
            total = len(modes) + len(statics.components)
            in_plane = len(rd.chordwise_modes(model, modes)) + len(statics.in_plane_components)
        # on a static manifold the chordwise modes enter linearly: the manifold's directions (a static solve
        # each) meet the route's cap, all of them (the chart's variables) the linear route's
        on_manifold = total - in_plane if route in (RouteKind.H2, RouteKind.H2_H3) else total
        if on_manifold > min(cap, free) or total > min(lim.retained, free):
            if on_manifold > cap and free > cap:
                why = f"the limit of {cap} for route {route.value}" + (
                    f" ({on_manifold} on its static manifold, the in-plane directions besides)" if in_plane else ""
                )
            elif total > free:
                why = f"the beam's {free} free coordinates"
            else:
                why = f"the limit of {lim.retained} directions of a route"
            extras = [f"{k}={v}" for k, v in (("torsion", torsion), ("chordwise", chordwise)) if v]
            extras += [f"statics={statics.value}"] if statics is not TipStatics.NONE else []
            parts = f"retained={retained}" + (
                f" with {', '.join(extras[:-1]) + ' and ' if len(extras) > 1 else ''}{extras[-1]} ({total} directions)"
                if extras
                else ""
            )
            if band is not None:
                parts = f"band {band[0]:g} to {band[1]:g} rad/s with its {total - len(statics.components)} modes" + (
                    f" and {len(statics.components)} tip statics" if statics is not TipStatics.NONE else "")  # fmt: skip
            ctx.fail(red, f"beam {name!r}: {parts} is above {why}")
        for attr in ("retained", "torsion", "statics", "chordwise", "band"):
            if route is RouteKind.FULL and red.get(attr) is not None:
                ctx.fail(red, f"beam {name!r}: {attr} is not read by route full (every nodal coordinate is kept)")
        if condensed is not None and route in (RouteKind.FULL, RouteKind.LINEAR):
            ctx.fail(
                red,
                f"beam {name!r}: condensed={condensed} is not read by route {route.value} (only H2 and H2+H3 condense)",
            )
        if condensed is not None and condensed > free - total:
            ctx.fail(red, f"beam {name!r}: condensed={condensed} is above the {free - total} free coordinates the retained "
                          f"directions leave")  # fmt: skip
    return BeamSpec(name=name, link=link, model=model, route=route, retained=retained, condensed=condensed,
                    torsion=torsion, statics=statics, chordwise=chordwise, band=band)  # fmt: skip


def _band(ctx: _Ctx, red, name: str, model) -> tuple | None:
    """``band="LOW HIGH"`` (rad/s, ``0 <= LOW < HIGH``) of a ``<pinflex:reduction>``, exclusive of the mode counts."""
    if red.get("band") is None:
        return None
    low, high = ctx.vector(red, "band", 2)
    if not 0 <= low < high:
        ctx.fail(red, f"beam {name!r}: band must be LOW HIGH in rad/s with 0 <= LOW < HIGH, got {red.get('band')!r}")
    given = [a for a in ("retained", "torsion", "chordwise") if red.get(a) is not None]
    if given:
        ctx.fail(red, f"beam {name!r}: band selects the retained modes by frequency: it excludes {', '.join(given)}")
    band = (float(low), float(high))
    if not len(rd.band_modes(model, band)):
        omega = rd.natural_frequencies(model)
        ctx.fail(red, f"beam {name!r}: no mode in the band {low:g} to {high:g} rad/s (the lowest are "
                      f"{', '.join(f'{w:.4g}' for w in omega[:4])} rad/s)")  # fmt: skip
    return band


def _surface(ctx: _Ctx, el, beams, links) -> SurfaceSpec:
    name = ctx.text(el, "name", required=True)
    beam = el.get("beam")
    if beam is not None and el.get("link") is not None:
        ctx.fail(el, "a surface is attached to its beam: 'link' is not read beside 'beam'")
    if beam is None:
        link = el.get("link")
        if link is not None:
            ctx.fail(el, f"attached to link {link!r}, which carries no beam: a surface needs 'beam='")
        ctx.fail(el, "missing attribute 'beam'")
    if beam not in beams:
        ctx.fail(el, f"unknown beam {beam!r}")
    lim = ctx.limits
    nu = ctx.number(el, "chordwise", required=True, positive=True, integer=True)
    nv = ctx.number(el, "spanwise", required=True, positive=True, integer=True)
    if nu > lim.chordwise:
        ctx.fail(el, f"chordwise={nu} is above the limit of {lim.chordwise} panels per patch")
    if nv > lim.spanwise:
        ctx.fail(el, f"spanwise={nv} is above the limit of {lim.spanwise} panels per patch")
    stations = el.findall(_NS + "station")
    if len(stations) > lim.stations_per_surface:
        ctx.fail(el, f"{len(stations)} <pinflex:station>, above the limit of {lim.stations_per_surface}")
    if len(stations) < 2:
        ctx.fail(el, f"needs at least two <pinflex:station>, got {len(stations)}")
    ctx.panels += nu * nv * (len(stations) - 1)
    if ctx.panels > lim.panels:
        ctx.fail(el, f"{ctx.panels} panels in the model so far, above the limit of {lim.panels}")
    L, A = ctx.length, ctx.angle
    y = [ctx.number(s, "y", required=True, scale=L) for s in stations]
    chord = [ctx.number(s, "chord", required=True, positive=True, scale=L) for s in stations]
    twist = [ctx.number(s, "twist", 0.0, scale=A) for s in stations]
    cambers = []
    for s in stations:
        code = s.get("camber", "0000")
        if not re.fullmatch(r"\d{4}", code):
            ctx.fail(s, f"camber must be a NACA 4-digit code, got {code!r}")
        cambers.append(Camber(code))

    def per_patch(attr):
        v = ctx.vector(el, attr, None, None, scale=A)
        if v is None:
            return 0.0
        if len(v) not in (1, len(stations) - 1):
            ctx.fail(el, f"attribute {attr!r} needs 1 or {len(stations) - 1} values, got {len(v)}")
        return float(v[0]) if len(v) == 1 else tuple(v.tolist())

    def deg(x):
        return np.rad2deg(x) if not isinstance(x, tuple) else tuple(np.rad2deg(x).tolist())

    try:
        planform = Planform(
            name,
            y=tuple(y),
            chord=tuple(chord),
            sweep_deg=deg(per_patch("sweep")),
            dihedral_deg=deg(per_patch("dihedral")),
            twist_deg=tuple(np.rad2deg(twist).tolist()),
            camber=tuple(cambers),
            x_ref=ctx.number(el, "x_ref", 0.25),
            origin=tuple(ctx.vector(el, "origin", 3, np.zeros(3), scale=L).tolist()),
        )
        att = at.attach(
            planform, beams[beam].model, panels=(nu, nv), spacing=(Spacing.UNIFORM, Spacing.COSINE), name=name
        )
    except (PlanformError, at.AttachmentError) as exc:
        ctx.fail(el, str(exc))
    return SurfaceSpec(att, beam)


def _urdf_stops(ctx: _Ctx, robot, name: str) -> tuple[float, float]:
    """``(lower, upper)`` (rad) of the URDF joint ``name``'s ``<limit>`` (infinite where it has none: a
    continuous joint, a revolute joint without ``<limit>`` or without the bound)."""
    for joint in robot.findall("joint"):
        if joint.get("name") != name or joint.get("type") != "revolute":
            continue
        limit = joint.find("limit")
        if limit is None:
            break
        bounds = []
        for attr, default in (("lower", -np.inf), ("upper", np.inf)):
            text = limit.get(attr)
            try:
                value = default if text is None else float(text)
            except ValueError:
                value = np.nan
            if np.isnan(value) or (text is not None and not np.isfinite(value)):
                ctx.fail(limit, f"joint {name!r}: <limit {attr}=> must be a finite angle (rad), got {text!r}")
            bounds.append(value)
        if not bounds[0] < bounds[1]:
            ctx.fail(limit, f"joint {name!r}: <limit> lower {bounds[0]:g} rad is not below upper {bounds[1]:g} rad")
        return bounds[0], bounds[1]
    return -np.inf, np.inf


def _joint_law(ctx: _Ctx, el, joints, robot) -> JointLaw:
    """A ``<pinflex:joint>``; a free or spring joint takes its rotation stops from the URDF ``<limit>``."""
    jn = ctx.text(el, "name", required=True)
    if jn not in joints:
        ctx.fail(el, f"no URDF <joint> named {jn!r}")
    if joints[jn] not in ("revolute", "continuous"):
        ctx.fail(el, f"a morphing law needs a revolute joint, {jn!r} is {joints[jn]!r}")
    kind_s = ctx.text(el, "law", required=True)
    try:
        kind = JointLawKind(kind_s)
    except ValueError:
        ctx.fail(el, f"law must be one of {', '.join(k.value for k in JointLawKind)}, got {kind_s!r}")
    unread = sorted(set(el.attrib) - {"name", "law"} - _LAW_ATTRIBUTES[kind])
    if unread:
        ctx.fail(el, f"attribute {unread[0]!r} has no meaning for law {kind.value!r} (it reads "
                     f"{', '.join(sorted(_LAW_ATTRIBUTES[kind]))})")  # fmt: skip
    A = ctx.angle
    start_angle = ctx.number(el, "from", 0.0, scale=A)
    rest = ctx.number(el, "rest", 0.0, scale=A)
    lower, upper = (-np.inf, np.inf) if kind.driven else _urdf_stops(ctx, robot, jn)
    held = [("from", start_angle)] + ([("rest", rest)] if kind is JointLawKind.SPRING_DAMPER else [])
    for what, angle in held:
        if not lower <= angle <= upper:
            ctx.fail(el, f"{what}={angle:.6g} rad lies outside the joint's <limit> [{lower:g}, {upper:g}] rad")
    return JointLaw(
        joint=jn,
        kind=kind,
        start_angle=start_angle,
        end_angle=ctx.number(el, "to", start_angle / A, scale=A),
        start=ctx.number(el, "start", 0.0, nonneg=True),
        duration=ctx.number(el, "duration", 1.0, positive=True),
        stiffness=ctx.number(el, "stiffness", 0.0, nonneg=True),
        damping=ctx.number(el, "damping", 0.0, nonneg=True),
        rest=rest,
        lower=lower,
        upper=upper,
        stop_stiffness=ctx.number(el, "stop_stiffness", STOP_STIFFNESS, positive=True),
        stop_damping=ctx.number(el, "stop_damping", 0.0, nonneg=True),
    )
