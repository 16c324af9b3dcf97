"""Perturbations of the simulated physics only, and the randomization files that draw them.

The robustness experiments (``sgenv trials``) ask how a plan survives a world that
differs from the planner's model. A :class:`SimPerturbation` changes what the
SIMULATOR is built from -- friction, contact geometry, the object, gravity, external
wrenches, the wrist sensor, the force loop's gain -- while the planner, the task and
the scene of the moment keep the nominal scene (:class:`sgenv.env.SharedGraspEnv`'s
``perturbation``: ``initial_scene`` stays nominal, ``env.sim`` is built from
:meth:`SimPerturbation.apply`). White sensor noise alone does not separate a robust
plan from a fragile one (the force loop averages it away); a friction or geometry
error does, because the physics then differs from the model the plan was made on.

Fields (defaults: nominal; every field has declared bounds)
-----------------------------------------------------------
``table_friction_scale``, ``hand_friction_scale``
    Factors on the friction coefficients of the environment contacts and of the hand
    contacts. Bullet keeps one coefficient per body (:mod:`sgenv.sim`, "Friction"): the
    contacts that share a table slab or the hand share one factor.
``hand_contact_offset``
    m: a fingertip (one hand contact) touches the object this much further along the
    face, along its t_L = (-n_y, n_x) (clipped to the face). The hand frame H stays:
    the contact is where the planner does not think it is. A palm's two contacts are
    the box's corners wherever the palm sits, so the offset leaves a palm unchanged.
``object_width_scale``, ``object_height_scale``, ``object_mass_scale``
    The box's size (scaled about the centroid of its environment contacts, so it
    stays on its table; the hand moves with its contacts) and mass.
``table_tilt``
    rad, counter-clockwise: the table -- and the robot standing on it -- tilted in
    gravity; modelled as gravity turned by ``-table_tilt`` in the scene frame.
``gravity``
    false: no gravity.
``external_force_x``, ``external_force_y``, ``external_torque``
    A constant wrench on the object (N, N, N m; W axes, at its centre), from reset.
``impulse_force_x``, ``impulse_force_y``, ``impulse_torque``, ``impulse_time``, ``impulse_duration``
    A wrench added for ``impulse_duration`` s, ``impulse_time`` s after the task
    start (the end of the preload); impulse = wrench x duration.
``sensor_bias_x``, ``sensor_bias_y``, ``sensor_bias_torque``
    Added to every wrist reading f_H, in H (N, N, N m).
``sensor_noise_force``, ``sensor_noise_torque``
    Standard deviation of white noise on fx, fy (N) and tau (N m), added in variance
    to the settings' ``sensor_noise``; drawn from the env's reset seed.
``sensor_delay``
    s: the wrist sensor reports the reading of this long ago (whole physics steps).
``sensor_rotation``
    rad: the wrist sensor's force axes turned from H's (a misaligned mount): the force
    loop applies its force target turned by ``-sensor_rotation``. It turns the whole
    measured wrench; a plan whose force loop holds the normal force only sees its
    normal force change.
``force_direction_error``
    rad: the HFVC's force target ``eta_af`` turned by this angle in its force-controlled
    plane (the first two rows of ``R_a``, scaled units; docs/method.md §7) before the
    force loop tracks it -- the error Φ_c measures: the angle the force direction may
    turn before another mode's cone projection is reached. No effect on a plan with
    ``n_af < 2`` (:class:`sgenv.control.ControlGains`).
``force_gain_scale``
    Factor on the force loop's admittance ``force_gain``: its bandwidth k_f k scales
    with it (:mod:`sgenv.control`).

Randomization files (``configs/randomization/*.yaml``)
------------------------------------------------------
A mapping from field names to a distribution; fields not named stay nominal::

    table_friction_scale: {lo: 0.8, hi: 1.2}          # uniform on [lo, hi]
    sensor_bias_y: {mean: 0.0, std: 0.5}              # normal, clipped to the field's bounds
    object_mass_scale: {mean: 1.0, std: 0.1, lo: 0.8, hi: 1.2}   # normal clipped to [lo, hi]
    gravity: {choice: [true, false]}                  # one of the values, equally likely
    impulse_duration: 0.02                            # a constant

Bundled files resolve by name (``default``, ``none``, ``friction``, ``force-direction``,
``external-force``; :func:`randomization_names`). Bad files raise
:class:`RandomizationError`, one line ``"<file>: <field>: <problem>"``, e.g.
``"default.yaml: table_friction_scale.hi: must be >= lo (1.2), got 0.8"``.

Draws. :meth:`Randomization.draw` ``(seed, trial)`` draws every field from its own
generator, ``numpy.random.default_rng([seed, trial, crc32(field name)])``: a trial's
perturbation depends on the seed, the trial index and the field only -- not on the
order trials run in, on the worker, or on which other fields the file names.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import os
import typing
import zlib
from dataclasses import dataclass
from importlib.resources import files
from pathlib import Path
from typing import Annotated, Any

import msgspec
import numpy as np

from planner_service.core.errors import (
    SettingsError,
    check_dataclass,
    field_problem,
    join_field,
    show,
)
from planner_service.core.planar import rotation
from planner_service.core.scene import BoxObject, Pose, Scene
from planner_service.core.yaml_files import YamlFileError, parse_yaml

if typing.TYPE_CHECKING:  # imported where used: the declaration stays free of pybullet
    from sgenv.control import ControlGains  # (sgenv.messages declares the episode header's
    from sgenv.sim import SimConfig, SimDisturbance  # perturbation field with it)

__all__ = [
    "RANDOMIZATION_PACKAGE",
    "Distribution",
    "Randomization",
    "RandomizationError",
    "SimPerturbation",
    "load_randomization",
    "randomization_names",
    "trial_seed",
]

RANDOMIZATION_PACKAGE = "sgenv.randomization_data"  # configs/randomization, installed
_SUFFIXES = (".yaml", ".yml")

# Bounds of the fields (msgspec.Meta, checked by SimPerturbation.__post_init__). Each is
# far beyond a sensible perturbation but keeps the world buildable and physical: a
# friction factor of 10 reaches Bullet's maximum coefficient from mu = 1; an object
# scaled by 1/2..2; a tilt of 0.5 rad (29 deg); wrenches of 100 N (6.7 K_F) and 10 N m;
# a 0.1 s (100-step) sensor delay, 5x the control period.
_SCALE = Annotated[float, msgspec.Meta(ge=0.0, le=10.0)]
_SIZE_SCALE = Annotated[float, msgspec.Meta(ge=0.5, le=2.0)]
_MASS_SCALE = Annotated[float, msgspec.Meta(ge=0.01, le=100.0)]
_FORCE = Annotated[float, msgspec.Meta(ge=-100.0, le=100.0)]  # N
_TORQUE = Annotated[float, msgspec.Meta(ge=-10.0, le=10.0)]  # N m


class RandomizationError(SettingsError):
    """A bad randomization file (one line ``"<file>: <field>: <problem>"``)."""


@dataclass(frozen=True)
class SimPerturbation:
    """Changes to the simulated physics (module docstring); the default changes nothing.

    Raises
    ------
    SettingsError
        ``"SimPerturbation.<field>: <problem>"`` for a value out of its bounds.
    """

    table_friction_scale: _SCALE = 1.0
    hand_friction_scale: _SCALE = 1.0
    hand_contact_offset: Annotated[float, msgspec.Meta(ge=-0.05, le=0.05)] = 0.0  # m
    object_width_scale: _SIZE_SCALE = 1.0
    object_height_scale: _SIZE_SCALE = 1.0
    object_mass_scale: _MASS_SCALE = 1.0
    table_tilt: Annotated[float, msgspec.Meta(ge=-0.5, le=0.5)] = 0.0  # rad
    gravity: bool = True
    external_force_x: _FORCE = 0.0
    external_force_y: _FORCE = 0.0
    external_torque: _TORQUE = 0.0
    impulse_force_x: _FORCE = 0.0
    impulse_force_y: _FORCE = 0.0
    impulse_torque: _TORQUE = 0.0
    impulse_time: Annotated[float, msgspec.Meta(ge=0.0, le=100.0)] = 0.0  # s after the task start
    impulse_duration: Annotated[float, msgspec.Meta(ge=0.0, le=10.0)] = 0.02  # s
    sensor_bias_x: _FORCE = 0.0
    sensor_bias_y: _FORCE = 0.0
    sensor_bias_torque: _TORQUE = 0.0
    sensor_noise_force: Annotated[float, msgspec.Meta(ge=0.0, le=100.0)] = 0.0  # N
    sensor_noise_torque: Annotated[float, msgspec.Meta(ge=0.0, le=10.0)] = 0.0  # N m
    sensor_delay: Annotated[float, msgspec.Meta(ge=0.0, le=0.1)] = 0.0  # s
    sensor_rotation: Annotated[float, msgspec.Meta(ge=-1.0, le=1.0)] = 0.0  # rad (57 deg)
    force_direction_error: Annotated[float, msgspec.Meta(ge=-math.pi, le=math.pi)] = 0.0  # rad
    force_gain_scale: _SCALE = 1.0

    def __post_init__(self) -> None:
        check_dataclass(self, SettingsError, "SimPerturbation.")

    def changed(self) -> dict[str, Any]:
        """The fields that differ from nominal, ``{name: value}``."""
        nominal = SimPerturbation()
        return {
            f.name: getattr(self, f.name)
            for f in dataclasses.fields(self)
            if getattr(self, f.name) != getattr(nominal, f.name)
        }

    # ------------------------------------------------------------------ apply
    def apply(
        self, scene: Scene, config: SimConfig | None = None, gains: ControlGains | None = None
    ) -> tuple[Scene, SimConfig, ControlGains, SimDisturbance]:
        """The simulator's scene, config, controller gains and disturbance under this perturbation.

        Parameters
        ----------
        scene : Scene
            The nominal scene (with a box object); it is not changed.
        config : SimConfig, optional
            The nominal simulator settings (default ``SimConfig()``).
        gains : ControlGains, optional
            The nominal force-loop gains (default ``ControlGains()``).

        Returns
        -------
        (Scene, SimConfig, ControlGains, SimDisturbance)
            For ``SharedGraspSim(scene, config, disturbance=...)`` and its controller.
        """
        from sgenv.control import ControlGains
        from sgenv.sim import SimConfig, SimDisturbance

        config = config or SimConfig()
        gains = gains or ControlGains()
        out = self._geometry(scene)
        out = dataclasses.replace(
            out,
            environment=tuple(
                dataclasses.replace(c, friction=c.friction * self.table_friction_scale)
                for c in out.environment
            ),
            hand_contacts=tuple(
                dataclasses.replace(c, friction=c.friction * self.hand_friction_scale)
                for c in out.hand_contacts
            ),
        )
        g = np.asarray(config.gravity if self.gravity else (0.0, 0.0), dtype=float)
        gx, gy = rotation(-self.table_tilt) @ g  # the table turned by +tilt in gravity
        nx, ny, nt = config.sensor_noise
        noise = (
            math.hypot(nx, self.sensor_noise_force),
            math.hypot(ny, self.sensor_noise_force),
            math.hypot(nt, self.sensor_noise_torque),
        )
        sim_config = dataclasses.replace(config, gravity=(float(gx), float(gy)), sensor_noise=noise)
        sim_gains = dataclasses.replace(
            gains,
            force_gain=gains.force_gain * self.force_gain_scale,
            force_direction_error=gains.force_direction_error + self.force_direction_error,
        )
        disturbance = SimDisturbance(
            external_wrench=(self.external_force_x, self.external_force_y, self.external_torque),
            impulse_wrench=(self.impulse_force_x, self.impulse_force_y, self.impulse_torque),
            impulse_start=self.impulse_time,
            impulse_duration=self.impulse_duration,
            sensor_bias=(self.sensor_bias_x, self.sensor_bias_y, self.sensor_bias_torque),
            sensor_delay_steps=int(round(self.sensor_delay / config.time_step)),
            sensor_rotation=self.sensor_rotation,
        )
        return out, sim_config, sim_gains, disturbance

    def _geometry(self, scene: Scene) -> Scene:
        """Object size and mass, and the hand contacts' offset along their face."""
        box = scene.object
        if box is None:
            raise SettingsError(
                "object", "missing: a perturbation needs the box object", source=scene.name
            )
        sx, sy = self.object_width_scale, self.object_height_scale
        r_o, c_o = rotation(box.pose.angle), np.asarray(box.pose.position, dtype=float)
        r_h, p_h = rotation(scene.hand.angle), np.asarray(scene.hand.position, dtype=float)
        env_w = scene.environment_positions
        hand_w = scene.hand_positions @ r_h.T + p_h
        # scale the box in its own frame about the centroid of its environment contacts
        anchor = ((env_w - c_o) @ r_o).mean(axis=0)
        scale = np.array([sx, sy])

        def scaled(p_w: np.ndarray) -> np.ndarray:
            local = (p_w - c_o) @ r_o
            return (anchor + scale * (local - anchor)) @ r_o.T + c_o

        size = (box.size[0] * sx, box.size[1] * sy)
        center = scaled(c_o[None, :])[0]
        env_new = scaled(env_w)
        hand_new = scaled(hand_w)
        hand_pos = p_h + (hand_new - hand_w).mean(axis=0)  # the hand follows its contacts
        # slide a fingertip contact along its face, within the face (a palm's contacts are
        # the box's corners wherever the palm is: the offset leaves them)
        d = self.hand_contact_offset
        if d and len(scene.hand_contacts) == 1:
            half = np.array(size) / 2
            normals_w = scene.hand_normals @ r_h.T
            for i, n_w in enumerate(normals_w):
                local = (hand_new[i] - center) @ r_o
                n_l = n_w @ r_o  # into the object: the face's inward normal
                axis = 0 if abs(n_l[1]) >= abs(n_l[0]) else 1  # along the face
                t_l = np.array([-n_l[1], n_l[0]])
                local = local + d * t_l
                local[axis] = float(np.clip(local[axis], -half[axis], half[axis]))
                hand_new[i] = local @ r_o.T + center
        hand_local = (hand_new - hand_pos) @ r_h
        return dataclasses.replace(
            scene,
            hand=Pose((float(hand_pos[0]), float(hand_pos[1])), scene.hand.angle),
            environment=tuple(
                dataclasses.replace(c, position=(float(p[0]), float(p[1])))
                for c, p in zip(scene.environment, env_new, strict=True)
            ),
            hand_contacts=tuple(
                dataclasses.replace(c, position=(float(p[0]), float(p[1])))
                for c, p in zip(scene.hand_contacts, hand_local, strict=True)
            ),
            object=BoxObject(
                size=(float(size[0]), float(size[1])),
                mass=box.mass * self.object_mass_scale,
                pose=Pose((float(center[0]), float(center[1])), box.pose.angle),
                shape=box.shape,
            ),
        )


