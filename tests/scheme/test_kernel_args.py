"""The compiled steps' argument lists against their one declaration (kernel.CONST_ARGS & co.):
an argument added, dropped or swapped in a signature, or packed from the wrong attribute, fails
here instead of compiling silently."""

from __future__ import annotations

import inspect

import numpy as np
import pytest

from sfdia.scheme import Scheme
from sfdia.scheme import gkernel as GK
from sfdia.scheme import kernel as KN


def _params(fn) -> tuple[str, ...]:
    return tuple(inspect.signature(fn.py_func).parameters)


@pytest.mark.parametrize("mod, step, run", [(KN, KN.scheme_step, KN.scheme_run),
                                            (GK, GK.gos_step, GK.gos_run)])
def test_the_signatures_follow_the_declaration(mod, step, run):
    head_step = ("s", "t", "first")
    head_run = ("S", "t", "first")
    assert _params(step) == (*head_step, *mod.CONST_ARGS, *mod.STATE_ARGS, *mod.WORK_ARGS,
                             *mod.STEP_OUT_ARGS)
    assert _params(run) == (*head_run, *mod.CONST_ARGS, *mod.STATE_ARGS, *mod.RUN_OUT_ARGS)
    names = (*mod.CONST_ARGS, *mod.STATE_ARGS, *mod.WORK_ARGS, *mod.STEP_OUT_ARGS)
    assert len(set(names)) == len(names)


def _assert_packed_by_name(sch, mod) -> None:
    """Every array a scheme passes to its compiled step is its attribute of the declared name."""
    for names, packed in ((mod.CONST_ARGS, sch._const()), (mod.STATE_ARGS, sch._state())):
        assert len(packed) == len(names)
        for name, arr in zip(names, packed, strict=True):
            assert arr is getattr(sch, mod.ARG_ATTRS.get(name, "_" + name)), name


def test_the_generalised_scheme_packs_each_argument_by_its_name():
    import dataclasses

    from sfdia.scheme.generalised import GeneralisedScheme
    from sfdia.signals import SensorConfig
    from sfdia.synthetic import synthetic_config, synthetic_table
    from sfdia.training.generalised import train_generalised, tune_generalised

    cfg = synthetic_config()
    every = SensorConfig("synthetic_all", tuple(dataclasses.replace(s, role="monitored")
                                                for s in cfg.sensors), "every sensor monitored")
    va = synthetic_table(300, 5.0, seed=12)
    model = train_generalised(synthetic_table(600, 5.0, seed=11), va, every).model
    model.thresholds, _ = tune_generalised(model, va)
    _assert_packed_by_name(GeneralisedScheme(model), GK)


def test_the_scheme_packs_each_argument_by_its_name(synth_model):
    sch = Scheme(synth_model)
    _assert_packed_by_name(sch, KN)
    # the arrays are the scheme's own (a restart keeps the networks, the state is new)
    C = sch._C
    sch.restart()
    assert sch._state()[KN.STATE_ARGS.index("C")] is C
    sch._ensure_buffers()
    assert len(sch._step_buf) == len(KN.WORK_ARGS)
    assert len(sch._step_out) == len(KN.STEP_OUT_ARGS)
    # the layout the step writes the threshold in force to
    assert sch._state()[KN.STATE_ARGS.index("fstate")].shape == (KN.N_FSTATE,
                                                                  len(synth_model.monitored))
    assert np.all(np.isfinite(sch._state()[KN.STATE_ARGS.index("fstate")][KN.S_TSEFF]))
