"""The physics study's set-up builder: each set-up compiles to the model options it names."""

import math

import mujoco
import pytest

from ssrl.studies import physics as ps
from ssrl.tasks import checkpoints as cp
from ssrl.tasks import truck


def _model(setup, arena=False):
    xml = (cp if arena else truck).get_model_and_assets()[0]
    return mujoco.MjModel.from_xml_string(ps.apply_setup(xml, setup, arena=arena))


def _mjb(model):
    import numpy as np

    buffer = np.zeros(mujoco.mj_sizeModel(model), np.uint8)
    mujoco.mj_saveModel(model, None, buffer)
    return buffer.tobytes()


def _collides(model, name):
    g = model.geom(name)
    return bool(g.contype[0] or g.conaffinity[0])


@pytest.mark.parametrize("setup", ps.SETUPS, ids=lambda s: s.name)
def test_every_setup_builds_the_options_it_names(setup):
    for arena in (False, True):
        m = _model(setup, arena)
        assert m.opt.timestep == pytest.approx(setup.timestep)
        assert mujoco.mjtIntegrator(m.opt.integrator).name == f"mjINT_{setup.integrator.upper()}"
        assert mujoco.mjtCone(m.opt.cone).name == f"mjCONE_{setup.cone.upper()}"
        assert m.opt.iterations == setup.iterations and m.opt.ls_iterations == setup.ls_iterations
        assert m.opt.tolerance == pytest.approx(setup.tolerance)
        assert m.opt.noslip_iterations == setup.noslip_iterations
        for flag in mujoco.mjtDisableBit.__members__.values():
            name = flag.name.removeprefix("mjDSBL_").lower()
            if name == "mjndisable":
                continue
            assert bool(m.opt.disableflags & flag.value) == (name in setup.disable), name
        contact = setup.body_contact
        if arena and setup.arena_body_contact is not None:
            contact = setup.arena_body_contact
        for geom in ps.BODY_GEOMS:
            assert _collides(m, geom) == contact, (geom, arena)
        for geom in ps.TYRE_GEOMS:
            assert _collides(m, geom)
        assert setup.substeps * setup.timestep == pytest.approx(truck.CONTROL_TIMESTEP)


def test_the_default_model_is_the_chosen_setup_and_old_differs_only_as_named():
    for arena in (False, True):
        xml = (cp if arena else truck).get_model_and_assets()[0]
        default = mujoco.MjModel.from_xml_string(xml)
        assert _mjb(default) == _mjb(_model(ps.CHOSEN, arena))
    old = _model(ps.OLD)
    assert old.opt.timestep == 0.005 and mujoco.mjtCone(old.opt.cone).name == "mjCONE_PYRAMIDAL"
    assert all(_collides(old, g) for g in ps.BODY_GEOMS)


def test_bad_setups_are_refused():
    with pytest.raises(ValueError, match="timestep 0.003"):
        ps.Setup("x", timestep=0.003)
    with pytest.raises(ValueError, match=r"unknown <flag> switch\(es\) \['gravty'\]"):
        ps.Setup("x", disable=("gravty",))
    with pytest.raises(ValueError, match="is it the truck model"):
        ps.apply_setup("<mujoco><worldbody/></mujoco>", ps.OLD)


def test_servo_settling_time_and_bench_row():
    import numpy as np

    assert ps.settling_time(np.array([0.5, 1.1, 0.99, 1.0])) == pytest.approx(0.3)
    assert ps.settling_time(np.array([1.0, 1.0])) == pytest.approx(0.1)
    assert math.isinf(ps.settling_time(np.array([0.5, 0.9])))
    row = ps.bench_physics_per_second(seconds=0.2, rounds=1)
    assert row.measured > 0 and row.baseline > 0 and row.unit == "ms"
    assert row.ratio == pytest.approx(row.measured / row.baseline)


def test_quick_study_of_one_setup_prints_every_check(capsys):
    rows = ps.run_study([ps.CHOSEN], long_steps=50, rounds=1)
    out = capsys.readouterr().out
    assert [c.name for c in rows[0].checks] == [
        "averaging over the input grid",
        "yaw rate r w tan(theta)/L and no slip",
        "Leader alone misses, with a copying partner reaches",
        "determinism",
        "50 random control steps",
        "servo step responses",
        "Exp2 pits trap; episodes",
        "Exp2 flat boxes: bicycle, seams",
    ]
    assert rows[0].passed, out
    assert "passes all" in out