#: The fields of :class:`SimPerturbation`, in declaration order.
FIELDS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(SimPerturbation))


def _field_bounds() -> dict[str, tuple[float, float] | None]:
    """Declared [lo, hi] of each numeric field (None for the boolean ``gravity``)."""
    hints = typing.get_type_hints(SimPerturbation, include_extras=True)
    out: dict[str, tuple[float, float] | None] = {}
    for name in FIELDS:
        meta = [m for m in getattr(hints[name], "__metadata__", ()) if isinstance(m, msgspec.Meta)]
        if not meta:
            out[name] = None
            continue
        m = meta[0]
        lo, hi = (m.ge if m.ge is not None else m.gt), (m.le if m.le is not None else m.lt)
        assert lo is not None and hi is not None, name  # every numeric field is bounded
        out[name] = (float(lo), float(hi))
    return out


_BOUNDS = _field_bounds()


# ---------------------------------------------------------------- randomization
class Distribution(msgspec.Struct, forbid_unknown_fields=True, frozen=True, kw_only=True):
    """One field's distribution: ``{lo, hi}`` uniform, ``{mean, std}`` normal (clipped to
    ``[lo, hi]`` if given, else to the field's bounds), or ``{choice: [...]}``."""

    lo: float | None = None
    hi: float | None = None
    mean: float | None = None
    std: float | None = None
    choice: list[bool | float] | None = None

    @property
    def kind(self) -> str:
        """``"choice"``, ``"normal"`` or ``"uniform"``."""
        if self.choice is not None:
            return "choice"
        return "normal" if self.mean is not None or self.std is not None else "uniform"


