"""A measured SimState builds its contacts when first read (sgenv.sim._Measured), and the
env reuses the law of a held action: the same values, the same instances, as before."""

from __future__ import annotations

import copy
import dataclasses
import pickle

import numpy as np
import pytest

from planner_service.core.scene import load_scene
from sgenv.env import SharedGraspEnv
from sgenv.physics import ENGINES
from sgenv.sim import SharedGraspSim, SimConfig, SimState
from sgenv.tasks import get_task


def _bits(x):
    """Every value to its exact bits (floats as hex, arrays as bytes), types kept."""
    if isinstance(x, float):
        return ("float", x.hex())
    if isinstance(x, np.ndarray):
        return ("ndarray", str(x.dtype), x.shape, x.tobytes())
    if isinstance(x, (list, tuple)):
        return (type(x).__name__, tuple(_bits(v) for v in x))
    if isinstance(x, dict):
        return ("dict", tuple((k, _bits(v)) for k, v in x.items()))
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return (
            type(x).__name__,
            tuple((f.name, _bits(getattr(x, f.name))) for f in dataclasses.fields(x)),
        )
    return (type(x).__name__, x)


def _pivoted(engine: str) -> SharedGraspSim:
    """cube-palm after a pivot: the bottom-right corner lifted (a separated scene contact)."""
    s = SharedGraspSim(load_scene("cube-palm"), SimConfig(engine=engine))
    s.reset(seed=0)
    for _ in range(30):
        s.step((-0.05, 0.0, 0.5))
    return s


@pytest.mark.parametrize("engine", ENGINES)
def test_unread_state_gives_the_forces_letters_and_names_of_its_contacts(engine):
    s = _pivoted(engine)
    lazy, built = s.state(), s.state()  # one measurement twice (no step between)
    contacts, named = built.contacts, built.named_contacts  # built now
    assert "s" in built.mode and named
    # read without building: the values of the built contacts
    moment, normal, tangential = lazy.loads()
    assert "_measured" in vars(lazy)
    assert moment == [(c.name, c.normal_force) for c in named]
    assert normal == [c.normal_force for c in contacts]
    assert tangential == [c.tangential_force for c in contacts]
    assert lazy.realized_by_name == {c.name: c.mode for c in named}
    assert lazy.mode == "".join(c.mode for c in contacts)
    assert _bits(lazy.contact_normal_forces) == _bits(np.array(normal))
    assert "_measured" in vars(lazy)  # still not built
    # built: the constructor's instance (its fields, in field order, nothing else)
    assert _bits(lazy) == _bits(built)
    names = [f.name for f in dataclasses.fields(SimState)]
    assert list(vars(lazy)) == names == list(vars(built))
    oracle = SimState(**{name: getattr(built, name) for name in names})
    assert _bits(oracle) == _bits(built) and repr(oracle) == repr(built)
    assert oracle.loads() == built.loads() == (moment, normal, tangential)
    s.close()


@pytest.mark.parametrize("engine", ENGINES)
def test_unread_state_pickles_copies_and_replaces_as_a_built_one(engine):
    s = _pivoted(engine)
    reference = s.state()
    expected = _bits(reference)  # (builds it)
    for made in (
        lambda st: pickle.loads(pickle.dumps(st)),
        copy.copy,
        copy.deepcopy,
        lambda st: dataclasses.replace(st, time=st.time),
    ):
        st = s.state()
        assert "_measured" in vars(st)
        other = made(st)
        assert _bits(other) == expected
        assert list(vars(other)) == [f.name for f in dataclasses.fields(SimState)]
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.state().contacts = ()  # type: ignore[misc]
    assert SimState.named_contacts == ()  # the field's default, as before
    s.close()


def test_held_action_reuses_its_law_with_the_same_trajectory():
    task = get_task("pivot-slide")

    def run(reuse: bool) -> list:
        env = SharedGraspEnv(task.scene, task, sim_config=SimConfig(engine="mujoco"))
        env.reset(seed=0)
        nx, ny = env.grasp_normal.tolist()  # press along the grasp normal, slide along it
        action = {
            "R_a": np.array([[nx, ny, 0.0], [-ny, nx, 0.0], [0.0, 0.0, 1.0]]),
            "n_af": 1,
            "omega_av": np.array([0.01, 0.0, 0.0]),
            "eta_af": np.array([15.0, 0.0, 0.0]),
        }
        out, laws = [], []
        for _ in range(6):
            if not reuse:
                env._last_law = None  # a law made again every period
            laws.append(env._law(action))
            out.append(_bits(env.step(action)[:4]))
        if reuse:  # one law for the held action, a new one for new gains
            assert all(law is laws[0] for law in laws)
            env.controller.gains = dataclasses.replace(env.controller.gains)
            assert env._law(action) is not laws[0]
        else:
            assert len({id(law) for law in laws}) > 1
        env.close()
        return out

    assert run(True) == run(False)