_Value = bool | float | Distribution


@dataclass(frozen=True)
class Randomization:
    """A randomization file: one distribution (or constant) per named field.

    Attributes
    ----------
    source : str
        Where it came from (file name), for messages.
    fields : tuple of (str, bool or float or Distribution)
        In file order.
    """

    source: str
    fields: tuple[tuple[str, Any], ...] = ()

    @property
    def names(self) -> tuple[str, ...]:
        """The fields the file names."""
        return tuple(name for name, _ in self.fields)

    def draw_values(self, seed: int, trial: int) -> dict[str, bool | float]:
        """The drawn value of every named field for (seed, trial), ``{name: value}``."""
        out: dict[str, bool | float] = {}
        for name, spec in self.fields:
            if not isinstance(spec, Distribution):
                out[name] = spec
                continue
            rng = np.random.default_rng([seed, trial, zlib.crc32(name.encode())])
            if spec.kind == "choice":
                assert spec.choice is not None
                value: bool | float = spec.choice[int(rng.integers(len(spec.choice)))]
            elif spec.kind == "normal":
                bounds = _BOUNDS[name]
                assert bounds is not None and spec.mean is not None and spec.std is not None
                lo = bounds[0] if spec.lo is None else spec.lo
                hi = bounds[1] if spec.hi is None else spec.hi
                value = float(np.clip(rng.normal(spec.mean, spec.std), lo, hi))
            else:
                assert spec.lo is not None and spec.hi is not None
                value = float(rng.uniform(spec.lo, spec.hi))
            out[name] = value
        return out

    def draw(self, seed: int, trial: int) -> SimPerturbation:
        """The perturbation of trial ``trial`` under ``seed`` (module docstring, "Draws")."""
        return _perturbation(self.draw_values(seed, trial))

    def extremes(self) -> list[tuple[str, SimPerturbation]]:
        """``("<field>.lo"/".hi"/".choice[i]", perturbation)`` with one field at an end of its
        range and the others nominal: what a caller builds once to check the world stays buildable."""
        out: list[tuple[str, SimPerturbation]] = []
        for name, spec in self.fields:
            if not isinstance(spec, Distribution):
                out.append((name, _perturbation({name: spec})))
            elif spec.kind == "choice":
                assert spec.choice is not None
                out += [
                    (f"{name}.choice[{i}]", _perturbation({name: v}))
                    for i, v in enumerate(spec.choice)
                ]
            else:
                bounds = _BOUNDS[name]
                assert bounds is not None
                lo = spec.lo if spec.lo is not None else bounds[0]
                hi = spec.hi if spec.hi is not None else bounds[1]
                out += [
                    (f"{name}.lo", _perturbation({name: lo})),
                    (f"{name}.hi", _perturbation({name: hi})),
                ]
        return out


def _perturbation(values: dict[str, Any]) -> SimPerturbation:
    """``SimPerturbation(**values)`` (field names checked by the caller)."""
    return SimPerturbation(**values)


def trial_seed(seed: int, trial: int) -> int:
    """The env's reset seed of trial ``trial`` (sensor noise, pose noise): a 32-bit integer
    of ``numpy.random.SeedSequence([seed, trial])``, a function of (seed, trial) only."""
    return int(np.random.SeedSequence([seed, trial]).generate_state(1)[0])


def _check_value(source: str, name: str, where: str, value: Any) -> None:
    try:
        _perturbation({name: value})
    except SettingsError as exc:
        raise RandomizationError(where, exc.problem, source=source) from None


def randomization_from_dict(data: Any, *, source: str = "randomization") -> Randomization:
    """Validate the mapping of a randomization file (see the module docstring).

    Raises
    ------
    RandomizationError
        ``"<source>: <field>[.<key>]: <problem>"``.
    """
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise RandomizationError(
            "(top level)",
            "expected a mapping from perturbation fields to distributions",
            source=source,
        )
    fields: list[tuple[str, Any]] = []
    for key, raw in data.items():
        name = str(key)
        if name not in FIELDS:
            close = difflib.get_close_matches(name, FIELDS, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise RandomizationError(
                name,
                f"unknown perturbation field (allowed: {', '.join(FIELDS)}){hint}",
                source=source,
            )
        boolean = _BOUNDS[name] is None
        if isinstance(raw, bool) != boolean and not isinstance(raw, dict):
            want = (
                "true, false or {choice: [...]}"
                if boolean
                else "a number or {lo, hi} / {mean, std} / {choice}"
            )
            raise RandomizationError(name, f"must be {want}, got {show(raw)}", source=source)
        try:
            spec = msgspec.convert(raw, _Value)
        except msgspec.ValidationError as exc:
            path, problem = field_problem(exc, Distribution, raw)
            raise RandomizationError(join_field(name, *path), problem, source=source) from None
        if not isinstance(spec, Distribution):
            _check_value(source, name, name, spec)
            fields.append((name, spec))
            continue
        _check_distribution(source, name, spec, boolean)
        fields.append((name, spec))
    return Randomization(source, tuple(fields))


def _check_distribution(source: str, name: str, spec: Distribution, boolean: bool) -> None:
    def fail(key: str, problem: str) -> RandomizationError:
        return RandomizationError(join_field(name, key), problem, source=source)

    if spec.choice is not None:
        others = [k for k in ("lo", "hi", "mean", "std") if getattr(spec, k) is not None]
        if others:
            raise fail(others[0], "not allowed with choice")
        if not spec.choice:
            raise fail("choice", "must name at least one value")
        for i, v in enumerate(spec.choice):
            if isinstance(v, bool) != boolean:
                raise fail(
                    f"choice[{i}]",
                    f"must be {'true or false' if boolean else 'a number'}, got {show(v)}",
                )
            _check_value(source, name, join_field(name, "choice", i), v)
        return
    if boolean:
        raise RandomizationError(
            name, "a boolean field takes true, false or {choice: [...]}", source=source
        )
    if spec.kind == "normal":
        if spec.mean is None:
            raise fail("mean", "missing (a normal distribution needs mean and std)")
        if spec.std is None:
            raise fail("std", "missing (a normal distribution needs mean and std)")
        if not (math.isfinite(spec.std) and spec.std >= 0):
            raise fail("std", f"must be >= 0, got {show(spec.std)}")
        _check_value(source, name, join_field(name, "mean"), spec.mean)
    else:
        if spec.lo is None:
            raise fail("lo", "missing (a uniform distribution needs lo and hi)")
        if spec.hi is None:
            raise fail("hi", "missing (a uniform distribution needs lo and hi)")
    for key in ("lo", "hi"):
        value = getattr(spec, key)
        if value is not None:
            _check_value(source, name, join_field(name, key), value)
    if spec.lo is not None and spec.hi is not None and spec.hi < spec.lo:
        raise fail("hi", f"must be >= lo ({spec.lo:g}), got {spec.hi:g}")


def randomization_names() -> list[str]:
    """Names of the bundled randomization files (``configs/randomization/*.yaml``), sorted."""
    return sorted(
        e.name[:-5]
        for e in files(RANDOMIZATION_PACKAGE).iterdir()
        if e.name.endswith(".yaml") and e.is_file()
    )


def load_randomization(path_or_name: str | os.PathLike[str] | None) -> Randomization:
    """A randomization file or bundled name (None: no perturbation).

    Raises
    ------
    RandomizationError
        An unknown name, an unreadable file, invalid YAML or a bad field (one line).
    """
    if path_or_name is None:
        return Randomization("(none)")
    text_arg = os.fspath(path_or_name)
    is_path = (
        isinstance(path_or_name, os.PathLike)
        or os.sep in text_arg
        or text_arg.lower().endswith(_SUFFIXES)
    )
    if not is_path and text_arg in randomization_names():
        source = f"{text_arg}.yaml"
        text = (files(RANDOMIZATION_PACKAGE) / source).read_text(encoding="utf-8")
    else:
        source = text_arg
        path = Path(text_arg)
        if not is_path and not path.is_file():
            raise RandomizationError(
                "randomization",
                f"unknown randomization {text_arg!r} (known: {', '.join(randomization_names())}; or a file)",
            )
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
            raise RandomizationError("file", f"cannot read: {reason}", source=source) from None
    try:
        data = parse_yaml(text, source)
    except YamlFileError as exc:
        raise RandomizationError(exc.field, exc.problem, source=source) from None
    return randomization_from_dict(data, source=source)
